"""Gymnasium environments of battery_env, registered on ``import battery_env``.

==============================  ==========================================================
id                              class
==============================  ==========================================================
``battery_env/Cell-v0``         :class:`CellEnv`: the generic current-controlled cell
``battery_env/FastCharge-v0``   :class:`FastChargeEnv`: charge to a target SOC, fast and safe
``battery_env/DriveCycle-v0``   :class:`DriveCycleEnv`: deliver a drive-cycle current
``battery_env/Pack-v0``         :class:`PackEnv`: cells in series and parallel (pack current)
``battery_env/GovernedPack-v0`` the pack under its governor, ``governor="mrg"`` or
                                ``"lmrg"`` (:mod:`governors.pack_env`)
==============================  ==========================================================

>>> import gymnasium as gym
>>> import battery_env
>>> env = gym.make("battery_env/FastCharge-v0")

Every id also has a native vector environment (``vector_entry_point``,
:mod:`battery_env.envs.vector`, :mod:`battery_env.envs.pack_vector`):
``gym.make_vec("battery_env/FastCharge-v0", num_envs=64)`` steps 64 cells together on the
batched model, ``gym.make_vec("battery_env/Pack-v0", num_envs=16)`` the cells of 16 packs.

The governed pack is an id of its own, so that ``gym.make`` (and ``gym.make_vec``, the
batched pack governors) reach it with a governor chosen by name:
``gym.make("battery_env/GovernedPack-v0", governor="lmrg", governor_kwargs={"horizon":
2.0}, n_series=2, n_parallel=2)``. Its entry points live in :mod:`governors.pack_env`
(loaded by Gymnasium on first use: ``battery_env`` itself never imports ``governors``).

Wrappers (governors, baselines) reach the model through ``env.unwrapped``; see
:mod:`battery_env.envs.cell` for that protocol. Episode limits: :data:`MAX_EPISODE_STEPS`
(``env.spec.max_episode_steps`` of ``gym.make``).
"""

from __future__ import annotations

import gymnasium as gym

from .cell import CellEnv, default_cost_scale
from .drive_cycle import DriveCycleEnv
from .fast_charge import FastChargeEnv
from .pack import PackEnv
from .pack_vector import PackVectorEnv
from .vector import CellVectorEnv, DriveCycleVectorEnv, FastChargeVectorEnv

__all__ = [
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "PACK_ENV_IDS",
    "GOVERNED_PACK_ENV_IDS",
    "GOVERNED_PACK_VECTOR_ENTRY_POINTS",
    "PACK_VECTOR_ENTRY_POINTS",
    "VECTOR_ENTRY_POINTS",
    "CellEnv",
    "CellVectorEnv",
    "DriveCycleEnv",
    "DriveCycleVectorEnv",
    "FastChargeEnv",
    "FastChargeVectorEnv",
    "PackEnv",
    "PackVectorEnv",
    "default_cost_scale",
]

#: The registered ids and their entry points.
ENV_IDS: dict[str, str] = {
    "battery_env/Cell-v0": "battery_env.envs.cell:CellEnv",
    "battery_env/FastCharge-v0": "battery_env.envs.fast_charge:FastChargeEnv",
    "battery_env/DriveCycle-v0": "battery_env.envs.drive_cycle:DriveCycleEnv",
}

#: The native vector environment of each id (``gym.make_vec(id, num_envs=N)``; see
#: :mod:`battery_env.envs.vector`).
VECTOR_ENTRY_POINTS: dict[str, str] = {
    "battery_env/Cell-v0": "battery_env.envs.vector:CellVectorEnv",
    "battery_env/FastCharge-v0": "battery_env.envs.vector:FastChargeVectorEnv",
    "battery_env/DriveCycle-v0": "battery_env.envs.vector:DriveCycleVectorEnv",
}

#: Ids of environments that are not single cells (``ENV_IDS`` are the cell tasks, with the
#: CellEnv protocol): the pack, ``max_episode_steps=3600``.
PACK_ENV_IDS: dict[str, str] = {"battery_env/Pack-v0": "battery_env.envs.pack:PackEnv"}

#: The native vector environment of each pack id: N packs on one batched model of all their
#: cells (:mod:`battery_env.envs.pack_vector`).
PACK_VECTOR_ENTRY_POINTS: dict[str, str] = {
    "battery_env/Pack-v0": "battery_env.envs.pack_vector:PackVectorEnv",
}

#: Ids of governed packs: the pack under its pack governor, chosen by name (``governor``,
#: ``governor_kwargs``; :mod:`governors.pack_env`), ``max_episode_steps=3600`` as the pack.
#: Not in :data:`PACK_ENV_IDS`: the Ray recipes govern those themselves.
GOVERNED_PACK_ENV_IDS: dict[str, str] = {
    "battery_env/GovernedPack-v0": "governors.pack_env:make_governed_pack",
}

#: The native vector environment of each governed pack id (the batched pack governors on
#: the native pack vector env).
GOVERNED_PACK_VECTOR_ENTRY_POINTS: dict[str, str] = {
    "battery_env/GovernedPack-v0": "governors.pack_env:make_governed_pack_vector",
}

#: ``max_episode_steps`` of each id: the default ``time_limit_s / dt`` (3600 s / 1 s), so that
#: ``gym.make``'s TimeLimit and the env's own limit end an episode on the same step.
#: DriveCycle has none: its episode is its profile, whose length in control periods depends on
#: ``cycle``, ``repeats`` and ``dt`` (the env truncates itself at the profile's end,
#: ``"end_of_cycle"``), and a fixed step limit would cut every longer profile short.
MAX_EPISODE_STEPS: dict[str, int | None] = {
    "battery_env/Cell-v0": 3600,
    "battery_env/FastCharge-v0": 3600,
    "battery_env/DriveCycle-v0": None,
    **dict.fromkeys(PACK_ENV_IDS, 3600),
    **dict.fromkeys(GOVERNED_PACK_ENV_IDS, 3600),
}


def _register() -> None:
    tables = (
        (ENV_IDS, VECTOR_ENTRY_POINTS),
        (PACK_ENV_IDS, PACK_VECTOR_ENTRY_POINTS),
        (GOVERNED_PACK_ENV_IDS, GOVERNED_PACK_VECTOR_ENTRY_POINTS),
    )
    for ids, vector_entry_points in tables:
        for env_id, entry_point in ids.items():
            if env_id not in gym.registry:
                gym.register(
                    id=env_id,
                    entry_point=entry_point,
                    vector_entry_point=vector_entry_points[env_id],
                    max_episode_steps=MAX_EPISODE_STEPS[env_id],
                )


_register()
