"""The ground's material, rasterized once per scene from the shapely map layers.

Painting order (later wins): grass everywhere, asphalt on the drivable region and parking,
concrete on sidewalks, lane paint on the markings (lines, painted ``paint_width`` wide; the lane
boundaries stand in where a map has no markings layer content).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import numpy as np
import shapely

from scenegym.scene import MATERIALS, MapLayers

__all__ = ["MaterialRaster", "material_index"]

_SHIFT = 4  # cv2 fixed-point bits: vertices placed to 1/16 of a cell


def material_index(name: str) -> int:
    """Index of a material name in ``MATERIALS``; raises ValueError listing the known names."""
    try:
        return MATERIALS.index(name)
    except ValueError:
        raise ValueError(f"material must be one of {list(MATERIALS)}, got {name!r}") from None


@dataclasses.dataclass(frozen=True, eq=False)
class MaterialRaster:
    """A world-frame raster of ground materials.

    Attributes:
        codes: uint8 ``[n_y, n_x]``: ``codes[j, i]`` is the material (index into ``MATERIALS``) of
            the cell ``x in [x0 + i*cell, x0 + (i+1)*cell)``, ``y in [y0 + j*cell, ...)``.
        x0, y0: the raster's lower-left corner, world frame [m].
        cell: cell size [m].
        default: material outside the raster.
    """

    codes: np.ndarray
    x0: float
    y0: float
    cell: float
    default: int

    @staticmethod
    def from_map(
        scene_map: MapLayers,
        *,
        cell: float = 0.1,
        margin: float = 20.0,
        paint_width: float = 0.15,
        max_cells: int = 40_000_000,
    ) -> MaterialRaster:
        """Rasterize the map's surfaces.

        Args:
            scene_map: the vector map.
            cell: wanted cell size [m]; grown when the raster would exceed ``max_cells``.
            margin: extra border around the map bounds [m]; beyond the raster, ``default``.
            paint_width: width of painted lines [m].
            max_cells: cap on the raster size.

        Returns:
            The raster; built with cv2.fillPoly (about one cell of tolerance at edges).
        """
        if not (cell > 0):
            raise ValueError(f"cell must be positive, got {cell}")
        grass = material_index("grass")
        bounds = _finite_bounds(scene_map)
        if bounds is None:
            return MaterialRaster(np.full((1, 1), grass, np.uint8), 0.0, 0.0, 1.0, grass)
        x_min, y_min, x_max, y_max = bounds
        x_min, y_min, x_max, y_max = x_min - margin, y_min - margin, x_max + margin, y_max + margin
        while math.ceil((x_max - x_min) / cell) * math.ceil((y_max - y_min) / cell) > max_cells:
            cell *= 1.25
        n_x = max(1, math.ceil((x_max - x_min) / cell))
        n_y = max(1, math.ceil((y_max - y_min) / cell))
        codes = np.full((n_y, n_x), grass, dtype=np.uint8)
        raster = MaterialRaster(codes, float(x_min), float(y_min), float(cell), grass)
        layers = scene_map.layers
        asphalt = material_index("asphalt")
        raster._fill(layers.get("drivable"), asphalt)
        raster._fill(layers.get("junctions"), asphalt)
        raster._fill(layers.get("parking"), asphalt)
        raster._fill(layers.get("sidewalks"), material_index("concrete"))
        paint = layers.get("markings")
        if paint is None or shapely.is_empty(paint):
            paint = layers.get("lane_boundaries")
        raster._stroke(paint, material_index("lane_paint"), paint_width)
        codes.setflags(write=False)
        return raster

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Material of world points (any shape), int64."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        i = np.floor((x - self.x0) / self.cell)
        j = np.floor((y - self.y0) / self.cell)
        n_y, n_x = self.codes.shape
        inside = (i >= 0) & (i < n_x) & (j >= 0) & (j < n_y)
        ii = np.where(inside, i, 0).astype(np.int64)
        jj = np.where(inside, j, 0).astype(np.int64)
        return np.where(inside, self.codes[jj, ii], self.default).astype(np.int64)

    def _pixels(self, coords: np.ndarray) -> np.ndarray:
        # cv2 pixel (i, j) is centred at integer coordinates; cell i covers [i-0.5, i+0.5).
        px = (np.asarray(coords)[:, :2] - (self.x0, self.y0)) / self.cell - 0.5
        return np.round(px * (1 << _SHIFT)).astype(np.int32)

    def _fill(self, geom: Any, value: int) -> None:
        for poly in _polygons(geom):
            rings = [self._pixels(np.asarray(poly.exterior.coords))]
            rings += [self._pixels(np.asarray(r.coords)) for r in poly.interiors]
            # One call per polygon: cv2 fills several rings with the even-odd rule (holes).
            cv2.fillPoly(self.codes, rings, int(value), lineType=cv2.LINE_8, shift=_SHIFT)

    def _stroke(self, geom: Any, value: int, width: float) -> None:
        lines = _lines(geom)
        if not lines:
            return
        thickness = max(1, int(round(width / self.cell)))
        pts = [self._pixels(np.asarray(line.coords)) for line in lines]
        cv2.polylines(
            self.codes, pts, False, int(value), thickness=thickness, lineType=cv2.LINE_8,
            shift=_SHIFT,
        )  # fmt: skip


def _finite_bounds(scene_map: MapLayers) -> tuple[float, float, float, float] | None:
    geoms = [g for g in scene_map.layers.values() if g is not None and not shapely.is_empty(g)]
    if not geoms:
        return None
    b = shapely.total_bounds(geoms)
    if not np.isfinite(b).all():
        return None
    return float(b[0]), float(b[1]), float(b[2]), float(b[3])


def _polygons(geom: Any) -> list[Any]:
    if geom is None or shapely.is_empty(geom):
        return []
    parts = shapely.get_parts(geom)
    out: list[Any] = []
    for g in parts:
        kind = shapely.get_type_id(g)
        if kind == 3:  # Polygon
            out.append(g)
        elif kind in (6, 7):  # MultiPolygon, GeometryCollection
            out.extend(_polygons(g))
    return out


def _lines(geom: Any) -> list[Any]:
    if geom is None or shapely.is_empty(geom):
        return []
    out: list[Any] = []
    for g in shapely.get_parts(geom):
        kind = shapely.get_type_id(g)
        if kind in (1, 2):  # LineString, LinearRing
            out.append(g)
        elif kind == 3:  # a polygon's outline is painted too
            out.append(g.exterior)
            out.extend(g.interiors)
        elif kind in (5, 6, 7):
            out.extend(_lines(g))
    return out
