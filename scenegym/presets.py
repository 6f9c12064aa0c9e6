"""Presets: the BEV grid, the height bins, the horizons and the LiDAR of a configuration.

Two presets are part of the contract (DESIGN.md section 4): ``paper`` (the seed paper's setup)
and ``cpu`` (the default, for tests and demos).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenegym.geometry import Grid
from scenegym.scene import MATERIALS

__all__ = [
    "HEIGHT_REFERENCES",
    "LidarConfig",
    "Preset",
    "PRESETS",
    "SENSOR_MODELS",
    "get_preset",
    "lidar_model",
    "HDL64E_BEAMS_DEG",
    "HDL32E_BEAMS_DEG",
    "DEFAULT_REFLECTIVITY",
    "DEFAULT_PAINT",
]

# Diffuse reflectivity in [0, 1] at 905 nm per material name: dark asphalt, retro-reflective
# paint, brighter concrete than asphalt. Vehicles draw their paint per actor (``DEFAULT_PAINT``);
# the ``vehicle_body`` value is used where no actor reflectivity is given.
_REFLECTIVITY_BY_NAME: dict[str, float] = {
    "asphalt": 0.10,
    "lane_paint": 0.70,
    "concrete": 0.30,
    "grass": 0.20,
    "vehicle_body": 0.45,
    "building": 0.35,
    "pole": 0.55,
    "vegetation": 0.25,
    "pedestrian": 0.30,
    "cyclist": 0.35,
}

#: Reflectivity per material in the order of ``scenegym.scene.MATERIALS`` (0.3 for a material
#: this table does not name).
DEFAULT_REFLECTIVITY: tuple[float, ...] = tuple(
    _REFLECTIVITY_BY_NAME.get(name, 0.3) for name in MATERIALS
)

#: Vehicle paint at 905 nm as a mixture ``(weight, low, high)``: each actor draws a component,
#: then a reflectivity uniform in ``[low, high]``. Black, coloured, grey/silver, white.
DEFAULT_PAINT: tuple[tuple[float, float, float], ...] = (
    (0.20, 0.03, 0.10),
    (0.20, 0.12, 0.40),
    (0.35, 0.30, 0.55),
    (0.25, 0.55, 0.80),
)

#: Velodyne HDL-64E elevation table [deg], top beam first: two laser blocks of 32, the upper one
#: from +2.0 to -8.33 deg (1/3 deg apart), the lower one from -8.83 to -24.33 deg (1/2 deg apart).
HDL64E_BEAMS_DEG: tuple[float, ...] = tuple(
    float(round(a, 4))
    for a in np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.33, 32)])
)

#: Velodyne HDL-32E elevation table [deg]: 32 beams from +10.67 to -30.67 deg, 4/3 deg apart.
HDL32E_BEAMS_DEG: tuple[float, ...] = tuple(
    float(round(a, 4)) for a in np.linspace(10.67, -30.67, 32)
)

#: Sensor models by name: the fields of ``LidarConfig`` each one sets (``lidar_model``).
SENSOR_MODELS: dict[str, dict[str, object]] = {
    "hdl64e": {"beam_angles_deg": HDL64E_BEAMS_DEG, "n_azimuth": 2083, "max_range": 120.0},
    "hdl32e": {"beam_angles_deg": HDL32E_BEAMS_DEG, "n_azimuth": 2170, "max_range": 100.0},
}


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR.

    Geometry: beam ``b`` has elevation ``beam_angles_deg[b]``; column ``a`` has azimuth
    ``azimuths()[a]`` (counter-clockwise from the ego's +x). The sensor spins counter-clockwise
    at ``rate_hz``; with ``rolling_shutter`` column ``a`` fires at ``column_times()[a]`` seconds
    from the frame time (all beams of a column at once), looking along the ego's heading at the
    frame time itself.

    Radiometry: a surface of reflectivity ``rho`` seen at range ``r`` [m] with incidence cosine
    ``c`` has the signal ``s = rho * (0.25 + 0.75 c) / r^2`` [1/m^2]. It is detected with
    probability ``(1 - dropout) / (1 + (detection_threshold / s) ^ detection_order)``;
    its range noise is ``range_noise_std * min(sqrt(1 + detection_threshold / s), 5)`` [m]; its
    intensity is ``rho * (0.25 + 0.75 c) / (1 + r / intensity_range_scale)`` plus Gaussian noise
    of ``intensity_noise_std``, clipped to [0, 1]. A ray returns a spurious point (dust, multipath)
    with probability ``spurious_rate``, uniformly between ``min_range`` and
    ``spurious_max_range``, if nothing nearer was detected.

    Attributes:
        model: name of the sensor model (``SENSOR_MODELS``) the tables come from, or "custom".
        beam_angles_deg: vertical angle of each beam [deg], strictly decreasing (top beam first).
        n_azimuth: azimuth steps per revolution.
        max_range: maximum range [m].
        min_range: minimum range [m]; closer returns are dropped.
        mount_height: sensor height above the ego's ground [m].
        mount_x: sensor position along the ego's heading, from the box centre [m].
        range_noise_std: Gaussian range noise of a strong return [m].
        dropout: probability that any return is lost, whatever its signal.
        rate_hz: rotation rate [Hz].
        rolling_shutter: fire each column at its own time (actors and the ego move during the
            sweep); False casts every ray at the frame time.
        reflectivity: diffuse reflectivity in [0, 1] per material (order of
            ``scenegym.scene.MATERIALS``).
        paint: vehicle paint mixture ``((weight, low, high), ...)``, drawn per actor.
        glass_reflectivity, plate_reflectivity, light_reflectivity: vehicle windows (dark),
            number plates and lamps (retro-reflective, bright).
        intensity_noise_std: Gaussian noise on the intensity (fraction of full scale).
        intensity_range_scale: range at which intensity has fallen by half [m].
        detection_threshold: signal at which half the returns are detected [1/m^2] (about a
            10% target at 50 m at grazing incidence, the HDL-64E's specification).
        detection_order: steepness of the detection curve (an integer power: 3 takes a return
            from 90% to 10% detected over a factor of 2 in range).
        spurious_rate: probability per ray of a spurious return.
        spurious_max_range: farthest spurious return [m].
        foliage_density: extinction coefficient of tree crowns [1/m]: a ray crossing ``d``
            metres of crown returns from it with probability ``1 - exp(-foliage_density d)``.
    """

    model: str = "hdl64e"
    beam_angles_deg: tuple[float, ...] = HDL64E_BEAMS_DEG
    n_azimuth: int = 2083
    max_range: float = 120.0
    min_range: float = 1.0
    mount_height: float = 1.8
    mount_x: float = 0.0
    range_noise_std: float = 0.02
    dropout: float = 0.005
    rate_hz: float = 10.0
    rolling_shutter: bool = True
    reflectivity: tuple[float, ...] = DEFAULT_REFLECTIVITY
    paint: tuple[tuple[float, float, float], ...] = DEFAULT_PAINT
    glass_reflectivity: float = 0.05
    plate_reflectivity: float = 0.90
    light_reflectivity: float = 0.75
    intensity_noise_std: float = 0.02
    intensity_range_scale: float = 150.0
    detection_threshold: float = 1.3e-5
    detection_order: int = 3
    spurious_rate: float = 2e-4
    spurious_max_range: float = 30.0
    foliage_density: float = 0.8

    def __post_init__(self) -> None:
        angles = tuple(float(a) for a in self.beam_angles_deg)
        object.__setattr__(self, "beam_angles_deg", angles)
        if len(angles) == 0:
            raise ValueError("LidarConfig.beam_angles_deg must hold at least one beam, got none")
        if any(not math.isfinite(a) or not -90.0 < a < 90.0 for a in angles):
            raise ValueError(
                f"LidarConfig.beam_angles_deg must lie in (-90, 90) degrees, got {angles}"
            )
        if any(b >= a for a, b in zip(angles, angles[1:])):
            raise ValueError(
                "LidarConfig.beam_angles_deg must be strictly decreasing (top beam first), "
                f"got {angles}"
            )
        if int(self.n_azimuth) != self.n_azimuth or self.n_azimuth < 1:
            raise ValueError(
                f"LidarConfig.n_azimuth must be a positive integer, got {self.n_azimuth}"
            )
        if not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"LidarConfig.max_range must be positive, got {self.max_range}")
        if not (0 <= self.min_range < self.max_range):
            raise ValueError(
                f"LidarConfig.min_range must be in [0, max_range={self.max_range}), got {self.min_range}"
            )
        if not (0 < self.mount_height < 10):
            raise ValueError(
                f"LidarConfig.mount_height must be in (0, 10) m, got {self.mount_height}"
            )
        if not (self.range_noise_std >= 0):
            raise ValueError(
                f"LidarConfig.range_noise_std must be non-negative, got {self.range_noise_std}"
            )
        if not (0 <= self.dropout < 1):
            raise ValueError(f"LidarConfig.dropout must be in [0, 1), got {self.dropout}")
        if not (self.rate_hz > 0):
            raise ValueError(f"LidarConfig.rate_hz must be positive, got {self.rate_hz}")
        refl = tuple(float(r) for r in self.reflectivity)
        object.__setattr__(self, "reflectivity", refl)
        if len(refl) != len(MATERIALS) or any(not 0 <= r <= 1 for r in refl):
            raise ValueError(
                f"LidarConfig.reflectivity must hold {len(MATERIALS)} values in [0, 1] "
                f"(one per material of scenegym.scene.MATERIALS), got {refl}"
            )
        paint = tuple(tuple(float(v) for v in comp) for comp in self.paint)
        object.__setattr__(self, "paint", paint)
        if not paint or any(
            len(c) != 3 or not (c[0] > 0 and 0 <= c[1] <= c[2] <= 1) for c in paint
        ):
            raise ValueError(
                "LidarConfig.paint must be a non-empty tuple of (weight > 0, low, high) with "
                f"0 <= low <= high <= 1, got {paint}"
            )
        for name in ("glass_reflectivity", "plate_reflectivity", "light_reflectivity"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"LidarConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in (
            "intensity_range_scale",
            "detection_threshold",
            "spurious_max_range",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"LidarConfig.{name} must be positive, got {value}")
        if not (self.intensity_noise_std >= 0):
            raise ValueError(
                "LidarConfig.intensity_noise_std must be non-negative, "
                f"got {self.intensity_noise_std}"
            )
        if (
            isinstance(self.detection_order, bool)
            or int(self.detection_order) != self.detection_order
            or not 1 <= self.detection_order <= 8
        ):
            raise ValueError(
                f"LidarConfig.detection_order must be an integer in [1, 8], got {self.detection_order}"
            )
        if not (0 <= self.spurious_rate < 1):
            raise ValueError(
                f"LidarConfig.spurious_rate must be in [0, 1), got {self.spurious_rate}"
            )
        if not (self.foliage_density > 0):
            raise ValueError(
                f"LidarConfig.foliage_density must be positive, got {self.foliage_density}"
            )

    @property
    def n_beams(self) -> int:
        return len(self.beam_angles_deg)

    @property
    def period(self) -> float:
        """Duration of one revolution [s]."""
        return 1.0 / self.rate_hz

    def beam_angles(self) -> np.ndarray:
        """Vertical angles [rad], float64 ``[n_beams]``."""
        return np.deg2rad(np.asarray(self.beam_angles_deg, dtype=np.float64))

    def azimuths(self) -> np.ndarray:
        """Azimuth of each column [rad], float64 ``[n_azimuth]``, counter-clockwise from +x."""
        return np.arange(self.n_azimuth, dtype=np.float64) * (2 * np.pi / self.n_azimuth) - np.pi

    def column_times(self) -> np.ndarray:
        """Firing time of each column from the frame time [s], float64 ``[n_azimuth]``.

        ``azimuth / (2 pi rate_hz)``: from ``-period / 2`` (column 0, looking backwards) through
        0 (looking ahead) to just under ``period / 2``; all zeros without ``rolling_shutter``.
        """
        if not self.rolling_shutter:
            return np.zeros(self.n_azimuth, dtype=np.float64)
        return self.azimuths() / (2 * np.pi * self.rate_hz)


def lidar_model(name: str, **overrides: object) -> LidarConfig:
    """A ``LidarConfig`` of a named sensor model (``SENSOR_MODELS``), with field overrides.

    Raises:
        ValueError: an unknown model name (the message lists the known ones) or a bad field.
    """
    try:
        fields = SENSOR_MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"sensor model must be one of {sorted(SENSOR_MODELS)}, got {name!r}"
        ) from None
    return LidarConfig(**{"model": name, **fields, **overrides})  # type: ignore[arg-type]


#: What a BEV height bin can be measured from (``Preset.heights``).
HEIGHT_REFERENCES: tuple[str, ...] = ("ground", "ego")


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named configuration of the BEV grid, the horizons and the sensor.

    Attributes:
        name: preset name.
        grid: BEV grid in the ego frame.
        z_min: bottom of the voxel column in the ego frame [m].
        z_max: top of the voxel column [m].
        z_cell: height bin [m].
        t_history: ``T_h`` LiDAR sweeps fed to the model (current included).
        t_future: ``T_f`` future waypoints at t = 1..T_f.
        lidar: the sensor.
        dt: time step [s].
        heights: what a point's height bin measures: ``"ground"``, its height above the map's
            sloped terrain under it (``scenegym.sensors.scene_terrain``; curbs and camber are
            not subtracted), so the ground's returns stay in the lowest bin on a slope, as
            with a map's ground-height prior; ``"ego"``, its z in the ego frame.
    """

    name: str
    grid: Grid
    z_min: float
    z_max: float
    z_cell: float
    t_history: int
    t_future: int
    lidar: LidarConfig
    dt: float = 0.1
    heights: str = "ground"

    def __post_init__(self) -> None:
        if self.heights not in HEIGHT_REFERENCES:
            raise ValueError(
                f"Preset.heights must be one of {list(HEIGHT_REFERENCES)}, got {self.heights!r}"
            )
        if not (self.z_max > self.z_min):
            raise ValueError(f"Preset.z_max ({self.z_max}) must exceed Preset.z_min ({self.z_min})")
        if not (self.z_cell > 0):
            raise ValueError(f"Preset.z_cell must be positive, got {self.z_cell}")
        if self.t_history < 1:
            raise ValueError(f"Preset.t_history must be >= 1, got {self.t_history}")
        if self.t_future < 1:
            raise ValueError(f"Preset.t_future must be >= 1, got {self.t_future}")

    @property
    def n_z(self) -> int:
        """Number of height bins ``V``."""
        return int(math.ceil((self.z_max - self.z_min) / self.z_cell - 1e-9))


PRESETS: dict[str, Preset] = {
    "paper": Preset(
        name="paper",
        grid=Grid(-75.0, 75.0, -50.0, 50.0, 0.16),
        z_min=-0.2,
        z_max=3.0,
        z_cell=0.2,
        t_history=10,
        t_future=30,
        lidar=lidar_model("hdl64e"),
    ),
    "cpu": Preset(
        name="cpu",
        grid=Grid(-40.0, 40.0, -40.0, 40.0, 0.4),
        z_min=-0.2,
        z_max=3.0,
        z_cell=0.4,
        t_history=5,
        t_future=30,
        # An HDL-32E's beam table at half its azimuth resolution (0.35 deg): range images of
        # 32 x 1024 keep the dataset under 80 kB per frame.
        lidar=lidar_model("hdl32e", n_azimuth=1024),
    ),
}


def get_preset(name: str | Preset) -> Preset:
    """Look a preset up by name (``"paper"`` or ``"cpu"``); a ``Preset`` passes through."""
    if isinstance(name, Preset):
        return name
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}") from None
