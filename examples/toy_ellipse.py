"""The paper's toy example (Cui et al., ICRA 2021, Figure 3): the ellipse loss pushes an actor
that straddles a road boundary back onto the road, correcting both its position and heading.

Everything right of a vertical boundary line (x > ``boundary_x``) is non-drivable. An actor box
starts across the line, turned towards it; ``steps`` plain gradient-descent updates on
``(x, y, theta)`` minimise the ellipse loss alone, once truncated at unit Mahalanobis distance
and once untruncated. The truncated loss stops with its ellipse just touching the boundary; the
untruncated one keeps pushing the actor away.

Writes ``toy.json`` (initial and final states, loss curves, the final gap between the unit
ellipse and the line) and ``toy.png`` (four panels: initial and final state of each variant).

Usage::

    python examples/toy_ellipse.py --out runs/toy
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.losses import K_SIGMA, ellipse_loss
from scenegym.geometry import Grid, box_corners
from scenegym.progress import progress as progress_bar

__all__ = ["ToyArgs", "run_toy", "unit_ellipse_gap", "main"]


@dataclasses.dataclass(frozen=True)
class ToyArgs:
    """Settings of the toy experiment."""

    out: Path = Path("runs/toy")
    """Output directory for toy.json and toy.png."""
    steps: int = 1000
    """Gradient-descent steps per variant."""
    lr: float = 2.0
    """Step size on (x [m], y [m], theta [rad])."""
    cell: float = 0.1
    """Cell size of the toy grid [m]."""
    half_extent: float = 8.0
    """The grid spans [-half_extent, half_extent] in x and y [m]."""
    boundary_x: float = 0.0
    """x of the boundary line [m]; cells right of it are non-drivable."""
    length: float = 4.5
    """Actor box length [m]."""
    width: float = 2.0
    """Actor box width [m]."""
    x0: float = -0.6
    """Initial centre x [m] (left of the line: the box straddles it)."""
    y0: float = 0.0
    """Initial centre y [m]."""
    theta0_deg: float = 45.0
    """Initial heading [deg], counter-clockwise from +x (towards the non-drivable side)."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps must be positive, got {self.steps}")
        if not (self.lr > 0 and self.cell > 0 and self.length > 0 and self.width > 0):
            raise ValueError("lr, cell, length and width must be positive")
        if not -self.half_extent < self.boundary_x < self.half_extent:
            raise ValueError(
                f"boundary_x must lie inside the grid (-{self.half_extent}, {self.half_extent}), "
                f"got {self.boundary_x}"
            )


def _setup(args: ToyArgs) -> tuple[Grid, torch.Tensor]:
    h = args.half_extent
    grid = Grid(-h, h, -h, h, args.cell)
    xs, _ = grid.cell_centers()
    drivable = torch.ones(grid.shape, dtype=torch.float64)
    drivable[torch.as_tensor(xs > args.boundary_x)] = 0.0
    return grid, drivable


def unit_ellipse_gap(state: np.ndarray, length: float, width: float, boundary_x: float) -> float:
    """Distance [m] from the unit-Mahalanobis ellipse's rightmost point to the boundary line
    (negative: the ellipse crosses it)."""
    x, _, theta = (float(v) for v in state)
    sl, sw = K_SIGMA * length, K_SIGMA * width
    reach = math.sqrt((sl * math.cos(theta)) ** 2 + (sw * math.sin(theta)) ** 2)
    return boundary_x - (x + reach)


def run_toy(args: ToyArgs, truncation: float | None, *, progress: bool = True) -> dict[str, Any]:
    """Run one variant: plain gradient descent on ``(x, y, theta)`` of the ellipse loss.

    Args:
        args: the experiment settings.
        truncation: Mahalanobis radius (1.0 in the paper) or None for no truncation.
        progress: show a progress bar.

    Returns:
        A JSON-friendly dict: ``initial`` and ``final`` ``[x, y, theta]`` (m, m, rad),
        ``loss`` per step, ``gap_initial`` / ``gap_final`` (see :func:`unit_ellipse_gap`),
        ``heading_to_line_deg_initial`` / ``_final`` (angle between heading and the line).
    """
    grid, drivable = _setup(args)
    state = torch.tensor(
        [args.x0, args.y0, math.radians(args.theta0_deg)], dtype=torch.float64, requires_grad=True
    )
    size = torch.tensor([args.length, args.width], dtype=torch.float64)
    losses = []
    initial = state.detach().numpy().copy()
    desc = f"toy truncation={truncation}"
    for _ in progress_bar(range(args.steps), desc=desc, disable=not progress, leave=False):
        wp = torch.cat([state[:2], size, state[2:]])[None, None]
        loss = ellipse_loss(wp, drivable, grid, truncation=truncation).sum()
        (grad,) = torch.autograd.grad(loss, state)
        with torch.no_grad():
            state -= args.lr * grad
        losses.append(float(loss.detach()))
    final = state.detach().numpy().copy()

    def to_line(theta: float) -> float:  # the line runs along y: 90 degrees either way
        return abs(math.degrees(math.atan2(abs(math.cos(theta)), abs(math.sin(theta)))))

    return {
        "truncation": truncation,
        "initial": initial.tolist(),
        "final": final.tolist(),
        "loss": losses,
        "gap_initial": unit_ellipse_gap(initial, args.length, args.width, args.boundary_x),
        "gap_final": unit_ellipse_gap(final, args.length, args.width, args.boundary_x),
        "heading_to_line_deg_initial": to_line(float(initial[2])),
        "heading_to_line_deg_final": to_line(float(final[2])),
    }


def _raster(grid: Grid, state: np.ndarray, args: ToyArgs, truncation: float | None) -> np.ndarray:
    """Gaussian raster of a state on the grid (for display), ``[n_x, n_y]``."""
    xs, ys = grid.cell_centers()
    cx, cy = np.meshgrid(xs, ys, indexing="ij")
    x, y, th = state
    dl = math.cos(th) * (cx - x) + math.sin(th) * (cy - y)
    dw = -math.sin(th) * (cx - x) + math.cos(th) * (cy - y)
    m2 = (dl / (K_SIGMA * args.length)) ** 2 + (dw / (K_SIGMA * args.width)) ** 2
    g = np.exp(-0.5 * m2)
    if truncation is not None:
        g = np.where(m2 <= truncation**2, g, 0.0)
    return g


def _plot(results: list[dict[str, Any]], args: ToyArgs, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid, _ = _setup(args)
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.4))
    panels = [
        (results[0], "initial", "initial (truncated)"),
        (results[1], "initial", "initial (no truncation)"),
        (results[0], "final", f"after {args.steps} steps, truncated at 1"),
        (results[1], "final", f"after {args.steps} steps, no truncation"),
    ]
    extent = (grid.x_min, grid.x_max, grid.y_min, grid.y_max)
    for ax, (res, key, title) in zip(axes, panels):
        state = np.asarray(res[key])
        img = _raster(grid, state, args, res["truncation"])
        ax.imshow(img.T, origin="lower", extent=extent, cmap="Blues", vmin=0, vmax=1)
        ax.axvspan(args.boundary_x, grid.x_max, color="0.6", alpha=0.35, lw=0)
        ax.axvline(args.boundary_x, color="k", lw=2)
        box = np.array([state[0], state[1], args.length, args.width, state[2]])
        corners = np.vstack([box_corners(box), box_corners(box)[:1]])
        ax.plot(corners[:, 0], corners[:, 1], color="tab:red", lw=2)
        t = np.linspace(0, 2 * np.pi, 200)
        el = np.stack([K_SIGMA * args.length * np.cos(t), K_SIGMA * args.width * np.sin(t)])
        c, s = math.cos(state[2]), math.sin(state[2])
        ex = state[0] + c * el[0] - s * el[1]
        ey = state[1] + s * el[0] + c * el[1]
        ax.plot(ex, ey, color="tab:blue", lw=1.5)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(grid.x_min, 3)
        ax.set_ylim(-5, 5)
        ax.set_aspect("equal")
    fig.tight_layout()
    _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def main(args: ToyArgs) -> dict[str, Any]:
    """Run both variants; write ``toy.json`` and ``toy.png`` into ``args.out``."""
    results = [run_toy(args, 1.0), run_toy(args, None)]
    summary = {"args": {k: str(v) for k, v in dataclasses.asdict(args).items()}, "runs": results}

    def dump(tmp: str) -> None:
        with open(tmp, "w") as f:
            json.dump(summary, f, indent=1)

    _atomic_write(args.out / "toy.json", dump)
    _plot(results, args, args.out / "toy.png")
    for res in results:
        print(
            f"truncation={res['truncation']}: gap to line {res['gap_initial']:+.3f} -> "
            f"{res['gap_final']:+.3f} m, heading to line {res['heading_to_line_deg_initial']:.1f}"
            f" -> {res['heading_to_line_deg_final']:.1f} deg, loss {res['loss'][0]:.4f} -> "
            f"{res['loss'][-1]:.2e}"
        )
    return summary


if __name__ == "__main__":
    import tyro

    main(tyro.cli(ToyArgs))
