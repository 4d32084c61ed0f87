"""Gymnasium environments of battery_env, registered on ``import battery_env``.

==============================  ==========================================================
id                              class
==============================  ==========================================================
``battery_env/Cell-v0``         :class:`CellEnv`: the generic current-controlled cell
``battery_env/FastCharge-v0``   :class:`FastChargeEnv`: charge to a target SOC, fast and safe
``battery_env/DriveCycle-v0``   :class:`DriveCycleEnv`: deliver a drive-cycle current
==============================  ==========================================================

>>> import gymnasium as gym
>>> import battery_env
>>> env = gym.make("battery_env/FastCharge-v0")

Wrappers (governors, baselines) reach the model through ``env.unwrapped``; see
:mod:`battery_env.envs.cell` for that protocol.
"""

from __future__ import annotations

import gymnasium as gym

from .cell import CellEnv, default_cost_scale
from .drive_cycle import DriveCycleEnv
from .fast_charge import FastChargeEnv

__all__ = ["ENV_IDS", "CellEnv", "DriveCycleEnv", "FastChargeEnv", "default_cost_scale"]

#: The registered ids and their entry points.
ENV_IDS: dict[str, str] = {
    "battery_env/Cell-v0": "battery_env.envs.cell:CellEnv",
    "battery_env/FastCharge-v0": "battery_env.envs.fast_charge:FastChargeEnv",
    "battery_env/DriveCycle-v0": "battery_env.envs.drive_cycle:DriveCycleEnv",
}


def _register() -> None:
    # Episode limits are internal (time_limit_s), so that the final info carries the summary.
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


_register()
