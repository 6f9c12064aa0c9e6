"""Draw a generated map with its actors to a PNG (matplotlib).

Usage::

    python examples/draw_map.py --scenario urban --seed 0 --out map.png [--frame 0] [--trails]
"""

from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as PatchPolygon  # noqa: E402

from scenegym.geometry import box_corners  # noqa: E402
from scenegym.scene import ACTOR_CLASSES, MATERIALS  # noqa: E402

CLASS_COLORS = {
    "car": "#1f77b4",
    "suv": "#2ca02c",
    "truck": "#ff7f0e",
    "bus": "#9467bd",
    "pedestrian": "#d62728",
    "cyclist": "#e377c2",
}
MATERIAL_COLORS = {"building": "#8c8c8c", "pole": "#222222", "vegetation": "#3a7d2c"}


def _fill(ax, geom, **kw) -> None:
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        ax.add_patch(PatchPolygon(np.asarray(poly.exterior.coords), closed=True, **kw))
        for ring in poly.interiors:
            ax.add_patch(PatchPolygon(np.asarray(ring.coords), closed=True, fc="white", ec="none"))


def _lines(ax, geom, **kw) -> None:
    for line in getattr(geom, "geoms", [geom]):
        if line.is_empty:
            continue
        xy = np.asarray(line.coords)
        ax.plot(xy[:, 0], xy[:, 1], **kw)


def draw(scene, out: str, frame: int = 0, trails: bool = True) -> None:
    """Render ``scene`` at ``frame`` (map layers, structures, actor boxes) into ``out``."""
    layers = scene.map.layers
    fig, ax = plt.subplots(figsize=(14, 10), dpi=110)
    _fill(ax, layers["sidewalks"], fc="#e8dcc8", ec="none")
    _fill(ax, layers["parking"], fc="#c9d6e3", ec="none")
    _fill(ax, layers["drivable"], fc="#b8b8b8", ec="none")
    _fill(ax, layers["junctions"], fc="#a9a9a9", ec="none")
    _lines(ax, layers["markings"], color="white", lw=0.6)
    _lines(ax, layers["centerlines"], color="#f2d45c", lw=0.3, ls=":")
    st = scene.map.structures
    for box, mat in zip(st.boxes, st.material):
        name = MATERIALS[int(mat)]
        ax.add_patch(
            PatchPolygon(
                box_corners(box), closed=True, fc=MATERIAL_COLORS.get(name, "k"), ec="none"
            )
        )
    for a in range(scene.n_actors):
        if trails:
            xy = scene.boxes[: frame + 1, a, :2]
            xy = xy[scene.valid[: frame + 1, a]]
            if len(xy) > 1:
                ax.plot(xy[:, 0], xy[:, 1], color="#444444", lw=0.5)
        if not scene.valid[frame, a]:
            continue
        if a == scene.ego_index:
            color = "#d62728"
        elif scene.parked[a]:
            color = "#7f7f7f"
        else:
            color = CLASS_COLORS[ACTOR_CLASSES[int(scene.classes[a])]]
        ax.add_patch(
            PatchPolygon(box_corners(scene.boxes[frame, a]), closed=True, fc=color, ec="k", lw=0.4)
        )
    x0, y0, x1, y1 = scene.map.bounds()
    ax.set_xlim(x0 - 5, x1 + 5)
    ax.set_ylim(y0 - 5, y1 + 5)
    ax.set_aspect("equal")
    ax.set_title(f"{scene.scenario}  seed={scene.seed}  frame={frame}  t={frame * scene.dt:.1f}s")
    fig.tight_layout()
    tmp = out + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="urban", help="scenario name or TOML path")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="map.png", help="output PNG")
    parser.add_argument("--frame", type=int, default=0, help="frame whose actors are drawn")
    parser.add_argument("--duration", type=float, default=20.0, help="scene duration [s]")
    parser.add_argument("--no-trails", action="store_true", help="do not draw past trajectories")
    args = parser.parse_args(argv)
    from scenegym.world import generate_scene

    scene = generate_scene(args.scenario, seed=args.seed, duration_s=args.duration)
    frame = min(max(args.frame, 0), scene.n_frames - 1)
    draw(scene, args.out, frame=frame, trails=not args.no_trails)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
