"""Exact rasterization (``scenegym.raster``): the scanline fill equals ``contains_xy`` at the
cell centres, for polygons with holes, line layers, degenerate edges and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, MultiLineString, Polygon

from scenegym.bev import default_half_width
from scenegym.geometry import Grid
from scenegym.presets import PRESETS
from scenegym.raster import (
    BAND_EPS,
    _scanline_fill,
    _to_cells,
    cell_centres_world,
    polygonal,
    prepare_geometry,
    rasterize,
    rasterize_reference,
)

CPU = PRESETS["cpu"]


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_raster_equals_contains_xy_random_polygons_rotated_poses(
    preset, random_map_polygon, random_pose
):
    grid = PRESETS[preset].grid
    rng = np.random.default_rng(3 if preset == "cpu" else 4)
    trials = 8 if preset == "cpu" else 2
    for _ in range(trials):
        geom = random_map_polygon(rng)
        assert shapely.is_valid(geom) and sum(len(p.interiors) for p in shapely.get_parts(geom))
        pose = random_pose(rng)
        fast = rasterize(geom, pose, grid)
        ref = rasterize_reference(geom, pose, grid)
        assert fast.dtype == np.uint8 and fast.shape == grid.shape
        assert 0.05 * fast.size < int(ref.sum()) < fast.size  # a real, partial coverage
        assert int((fast != ref).sum()) == 0


def test_raster_exact_where_edges_run_through_cell_centres():
    # Edges exactly on cell centres (x = -10.2, y = 5.4 are centres on the cpu grid): the
    # boundary band is re-tested with shapely, so on-boundary centres are 0 like contains_xy.
    grid = CPU.grid
    geom = shapely.union_all(
        [
            shapely.box(-10.2, -5.0, 10.2, 5.4),
            Polygon([(-30.2, -30.2), (-20.2, -30.2), (-20.2, -20.2)]),  # diagonal through centres
        ]
    )
    rg = prepare_geometry(geom)
    for theta in (0.0, math.pi / 2, math.pi, -math.pi / 2):
        pose = np.array([0.0, 0.0, theta])
        fast = rasterize(rg, pose, grid)
        ref = rasterize_reference(geom, pose, grid)
        assert int((fast != ref).sum()) == 0
    # The band really is where the scanline alone would be ambiguous.
    u, v = _to_cells(rg.coords, 0.0, 0.0, 1.0, 0.0, grid.x_min, grid.y_min, grid.cell)
    out = np.zeros(grid.shape, np.uint8)
    band = np.zeros(grid.shape, np.uint8)
    keep = np.ones(rg.n_rings, dtype=bool)
    idx = np.empty(grid.n_x * grid.n_y, np.int64)
    n_band = _scanline_fill(u, v, rg.ring_offsets, keep, *grid.shape, BAND_EPS, out, band, idx)
    assert n_band == int(band.sum()) > 100
    assert (np.sort(idx[:n_band]) == np.flatnonzero(band)).all()
    xw, yw = cell_centres_world(grid, None)
    on_boundary = shapely.intersects_xy(shapely.boundary(geom), xw, yw)
    assert (band[on_boundary] == 1).all()


def test_raster_generic_geometry_has_empty_band(random_map_polygon):
    grid = CPU.grid
    rg = prepare_geometry(random_map_polygon(np.random.default_rng(8)))
    c, s = math.cos(0.3), math.sin(0.3)
    u, v = _to_cells(rg.coords, 1.1, -2.3, c, s, grid.x_min, grid.y_min, grid.cell)
    band = np.zeros(grid.shape, np.uint8)
    keep = np.ones(rg.n_rings, dtype=bool)
    out = np.zeros(grid.shape, np.uint8)
    idx = np.empty(grid.n_x * grid.n_y, np.int64)
    assert _scanline_fill(u, v, rg.ring_offsets, keep, *grid.shape, BAND_EPS, out, band, idx) == 0


def test_raster_culls_far_rings_and_handles_empty():
    grid = Grid(-5.0, 5.0, -4.0, 4.0, 0.25)
    far = shapely.box(1000, 1000, 1010, 1010)
    near = shapely.box(-2.1, -1.3, 3.3, 2.2)
    geom = shapely.MultiPolygon([far, near])
    pose = np.array([0.5, -0.2, 0.4])
    assert (rasterize(geom, pose, grid) == rasterize_reference(geom, pose, grid)).all()
    assert rasterize(far, pose, grid).sum() == 0
    assert rasterize(shapely.Polygon(), pose, grid).sum() == 0
    assert rasterize(None, pose, grid).shape == grid.shape
    # The whole grid inside one big polygon: every cell set.
    assert rasterize(shapely.box(-100, -100, 100, 100), pose, grid).all()


def test_raster_invalid_multipolygon_is_unioned():
    grid = Grid(-5.0, 5.0, -5.0, 5.0, 0.2)
    a, b = shapely.box(-3, -3, 1, 1), shapely.box(-1, -1, 3, 3)
    overlapping = shapely.MultiPolygon([a, b])
    assert not shapely.is_valid(overlapping)
    fast = rasterize(overlapping, None, grid)
    assert (fast == rasterize_reference(shapely.union(a, b), None, grid)).all()
    assert fast[25, 25] == 1  # the overlap is inside (not even-odd cancelled)


@pytest.mark.parametrize("half_width", [None, 0.25])
def test_line_layers_equal_contains_xy_of_buffered_lines(half_width, random_pose):
    grid = CPU.grid
    rng = np.random.default_rng(11)
    lines = MultiLineString([rng.uniform(-45, 45, (5, 2)) for _ in range(12)])
    hw = default_half_width(grid) if half_width is None else half_width
    buffered = polygonal(lines, hw)
    assert buffered.geom_type in ("Polygon", "MultiPolygon") and shapely.is_valid(buffered)
    for _ in range(4):
        pose = random_pose(rng)
        fast = rasterize(lines, pose, grid, half_width=hw)
        ref = rasterize_reference(buffered, pose, grid)
        assert int((fast != ref).sum()) == 0
        assert fast.sum() > 500  # the strokes are there
    # A straight axis-aligned line: a 1-cell-wide stroke at the default half-width.
    stroke = rasterize(LineString([(-20.0, 3.1), (20.0, 3.1)]), None, grid, half_width=hw)
    if half_width is None:
        assert (stroke.sum(axis=1)[60:140] == 1).all()


def test_raster_bad_input():
    grid = CPU.grid
    with pytest.raises(ValueError, match="pose"):
        rasterize(shapely.box(0, 0, 1, 1), (0.0, 0.0), grid)
    with pytest.raises(ValueError, match="pose"):
        rasterize(shapely.box(0, 0, 1, 1), (0.0, np.nan, 0.0), grid)
    with pytest.raises(ValueError, match="half_width"):
        rasterize(LineString([(0, 0), (1, 1)]), None, grid)
    with pytest.raises(ValueError, match="grid"):
        rasterize(shapely.box(0, 0, 1, 1), None, (0, 1, 0, 1, 0.1))
    with pytest.raises(ValueError, match="geometry"):
        rasterize([(0, 0), (1, 1)], None, grid)
    with pytest.raises(ValueError, match="out"):
        rasterize(shapely.box(0, 0, 1, 1), None, grid, out=np.zeros((3, 3), np.uint8))


def test_raster_exact_on_lattice_polygons_with_degeneracies():
    # Vertices on a lattice of half cells: edges and vertices run exactly through cell centres
    # and cell corners, in poses rotated by multiples of 90 degrees and offset by half cells.
    grid = Grid(-4.0, 4.0, -3.0, 3.0, 0.5)
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(200):
        pts = rng.integers(-10, 11, (int(rng.integers(3, 8)), 2)) * 0.25
        parts = shapely.get_parts(shapely.make_valid(Polygon(pts)))
        polys = [p for p in parts if p.geom_type in ("Polygon", "MultiPolygon")]
        if not polys:
            continue
        geom = shapely.union_all(polys)
        pose = np.array(
            [
                rng.integers(-4, 5) * 0.25,
                rng.integers(-4, 5) * 0.25,
                rng.integers(0, 4) * math.pi / 2,
            ]
        )
        assert (rasterize(geom, pose, grid) == rasterize_reference(geom, pose, grid)).all()
        checked += 1
    assert checked > 150
