"""Policies for battery_env: baselines (CC-CV, constant current, profile replay, governed
maximum current), all with stable-baselines3's ``predict`` signature (:mod:`agents.baselines`).
"""

from .baselines import (
    BaselinePolicy,
    CCCVPolicy,
    ConstantCurrent,
    GovernedMaxCurrent,
    ProfileReplay,
    current_to_action_fn,
)

__all__ = [
    "BaselinePolicy",
    "CCCVPolicy",
    "ConstantCurrent",
    "GovernedMaxCurrent",
    "ProfileReplay",
    "current_to_action_fn",
]
