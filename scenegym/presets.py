"""Presets: the BEV grid, the height bins, the horizons and the LiDAR of a configuration.

Two presets are part of the contract (DESIGN.md section 4): ``paper`` (the seed paper's setup)
and ``cpu`` (the default, for tests and demos).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenegym.geometry import Grid

__all__ = [
    "LidarConfig",
    "Preset",
    "PRESETS",
    "get_preset",
    "HDL64E_BEAMS_DEG",
    "DEFAULT_REFLECTIVITY",
]

# Diffuse reflectivity in [0, 1] per material, in the order of ``scenegym.scene.MATERIALS``
# (asphalt, lane_paint, concrete, grass, vehicle_body, building, pole, vegetation): dark asphalt,
# retro-reflective paint, brighter concrete than asphalt.
DEFAULT_REFLECTIVITY: tuple[float, ...] = (0.10, 0.70, 0.30, 0.20, 0.45, 0.35, 0.55, 0.25)

# Velodyne HDL-64E-like vertical table: +2.0 to -24.8 degrees, 64 beams (evenly spaced
# approximation of the two laser blocks; the real sensor's upper block is slightly denser).
HDL64E_BEAMS_DEG: tuple[float, ...] = tuple(float(a) for a in np.linspace(2.0, -24.8, 64))


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR.

    Attributes:
        beam_angles_deg: vertical angle of each beam [deg], strictly decreasing (top beam first).
        n_azimuth: azimuth steps per revolution.
        max_range: maximum range [m].
        min_range: minimum range [m]; closer returns are dropped.
        mount_height: sensor height above the ego's ground [m].
        mount_x: sensor position along the ego's heading, from the box centre [m].
        range_noise_std: Gaussian range noise [m].
        dropout: probability that a return is lost.
        rate_hz: rotation rate [Hz].
        reflectivity: diffuse reflectivity in [0, 1] per material (order of
            ``scenegym.scene.MATERIALS``); intensity = reflectivity * (0.25 + 0.75 cos(incidence)).
        intensity_noise_std: Gaussian noise on the intensity (fraction of full scale).
    """

    beam_angles_deg: tuple[float, ...] = HDL64E_BEAMS_DEG
    n_azimuth: int = 2083
    max_range: float = 120.0
    min_range: float = 1.0
    mount_height: float = 1.8
    mount_x: float = 0.0
    range_noise_std: float = 0.02
    dropout: float = 0.01
    rate_hz: float = 10.0
    reflectivity: tuple[float, ...] = DEFAULT_REFLECTIVITY
    intensity_noise_std: float = 0.02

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
        if len(refl) != len(DEFAULT_REFLECTIVITY) or any(not 0 <= r <= 1 for r in refl):
            raise ValueError(
                f"LidarConfig.reflectivity must hold {len(DEFAULT_REFLECTIVITY)} values in [0, 1] "
                f"(one per material of scenegym.scene.MATERIALS), got {refl}"
            )
        if not (self.intensity_noise_std >= 0):
            raise ValueError(
                "LidarConfig.intensity_noise_std must be non-negative, "
                f"got {self.intensity_noise_std}"
            )

    @property
    def n_beams(self) -> int:
        return len(self.beam_angles_deg)

    def beam_angles(self) -> np.ndarray:
        """Vertical angles [rad], float64 ``[n_beams]``."""
        return np.deg2rad(np.asarray(self.beam_angles_deg, dtype=np.float64))

    def azimuths(self) -> np.ndarray:
        """Azimuth of each column [rad], float64 ``[n_azimuth]``, counter-clockwise from +x."""
        return np.arange(self.n_azimuth, dtype=np.float64) * (2 * np.pi / self.n_azimuth) - np.pi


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

    def __post_init__(self) -> None:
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
        lidar=LidarConfig(),
    ),
    "cpu": Preset(
        name="cpu",
        grid=Grid(-40.0, 40.0, -40.0, 40.0, 0.4),
        z_min=-0.2,
        z_max=3.0,
        z_cell=0.4,
        t_history=5,
        t_future=30,
        lidar=LidarConfig(
            beam_angles_deg=tuple(float(a) for a in np.linspace(2.0, -24.8, 32)),
            n_azimuth=1024,
        ),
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
