"""The replays render: a tiny scene replay through the Rerun viewer, as scripts/screenshots.sh does.

``rerun FILE --screenshot-to PNG --window-size 1600x1000`` under Xvfb with Mesa's software Vulkan
(lavapipe). The image is split into the views of ``default_blueprint()`` (the viewport is found by
the viewer's panel separators, then divided by the blueprint's shares) and each view must show
something: not a uniform area and not the viewer's "No data available." placeholder.

Needs the Debian packages xvfb, xauth, libvulkan1 and mesa-vulkan-drivers (scripts/setup.sh
installs them when run as root). Without them the test fails and says which are missing; set
SCENEGYM_NO_DISPLAY_TESTS=1 to opt out.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from PIL import Image

from scenegym.viz.recording import default_blueprint

WINDOW = (1600, 1000)
#: Colour of the viewer's panel separators (Rerun's dark theme), with a tolerance per channel.
SEPARATOR = np.array([53, 52, 52])
SEPARATOR_TOL = 3
#: Height of a view's title bar, in points (the window's logical pixels).
TITLE_BAR = 30
#: A view shows something if this fraction of its pixels differ from its background colour
#: (1600x1000, Rerun 0.46: a plot with no series, just axes, grid and time cursor, ~2.7%; a plot
#: with one ~6.5%; an empty BEV ~0.2%; the 3D view of a scene ~50%)...
MIN_INK = 0.04
#: ...and they spread over this fraction of its width and of its height (the "No data available."
#: placeholder is one short line of text in the middle).
MIN_SPREAD = 0.3

Rect = tuple[int, int, int, int]  # x0, y0, x1, y1 (pixels, end exclusive)

pytestmark = pytest.mark.skipif(
    os.environ.get("SCENEGYM_NO_DISPLAY_TESTS") == "1",
    reason="SCENEGYM_NO_DISPLAY_TESTS=1: display tests opted out",
)


def _missing_packages() -> list[str]:
    """The Debian packages that rendering under Xvfb with software Vulkan lacks here."""
    missing = [
        pkg for tool, pkg in (("xvfb-run", "xvfb"), ("xauth", "xauth")) if not shutil.which(tool)
    ]
    ldconfig = shutil.which("ldconfig") or "/sbin/ldconfig"
    libs = subprocess.run([ldconfig, "-p"], capture_output=True, text=True).stdout
    if "libvulkan.so.1" not in libs:
        missing.append("libvulkan1")
    icds = glob.glob("/usr/share/vulkan/icd.d/*.json") + glob.glob("/etc/vulkan/icd.d/*.json")
    if not icds:
        missing.append("mesa-vulkan-drivers")
    return missing


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` of each run of True in a 1-D boolean array (end exclusive)."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _viewport(sep: np.ndarray) -> Rect:
    """The viewport: between the side panels' separator lines, over the height of the left one
    (which runs from the top bar down to the time panel)."""
    h = sep.shape[0]
    cols = _runs(sep[int(0.15 * h) : int(0.6 * h)].mean(axis=0) > 0.95)
    assert len(cols) >= 2, f"no side-panel separators found (columns {cols}); viewer look changed?"
    x0, x1 = cols[0][1], cols[-1][0]
    y0, y1 = max(_runs(sep[:, cols[0][0]]), key=lambda r: r[1] - r[0])
    assert y1 - y0 > 0.5 * h, f"the left panel's separator spans only rows {y0}..{y1}"
    return x0, y0, x1, y1


def _layout(node: rrb.Container | rrb.View, rect: Rect) -> list[tuple[str, Rect, list[Rect]]]:
    """``(view name, rect, [rect of each sibling boundary])`` of the visible views of a blueprint
    node laid out in ``rect`` (Horizontal, Vertical, Grid and Tabs containers)."""
    if isinstance(node, rrb.View):
        return [(str(node.name), rect, [])]
    assert isinstance(node, rrb.Container), f"unexpected blueprint node {node!r}"
    kids = list(node.contents)
    x0, y0, x1, y1 = rect
    kind = node.kind.name
    if kind == "Tabs":
        active = node.active_tab if isinstance(node.active_tab, int) else 0
        return _layout(kids[active], (x0, y0 + 24, x1, y1))
    if kind == "Grid":
        ncol = node.grid_columns or int(np.ceil(np.sqrt(len(kids))))
        nrow = int(np.ceil(len(kids) / ncol))
        xs = _cuts(x0, x1, node.column_shares, ncol)
        ys = _cuts(y0, y1, node.row_shares, nrow)
        cells = [
            (xs[i % ncol], ys[i // ncol], xs[i % ncol + 1], ys[i // ncol + 1])
            for i in range(len(kids))
        ]
    elif kind == "Horizontal":
        xs = _cuts(x0, x1, node.column_shares, len(kids))
        cells = [(xs[i], y0, xs[i + 1], y1) for i in range(len(kids))]
    elif kind == "Vertical":
        ys = _cuts(y0, y1, node.row_shares, len(kids))
        cells = [(x0, ys[i], x1, ys[i + 1]) for i in range(len(kids))]
    else:
        raise AssertionError(f"unsupported container kind {kind}")
    out = []
    for kid, cell in zip(kids, cells, strict=True):
        boundaries = []
        if kind == "Horizontal" and cell[2] < x1:
            boundaries.append((cell[2], cell[1], cell[2], cell[3]))
        if kind == "Vertical" and cell[3] < y1:
            boundaries.append((cell[0], cell[3], cell[2], cell[3]))
        for name, r, b in _layout(kid, cell):
            out.append((name, r, b + boundaries))
    return out


def _cuts(a: int, b: int, shares: object, n: int) -> list[int]:
    """``n + 1`` positions dividing ``[a, b]`` by ``shares`` (equal parts if None)."""
    s = np.ones(n) if shares is None else np.asarray(shares, dtype=float)[:n]
    return [int(round(a + (b - a) * f)) for f in np.concatenate([[0.0], np.cumsum(s) / s.sum()])]


def _has_separator(sep: np.ndarray, line: Rect, slack: int) -> bool:
    """Whether a separator line lies within ``slack`` pixels of the predicted boundary ``line``."""
    x0, y0, x1, y1 = line
    if x0 == x1:  # vertical
        band = sep[y0 + slack : y1 - slack, max(0, x0 - slack) : x0 + slack + 1]
        return bool((band.mean(axis=0) > 0.9).any())
    band = sep[max(0, y0 - slack) : y0 + slack + 1, x0 + slack : x1 - slack]
    return bool((band.mean(axis=1) > 0.9).any())


def _ink(region: np.ndarray) -> tuple[float, float, float]:
    """Fraction of pixels off the region's most common colour, and their spread in x and in y."""
    flat = region.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    background = colours[counts.argmax()]
    off = np.abs(region.astype(int) - background).max(axis=2) > 30
    if not off.any():
        return 0.0, 0.0, 0.0
    ys, xs = np.nonzero(off)
    h, w = off.shape
    return float(off.mean()), (xs.max() - xs.min() + 1) / w, (ys.max() - ys.min() + 1) / h


def _render(rrd: Path, png: Path) -> None:
    """Render ``rrd`` to ``png`` with the viewer under Xvfb, as scripts/screenshots.sh does."""
    rerun = Path(sys.executable).with_name("rerun")
    size = f"{WINDOW[0]}x{WINDOW[1]}"
    # A small X screen (the viewer renders offscreen, the window need not fit): the pointer, at
    # its centre, rests on the empty top bar, not on an object whose tooltip would cover a view.
    cmd = ["xvfb-run", "-a", "-s", "-screen 0 800x48x24", str(rerun), str(rrd), "--new"]
    cmd += ["--screenshot-to", str(png), "--window-size", size]
    env = dict(os.environ, RUST_LOG="error")  # no warning toasts over the views
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=180)
    log = (proc.stdout + proc.stderr)[-4000:]
    assert proc.returncode == 0 and png.is_file(), (
        f"rerun screenshot failed ({proc.returncode}):\n{log}"
    )


def test_replay_screenshot_shows_every_view(tiny_data, repo_root, tmp_path):
    missing = _missing_packages()
    if missing:
        pytest.fail(
            f"rendering a replay needs the Debian packages {', '.join(missing)}: run scripts/setup.sh "
            f"as root or apt-get install {' '.join(missing)} (SCENEGYM_NO_DISPLAY_TESTS=1 opts out)"
        )
    rerun = Path(sys.executable).with_name("rerun")
    assert rerun.is_file(), f"{rerun} not found (rerun-sdk)"
    rrd, png = tmp_path / "scene.rrd", tmp_path / "scene.png"
    cmd = [sys.executable, "-m", "scenegym.cli", "replay", str(tiny_data), "--scene", "0"]
    cmd += ["--out", str(rrd), "--bev", "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(repo_root))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=repo_root, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _render(rrd, png)

    img = np.asarray(Image.open(png).convert("RGB"))
    scale = img.shape[1] / WINDOW[0]
    assert img.shape[0] == pytest.approx(WINDOW[1] * scale, abs=2), img.shape
    sep = (np.abs(img.astype(int) - SEPARATOR) <= SEPARATOR_TOL).all(axis=2)
    views = _layout(default_blueprint().root_container, _viewport(sep))
    assert views, "the default blueprint has no views"
    slack, title, margin = int(6 * scale), int(TITLE_BAR * scale), int(6 * scale)
    problems = []
    for name, (x0, y0, x1, y1), boundaries in views:
        for line in boundaries:
            if not _has_separator(sep, line, slack):
                problems.append(f"{name}: no panel separator at {line} (blueprint not applied?)")
        region = img[y0 + title : y1 - margin, x0 + margin : x1 - margin]
        ink, spread_x, spread_y = _ink(region)
        if ink < MIN_INK or min(spread_x, spread_y) < MIN_SPREAD:
            problems.append(
                f"view {name!r} at {(x0, y0, x1, y1)} looks blank: {ink:.2%} of pixels drawn, "
                f"spread {spread_x:.0%} x {spread_y:.0%}"
            )
    if problems:
        pytest.fail("\n".join(problems) + f"\n(the screenshot: {png})")
