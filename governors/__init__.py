"""Reference governors for the battery_env DFN cell (Perez, Shahmohammadhamedani & Moura 2015).

Every governor has one call signature::

    res = governor(state, i_ref)     # GovernorResult: beta in [0, 1], current == beta * i_ref,
                                     # limiting, n_forward_sims, feasible, steps (the model
                                     # steps simulated at current), + LMRG limits

>>> from battery_env import DFN, constraints
>>> from governors import MRG, LMRG, CCCV, GovernorWrapper
>>> model = DFN("paper")
>>> mrg = MRG(model, constraints.paper(), horizon=5.0)     # tol=0.005, max_iter=25
>>> lmrg = LMRG(model, constraints.paper(), horizon=5.0)   # + current_limit, power_capacity
>>> cccv = CCCV(model, v_max=4.2)                          # CC until v_max, then V = v_max

- :class:`MRG`: nonlinear, simulated feasibility (eq. 19-24), guaranteed constraints.
- :class:`LMRG`: linearised, explicit 1-D linear program (eq. 26-39), fast, approximate.
- :class:`VoltageOnly`: the MRG on ``V in [2.8, 3.9] V`` (the paper's VO controller).
- :class:`CCCV`: constant current until ``v_max``, then the current that holds ``v_max``.
- :class:`GovernorWrapper`: a Gymnasium wrapper; the action becomes the reference, the
  governed action goes down through every wrapper below it, and the period the governor
  simulated is handed to the environment instead of being simulated twice.
- :func:`simulate`: a closed loop of any policy (a function, an SB3 model), governed or not,
  on the bare model, outside any environment.
- Output feedback (:mod:`governors.feedback`): ``GovernorWrapper(env, MRG, estimator=EKF,
  backoff=k)`` and ``simulate(..., estimator=EKF, sensor=Sensor(), backoff=k)`` govern the
  state estimate of a filter fed by sensor readings, each constraint tightened by ``k``
  standard deviations of its estimated output (``Governor.back_off``).
- Packs (:mod:`governors.batch_pack`): :class:`BatchPackMRG`, N pack governors (the most
  limiting cell of each pack decides) whose trials run on one batched model, and
  :class:`GovernedPackVectorEnv`, the governed native pack vector env
  (``GovernedPackVectorEnv(gym.make_vec("battery_env/Pack-v0", num_envs=N))``); the
  linearised pack governors (:mod:`governors.pack_lmrg`): :class:`PackLMRG` (every cell
  linearised at its state, the parallel split predicted, one linear program) and
  :class:`BatchPackLMRG` over the packs of a vector env (``governor="lmrg"``). Packs with
  ``control="power"`` are governed too (the governor scales the pack power).

Nothing here imports Gymnasium except :mod:`governors.wrapper`, :mod:`governors.batch_pack`
and :mod:`governors.pack_lmrg` (loaded on first use of ``GovernorWrapper``,
``BatchPackMRG``, ``GovernedPackVectorEnv``, ``PackLMRG``, ``BatchPackLMRG``).
"""

from __future__ import annotations

from typing import Any

from .base import Governor, GovernorResult
from .cccv import CCCV
from .lmrg import LMRG, solve_beta_lp
from .mrg import MRG, VoltageOnly
from .simulate import Trajectory, reference_from_policy, simulate

__all__ = [
    "BatchPackLMRG",
    "BatchPackMRG",
    "CCCV",
    "Governor",
    "GovernorResult",
    "GovernedPackVectorEnv",
    "GovernorWrapper",
    "LMRG",
    "MRG",
    "PackLMRG",
    "Trajectory",
    "VoltageOnly",
    "reference_from_policy",
    "simulate",
    "solve_beta_lp",
]


def __getattr__(name: str) -> Any:
    if name == "GovernorWrapper":  # lazy: the only Gymnasium-dependent piece
        from .wrapper import GovernorWrapper

        return GovernorWrapper
    if name in ("BatchPackMRG", "GovernedPackVectorEnv"):  # lazy: they import Gymnasium
        from . import batch_pack

        return getattr(batch_pack, name)
    if name in ("PackLMRG", "BatchPackLMRG"):
        from . import pack_lmrg

        return getattr(pack_lmrg, name)
    raise AttributeError(f"module 'governors' has no attribute {name!r}")
