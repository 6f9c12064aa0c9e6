"""Tests of the LiDAR's realism: rolling shutter, deskewing, shapes, reflectivity, losses, tables."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from scenegym.presets import (
    HDL32E_BEAMS_DEG,
    HDL64E_BEAMS_DEG,
    PRESETS,
    SENSOR_MODELS,
    LidarConfig,
    lidar_model,
)
from scenegym.scene import MAP_LAYERS, MATERIALS, MapLayers, Scene, Structures
from scenegym.sensors import (
    Boxes3D,
    GroundConfig,
    Sweep,
    cast_rays,
    cast_rays_reference,
    make_lidar_source,
)
from scenegym.sensors.lidar import (
    SURFACE_BODY,
    SURFACE_BUS,
    SURFACE_CABIN,
    _surface_reference,
    _surface_rho,
    actor_primitives,
    structure_primitives,
)
from scenegym.sensors.raycast import BOX, CYLINDER, FOLIAGE
from scenegym.sweeps import column_poses, track_motion

M = {name: i for i, name in enumerate(MATERIALS)}
SMALL = LidarConfig(
    model="custom",
    beam_angles_deg=(10.0, 2.0, 0.0, -1.0, -3.0, -6.0, -10.0, -15.0, -20.0, -24.8),
    n_azimuth=720,
    range_noise_std=0.0,
    dropout=0.0,
    intensity_noise_std=0.0,
)
QUIET = dataclasses.replace(
    PRESETS["cpu"].lidar,
    range_noise_std=0.0,
    dropout=0.0,
    intensity_noise_std=0.0,
    detection_threshold=1e-12,
    spurious_rate=0.0,
)


def flat_map(structures: Structures | None = None) -> MapLayers:
    layers = {name: shapely.GeometryCollection() for name in MAP_LAYERS}
    layers["drivable"] = shapely.box(-300, -20, 300, 20)
    return MapLayers(layers, structures if structures is not None else Structures.empty())


def moving_scene(v_ego: float, v_car: float, *, lidar: LidarConfig = QUIET, heading=0.0):
    """Three frames 0.1 s apart: the ego along +x at ``v_ego``; a car 8 m to its left and one
    12 m behind it, both at ``v_car``; a long wall 15 m to the right and one 25 m behind."""
    t = (np.arange(3) - 1) * 0.1
    boxes = np.zeros((3, 3, 5))
    boxes[:, 0] = np.stack([v_ego * t, 0 * t, 4.6 + 0 * t, 1.9 + 0 * t, heading + 0 * t], 1)
    boxes[:, 1] = np.stack([v_car * t, 8 + 0 * t, 4.5 + 0 * t, 1.9 + 0 * t, 0 * t], 1)
    boxes[:, 2] = np.stack([-12 + v_car * t, 0 * t, 4.5 + 0 * t, 1.9 + 0 * t, 0 * t], 1)
    walls = Structures(
        np.array([[0.0, -15.0, 60.0, 1.0, 0.0], [-25.0, 0.0, 1.0, 20.0, 0.0]]),
        np.array([[0.0, 4.0]] * 2),
        np.array([M["building"]] * 2),
    )
    scene_map = flat_map(walls)
    z = np.array([[0.0, 1.6]] * 3)
    valid = np.ones((3, 3), dtype=bool)
    src = make_lidar_source(scene_map, boxes, valid, z, np.zeros(3, np.int64), 0, lidar, 0)
    scene = Scene(
        "test", 0, "cpu", scene_map, boxes, valid, np.zeros(3, bool), z, np.zeros(3, np.int64),
        np.arange(3), np.zeros((3, 3)), 0, 0.1, src, src.beam_angles, src.azimuths,
        src.sensor_offset,
    )  # fmt: skip
    return scene, src


def test_column_times_cover_one_revolution():
    cfg = PRESETS["paper"].lidar
    tau = cfg.column_times()
    assert tau.shape == (cfg.n_azimuth,)
    assert tau[0] == pytest.approx(-0.05) and tau[-1] < 0.05 and np.all(np.diff(tau) > 0)
    # The column looking ahead fires at the frame time (to within half a column).
    assert abs(tau[np.argmin(np.abs(cfg.azimuths()))]) <= 0.5 * 0.1 / cfg.n_azimuth + 1e-12
    assert not dataclasses.replace(cfg, rolling_shutter=False).column_times().any()


def test_single_moving_box_matches_column_by_column_reference():
    """A moving box and a moving, turning sensor: the fast caster with motion equals the
    brute-force caster run once per column on the box posed at that column's time."""
    motion = np.array([[[14.0, 3.0, 0.4], [15.0, 2.0, 0.6]]])
    prims = Boxes3D(
        np.array([[-9.0, 2.0, 4.5, 1.9, 0.3]]),
        np.array([[0.0, 1.6]]),
        np.array([M["vehicle_body"]]),
        np.array([1]),
        None,
        motion,
    )
    tau = SMALL.column_times()
    ego = np.array([[8.0, 0.5, 0.2], [9.0, 0.0, 0.3]])  # (vx, vy, omega) before / after
    seg = ego[(tau >= 0).astype(int)]
    headings = 0.1 + tau * seg[:, 2]
    origins = np.stack([tau * seg[:, 0], tau * seg[:, 1], np.full_like(tau, 1.8)], axis=1)
    beams, az = SMALL.beam_angles(), SMALL.azimuths()
    fast = cast_rays(prims, origins, headings, beams, az, 120.0, column_times=tau)
    ref = cast_rays_reference(prims, origins, headings, beams, az, 120.0, column_times=tau)
    for a in range(len(az)):
        col = cast_rays_reference(
            prims.at(float(tau[a])), origins[a], headings[a], beams, az[a : a + 1], 120.0
        )
        for hits in (fast, ref):
            np.testing.assert_array_equal(np.isfinite(hits.t[:, a]), np.isfinite(col.t[:, 0]))
            both = np.isfinite(col.t[:, 0])
            assert np.abs(hits.t[both, a] - col.t[both, 0]).max(initial=0) < 1e-6
            np.testing.assert_array_equal(hits.prim[:, a], col.prim[:, 0])
    assert (fast.prim == 0).sum() > 20, "the box is seen"
    # Without the motion it is seen elsewhere: the test can fail.
    still = cast_rays(prims.at(0.0), origins, headings, beams, az, 120.0, column_times=tau)
    assert not np.array_equal(still.prim == 0, fast.prim == 0)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-40, 40),
    y=st.floats(-40, 40),
    length=st.floats(0.2, 12),
    width=st.floats(0.2, 12),
    theta=st.floats(-math.pi, math.pi),
    z0=st.floats(0, 4),
    h=st.floats(0.3, 10),
    kind=st.sampled_from([BOX, CYLINDER, FOLIAGE]),
    vx=st.floats(-30, 30),
    omega=st.floats(-1, 1),
    ego_v=st.floats(0, 30),
    heading=st.floats(-math.pi, math.pi),
)
def test_single_primitive_with_motion_matches_reference(
    x, y, length, width, theta, z0, h, kind, vx, omega, ego_v, heading
):
    """Boxes, cylinders and foliage, moving or not, near or far, across the azimuth seam."""
    prims = Boxes3D(
        np.array([[x, y, length, width, theta]]),
        np.array([[z0, h]]),
        np.array([M["building"]]),
        np.array([-1]),
        np.array([kind], dtype=np.int8),
        np.array([[[vx, 0.5 * vx, omega], [vx, -0.5 * vx, omega]]]),
    )
    tau = SMALL.column_times()
    origins = np.stack(
        [ego_v * tau * math.cos(heading), ego_v * tau * math.sin(heading), np.full_like(tau, 1.8)],
        axis=1,
    )
    args = (prims, origins, np.full_like(tau, heading), SMALL.beam_angles(), SMALL.azimuths())
    kw = {"column_times": tau, "foliage_key": 99, "foliage_density": 0.8}
    fast = cast_rays(*args, 120.0, **kw)
    ref = cast_rays_reference(*args, 120.0, **kw)
    np.testing.assert_array_equal(np.isfinite(fast.t), np.isfinite(ref.t))
    both = np.isfinite(ref.t)
    assert np.abs(fast.t[both] - ref.t[both]).max(initial=0) < 1e-3
    assert (fast.prim == ref.prim).mean() > 0.998
    same = (fast.prim == ref.prim) & (fast.prim >= 0)
    assert np.abs(fast.cos_incidence[same] - ref.cos_incidence[same]).max(initial=0) < 1e-4
    assert np.abs(fast.local[:, same] - ref.local[:, same]).max(initial=0) < 1e-3


def test_cylinder_and_foliage_shapes():
    """A pole returns a round outline; a crown returns fewer points than a solid ellipsoid and
    some rays pass through it to the wall behind."""
    beams, az = SMALL.beam_angles(), SMALL.azimuths()
    origin = np.array([0.0, 0.0, 1.8])
    pole = Boxes3D(
        np.array([[10.0, 0.0, 2.0, 2.0, 0.0]]),
        np.array([[0.0, 8.0]]),
        np.array([M["pole"]]),
        np.array([-1]),
        np.array([CYLINDER], dtype=np.int8),
    )
    hits = cast_rays(pole, origin, 0.0, beams, az, 120.0)
    b, a = np.nonzero(hits.prim == 0)
    r_h = hits.t[b, a] * np.cos(beams[b])
    x, y = r_h * np.cos(az[a]), r_h * np.sin(az[a])
    np.testing.assert_allclose(np.hypot(x - 10.0, y), 1.0, atol=1e-6)
    assert hits.cos_incidence[b, a].min() < 0.5 < hits.cos_incidence[b, a].max()
    crown = Boxes3D(
        np.array([[12.0, 0.0, 4.0, 4.0, 0.0], [20.0, 0.0, 1.0, 30.0, 0.0]]),
        np.array([[0.5, 5.0], [0.0, 8.0]]),
        np.array([M["vegetation"], M["building"]]),
        np.array([-1, -2]),
        np.array([FOLIAGE, BOX], dtype=np.int8),
    )
    hits = cast_rays(crown, origin, 0.0, beams, az, 120.0, foliage_key=5)
    solid = cast_rays(
        Boxes3D(crown.boxes, crown.z, crown.material, crown.owner), origin, 0.0, beams, az, 120.0
    )
    in_crown = (hits.prim == 0).sum()
    behind = (solid.prim == 0) & (hits.prim == 1)
    assert 0 < in_crown < (solid.prim == 0).sum()
    assert behind.sum() > 0, "some rays pass through the crown"
    # Returns from inside the crown, not only on its surface; the draws are keyed.
    assert (hits.t[hits.prim == 0] > solid.t[hits.prim == 0] + 0.2).any()
    again = cast_rays(crown, origin, 0.0, beams, az, 120.0, foliage_key=5)
    other = cast_rays(crown, origin, 0.0, beams, az, 120.0, foliage_key=6)
    np.testing.assert_array_equal(again.t, hits.t)
    assert not np.array_equal(other.t, hits.t)


def test_structures_become_poles_and_trees():
    st_ = Structures(
        np.array([[0, 0, 0.3, 0.3, 0], [5, 0, 3.0, 3.0, 0], [10, 0, 8, 8, 0.0]], float),
        np.array([[0, 7.0], [0, 6.0], [0, 10.0]]),
        np.array([M["pole"], M["vegetation"], M["building"]]),
    )
    prims = structure_primitives(flat_map(st_))
    np.testing.assert_array_equal(prims.kind, [CYLINDER, FOLIAGE, BOX, CYLINDER])
    np.testing.assert_array_equal(prims.owner, [-1, -2, -3, -2])
    crown, trunk = prims.z[1], prims.z[3]
    assert crown[0] == pytest.approx(1.8) and crown.sum() == pytest.approx(6.0)
    assert trunk[0] == 0 and trunk.sum() > crown[0] and prims.boxes[3, 2] < 0.6


def test_rolling_shutter_distorts_and_deskew_restores(benchmark_log=None):
    """A car at 15 m/s is seen where it is when the beam reaches it; the ego at 15 m/s sees a
    static wall distorted in its raw sweep and straight once deskewed."""
    scene, _ = moving_scene(0.0, 15.0)
    sw = scene.lidar_source.sweep(1)
    pts = scene.lidar(1)
    owner = sw.owner[sw.range > 0]
    side = pts[owner == 1]
    # The car beside (azimuth +90 deg) is hit about a quarter period after the frame time.
    assert side[:, 0].mean() == pytest.approx(15.0 * 0.025, abs=0.15)
    behind = pts[owner == 2]
    # The car behind straddles the seam: the end of the sweep (its left half, y > 0) sees its
    # front 0.1 s * 15 m/s = 1.5 m ahead of where the start of the sweep (y < 0) saw it.
    split = behind[behind[:, 1] > 0.05, 0].max() - behind[behind[:, 1] < -0.05, 0].max()
    assert split == pytest.approx(1.5, abs=0.1)
    static, _ = moving_scene(0.0, 15.0, lidar=dataclasses.replace(QUIET, rolling_shutter=False))
    st_pts = static.lidar(1)
    st_owner = static.lidar_source.sweep(1).owner
    st_side = st_pts[st_owner[st_owner != Sweep.NO_RETURN_OWNER] == 1]
    assert abs(st_side[:, 0].mean()) < 0.1

    scene, src = moving_scene(15.0, 0.0)
    raw = scene.lidar(1).astype(np.float64)
    desk = scene.lidar(1, deskew=True).astype(np.float64)
    sw = src.sweep(1)
    owner = sw.owner[sw.range > 0]
    back_raw, back_desk = raw[owner == -2], desk[owner == -2]
    # The back wall's near face at x = -24.5 (the ego is at x = 0 at the frame time).
    assert np.abs(back_desk[:, 0] + 24.5).max() < 1e-3
    assert np.abs(back_raw[:, 0] + 24.5).max() > 0.5
    side_desk = desk[owner == -1]
    assert np.abs(side_desk[:, 1] + 14.5).max() < 1e-3


def test_lidar_fields_time_and_ring():
    scene, src = moving_scene(10.0, 0.0)
    rng, _ = scene.range_image(1)
    pts = scene.lidar(1, fields=True)
    assert pts.shape == (int((rng > 0).sum()), 6) and pts.dtype == np.float32
    b, a = np.nonzero(rng > 0)
    np.testing.assert_array_equal(pts[:, 5], b)
    np.testing.assert_allclose(pts[:, 4], src.column_times[a], atol=1e-7)
    np.testing.assert_array_equal(pts[:, :4], scene.lidar(1))
    both = scene.lidar(1, fields=True, deskew=True)
    np.testing.assert_array_equal(both[:, 2:], pts[:, 2:])
    assert not np.array_equal(both[:, :2], pts[:, :2])


def test_track_motion_and_column_poses():
    boxes = np.zeros((3, 2, 5))
    boxes[:, 0, 0] = [0.0, 1.0, 3.0]
    boxes[:, 0, 4] = [3.1, -3.1, -3.0]  # heading wraps across pi
    boxes[:, 1] = [[np.nan] * 5, [0, 0, 1, 1, 0], [0.5, 0, 1, 1, 0]]
    valid = np.isfinite(boxes).all(-1)
    m = track_motion(boxes, valid, 1, 0.1)
    np.testing.assert_allclose(m[0, :, 0], [10.0, 20.0])
    np.testing.assert_allclose(m[0, :, 2], [(2 * np.pi - 6.2) / 0.1, 1.0], atol=1e-9)
    np.testing.assert_allclose(m[1, :, 0], [5.0, 5.0])  # no frame before: the one after
    poses = column_poses(m[0], math.pi / 2, np.array([-0.05, 0.0, 0.05]))
    np.testing.assert_allclose(poses[:, 1], [0.5, 0.0, -1.0], atol=1e-9)  # world +x = ego -y


def test_reflectivity_per_actor_and_parts():
    cfg = PRESETS["cpu"].lidar
    scene_map = flat_map()
    n = 60
    boxes = np.zeros((1, n + 1, 5))
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)
    boxes[0, 1:, 0], boxes[0, 1:, 1] = 20 * np.cos(ang), 20 * np.sin(ang)
    boxes[0, :, 2:4] = [4.5, 1.9]
    z = np.tile([0.0, 1.5], (n + 1, 1))
    classes = np.zeros(n + 1, np.int64)
    src = make_lidar_source(scene_map, boxes, np.ones((1, n + 1), bool), z, classes, 0, cfg, 3)
    refl = src.actor_reflectivity
    assert refl.shape == (n + 1,) and refl.min() < 0.12 and refl.max() > 0.55
    again = make_lidar_source(scene_map, boxes, np.ones((1, n + 1), bool), z, classes, 0, cfg, 3)
    np.testing.assert_array_equal(again.actor_reflectivity, refl)
    prims = src.primitives(0)
    np.testing.assert_allclose(prims.reflectivity, np.repeat(refl[1:], 2))
    np.testing.assert_array_equal(prims.surface[:2], [SURFACE_BODY, SURFACE_CABIN])
    # Plates and lamps on the ends of a body, glass on a cabin, the bus's window band.
    params = src._params
    assert _surface_rho(SURFACE_BODY, 0.3, 2.25, 0.0, 0.5, 2.25, 0.95, 0, params) == 0.9
    assert _surface_rho(SURFACE_BODY, 0.3, 2.25, 0.8, 0.75, 2.25, 0.95, 0, params) == 0.75
    assert _surface_rho(SURFACE_BODY, 0.3, 0.0, 0.95, 0.5, 2.25, 0.95, 1, params) == 0.3
    assert _surface_rho(SURFACE_CABIN, 0.3, 0.0, 0.85, 0.5, 1.1, 0.85, 1, params) == 0.05
    assert _surface_rho(SURFACE_CABIN, 0.3, 0.0, 0.0, 1.0, 1.1, 0.85, 2, params) == 0.3
    assert _surface_rho(SURFACE_BUS, 0.3, 0.0, 1.25, 0.6, 6.0, 1.25, 1, params) == 0.05
    rng = np.random.default_rng(0)
    k = 500
    args = [
        rng.integers(0, 4, k),
        rng.uniform(0, 1, k),
        rng.uniform(-2.3, 2.3, k),
        rng.uniform(-1, 1, k),
        rng.uniform(0, 1, k),
        np.full(k, 2.25),
        np.full(k, 1.0),
        rng.integers(0, 3, k),
    ]
    ref = _surface_reference(*args, params)
    fast = [
        _surface_rho(*(float(v[i]) if v.dtype.kind == "f" else int(v[i]) for v in args), params)
        for i in range(k)
    ]  # noqa: E501
    np.testing.assert_allclose(fast, ref)
    # In a sweep: the spread of intensity between actors is wide, plates are bright.
    sw = src.sweep(0)
    means = [sw.intensity[sw.owner == c].mean() for c in range(1, n + 1) if (sw.owner == c).sum()]
    assert np.std(means) / np.mean(means) > 0.3
    assert (sw.intensity[sw.owner >= 0] > 0.6 * 255).any()


def test_losses_grow_with_range_and_darkness():
    cfg = PRESETS["paper"].lidar
    scene_map = flat_map()
    boxes = np.zeros((1, 1, 5))
    boxes[0, 0, 2:4] = [4.6, 1.9]
    # Flat ground: the beams' ground ranges are those of a sensor 1.8 m above a plane.
    src = make_lidar_source(
        scene_map, boxes, np.ones((1, 1), bool), np.array([[0.0, 1.6]]), np.zeros(1, np.int64),
        0, cfg, 0, ground=GroundConfig(flat=True),
    )  # fmt: skip
    quiet, noisy = src.sweep(0, noise=False), src.sweep(0)
    ground = quiet.owner == Sweep.GROUND_OWNER
    r = quiet.true_range
    lost = ground & (noisy.range == 0)
    near = ground & (r < 15)
    far = ground & (r > 45) & (r < 80)
    assert lost[near].mean() < 0.02 and lost[far].mean() > 0.5
    # Spurious returns: a few per sweep, faint, within their range.
    spur = noisy.owner == Sweep.SPURIOUS_OWNER
    # Drawn on spurious_rate of the rays, kept where nothing nearer returned.
    expected = cfg.spurious_rate * r.size
    assert 3 <= spur.sum() < 1.5 * expected
    assert (noisy.range[spur] <= cfg.spurious_max_range).all()
    assert (noisy.intensity[spur] <= 0.08 * 255 + 1).all()
    # Dark paint drops out at a range where white paint still returns.
    n = 2
    boxes = np.zeros((1, n + 1, 5))
    boxes[0, 0, 2:4] = [4.6, 1.9]
    boxes[0, 1:] = [[70.0, 0.0, 4.5, 1.9, np.pi / 2], [0.0, 70.0, 4.5, 1.9, 0.0]]
    src = make_lidar_source(
        scene_map, boxes, np.ones((1, n + 1), bool), np.tile([0.0, 1.5], (n + 1, 1)),
        np.zeros(n + 1, np.int64), 0, cfg, 0,
    )  # fmt: skip
    src.actor_reflectivity[:] = [0.5, 0.04, 0.75]
    quiet, noisy = src.sweep(0, noise=False), src.sweep(0)
    kept = [(noisy.owner == c).sum() / max((quiet.owner == c).sum(), 1) for c in (1, 2)]
    assert kept[0] < 0.5 < kept[1]


def test_beam_tables_of_the_sensor_models():
    upper, lower = np.array(HDL64E_BEAMS_DEG[:32]), np.array(HDL64E_BEAMS_DEG[32:])
    assert upper[0] == 2.0 and upper[-1] == pytest.approx(-8.33)
    assert lower[0] == pytest.approx(-8.83) and lower[-1] == pytest.approx(-24.33)
    np.testing.assert_allclose(-np.diff(upper), 10.33 / 31, atol=1e-3)
    np.testing.assert_allclose(-np.diff(lower), 15.5 / 31, atol=1e-3)
    assert HDL32E_BEAMS_DEG[0] == 10.67 and HDL32E_BEAMS_DEG[-1] == -30.67
    assert PRESETS["paper"].lidar.model == "hdl64e"
    assert PRESETS["paper"].lidar.beam_angles_deg == HDL64E_BEAMS_DEG
    cpu = PRESETS["cpu"].lidar
    assert cpu.model == "hdl32e" and cpu.beam_angles_deg == HDL32E_BEAMS_DEG
    assert (cpu.n_beams, cpu.n_azimuth) == (32, 1024)
    assert lidar_model("hdl32e").n_azimuth == SENSOR_MODELS["hdl32e"]["n_azimuth"]
    assert lidar_model("hdl64e", n_azimuth=1000).n_azimuth == 1000
    with pytest.raises(ValueError, match="hdl32e"):
        lidar_model("vlp16")
    for field, value in (
        ("paint", ((1.0, 0.5, 0.2),)),
        ("detection_order", 0),
        ("spurious_rate", 1.5),
        ("glass_reflectivity", 2.0),
        ("foliage_density", 0.0),
    ):
        with pytest.raises(ValueError, match=field):
            LidarConfig(**{field: value})


def test_actor_parts_move_with_the_actor():
    boxes = np.array([[0.0, 0.0, 10.0, 2.5, 0.0]])
    motion = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])
    parts = actor_primitives(boxes, np.array([[0.0, 3.0]]), np.array([2]), np.array([0]), motion)
    # The truck's cab (3.8 m ahead of the centre) moves sideways as the truck turns.
    np.testing.assert_allclose(parts.motion[0, :, 1], 3.8)
    np.testing.assert_allclose(parts.motion[:, :, 2], 1.0)


def test_sweep_bytes_deterministic_with_shutter():
    scene, src = moving_scene(12.0, 15.0, lidar=PRESETS["cpu"].lidar)
    again, _ = moving_scene(12.0, 15.0, lidar=PRESETS["cpu"].lidar)
    a, b = scene.range_image(1), again.range_image(1)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    fast = src.sweep(1)
    ref = src.sweep(1, method="reference")
    np.testing.assert_array_equal(fast.range > 0, ref.range > 0)
    assert np.abs(fast.range - ref.range).max() < 1e-4
    assert np.abs(fast.intensity.astype(int) - ref.intensity).max() <= 1
    np.testing.assert_array_equal(fast.owner, ref.owner)
