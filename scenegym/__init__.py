"""scenegym: a synthetic world for scene-compliant motion prediction.

``import scenegym`` registers the Gymnasium environment ``scenegym/ScenePrediction-v0`` and
re-exports the entry points of the world: ``generate_scene`` (a ``Scene`` from a scenario, seed and
preset), ``Grid`` and ``box_corners`` (the BEV conventions) and the presets.
"""

from __future__ import annotations

import gymnasium

from scenegym.geometry import Grid, box_corners
from scenegym.presets import PRESETS, Preset, get_preset
from scenegym.scene import Scene
from scenegym.targets import DEFAULT_EPISODE_STEPS
from scenegym.version import __version__
from scenegym.world import generate_scene

__all__ = [
    "Grid",
    "box_corners",
    "Preset",
    "PRESETS",
    "Scene",
    "get_preset",
    "generate_scene",
    "__version__",
]

ENV_ID = "scenegym/ScenePrediction-v0"

# max_episode_steps: the length of a default episode (166 steps); every episode ends by
# `terminated` at its scene's last frame anyway (ScenePredictionEnv documents longer scenes).
if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="scenegym.envs.prediction:ScenePredictionEnv",
        max_episode_steps=DEFAULT_EPISODE_STEPS,
    )
