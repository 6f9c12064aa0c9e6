"""scenegym: a synthetic world for scene-compliant motion prediction.

``import scenegym`` registers the Gymnasium environment ``scenegym/ScenePrediction-v0``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium

from scenegym.geometry import Grid, box_corners
from scenegym.presets import PRESETS, Preset, get_preset

if TYPE_CHECKING:
    from scenegym.scene import Scene

__all__ = ["Grid", "box_corners", "Preset", "PRESETS", "get_preset", "generate_scene"]
__version__ = "0.1.0"

ENV_ID = "scenegym/ScenePrediction-v0"


def generate_scene(scenario: str, seed: int = 0, preset: str = "cpu", **kwargs: Any) -> Scene:
    """Generate one scene; deterministic in ``(scenario, seed, preset)``.

    Args:
        scenario: a scenario name from ``scenarios/`` (or a path to a TOML file, or a Scenario).
        seed: the seed of the map, the traffic and the sensor noise.
        preset: ``"cpu"`` or ``"paper"``.

    Returns:
        The ``Scene`` (DESIGN.md section 5).
    """
    from scenegym.world import generate_scene as _generate

    return _generate(scenario, seed=seed, preset=preset, **kwargs)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="scenegym.envs.prediction:ScenePredictionEnv")
