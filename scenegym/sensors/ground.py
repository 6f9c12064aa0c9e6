"""The ground's relief: raised sidewalks behind curbs, road camber, grass verges.

The ground is a height field on the cells of the scene's :class:`MaterialRaster` (same corner,
cell and shape): each cell is flat at its height (``GroundRaster.heights``, uint8 codes of
``STEP`` metres). Heights are drawn per map (per scene seed) from a :class:`GroundConfig`:

- road (asphalt and lane paint: the drivable surface, junctions and parking lots) is cambered:
  it rises from its edge at ``camber`` (a cross slope, drawn per map) up to ``crown_cap`` metres
  from the edge, so a two-lane road's crown is a few centimetres above its gutters;
- sidewalks (concrete) are raised to the curb height (drawn per map): the step where they meet
  the road is the curb;
- grass slopes from the sidewalk's height down to the road's over ``verge`` metres from the
  nearest sidewalk (level with the road far from sidewalks: a highway's shoulder has no curb);
- on a share ``slope_share`` of the maps, the whole map lies on gentle slopes (a
  :class:`Terrain`: a long swell of wavelength ``wavelength`` whose steepest grade is drawn from
  ``grade``), added to the relief above; heights are then uint16 codes.

Outside the raster the ground continues at the height of the nearest edge cell (no cliff at
the raster's edge on a sloped map; the level 0 of the margin's cells on the others).

The casters (``scenegym.sensors.raycast``) march each ray over this field; :func:`curb_lines`
gives the curbs as lines (the sidewalk edges along the road) for the map raster.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numba
import numpy as np
import shapely

from scenegym.scene import MapLayers
from scenegym.sensors.materials import MaterialRaster, material_index

__all__ = ["STEP", "TILE", "GroundConfig", "GroundRaster", "Terrain", "curb_lines"]

#: Height quantum of ``GroundRaster.heights`` [m]: uint8 codes cover 0 .. 0.51 m (the relief),
#: uint16 codes 0 .. 131 m (the relief on a sloped terrain).
STEP = 0.002
# Cells of the material raster per cell of the grid the camber and verges are computed on.
_COARSE = 4
#: Cells per side of the tiles of ``GroundRaster.tile_max``.
TILE = 16


def _check_range(name: str, value: tuple[float, float], lo: float, hi: float, unit: str) -> None:
    """Raise a ValueError naming ``GroundConfig.<name>`` unless ``lo <= low <= high <= hi``."""
    a, b = (float(v) for v in value)
    if not lo <= a <= b <= hi:
        raise ValueError(
            f"GroundConfig.{name} must be (low, high) with {lo:g} <= low <= high <= {hi:g}"
            f"{unit}, got {value}"
        )


@dataclasses.dataclass(frozen=True)
class GroundConfig:
    """How the ground's relief is drawn per map.

    Attributes:
        curb_height: ``(low, high)`` range of the curb height drawn per map [m] (uniform).
        camber: ``(low, high)`` range of the road's cross slope drawn per map (rise / run).
        crown_cap: distance from the road's edge beyond which the road is level [m].
        verge: width over which grass falls from the sidewalk's height to the road's [m].
        slope_share: share of the maps that lie on a sloped :class:`Terrain` (drawn per map).
        grade: ``(low, high)`` range of a sloped map's steepest grade (rise / run, uniform).
        wavelength: ``(low, high)`` range of its swell's wavelength [m] (uniform).
        flat: no relief at all (every height 0): the plane ``z = 0`` of the older sensor.
    """

    curb_height: tuple[float, float] = (0.10, 0.20)
    camber: tuple[float, float] = (0.015, 0.025)
    crown_cap: float = 3.5
    verge: float = 3.0
    slope_share: float = 0.5
    grade: tuple[float, float] = (0.01, 0.04)
    wavelength: tuple[float, float] = (250.0, 500.0)
    flat: bool = False

    def __post_init__(self) -> None:
        _check_range("curb_height", self.curb_height, 0.0, 0.3, " m")
        _check_range("camber", self.camber, 0.0, 0.05, "")
        for name in ("crown_cap", "verge"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GroundConfig.{name} must be positive [m], got {value}")
        if self.curb_height[1] + self.camber[1] * self.crown_cap > 255 * STEP:
            raise ValueError("GroundConfig: the highest ground must stay under 0.51 m")
        if not (math.isfinite(self.slope_share) and 0 <= self.slope_share <= 1):
            raise ValueError(f"GroundConfig.slope_share must be in [0, 1], got {self.slope_share}")
        _check_range("grade", self.grade, 0.0, 0.08, " (gentle slopes)")
        _check_range("wavelength", self.wavelength, 50.0, 5000.0, " m")

    def draw(self, seed: int) -> tuple[float, float]:
        """``(curb height [m], camber)`` of the map of scene ``seed`` (0, 0 if ``flat``)."""
        if self.flat:
            return 0.0, 0.0
        gen = np.random.Generator(np.random.PCG64([int(seed), 0xC0B5]))
        u, v = gen.random(2)
        curb = self.curb_height[0] + u * (self.curb_height[1] - self.curb_height[0])
        camber = self.camber[0] + v * (self.camber[1] - self.camber[0])
        return float(curb), float(camber)

    def draw_terrain(self, seed: int) -> Terrain | None:
        """The sloped :class:`Terrain` of the map of scene ``seed``, None for a level map (its
        own stream: the curb and camber of a seed do not depend on it)."""
        if self.flat or self.slope_share <= 0 or self.grade[1] <= 0:
            return None
        gen = np.random.Generator(np.random.PCG64([int(seed), 0x5109E]))
        u = gen.random(5)
        if u[0] >= self.slope_share:
            return None
        grade = self.grade[0] + u[1] * (self.grade[1] - self.grade[0])
        if grade <= 0:
            return None
        wavelength = self.wavelength[0] + u[2] * (self.wavelength[1] - self.wavelength[0])
        k = 2 * math.pi / wavelength
        return Terrain(
            float(grade / k), float(k), 2 * math.pi * float(u[3]), 2 * math.pi * float(u[4])
        )


@dataclasses.dataclass(frozen=True)
class Terrain:
    """Gentle slopes under a whole map: a swell ``amplitude * sin(wavenumber * (x cos(direction)
    + y sin(direction)) + phase)`` [m] (world frame), so the steepest grade is ``amplitude *
    wavenumber``.

    Attributes:
        amplitude: [m]; wavenumber: [rad/m]; direction, phase: [rad].
    """

    amplitude: float
    wavenumber: float
    direction: float
    phase: float

    @property
    def grade(self) -> float:
        """Steepest grade (rise / run)."""
        return self.amplitude * self.wavenumber

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height [m] at world points (any shape), between ``-amplitude`` and
        ``amplitude``."""
        k = self.wavenumber
        kx, ky = k * math.cos(self.direction), k * math.sin(self.direction)
        # The fast codes' order of operations: kx x + (ky y + phase).
        return self.amplitude * np.sin(kx * np.asarray(x) + (ky * np.asarray(y) + self.phase))

    def codes(self, x0: float, y0: float, cell: float, shape: tuple[int, int]) -> np.ndarray:
        """uint16 ``[n_y, n_x]`` height codes (``STEP``, offset by ``amplitude``: 0 at the
        swell's trough) of the cells ``x in [x0 + i*cell, ...)``, ``y in [y0 + j*cell, ...)``,
        at their centres; plain numpy."""
        n_y, n_x = shape
        xc = x0 + (np.arange(n_x) + 0.5) * cell
        yc = y0 + (np.arange(n_y) + 0.5) * cell
        h = self.height(xc[None, :], yc[:, None]) + self.amplitude
        return np.round(h / STEP).astype(np.uint16)


@dataclasses.dataclass(frozen=True, eq=False)
class GroundRaster:
    """The ground's height per cell, on the cells of a :class:`MaterialRaster`.

    Attributes:
        heights: uint8 (uint16 on a sloped terrain) ``[n_y, n_x]``: ``heights[j, i] * STEP`` is
            the height [m] of the cell ``x in [x0 + i*cell, ...)``, ``y in [y0 + j*cell, ...)``;
            outside the raster, the nearest edge cell's.
        x0, y0, cell: as the material raster's.
        default: height code of an empty raster's outside (the flat ground's 0).
        curb: the curb height of this map [m].
        camber: the road's cross slope of this map.
        terrain: the map's sloped :class:`Terrain` (None: level), in ``heights`` already.
    """

    heights: np.ndarray
    x0: float
    y0: float
    cell: float
    default: int
    curb: float = 0.0
    camber: float = 0.0
    terrain: Terrain | None = None

    @functools.cached_property
    def h_min(self) -> float:
        """Lowest ground [m] (the default outside included)."""
        return STEP * min(int(self.heights.min()), self.default)

    @functools.cached_property
    def h_max(self) -> float:
        """Highest ground [m]."""
        return STEP * max(int(self.heights.max()), self.default)

    @functools.cached_property
    def tile_max(self) -> np.ndarray:
        """uint8 ``[ceil(n_y / TILE), ceil(n_x / TILE)]``: the highest code within one tile
        (``TILE`` cells) of each tile, its eight neighbours included: every cell within a tile's
        width of a point of tile ``(J, I)`` is at most ``tile_max[J, I]`` (the fast caster's
        skip test)."""
        n_y, n_x = self.heights.shape
        t_y, t_x = -(-n_y // TILE), -(-n_x // TILE)
        # Edge-padded: the partial tiles of the last row and column see their own cells.
        pad = np.pad(self.heights, ((0, t_y * TILE - n_y), (0, t_x * TILE - n_x)), mode="edge")
        tiles = pad.reshape(t_y, TILE, t_x, TILE).max(axis=(1, 3))
        return cv2.dilate(tiles, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)

    @staticmethod
    def flat(materials: MaterialRaster) -> GroundRaster:
        """Height 0 everywhere (one cell: lookups outside it return the default, 0)."""
        return GroundRaster(np.zeros((1, 1), np.uint8), materials.x0, materials.y0, 1.0, 0)

    @staticmethod
    def from_materials(
        materials: MaterialRaster, config: GroundConfig, seed: int, *, method: str = "fast"
    ) -> GroundRaster:
        """The relief of the map whose ground materials are ``materials`` (see the module).

        ``method``: ``"fast"`` (the full-resolution masks by table lookup, composed in one
        numba pass: two full-resolution temporaries fewer) or ``"reference"`` (plain numpy);
        the same heights."""
        if method not in ("fast", "reference"):
            raise ValueError(f"method must be 'fast' or 'reference', got {method!r}")
        curb, camber = config.draw(seed)
        terrain = config.draw_terrain(seed)
        if config.flat or (curb == 0 and camber == 0 and terrain is None):
            return GroundRaster.flat(materials)
        build = _relief if method == "fast" else _relief_reference
        heights = build(materials, config, curb, camber)
        if terrain is not None:
            m = materials
            if method == "fast":
                heights = _add_terrain(heights, m.x0, m.y0, m.cell, terrain)
            else:
                heights = heights + terrain.codes(m.x0, m.y0, m.cell, heights.shape)
        heights.setflags(write=False)
        return GroundRaster(
            heights,
            materials.x0,
            materials.y0,
            materials.cell,
            0,
            float(curb),
            float(camber),
            terrain,
        )

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height [m] at world points (any shape), float64."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        n_y, n_x = self.heights.shape
        i = np.clip(np.floor((x - self.x0) / self.cell), 0, n_x - 1).astype(np.int64)
        j = np.clip(np.floor((y - self.y0) / self.cell), 0, n_y - 1).astype(np.int64)
        return STEP * self.heights[j, i].astype(np.float64)


def curb_lines(scene_map: MapLayers, tolerance: float = 0.05) -> shapely.Geometry:
    """The curbs of a map as lines: the parts of the sidewalks' outlines along the drivable
    surface (within ``tolerance`` metres of it), world frame. Empty without sidewalks."""
    sidewalks = scene_map.layers.get("sidewalks")
    drivable = scene_map.layers.get("drivable")
    if sidewalks is None or drivable is None or sidewalks.is_empty or drivable.is_empty:
        return shapely.MultiLineString()
    edges = shapely.boundary(sidewalks)
    near = shapely.buffer(shapely.boundary(drivable), tolerance)
    curbs = shapely.intersection(edges, near)
    lines = [
        g
        for g in shapely.get_parts(curbs)
        if shapely.get_type_id(g) in (1, 2) and g.length > tolerance
    ]
    return (
        shapely.line_merge(shapely.MultiLineString(lines)) if lines else shapely.MultiLineString()
    )


def _smooth_parts(
    road: np.ndarray,
    sidewalk: np.ndarray,
    cell: float,
    config: GroundConfig,
    curb: float,
    camber: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Camber and verge height codes (uint8, full resolution) from the road and sidewalk masks
    (uint8 0/1 ``[n_y, n_x]``): distances on a grid ``_COARSE`` times coarser, interpolated back
    (their slopes are a few percent: a coarse cell's error is a few millimetres)."""
    n_y, n_x = road.shape
    f = _COARSE
    size = (max(1, -(-n_x // f)), max(1, -(-n_y // f)))
    coarse_cell = cell * f
    road_c = cv2.resize(road, size, interpolation=cv2.INTER_AREA) > 0
    walk_c = cv2.resize(sidewalk, size, interpolation=cv2.INTER_AREA) > 0
    d_edge = cv2.distanceTransform(road_c.astype(np.uint8), cv2.DIST_L2, 3) * coarse_cell
    d_side = cv2.distanceTransform((~walk_c).astype(np.uint8), cv2.DIST_L2, 3) * coarse_cell
    camber_c = np.minimum(d_edge, config.crown_cap) * (camber / STEP)
    verge_c = np.clip(1.0 - d_side / config.verge, 0.0, 1.0) * (curb / STEP)
    up = cv2.INTER_LINEAR
    heights = cv2.resize(np.round(camber_c).astype(np.uint8), (n_x, n_y), interpolation=up)
    verge = cv2.resize(np.round(verge_c).astype(np.uint8), (n_x, n_y), interpolation=up)
    return heights, verge


def _relief_reference(
    materials: MaterialRaster, config: GroundConfig, curb: float, camber: float
) -> np.ndarray:
    """Height codes ``[n_y, n_x]``, plain numpy: camber on the road, the curb height on
    sidewalks, verges elsewhere."""
    codes = materials.codes
    road = (codes == material_index("asphalt")) | (codes == material_index("lane_paint"))
    sidewalk = codes == material_index("concrete")
    heights, verge = _smooth_parts(
        road.view(np.uint8), sidewalk.view(np.uint8), materials.cell, config, curb, camber
    )
    np.copyto(heights, verge, where=~road)
    heights[sidewalk] = np.uint8(round(curb / STEP))
    return heights


def _relief(
    materials: MaterialRaster, config: GroundConfig, curb: float, camber: float
) -> np.ndarray:
    """As :func:`_relief_reference`, with the masks from one table lookup each (cv2.LUT) and
    the composition in one pass (no full-resolution temporaries besides the masks)."""
    codes = materials.codes
    road_lut = np.zeros(256, np.uint8)
    road_lut[[material_index("asphalt"), material_index("lane_paint")]] = 1
    walk_lut = np.zeros(256, np.uint8)
    walk_lut[material_index("concrete")] = 1
    road = cv2.LUT(codes, road_lut)
    sidewalk = cv2.LUT(codes, walk_lut)
    heights, verge = _smooth_parts(road, sidewalk, materials.cell, config, curb, camber)
    _compose(heights, verge, road, sidewalk, int(round(curb / STEP)))
    return heights


@numba.njit(cache=True)
def _compose(
    heights: np.ndarray, verge: np.ndarray, road: np.ndarray, sidewalk: np.ndarray, curb: int
) -> None:
    """In place: ``heights`` (the camber) stays on road cells, sidewalks get ``curb``, the rest
    ``verge``."""
    n_y, n_x = heights.shape
    for j in range(n_y):
        for i in range(n_x):
            if sidewalk[j, i]:
                heights[j, i] = curb
            elif not road[j, i]:
                heights[j, i] = verge[j, i]


def _add_terrain(
    heights: np.ndarray, x0: float, y0: float, cell: float, terrain: Terrain
) -> np.ndarray:
    """uint16 ``heights + terrain.codes(...)``, the swell evaluated row by row (one sine per
    cell, no full-resolution float temporaries)."""
    out = heights.astype(np.uint16)
    k = terrain.wavenumber
    kx, ky = k * math.cos(terrain.direction), k * math.sin(terrain.direction)
    _terrain_rows(out, x0, y0, cell, terrain.amplitude, kx, ky, terrain.phase)
    return out


@numba.njit(cache=True)
def _terrain_rows(
    out: np.ndarray, x0: float, y0: float, cell: float, amp: float, kx: float, ky: float, ph: float
) -> None:
    n_y, n_x = out.shape
    xs = np.empty(n_x)
    for i in range(n_x):
        xs[i] = kx * (x0 + (i + 0.5) * cell)
    for j in range(n_y):
        yj = ky * (y0 + (j + 0.5) * cell) + ph
        for i in range(n_x):
            out[j, i] += np.uint16(np.round((amp * math.sin(xs[i] + yj) + amp) / STEP))
