"""Exact rasterization of shapely geometries onto a BEV ``Grid`` in the frame of a pose.

A cell ``[i, j]`` of a raster is 1 exactly where ``shapely.contains_xy(geometry, xw, yw)`` is
True for the cell centre ``(xw, yw)`` transformed into the world frame (``cell_centres_world``).
Points on the boundary are not contained, as in shapely.

How it is fast and still exact:

1. The rings of the geometry (exterior and holes) are moved into cell-index coordinates
   ``(u, v)`` (cell ``[i, j]`` has its centre at ``u = i, v = j``) and filled row by row with an
   even-odd scanline (numba): the crossings of each ring edge with the row ``u = i`` are sorted
   and the cells strictly between pairs are set. This is exact for the transformed geometry up
   to float64 rounding (about 1e-12 cells).
2. Transforming the geometry moves its edges by about 1e-12 cells, so only cells whose centre lies
   within ``BAND_EPS`` (1e-6 cells, L-infinity) of an edge can differ from ``contains_xy`` in the
   world frame. The scanline marks those cells (a thin band: empty for generic geometry, a row of
   cells where an edge runs exactly through cell centres) and they are re-tested with
   ``shapely.contains_xy`` at exactly the coordinates the reference uses.

Rings whose bounding box misses the grid's footprint are dropped before filling: a closed ring
only changes the parity of points inside it, so this does not change any cell.

Line geometries (lane boundaries, markings, centrelines) are rasterized as their buffer
(``polygonal``): the raster equals ``contains_xy`` of the buffered geometry.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numba
import numpy as np
import shapely

from scenegym.geometry import Grid

__all__ = [
    "BAND_EPS",
    "LINE_QUAD_SEGS",
    "RasterGeometry",
    "cell_centres_world",
    "polygonal",
    "prepare_geometry",
    "rasterize",
    "rasterize_reference",
]

#: Half-width [cells] of the slab around each edge whose cells are re-tested with shapely.
BAND_EPS = 1e-6

#: Segments per quarter circle of the round caps and joins of buffered lines.
LINE_QUAD_SEGS = 4

_POLYGONAL = ("Polygon", "MultiPolygon")


def polygonal(geometry: Any, half_width: float | None = None) -> Any:
    """The polygonal geometry a raster is taken of.

    Polygons pass through (a union is taken only where the input is not valid, e.g. overlapping
    parts of a MultiPolygon). Lines, points and the non-polygonal parts of a collection are
    buffered by ``half_width`` (round caps and joins, ``LINE_QUAD_SEGS`` segments per quarter
    circle) and united with the polygonal parts.

    Args:
        geometry: a shapely geometry (world frame), or None / empty for nothing.
        half_width: buffer distance [m] for non-polygonal parts; required when there are any.

    Returns:
        A shapely Polygon or MultiPolygon (possibly empty), valid.
    """
    if geometry is None:
        return shapely.MultiPolygon()
    if not isinstance(geometry, shapely.Geometry):
        raise ValueError(f"geometry must be a shapely geometry, got {type(geometry).__name__}")
    if shapely.is_empty(geometry):
        return shapely.MultiPolygon()
    if geometry.geom_type in _POLYGONAL and shapely.is_valid(geometry):
        return geometry
    parts = shapely.get_parts(geometry)
    if geometry.geom_type == "GeometryCollection":
        # Nested collections are rare; flatten one more level where they occur.
        flat: list[Any] = []
        for p in parts:
            flat.extend(shapely.get_parts(p) if p.geom_type.startswith(("Multi", "Geo")) else [p])
        parts = np.asarray(flat, dtype=object)
    kinds = shapely.get_type_id(parts)
    is_poly = (kinds == 3) | (kinds == 6)
    polys = list(parts[is_poly])
    others = list(parts[~is_poly & ~shapely.is_empty(parts)])
    pieces = list(shapely.make_valid(np.asarray(polys, dtype=object))) if polys else []
    if others:
        if half_width is None or not (math.isfinite(half_width) and half_width > 0):
            raise ValueError(
                "half_width must be a positive number [m] to rasterize line or point geometry, "
                f"got {half_width!r}"
            )
        pieces.append(
            shapely.buffer(shapely.GeometryCollection(others), half_width, quad_segs=LINE_QUAD_SEGS)
        )
    if not pieces:
        return shapely.MultiPolygon()
    merged = shapely.union_all(pieces)
    keep = [p for p in shapely.get_parts(merged) if p.geom_type in _POLYGONAL]
    if not keep:
        return shapely.MultiPolygon()
    out = shapely.union_all(keep)
    return out if out.geom_type in _POLYGONAL else shapely.MultiPolygon()


@dataclasses.dataclass(frozen=True, eq=False)
class RasterGeometry:
    """A polygonal geometry prepared for repeated rasterization (one per map layer).

    Attributes:
        geometry: the valid (Multi)Polygon that rasters are exact for, world frame.
        coords: float64 ``[N, 2]`` vertices of all rings, each ring closed (last = first) [m].
        ring_offsets: int64 ``[R + 1]``; ring ``r`` is
            ``coords[ring_offsets[r] : ring_offsets[r + 1]]``.
        ring_bounds: float64 ``[R, 4]`` ``(x_min, y_min, x_max, y_max)`` per ring [m].
    """

    geometry: Any
    coords: np.ndarray
    ring_offsets: np.ndarray
    ring_bounds: np.ndarray

    @property
    def n_rings(self) -> int:
        return int(self.ring_bounds.shape[0])


def prepare_geometry(geometry: Any, half_width: float | None = None) -> RasterGeometry:
    """Prepare a geometry (see ``polygonal``) for ``rasterize``.

    Args:
        geometry: shapely geometry in the world frame; lines need ``half_width``.
        half_width: buffer distance [m] for line and point parts.

    Returns:
        The ``RasterGeometry``. Raises ValueError for non-finite coordinates.
    """
    if isinstance(geometry, RasterGeometry):
        return geometry
    poly = polygonal(geometry, half_width)
    rings = shapely.get_rings(shapely.get_parts(poly)) if not poly.is_empty else []
    if len(rings) == 0:
        return RasterGeometry(poly, np.zeros((0, 2)), np.zeros(1, dtype=np.int64), np.zeros((0, 4)))
    coords, ring_index = shapely.get_coordinates(rings, return_index=True)
    if not np.isfinite(coords).all():
        raise ValueError("geometry must have finite coordinates, got NaN or inf")
    counts = np.bincount(ring_index, minlength=len(rings))
    offsets = np.zeros(len(rings) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    bounds = shapely.bounds(rings)
    return RasterGeometry(
        poly, np.ascontiguousarray(coords, dtype=np.float64), offsets, np.asarray(bounds)
    )


def _check_pose(pose: Any) -> tuple[float, float, float]:
    if pose is None:
        return 0.0, 0.0, 0.0
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"pose must be a finite (x, y, theta) of shape (3,), got {pose!r}")
    return float(p[0]), float(p[1]), float(p[2])


def cell_centres_world(
    grid: Grid, pose: Any, i: np.ndarray | None = None, j: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of cell centres of ``grid`` in the frame of ``pose``.

    This is the one definition of the points a raster is exact at; ``rasterize`` re-tests its
    band cells at exactly these coordinates.

    Args:
        grid: the BEV grid (ego frame of ``pose``).
        pose: ``(x, y, theta)`` of the frame in the world [m, rad]; None for the identity.
        i, j: int arrays of cell indices (same shape); None for every cell.

    Returns:
        ``(xw, yw)`` float64, shape of ``i`` (or ``(n_x, n_y)`` for every cell) [m].
    """
    x0, y0, th = _check_pose(pose)
    xs, ys = grid.cell_centers()
    if i is None or j is None:
        xe, ye = np.meshgrid(xs, ys, indexing="ij")
    else:
        xe, ye = xs[i], ys[j]
    c, s = math.cos(th), math.sin(th)
    return x0 + c * xe - s * ye, y0 + s * xe + c * ye


def rasterize_reference(geometry: Any, pose: Any, grid: Grid) -> np.ndarray:
    """Plain reference: ``shapely.contains_xy`` on every cell centre.

    Args:
        geometry: shapely geometry (world frame) or a ``RasterGeometry`` (its polygonal geometry).
        pose: ``(x, y, theta)`` of the raster's frame in the world; None for the identity.
        grid: the BEV grid.

    Returns:
        uint8 ``[n_x, n_y]``.
    """
    if isinstance(geometry, RasterGeometry):
        geometry = geometry.geometry
    xw, yw = cell_centres_world(grid, pose)
    if geometry is None or shapely.is_empty(geometry):
        return np.zeros(grid.shape, dtype=np.uint8)
    return shapely.contains_xy(geometry, xw, yw).astype(np.uint8)


@numba.njit(cache=True)
def _scanline_fill(
    u, v, ring_offsets, ring_keep, n_x, n_y, eps, out, band, band_idx
):  # pragma: no cover
    """Even-odd scanline fill of rings in cell coordinates; marks near-boundary cells in band.

    Args:
        u, v: float64 ``[N]`` ring vertices in cell coordinates (cell ``[i, j]`` centred at
            ``(i, j)``).
        ring_offsets: int64 ``[R + 1]``; ring_keep: bool ``[R]``.
        out: uint8 ``[n_x, n_y]`` zeroed, filled in place. band: uint8 ``[n_x, n_y]`` zeroed,
            set to 1 on band cells. band_idx: int64 ``[n_x * n_y]``: the band's flat indices
            ``i * n_y + j`` are written to its first entries.

    Returns:
        Number of band cells.
    """
    counts = np.zeros(n_x + 1, dtype=np.int64)
    n_band = 0
    # Pass 1: crossings per row (half-open rule min(u) <= i < max(u)) and the band.
    for r in range(ring_keep.shape[0]):
        if not ring_keep[r]:
            continue
        for k in range(ring_offsets[r], ring_offsets[r + 1] - 1):
            ua, ub = u[k], u[k + 1]
            va, vb = v[k], v[k + 1]
            lo = min(ua, ub)
            hi = max(ua, ub)
            i0 = max(math.ceil(lo), 0.0)
            i1 = min(math.ceil(hi) - 1.0, n_x - 1.0)
            if i0 <= i1:
                for i in range(int(i0), int(i1) + 1):
                    counts[i + 1] += 1
            # Band: cells within eps (L-inf) of this edge.
            b0 = max(math.ceil(lo - eps), 0.0)
            b1 = min(math.floor(hi + eps), n_x - 1.0)
            if b0 > b1:
                continue
            du = ub - ua
            for i in range(int(b0), int(b1) + 1):
                if du != 0.0:
                    t0 = (i - eps - ua) / du
                    t1 = (i + eps - ua) / du
                    if t0 > t1:
                        t0, t1 = t1, t0
                    t0 = max(t0, 0.0)
                    t1 = min(t1, 1.0)
                    if t0 > t1:
                        continue
                    w0 = va + t0 * (vb - va)
                    w1 = va + t1 * (vb - va)
                else:
                    w0 = va
                    w1 = vb
                wlo = min(w0, w1)
                whi = max(w0, w1)
                j0 = max(math.ceil(wlo - eps), 0.0)
                j1 = min(math.floor(whi + eps), n_y - 1.0)
                if j0 <= j1:
                    for j in range(int(j0), int(j1) + 1):
                        if band[i, j] == 0:
                            band[i, j] = 1
                            band_idx[n_band] = i * n_y + j
                            n_band += 1
    for i in range(n_x):
        counts[i + 1] += counts[i]
    total = counts[n_x]
    xs = np.empty(total, dtype=np.float64)
    cursor = counts[:n_x].copy()
    # Pass 2: the crossing positions.
    for r in range(ring_keep.shape[0]):
        if not ring_keep[r]:
            continue
        for k in range(ring_offsets[r], ring_offsets[r + 1] - 1):
            ua, ub = u[k], u[k + 1]
            lo = min(ua, ub)
            hi = max(ua, ub)
            i0 = max(math.ceil(lo), 0.0)
            i1 = min(math.ceil(hi) - 1.0, n_x - 1.0)
            if i0 > i1:
                continue
            va, vb = v[k], v[k + 1]
            du = ub - ua
            for i in range(int(i0), int(i1) + 1):
                t = (i - ua) / du
                xs[cursor[i]] = va + t * (vb - va)
                cursor[i] += 1
    # Pass 3: fill the cells strictly between pairs of sorted crossings.
    for i in range(n_x):
        a = counts[i]
        b = counts[i + 1]
        if b - a < 2:
            continue
        row = np.sort(xs[a:b])
        for p in range(0, b - a - 1, 2):
            j0 = max(math.floor(row[p]) + 1.0, 0.0)
            j1 = min(math.ceil(row[p + 1]) - 1.0, n_y - 1.0)
            if j0 <= j1:
                out[i, int(j0) : int(j1) + 1] = 1
    return n_band


@numba.njit(cache=True)
def _to_cells(coords, x0, y0, c, s, x_min, y_min, cell):  # pragma: no cover
    n = coords.shape[0]
    u = np.empty(n, dtype=np.float64)
    v = np.empty(n, dtype=np.float64)
    for k in range(n):
        dx = coords[k, 0] - x0
        dy = coords[k, 1] - y0
        u[k] = (c * dx + s * dy - x_min) / cell - 0.5
        v[k] = (-s * dx + c * dy - y_min) / cell - 0.5
    return u, v


def _footprint_bounds(grid: Grid, pose: tuple[float, float, float]) -> np.ndarray:
    """World AABB ``(x_min, y_min, x_max, y_max)`` of the grid in the frame of pose, padded."""
    x0, y0, th = pose
    pad = grid.cell
    cx = np.array([grid.x_min - pad, grid.x_max + pad, grid.x_max + pad, grid.x_min - pad])
    cy = np.array([grid.y_min - pad, grid.y_min - pad, grid.y_max + pad, grid.y_max + pad])
    c, s = math.cos(th), math.sin(th)
    wx = x0 + c * cx - s * cy
    wy = y0 + s * cx + c * cy
    return np.array([wx.min(), wy.min(), wx.max(), wy.max()])


def rasterize(
    geometry: Any,
    pose: Any,
    grid: Grid,
    *,
    half_width: float | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Rasterize a geometry onto ``grid`` in the frame of ``pose``, exact at cell centres.

    The result equals ``rasterize_reference`` (``shapely.contains_xy`` at every cell centre of
    ``cell_centres_world``) of the polygonal geometry (``polygonal``: lines buffered by
    ``half_width``).

    Args:
        geometry: shapely geometry (world frame) or a ``RasterGeometry`` from
            ``prepare_geometry`` (prepare once and reuse it for many poses).
        pose: ``(x, y, theta)`` of the raster's frame (the ego) in the world [m, rad];
            None for the identity (geometry already in the grid's frame).
        grid: the BEV grid.
        half_width: buffer distance [m] for line geometry (ignored for a ``RasterGeometry``).
        out: optional uint8 ``[n_x, n_y]`` C-contiguous array to write into (overwritten).

    Returns:
        uint8 ``[n_x, n_y]``: 1 inside, 0 outside (``out`` when given).
    """
    if not isinstance(grid, Grid):
        raise ValueError(f"grid must be a scenegym.geometry.Grid, got {type(grid).__name__}")
    p = _check_pose(pose)
    rg = prepare_geometry(geometry, half_width)
    n_x, n_y = grid.shape
    if out is None:
        out = np.zeros((n_x, n_y), dtype=np.uint8)
    else:
        if out.shape != (n_x, n_y) or out.dtype != np.uint8 or not out.flags.c_contiguous:
            raise ValueError(
                f"out must be a C-contiguous uint8 array of shape {(n_x, n_y)}, "
                f"got {out.dtype} {out.shape}"
            )
        out[...] = 0
    if rg.n_rings == 0:
        return out
    fb = _footprint_bounds(grid, p)
    rb = rg.ring_bounds
    keep = (rb[:, 0] <= fb[2]) & (rb[:, 2] >= fb[0]) & (rb[:, 1] <= fb[3]) & (rb[:, 3] >= fb[1])
    if not keep.any():
        return out
    x0, y0, th = p
    u, v = _to_cells(
        rg.coords, x0, y0, math.cos(th), math.sin(th), grid.x_min, grid.y_min, grid.cell
    )
    band = np.zeros((n_x, n_y), dtype=np.uint8)
    band_idx = np.empty(n_x * n_y, dtype=np.int64)  # lazily mapped: only the used head is touched
    n_band = _scanline_fill(u, v, rg.ring_offsets, keep, n_x, n_y, BAND_EPS, out, band, band_idx)
    if n_band:
        bi, bj = np.divmod(band_idx[:n_band], n_y)
        xw, yw = cell_centres_world(grid, pose, bi, bj)
        out[bi, bj] = shapely.contains_xy(rg.geometry, xw, yw)
    return out
