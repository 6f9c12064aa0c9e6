"""Realism figures of generated scenes, next to reference ranges from real driving data.

:func:`scene_samples` measures one scene (with the ``RoadMap`` it was generated on, for lane
coordinates) into raw counts and per-sample arrays; :func:`aggregate` pools any number of them
into the figures of :data:`FIGURES`; :func:`map_figures` measures map variety. The figures:

- lane changes (a switch between two side lanes of one road, the lateral position crossing the
  lane boundary): duration [s] (the lateral speed relative to the old lane above
  ``LC_SPEED`` = 0.2 m/s around the switch), heading swing [deg] (largest box heading minus lane
  heading in that window), peak lateral speed [m/s] and the rate per vehicle-km;
- kinematics of the moving vehicle tracks (not parked, not in a parking manoeuvre; pedestrians
  and cyclists are left out), from the logged
  centres at 10 Hz: sideslip (velocity direction minus box heading, speed > 2 m/s) p99 [deg],
  lateral acceleration p99 [m/s^2], longitudinal jerk p99 [m/s^3], brakings harder than
  -6 m/s^2 (events) per vehicle-km;
- lane keeping: the lateral offset from the lane centre on ordinary lanes outside lane changes
  (std [m], and the share of positions within 5 cm of the centre);
- U-turn share of the moving tracks (net heading change, wrapped, above 150 deg);
- parked share of the off-drivable vehicle-frames (a box corner off ``scene.drivable``): the
  frames of parked vehicles and of any vehicle standing (slower than ``STANDING_SPEED``, e.g.
  one that has parked in a driveway or a lot bay, or waits there to leave); the rest are
  vehicles driving into or out of driveways and off-street lots, or backing out of driveways;
- prediction difficulty: a constant-velocity (CV) predictor's 3 s box is off the drivable
  surface while the ground-truth box is on it (share of moving samples), the across-path CV error
  at 3 s [m] (the error across the true heading at 3 s), and the share of 3 s futures turning
  less than 5 deg;
- maps (:func:`map_figures`): the IoU of the drivable surfaces of two seeds of a scenario, and
  enclosed blocks (holes of at least ``BLOCK_AREA`` m^2 in the drivable surface) per map.

Reference ranges (:data:`REFERENCE`) and their sources:

- highD: R. Krajewski, J. Bock, L. Kloeker, L. Eckstein, "The highD Dataset: A Drone Dataset of
  Naturalistic Vehicle Trajectories on German Highways", ITSC 2018 (110 500 vehicles, 45 000 km,
  5 600 complete lane changes: about 0.13 lane changes per vehicle-km).
- Lane-change durations: T. Toledo, D. Zohar, "Modeling Duration of Lane Changes", Transportation
  Research Record 1999, 2007 (mean 4.6 s, most between 3 and 7 s); C. Thiemann, M. Treiber,
  A. Kesting, "Estimating Acceleration and Lane-Changing Dynamics from NGSIM Trajectory Data",
  TRR 2088, 2008 (about 4 s, lateral speeds about 1 m/s).
- Argoverse 2: B. Wilson et al., "Argoverse 2: Next Generation Datasets for Self-Driving
  Perception and Forecasting", NeurIPS Datasets and Benchmarks 2021 (urban tracks at 10 Hz; the
  drivable area includes curbside parking; constant-velocity baselines far from the truth at
  3 s and beyond).
- nuScenes: H. Caesar et al., "nuScenes: A multimodal dataset for autonomous driving", CVPR 2020
  (drivable area includes curbside parking; parked vehicles are a large share of the annotated
  vehicles).
- Comfort and emergencies: IDM parameters and comfortable deceleration (about 2-3 m/s^2) from
  M. Treiber, A. Kesting, "Traffic Flow Dynamics", Springer 2013; naturalistic-driving jerk and
  lateral-acceleration percentiles (lateral p99 about 2-3 m/s^2, jerk rarely above 5 m/s^3),
  e.g. P. Bosetti, M. Da Lio, A. Saroldi, "On the human control of vehicles: an experimental
  study of acceleration", European Transport Research Review 6, 2014.
- Lateral position in the lane: highD lane-keeping offsets of about 0.2-0.3 m std (see e.g.
  "A Two-Level Stochastic Model for the Lateral Movement of Vehicles Within Their Lane",
  arXiv:2405.17080, 2024, which fits highD).

- Sideslip (velocity direction minus body heading at the box centre): a car's rear axle is about
  0.28 of its length behind the centre, so a kinematic turn of radius R slips by asin(0.28 L / R):
  9 deg for a 4.5 m car at the tightest urban radius of 8 m, under 2 deg on highways.

Ranges marked ``target`` in the table are this project's targets where a dataset gives no single
number (they follow from the sources above, e.g. a normal offset of std 0.25 m puts 16% of the
positions within 5 cm of the centre).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import shapely
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane

from scenegym.geometry import box_corners, wrap_angle
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex, lane_headings
from scenegym.scene import ACTOR_CLASSES, VEHICLE_CLASSES, Scene

__all__ = [
    "FIGURES",
    "REFERENCE",
    "Figure",
    "SceneSamples",
    "aggregate",
    "in_range",
    "lane_coordinates",
    "map_figures",
    "scene_samples",
]

LC_SPEED = 0.2  # [m/s] lateral speed that starts and ends a lane change
LC_WINDOW = 8.0  # [s] a lane change is looked for this far on both sides of the lane switch
HARD_BRAKE = -6.0  # [m/s^2]
MOVING_SPEED = 1.0  # [m/s] samples slower than this do not count as moving
STANDING_SPEED = 0.1  # [m/s] an off-drivable vehicle slower than this counts as parked
SLIP_SPEED = 2.0  # [m/s] sideslip is measured above this speed
UTURN_DEG = 150.0  # [deg] net heading change of a U-turn track
CV_HORIZON = 30  # frames (3 s at 10 Hz)
CV_STRIDE = 5  # CV samples every this many frames
BLOCK_AREA = 400.0  # [m^2] smallest hole of the drivable surface counted as an enclosed block


@dataclasses.dataclass(frozen=True)
class Figure:
    """One realism figure and its reference range.

    Attributes:
        key: the key in :func:`aggregate`'s result.
        label: a short human label with the unit.
        lo, hi: the reference range (``-inf``/``inf`` for one-sided ranges).
        source: where the range comes from (``"target"`` for this project's targets).
        scenarios: the scenarios the range applies to (empty: all).
    """

    key: str
    label: str
    lo: float
    hi: float
    source: str
    scenarios: tuple[str, ...] = ()


FIGURES: tuple[Figure, ...] = (
    Figure("lc_duration_s", "lane-change duration median [s]", 3.0, 6.0, "Toledo07, highD"),
    Figure("lc_heading_deg", "lane-change heading swing median [deg]", 0.5, 8.0, "Thiemann08"),
    Figure("lc_lat_speed", "lane-change lateral speed median [m/s]", 0.3, 1.5, "Thiemann08"),
    Figure("lc_per_km", "lane changes per vehicle-km", 0.065, 0.26, "highD x/2..2x", ("highway",)),
    Figure("sideslip_p99_deg", "sideslip p99 [deg]", 0.0, 9.0, "kinematics (see above)"),
    Figure("lat_acc_p99", "lateral acceleration p99 [m/s^2]", 0.0, 3.0, "Bosetti14"),
    Figure("jerk_p99", "longitudinal jerk p99 [m/s^3]", 0.0, 5.0, "Bosetti14"),
    Figure("hard_brakes_per_km", "brakings < -6 m/s^2 per vehicle-km", 0.0, 0.2, "target"),
    Figure("offset_std", "centreline offset std [m]", 0.2, 0.3, "highD (arXiv:2405.17080)"),
    Figure("near_center_share", "moving positions within 5 cm of a centre", 0.0, 0.3, "target"),
    Figure("uturn_share", "U-turn share of tracks", 0.0, 0.02, "AV2, nuScenes (target)"),
    Figure(
        "parked_offroad_share", "parked share of off-drivable frames", 0.0, 0.9, "AV2, nuScenes"
    ),
    Figure(
        "cv_orfp_3s",
        "CV 3 s box off-road, truth on-road",
        0.04,
        1.0,
        "target",
        ("urban", "intersection", "city"),
    ),
    Figure("cv_lateral_3s", "CV across-path error at 3 s [m]", 0.3, math.inf, "AV2 (CV baseline)"),
    Figure("straight_share", "3 s futures turning < 5 deg", 0.0, 1.0, "reported"),
)

#: Reference ranges by figure key: ``(lo, hi)``.
REFERENCE: dict[str, tuple[float, float]] = {f.key: (f.lo, f.hi) for f in FIGURES}


def in_range(key: str, value: float) -> bool:
    """Whether ``value`` lies in the reference range of figure ``key`` (NaN never does)."""
    lo, hi = REFERENCE[key]
    return bool(lo <= value <= hi)


def lane_coordinates(lane: AbstractLane, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lane coordinates ``(lon [N], lat [N])`` [m] of positions ``pos [N, 2]`` (vectorized
    highway-env ``local_coordinates`` for straight, sine and circular lanes)."""
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        delta = pos - lane.start
        lon = delta @ lane.direction
        lat = delta @ lane.direction_lateral
        if kind is SineLane:
            lat = lat - lane.amplitude * np.sin(lane.pulsation * lon + lane.phase)
        return lon, lat
    if kind is CircularLane:
        delta = pos - lane.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = lane.start_phase + (np.remainder(phi - lane.start_phase + np.pi, 2 * np.pi) - np.pi)
        r = np.linalg.norm(delta, axis=1)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (
            lane.radius - r
        )
    coords = np.array([lane.local_coordinates(p) for p in pos], dtype=np.float64).reshape(-1, 2)
    return coords[:, 0], coords[:, 1]


def _assign_lanes(
    road_map: RoadMap, pos: np.ndarray, heading: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[LaneIndex]]:
    """The lane of each position: ``(lane [N] int (-1: none), lat [N] [m], lane heading [N]
    [rad], lane indices)``; the lane with the smallest lateral offset among those whose extent
    holds the point and whose heading is within 45 deg of ``heading``."""
    n = len(pos)
    keys = list(road_map.lanes)
    best = np.full(n, -1, dtype=np.int64)
    best_lat = np.full(n, np.inf)
    best_h = np.zeros(n)
    for k, key in enumerate(keys):
        lane = road_map.lanes[key].lane
        lon, lat = lane_coordinates(lane, pos)
        w = float(lane.width_at(0.0))
        ok = (lon >= 0.0) & (lon <= lane.length) & (np.abs(lat) < w / 2 + 0.6)
        ok &= np.abs(lat) < np.abs(best_lat)
        if not ok.any():
            continue
        idx = np.flatnonzero(ok)
        lh = lane_headings(lane, lon[idx])
        good = np.abs(wrap_angle(heading[idx] - lh)) < math.radians(45.0)
        idx, lh = idx[good], lh[good]
        best[idx] = k
        best_lat[idx] = lat[idx]
        best_h[idx] = lh
    best_lat[best < 0] = np.nan
    return best, best_lat, best_h, keys


@dataclasses.dataclass
class SceneSamples:
    """Raw measurements of one scene, pooled by :func:`aggregate`.

    Attributes:
        scenario: the scene's scenario name.
        km: distance driven by the moving tracks [vehicle-km].
        tracks: moving tracks (actors that move at all).
        uturns: tracks with a net heading change above ``UTURN_DEG``.
        lc_duration, lc_heading_deg, lc_lat_speed, lc_speed: per lane change: duration [s],
            heading swing [deg], peak lateral speed [m/s], speed at the lane switch [m/s].
        hard_brakes: braking events below ``HARD_BRAKE``.
        sideslip_deg, lat_acc, jerk: per moving sample [deg], [m/s^2], [m/s^3] (absolute).
        offsets: lateral offsets from the lane centre on ordinary lanes, outside lane changes [m].
        offroad_frames, offroad_parked: valid vehicle-frames with a corner off the drivable
            surface, and those of parked or standing vehicles.
        cv_samples, cv_orfp: moving samples with a 3 s future on the drivable surface, and those
            whose CV box at 3 s is off it.
        cv_lateral: across-path CV errors at 3 s [m].
        turn_3s_deg: heading change over the 3 s future of each moving sample [deg].
    """

    scenario: str
    km: float = 0.0
    tracks: int = 0
    uturns: int = 0
    lc_duration: list[float] = dataclasses.field(default_factory=list)
    lc_heading_deg: list[float] = dataclasses.field(default_factory=list)
    lc_lat_speed: list[float] = dataclasses.field(default_factory=list)
    lc_speed: list[float] = dataclasses.field(default_factory=list)
    hard_brakes: int = 0
    sideslip_deg: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    lat_acc: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    jerk: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    offsets: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    offroad_frames: int = 0
    offroad_parked: int = 0
    cv_samples: int = 0
    cv_orfp: int = 0
    cv_lateral: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    turn_3s_deg: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of the runs of True in a bool ``[N]`` array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _lane_changes(
    road_map: RoadMap,
    keys: list[LaneIndex],
    lane: np.ndarray,
    lat: np.ndarray,
    lane_heading: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    dt: float,
    out: SceneSamples,
) -> np.ndarray:
    """Lane changes of one contiguous track (lane ``[T]``, lateral offset ``[T]`` [m] and lane
    heading ``[T]`` [rad] from :func:`_assign_lanes`; centres ``[T, 2]``, box headings ``[T]``);
    appends to ``out`` and returns bool ``[T]``: the frames inside a lane change."""
    t_n = len(lane)
    inside = np.zeros(t_n, dtype=bool)
    win = int(round(LC_WINDOW / dt))
    for t in range(1, t_n):
        a, b = int(lane[t - 1]), int(lane[t])
        if a < 0 or b < 0 or a == b:
            continue
        ka, kb = keys[a], keys[b]
        if ka[:2] != kb[:2]:
            continue
        la, lb = road_map.lanes[ka], road_map.lanes[kb]
        wa, wb = la.width, lb.width
        if not (abs(lat[t - 1]) > 0.3 * wa and abs(lat[t]) > 0.3 * wb):
            continue
        if np.sign(lat[t - 1]) == np.sign(lat[t]):
            continue
        lo, hi = max(0, t - win), min(t_n, t + win)
        _, y = lane_coordinates(la.lane, pos[lo:hi])
        vy = np.gradient(y, dt)
        k = t - lo
        road = np.array(
            [j >= 0 and not road_map.lanes[keys[j]].junction for j in lane[lo:hi].tolist()]
        )
        active = (np.abs(vy) >= LC_SPEED) & road
        start = k
        while start > 0 and active[start - 1]:
            start -= 1
        stop = k
        while stop < len(vy) and active[stop]:
            stop += 1
        if stop - start < 2:
            continue
        out.lc_duration.append((stop - start) * dt)
        dh = np.abs(
            wrap_angle(heading[lo + start : lo + stop] - lane_heading[lo + start : lo + stop])
        )
        dh = dh[lane[lo + start : lo + stop] >= 0]
        out.lc_heading_deg.append(float(np.degrees(dh.max())) if len(dh) else 0.0)
        out.lc_lat_speed.append(float(np.abs(vy[start:stop]).max()))
        out.lc_speed.append(float(np.linalg.norm(pos[min(t + 1, t_n - 1)] - pos[t - 1]) / (2 * dt)))
        inside[lo + start : lo + stop] = True
    return inside


def scene_samples(scene: Scene, road_map: RoadMap) -> SceneSamples:
    """Measure one scene (see the module docstring); ``road_map`` is the map it was generated
    on (``scenegym.world.build_scene_map`` of the same scenario, seed and duration)."""
    dt = float(scene.dt)
    out = SceneSamples(scenario=scene.scenario)
    boxes, valid = scene.boxes, scene.valid
    f_n, a_n = valid.shape
    maneuver = np.asarray(
        scene.metadata.get("maneuver", np.zeros((f_n, a_n), dtype=bool)), dtype=bool
    )
    drivable = scene.drivable
    shapely.prepare(drivable)
    # The figures are on vehicles (pedestrians walk off the road, cyclists have their own
    # kinematics).
    vehicle = np.isin(scene.classes, [ACTOR_CLASSES.index(c) for c in VEHICLE_CLASSES])
    # Off-drivable actor-frames and their parked share.
    fi, ai = np.nonzero(valid & vehicle[None, :])
    if len(fi):
        corners = box_corners(boxes[fi, ai])
        off = ~shapely.contains_xy(drivable, corners[..., 0], corners[..., 1]).all(-1)
        out.offroad_frames = int(off.sum())
        standing = scene.parked[ai] | ~(scene.speeds[fi, ai] >= STANDING_SPEED)
        out.offroad_parked = int((standing & off).sum())
    slips, lat_accs, jerks, offsets, cv_lat, turns = [], [], [], [], [], []
    for a in range(a_n):
        if scene.parked[a] or not vehicle[a]:
            continue
        moving = valid[:, a] & ~maneuver[:, a]
        for f0, f1 in _runs(moving):
            if f1 - f0 < 5:
                continue
            b = boxes[f0:f1, a]
            p, h = b[:, :2], b[:, 4]
            vel = np.gradient(p, dt, axis=0)
            speed = np.linalg.norm(vel, axis=1)
            step = np.linalg.norm(np.diff(p, axis=0), axis=1)
            dist = float(step.sum())
            if dist < 1.0:
                continue
            out.km += dist / 1000.0
            out.tracks += 1
            vh = np.arctan2(vel[:, 1], vel[:, 0])
            fast = speed > SLIP_SPEED
            slips.append(np.degrees(np.abs(wrap_angle(vh[fast] - h[fast]))))
            mov = speed > MOVING_SPEED
            if mov.sum() >= 2:
                # Net heading change (wrapped: a left turn through a roundabout is no U-turn).
                hh = vh[mov]
                if abs(math.degrees(float(wrap_angle(hh[-1] - hh[0])))) > UTURN_DEG:
                    out.uturns += 1
            acc_vec = np.gradient(vel, dt, axis=0)
            unit = vel / np.maximum(speed, 1e-6)[:, None]
            lat_acc = np.abs(unit[:, 0] * acc_vec[:, 1] - unit[:, 1] * acc_vec[:, 0])
            lat_accs.append(lat_acc[mov])
            sp = scene.speeds[f0:f1, a]
            acc = np.diff(sp) / dt
            jerks.append(np.abs(np.diff(acc)) / dt)
            out.hard_brakes += len(_runs(acc < HARD_BRAKE))
            # Lanes: offsets and lane changes.
            lane, lat, lane_h, keys = _assign_lanes(road_map, p, h)
            inside = _lane_changes(road_map, keys, lane, lat, lane_h, p, h, dt, out)
            ordinary = np.array(
                [k >= 0 and not road_map.lanes[keys[k]].junction for k in lane.tolist()]
            )
            keep = ordinary & ~inside & mov
            offsets.append(lat[keep])
            # Constant velocity at 3 s.
            for t in range(1, len(p) - CV_HORIZON, CV_STRIDE):
                if speed[t] < MOVING_SPEED:
                    continue
                truth = b[t + CV_HORIZON]
                v_last = (p[t] - p[t - 1]) / dt
                pred = b[t].copy()
                pred[:2] = p[t] + v_last * CV_HORIZON * dt
                c = box_corners(np.stack([truth, pred]))
                inn = shapely.contains_xy(drivable, c[..., 0], c[..., 1]).all(-1)
                if not inn[0]:
                    continue
                out.cv_samples += 1
                out.cv_orfp += int(not inn[1])
                n_true = np.array([-math.sin(truth[4]), math.cos(truth[4])])
                cv_lat.append(abs(float((pred[:2] - truth[:2]) @ n_true)))
                turns.append(abs(math.degrees(float(wrap_angle(truth[4] - b[t, 4])))))
    cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0)  # noqa: E731
    out.sideslip_deg = cat(slips)
    out.lat_acc = cat(lat_accs)
    out.jerk = cat(jerks)
    out.offsets = cat(offsets)
    out.cv_lateral = np.asarray(cv_lat, dtype=np.float64)
    out.turn_3s_deg = np.asarray(turns, dtype=np.float64)
    return out


def _pct(x: np.ndarray, q: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if len(x) else math.nan


def _median(x: Sequence[float]) -> float:
    return float(np.median(x)) if len(x) else math.nan


def aggregate(samples: Iterable[SceneSamples]) -> dict[str, Any]:
    """Pool the samples of several scenes into the figures of :data:`FIGURES` (NaN where
    there is nothing to measure) plus counts (``scenes``, ``km``, ``tracks``, ``lane_changes``,
    ``cv_samples``)."""
    ss = list(samples)
    km = sum(s.km for s in ss)
    lc_d = [x for s in ss for x in s.lc_duration]
    lc_h = [x for s in ss for x in s.lc_heading_deg]
    lc_v = [x for s in ss for x in s.lc_lat_speed]
    tracks = sum(s.tracks for s in ss)
    off = sum(s.offroad_frames for s in ss)
    cv_n = sum(s.cv_samples for s in ss)
    offsets = np.concatenate([s.offsets for s in ss]) if ss else np.zeros(0)
    turns = np.concatenate([s.turn_3s_deg for s in ss]) if ss else np.zeros(0)
    cv_lat = np.concatenate([s.cv_lateral for s in ss]) if ss else np.zeros(0)
    return {
        "scenes": len(ss),
        "km": km,
        "tracks": tracks,
        "lane_changes": len(lc_d),
        "cv_samples": cv_n,
        "lc_duration_s": _median(lc_d),
        "lc_heading_deg": _median(lc_h),
        "lc_lat_speed": _median(lc_v),
        "lc_per_km": len(lc_d) / km if km > 0 else math.nan,
        "sideslip_p99_deg": _pct(np.concatenate([s.sideslip_deg for s in ss]), 99),
        "lat_acc_p99": _pct(np.concatenate([s.lat_acc for s in ss]), 99),
        "jerk_p99": _pct(np.concatenate([s.jerk for s in ss]), 99),
        "hard_brakes_per_km": sum(s.hard_brakes for s in ss) / km if km > 0 else math.nan,
        "offset_std": float(np.std(offsets)) if len(offsets) else math.nan,
        "near_center_share": float((np.abs(offsets) < 0.05).mean()) if len(offsets) else math.nan,
        "uturn_share": sum(s.uturns for s in ss) / tracks if tracks else math.nan,
        "parked_offroad_share": sum(s.offroad_parked for s in ss) / off if off else math.nan,
        "cv_orfp_3s": sum(s.cv_orfp for s in ss) / cv_n if cv_n else math.nan,
        "cv_lateral_3s": float(cv_lat.mean()) if len(cv_lat) else math.nan,
        "straight_share": float((turns < 5.0).mean()) if len(turns) else math.nan,
    }


def _holes(geom: Any) -> int:
    polys = list(getattr(geom, "geoms", [geom]))
    n = 0
    for poly in polys:
        for ring in getattr(poly, "interiors", []):
            if shapely.Polygon(ring).area >= BLOCK_AREA:
                n += 1
    return n


def map_figures(drivables: Sequence[Any]) -> dict[str, float]:
    """Map variety of several maps of one scenario (their drivable surfaces, world frame):
    ``iou_between_seeds`` (mean IoU of consecutive pairs) and ``enclosed_blocks`` (mean holes
    of at least ``BLOCK_AREA`` m^2 per map)."""
    ious = []
    for a, b in zip(drivables[:-1], drivables[1:]):
        union = shapely.union(a, b).area
        ious.append(shapely.intersection(a, b).area / union if union > 0 else math.nan)
    return {
        "iou_between_seeds": float(np.mean(ious)) if ious else math.nan,
        "enclosed_blocks": float(np.mean([_holes(d) for d in drivables]))
        if drivables
        else math.nan,
    }
