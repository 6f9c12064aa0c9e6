"""Shapely layers of a built map (``scenegym.scene.MAP_LAYERS``) and its static structures."""

from __future__ import annotations

import math

import numpy as np
import shapely

from scenegym.geometry import box_corners
from scenegym.maps.builder import MapBuilder
from scenegym.maps.lanes import LaneIndex, LaneInfo, lane_stations, sample_lane
from scenegym.scene import MAP_LAYERS, MATERIALS, Structures

__all__ = [
    "drop_blocked_lots",
    "LANE_DECIMALS",
    "LANE_SLIVER_AREA",
    "SLIVER_AREA",
    "build_layers",
    "build_structures",
    "fill_small_holes",
    "lane_union",
]

#: Interior rings of the drivable region smaller than this are slivers, not islands [m^2].
SLIVER_AREA = 2.0

#: Interior rings of the union of the lanes smaller than this are rounding slivers along the
#: edges neighbouring lanes share (the smallest real gap between lanes is about 5e-3) [m^2].
LANE_SLIVER_AREA = 1e-6

#: Lane outlines are rounded to this many decimals [m] before they are united (1 nm).
LANE_DECIMALS = 9

#: Stations (fractions of its length) of the points on each lane's centre line that the union of
#: the lanes is checked to contain.
PROBE_FRACTIONS = np.array([0.25, 0.5, 0.75])


def fill_small_holes(geom, max_area: float = SLIVER_AREA):
    """Drop interior rings smaller than ``max_area`` from a (Multi)Polygon; the result is valid.

    A part that lay inside a dropped hole would overlap its filled parent, so the parts are
    united again where a hole was dropped from a MultiPolygon.
    """
    parts = getattr(geom, "geoms", [geom])
    out = []
    dropped = False
    for poly in parts:
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        holes = [r for r in poly.interiors if shapely.Polygon(r).area >= max_area]
        dropped |= len(holes) < len(poly.interiors)
        out.append(shapely.Polygon(poly.exterior, holes))
    if len(out) == 1:
        return out[0]
    if dropped:
        return _polygonal(shapely.union_all(out))
    return shapely.MultiPolygon(out)


def _polygonal(geom):
    """The polygonal parts of ``geom``: a Polygon, or a MultiPolygon (empty when there are none)."""
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom if not geom.is_empty else shapely.MultiPolygon()
    parts = [p for p in shapely.get_parts(geom) if p.geom_type in ("Polygon", "MultiPolygon")]
    if not parts:
        return shapely.MultiPolygon()
    return _polygonal(shapely.union_all(parts))


def _polys(rings: list[np.ndarray]) -> list:
    """Polygons of closed rings; a self-intersecting ring becomes its ``make_valid`` area."""
    polys = [shapely.Polygon(r) for r in rings]
    return [p if p.is_valid else _polygonal(shapely.make_valid(p)) for p in polys]


def _shared_stations(lanes: dict[LaneIndex, LaneInfo]) -> list[np.ndarray]:
    """Stations to sample each lane at (``lane_stations``), in the order of ``lanes``.

    The curved lanes of one road piece (one ``(from, to)`` edge of the network, side by side)
    are sampled at the same fractions of their lengths, so that neighbours share the vertices
    of their common edge: otherwise their chords differ by up to a few centimetres and leave
    slivers between the lanes, which also make the union of the lanes slow.
    """
    own = [lane_stations(info.lane) for info in lanes.values()]
    count: dict[tuple[str, str], int] = {}
    for idx, s in zip(lanes, own):
        if len(s) > 2:
            count[idx[:2]] = max(count.get(idx[:2], 0), len(s))
    return [
        s if len(s) <= 2 else np.linspace(0.0, float(info.lane.length), count[idx[:2]])
        for (idx, info), s in zip(lanes.items(), own)
    ]


def lane_union(rings: list[np.ndarray], probes: np.ndarray):
    """The union of lane outlines: a valid Polygon or MultiPolygon (empty when there are none).

    Neighbouring lanes share edges (and consecutive lanes their ends) whose vertices differ by a
    few ulps, and GEOS's floating-point overlay can silently drop a lane at such near-coincident
    edges. Rounding the outlines to ``LANE_DECIMALS`` makes those vertices equal; the union must
    then contain every probe point, else it is taken again with snap-rounding on the same grid
    (robust, about three times slower). Holes under ``LANE_SLIVER_AREA`` are filled.

    Args:
        rings: float64 ``[N_i, 2]`` closed outlines of the lanes, world frame [m].
        probes: float64 ``[P, 2]`` points inside the lanes (away from their edges) [m].
    """
    polys = _polys([np.round(r, LANE_DECIMALS) for r in rings])
    union = shapely.union_all(polys)
    if len(probes) and not shapely.contains_xy(union, probes[:, 0], probes[:, 1]).all():
        union = shapely.union_all(polys, grid_size=10.0**-LANE_DECIMALS)
    return fill_small_holes(_polygonal(union), LANE_SLIVER_AREA)


def drop_blocked_lots(b: MapBuilder) -> None:
    """Take out of ``b`` every off-street lot that runs into another road, sidewalk, driveway
    or an earlier lot (a grid's cross street behind it, a curve's outside): its surfaces and
    its bays. A lot is tested without its entrance, shrunk by 0.1 m (it meets its own
    sidewalk)."""
    if not b.lots:
        return
    lot_rings = {id(r) for _, rings in b.lots for r in rings}
    others = _polys(
        b.road_surfaces
        + b.junction_surfaces
        + b.sidewalk_surfaces
        + [r for r in b.parking_surfaces if id(r) not in lot_rings]
    ) + list(b.junction_polygons)
    tree = shapely.STRtree(others)
    kept: list = []
    dropped: set[int] = set()
    for lot_id, rings in b.lots:
        poly = _polys([rings[0]])[0].buffer(-0.1, join_style="mitre")
        if len(tree.query(poly, predicate="intersects")) or any(poly.intersects(k) for k in kept):
            dropped.add(lot_id)
        else:
            kept.append(poly)
    if not dropped:
        return
    gone = {id(r) for lot_id, rings in b.lots if lot_id in dropped for r in rings}
    b.parking_surfaces[:] = [r for r in b.parking_surfaces if id(r) not in gone]
    b.parking_spots[:] = [sp for sp in b.parking_spots if sp.lot not in dropped]
    b.lots[:] = [(i, rings) for i, rings in b.lots if i not in dropped]


def build_layers(b: MapBuilder) -> dict:
    """All map layers of ``MAP_LAYERS`` as shapely geometries (world frame)."""
    road = _polys(b.road_surfaces)
    junction = _polys(b.junction_surfaces) + [
        p.buffer(0.05, join_style="mitre") for p in b.junction_polygons
    ]
    # Pieces overlap by a few centimetres at their joins, so a plain union is seamless.
    drivable = fill_small_holes(shapely.union_all(road + junction))
    lane_polys, centers, edges, probes = [], [], [], []
    for info, s in zip(b.lanes.values(), _shared_stations(b.lanes)):
        lane = info.lane
        w = info.width
        c = sample_lane(lane, s, 0.0)
        left = sample_lane(lane, s, w / 2)
        right = sample_lane(lane, s, -w / 2)
        lane_polys.append(np.concatenate([left, right[::-1]]))
        probes.append(sample_lane(lane, PROBE_FRACTIONS * info.length, 0.0))
        centers.append(c)
        edges.append(left)
        edges.append(right)
    parking = shapely.union_all(_polys(b.parking_surfaces))
    if not parking.is_empty:
        parking = parking.difference(drivable)
    sidewalks = shapely.union_all(_polys(b.sidewalk_surfaces))
    if not sidewalks.is_empty:
        sidewalks = sidewalks.difference(drivable)
        if not parking.is_empty:
            sidewalks = sidewalks.difference(parking)
    # Neighbouring lanes share edges and junction lanes cross, so the surface is the union of
    # the lanes (a MultiPolygon of overlapping parts is not valid).
    lane_surfaces = lane_union(lane_polys, np.concatenate(probes) if probes else np.zeros((0, 2)))
    layers = {
        "drivable": drivable,
        "lane_surfaces": lane_surfaces,
        "lane_boundaries": shapely.MultiLineString(edges),
        "markings": shapely.MultiLineString(b.markings)
        if b.markings
        else shapely.MultiLineString(),
        "centerlines": shapely.MultiLineString(centers),
        "junctions": shapely.union_all(junction) if junction else shapely.MultiPolygon(),
        "parking": parking,
        "sidewalks": sidewalks,
        "crosswalks": shapely.MultiPolygon(),  # placed by scenegym.maps.crosswalks
    }
    assert set(layers) == set(MAP_LAYERS)
    for name in ("drivable", "lane_surfaces", "junctions", "parking", "sidewalks"):
        if layers[name].is_empty:  # keep the type of surface layers uniform
            layers[name] = shapely.MultiPolygon()
    return layers


def _box_polys(boxes: np.ndarray) -> np.ndarray:
    return shapely.polygons(box_corners(boxes))


class _Along:
    """Points at a station along a polyline, offset along its (outward) normals."""

    def __init__(self, pts: np.ndarray, nrm: np.ndarray) -> None:
        self.pts, self.nrm = pts, nrm
        self.seg = np.diff(pts, axis=0)
        self.seg_len = np.linalg.norm(self.seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])

    def __call__(self, s: float, off: float) -> tuple[np.ndarray, float]:
        i = min(max(int(np.searchsorted(self.cum, s)) - 1, 0), len(self.seg) - 1)
        t = (s - self.cum[i]) / max(self.seg_len[i], 1e-9)
        p = self.pts[i] + t * self.seg[i]
        n = self.nrm[i] / max(np.linalg.norm(self.nrm[i]), 1e-9)
        return p + off * n, math.atan2(self.seg[i][1], self.seg[i][0])


def build_structures(b: MapBuilder, layers: dict, density: float) -> Structures:
    """Buildings, poles and trees beside the roads, clear of every paved surface.

    Args:
        b: the builder (its roadside lines).
        layers: the map layers (used to keep structures off the road, parking and sidewalks).
        density: multiplier on the number of structures (0 = none).

    Returns:
        ``Structures`` with world-frame footprints, ``(z_bottom, h)`` and material indices.
    """
    if density <= 0 or not b.roadside:
        return Structures.empty()
    rng = b.rng
    m_building = MATERIALS.index("building")
    m_pole = MATERIALS.index("pole")
    m_tree = MATERIALS.index("vegetation")
    boxes, zs, mats = [], [], []
    for line in b.roadside:
        pts, nrm = line.points, line.normals
        total = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        if total < 5:
            continue

        at = _Along(pts, nrm)

        # Poles (street lights) just behind the sidewalk / shoulder.
        step = float(rng.uniform(25.0, 35.0)) / density
        for s in np.arange(rng.uniform(2, 10), total, step):
            p, h = at(float(s), 0.4 if line.urban else 1.5)
            boxes.append([p[0], p[1], 0.3, 0.3, h])
            zs.append([0.0, float(rng.uniform(6.0, 9.0))])
            mats.append(m_pole)
        # Trees.
        step = float(rng.uniform(10.0, 18.0)) / density
        for s in np.arange(rng.uniform(3, 12), total, step):
            size = float(rng.uniform(1.5, 3.5))
            p, h = at(float(s), (1.8 if line.urban else float(rng.uniform(4.0, 12.0))) + size / 2)
            boxes.append([p[0], p[1], size, size, h + float(rng.uniform(-0.3, 0.3))])
            zs.append([0.0, float(rng.uniform(4.0, 10.0))])
            mats.append(m_tree)
        if not line.urban:
            continue
        # Buildings along the street.
        s = float(rng.uniform(0.0, 6.0))
        while s < total:
            front = float(rng.uniform(8.0, 22.0))
            depth = float(rng.uniform(8.0, 18.0))
            setback = float(rng.uniform(4.0, 8.0))
            p, h = at(s + front / 2, setback + depth / 2)
            boxes.append([p[0], p[1], front, depth, h])
            zs.append([0.0, float(rng.uniform(4.0, 24.0))])
            mats.append(m_building)
            s += front + float(rng.uniform(2.0, 8.0)) / density
    if not boxes:
        return Structures.empty()
    boxes_a = np.asarray(boxes, dtype=np.float64)
    z_a = np.asarray(zs, dtype=np.float64)
    mat_a = np.asarray(mats, dtype=np.int64)
    polys = _box_polys(boxes_a)
    grown = _box_polys(boxes_a + np.array([0.0, 0.0, 1.0, 1.0, 0.0]))  # 0.5 m clear of the road
    ok = np.ones(len(polys), dtype=bool)
    for name, test in (("drivable", grown), ("parking", polys), ("sidewalks", polys)):
        geom = layers[name]
        if not geom.is_empty:
            shapely.prepare(geom)
            ok &= ~shapely.intersects(geom, test)
    # Greedy: keep each structure unless it overlaps an already kept one.
    tree = shapely.STRtree(polys)
    keep = np.zeros(len(polys), dtype=bool)
    for i in np.flatnonzero(ok):
        hits = tree.query(polys[i], predicate="intersects")
        if not keep[hits].any():
            keep[i] = True
    return Structures(boxes_a[keep], z_a[keep], mat_a[keep])
