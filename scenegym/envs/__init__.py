"""Gymnasium environments (``import scenegym`` registers ``scenegym/ScenePrediction-v0``)."""

from __future__ import annotations

from scenegym.envs.prediction import ScenePredictionEnv
from scenegym.envs.reward import RewardConfig, check_action, score_action

__all__ = ["RewardConfig", "ScenePredictionEnv", "check_action", "score_action"]
