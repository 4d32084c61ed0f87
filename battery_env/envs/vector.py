"""Native vector environments: N cells of one task stepped together on the batched model.

``gym.make_vec("battery_env/FastCharge-v0", num_envs=256)`` (the registered
``vector_entry_point``) returns a :class:`CellVectorEnv`: a
:class:`gymnasium.vector.VectorEnv` whose N sub-environments are ordinary task environments
(:class:`~battery_env.envs.CellEnv`, :class:`~battery_env.envs.FastChargeEnv`,
:class:`~battery_env.envs.DriveCycleEnv`) sharing one :class:`~battery_env.DFN`. Each step
simulates the control period of every running cell in one batched model call per sub-step
(:func:`batch_period`), hands each sub-environment its simulated period through the
:meth:`~battery_env.envs.CellEnv.offer_transition` protocol, and lets the sub-environment do
everything else exactly as a single environment does: the action map, reward, costs,
margins, termination reasons, observation modes, episode summary. A cell whose batched step
fails is re-simulated from its last good sub-step by its own environment with the
single-cell model, which raises the typed error and ends that episode with its reason
(``"model_domain"``, ``"solver_failure"``); the others go on.

Semantics (tested against Gymnasium's ``SyncVectorEnv`` of ``gym.make`` environments with
the same seeds, bit for bit):

- autoreset ``AutoresetMode.NEXT_STEP`` (``metadata["autoreset_mode"]``, the
  ``SyncVectorEnv`` default): the step after a sub-environment's episode ended resets it
  (no seed: its own generator continues) and returns the reset observation and info, reward
  0 and ``terminated = truncated = False``; its action is ignored;
- ``info`` is the vector convention: a dict of arrays, one entry per sub-environment, with a
  boolean mask ``info["_key"]`` of the sub-environments that reported ``key``; nested dicts
  (``margins``, ``summary``) nest the same way (``VectorEnv._add_info``);
- episode limits: ``max_episode_steps`` (given by ``gym.make_vec`` from the id's spec)
  truncates a sub-environment after that many steps, as ``gym.make``'s ``TimeLimit`` does;
- ``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (a list gives one seed each),
  ``options`` go to every sub-environment, ``options["reset_mask"]`` resets only those.

Array path: a step of ``CellEnv``, ``FastChargeEnv`` or ``DriveCycleEnv`` cells without
sensor, custom reward or rendering (``"measured"`` and ``"full"`` observations) runs as array
operations over the cells (:class:`_CellPlan` and its task subclasses repeat the single
env's arithmetic in its order, so every value is the same float): the cells' states live in
the batch state, their outputs, constraint statistics, charge and energy counters and task
state in arrays, and the vector ``info`` is built key by key. Only cells whose period fails
or ends their episode, and autoresets, run the sub-environment's own code. The
sub-environments lag behind meanwhile and are brought up to date whenever they are handed
out (:attr:`CellVectorEnv.envs`, ``get_attr``, ``set_attr``, ``call``, ``render``); after
``envs``, ``set_attr`` or ``call`` the next step runs per sub-environment (through
``step_current``, honouring anything done to them, e.g. a governor's offered period), the
step after that on the arrays again. Everything else (sensors, custom rewards, rendering,
the NumPy engine, sub-environments whose options were changed apart) steps per
sub-environment as before.

Not yet vectorised: the ``sensors`` observation mode of issue 12 (a sub-environment option
passed through, untested here), rendering beyond a tuple of each sub-environment's frame.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._checks import ArgumentTypeError, integer
from ..model import DFN, BatchDFN, ModelError, Outputs, State
from ..model.batch import CellStatus
from ..model.outputs import SCALAR_OUTPUTS
from .cell import CellEnv
from .drive_cycle import DriveCycleEnv
from .fast_charge import FastChargeEnv

_NAMES = tuple(SCALAR_OUTPUTS)
_V_ROW = _NAMES.index("voltage")
_ROW = {name: k for k, name in enumerate(_NAMES)}
_RESCUED = int(CellStatus.RESCUED)  # a plain int: NumPy compares it faster than the enum

__all__ = [
    "CellVectorEnv",
    "SubEnvVectorEnv",
    "DriveCycleVectorEnv",
    "FastChargeVectorEnv",
    "BatchStepper",
    "cell_infos",
    "clone_env",
    "merge_infos",
]


class BatchStepper:
    """Control periods of N cells of one model on :class:`~battery_env.model.BatchDFN`.

    Keeps the batch state between calls and replaces only the rows whose single state
    changed outside it (a reset, a re-simulated failure), so a step costs one batched model
    call per sub-step plus the per-cell :class:`~battery_env.State` and
    :class:`~battery_env.Outputs` objects the environments consume.

    Parameters
    ----------
    model : DFN
        The single-cell model of every cell (its parameter set, mesh, particle model and
        solver options make the batch).
    n_cells : int
        Number of cells.
    backend : {"compiled", "loop"}, optional
        :class:`~battery_env.model.BatchDFN` backend; default its own.
    threads : int, optional
        Its threads over cells; default its own (``BATTERY_ENV_THREADS``, else the cores).
    min_batch : int, default 2
        Fewer cells than this in a call are stepped by the single model (``model.step``,
        which the batched rows equal bit for bit) to save the batched call's fixed cost.

    Notes
    -----
    A model on the NumPy reference engine (``DFN(backend="numpy")``) has no batched twin:
    its cells are stepped by ``model.step`` in a loop (same results, no speed-up).
    """

    def __init__(
        self,
        model: DFN,
        n_cells: int,
        backend: str | None = None,
        threads: int | None = None,
        min_batch: int = 2,
    ) -> None:
        self.model = model
        self.n_cells = n_cells
        self.batch: BatchDFN | None = None
        if model.backend == "compiled":
            kw: dict[str, Any] = {} if backend is None else {"backend": backend}
            if threads is not None:
                kw["threads"] = threads
            self.batch = BatchDFN.from_model(model, n_cells, **kw)
        self.min_batch = integer("min_batch", min_batch, lo=1)
        self._bs = None
        self._rows: list[State | None] = [None] * n_cells

    def _sync(self, idx: Sequence[int], states: Sequence[State]) -> None:
        """Make rows ``idx`` of the batch state hold ``states``."""
        bm = self.batch
        if self._bs is None:
            full = list(self._rows)
            for i, s in zip(idx, states, strict=True):
                full[i] = s
            fill = next(s for s in full if s is not None)
            self._bs = bm.stack([fill if s is None else s for s in full])
            self._rows = full
            return
        rows = self._rows
        changed = [(i, s) for i, s in zip(idx, states, strict=True) if rows[i] is not s]
        if changed:
            cells = [i for i, _ in changed]
            self._bs = bm.replace_cells(self._bs, cells, [s for _, s in changed])
            for i, s in changed:
                rows[i] = s

    def period(
        self,
        idx: Sequence[int],
        states: Sequence[State],
        currents: Sequence[float],
        h: float,
        substeps: int,
    ) -> list[list[tuple[State, Outputs]]]:
        """The model steps of one control period for cells ``idx``.

        Parameters
        ----------
        idx : sequence of int
            The cells (distinct, in ``[0, n_cells)``).
        states : sequence of State
            Their present states.
        currents : sequence of float
            Their constant currents [A/m^2].
        h : float
            Sub-step [s].
        substeps : int
            Sub-steps in the period.

        Returns
        -------
        list of list
            Per cell of ``idx``, its successful ``(State, Outputs)`` sub-steps in order, as
            ``model.step`` gives them; a cell stops at its first failed sub-step (fewer than
            ``substeps``), and its environment re-simulates that one with the single model,
            which raises the typed error.
        """
        steps: list[list[tuple[State, Outputs]]] = [[] for _ in idx]
        alive = list(range(len(idx)))
        now = list(states)
        for _ in range(substeps):
            if not alive:
                break
            res = self.step_cells(
                [idx[j] for j in alive], [now[j] for j in alive], [currents[j] for j in alive], h
            )
            still = []
            for j, r in zip(alive, res, strict=True):
                if r is None:
                    continue  # failed: the env re-simulates this sub-step and reports it
                steps[j].append(r)
                now[j] = r[0]
                still.append(j)
            alive = still
        return steps

    def step_cells(
        self,
        idx: Sequence[int],
        states: Sequence[State],
        currents: Sequence[float],
        h: float,
        errors: bool = False,
    ) -> list[tuple[State, Outputs] | Exception | None]:
        """One model step of length ``h`` for cells ``idx`` in one batched call.

        Parameters
        ----------
        idx, states, currents, h
            The cells, their present states, their currents [A/m^2] and the step [s].
        errors : bool, default False
            Where a step failed, give the error ``model.step`` raises for it (the
            :class:`~battery_env.model.ModelError` of the batched model's per-cell report,
            which ran the single model's rescue) instead of None, so that a caller need not
            step the cell again to learn it.

        Returns
        -------
        list
            Per cell of ``idx``, ``(State, Outputs)`` exactly as ``model.step`` would, or
            where the step failed None (``errors`` False) or its error.
        """
        if self.batch is None or len(idx) < self.min_batch:
            return self._step_loop(states, currents, h, errors)  # rows resync at next batch
        bm = self.batch
        N = self.n_cells
        self._sync(idx, states)
        active = np.zeros(N, dtype=np.bool_)
        cur = np.zeros(N)
        active[list(idx)] = True
        cur[list(idx)] = currents
        bs, out = bm.step(self._bs, cur, h, active)
        ok = (out.status <= CellStatus.RESCUED).tolist()
        cols = out.matrix.T.tolist()  # per cell, its outputs in SCALAR_OUTPUTS order
        rows = self._rows
        good = [i for i in idx if ok[i] and cols[i][_V_ROW] > 0.0]
        # failed, or a voltage the single model refuses: None
        made = dict(zip(good, bm._row_states(bs, good), strict=True))
        res: list[tuple[State, Outputs] | None] = []
        models, pidx = bm.models, bm.param_index
        report = out.errors if errors else None
        for i in idx:
            st = made.get(i)
            if st is None:
                # the batch's own error (None for a cell the kernel stepped to a voltage
                # the single model refuses: not in practice, its rescue raises first)
                res.append(report[i] if report is not None else None)
                continue
            prof = partial(models[pidx[i]]._profiles, st)
            res.append((st, Outputs(dict(zip(_NAMES, cols[i], strict=True)), profile_fn=prof)))
            rows[i] = st
        # rows of failed cells still hold their old state (BatchDFN keeps it)
        self._bs = bs
        return res

    def _step_loop(self, states, currents, h, errors: bool = False):
        step = self.model.step
        res: list[tuple[State, Outputs] | Exception | None] = []
        for s, c in zip(states, currents, strict=True):
            try:
                res.append(step(s, c, h))
            except (ModelError, ArithmeticError, np.linalg.LinAlgError) as err:
                res.append(err if errors else None)
        return res


def merge_infos(n: int, pairs: Sequence[tuple[int, dict[str, Any]]]) -> dict[str, Any]:
    """The vector info of sub-environment infos: what Gymnasium's ``VectorEnv._add_info``
    makes when called on each ``(env index, info)`` of ``pairs`` in order, built key by key.

    Every key becomes an array with one entry per sub-environment and a boolean mask
    ``"_key"`` of the sub-environments that reported it; the array's dtype is the type of
    the first value (``int``, ``float``, ``bool``, NumPy numbers), ``(n, *shape)`` of a NumPy
    array's dtype, else ``object``; dict values nest. Keys come in order of first
    appearance, each mask right after its key, as in ``_add_info``.

    Parameters
    ----------
    n : int
        Number of sub-environments.
    pairs : sequence of (int, dict)
        The infos, in the order ``_add_info`` would see them.

    Returns
    -------
    dict
        The vector info.
    """
    infos = [info for _, info in pairs]
    where = [i for i, _ in pairs]
    if infos and all(info.keys() == infos[0].keys() for info in infos):
        # the usual case: every sub-environment reported the same keys
        keys: Any = infos[0].keys()
        uniform = True
        full = np.zeros(n, dtype=np.bool_)
        full[where] = True
    else:
        keys = {}
        for info in infos:
            for k in info:
                if k not in keys:
                    keys[k] = None
        uniform = False
    out: dict[str, Any] = {}
    for k in keys:
        if uniform:
            idx, vals = where, [info[k] for info in infos]
            mask = full.copy()
        else:
            idx = [i for i, info in pairs if k in info]
            vals = [info[k] for info in infos if k in info]
            mask = np.zeros(n, dtype=np.bool_)
            mask[idx] = True
        first = vals[0]
        t = type(first)
        if t is dict and k != "final_obs":
            if not all(type(v) is dict for v in vals):
                raise _Irregular(k)
            arr: Any = merge_infos(n, list(zip(idx, vals, strict=True)))
        else:
            if k == "final_obs":
                arr = np.full(n, None, dtype=object)
            elif t in (int, float, bool) or issubclass(t, np.number):
                arr = np.zeros(n, dtype=t)
            elif isinstance(first, np.ndarray):
                arr = np.zeros((n, *first.shape), dtype=first.dtype)
            else:
                arr = np.full(n, None, dtype=object)
            if arr.dtype != object and arr.ndim == 1 and set(map(type, vals)) == {t}:
                arr[idx] = vals
            else:
                for i, v in zip(idx, vals, strict=True):
                    arr[i] = v
        out[k] = arr
        out[f"_{k}"] = mask
    return out


class _Irregular(Exception):
    """A key whose values are dicts in some infos and not in others (``_add_info`` path)."""


def clone_env(proto: CellEnv) -> CellEnv:
    """A copy of a (not yet reset) environment that shares ``proto.model``.

    Every other attribute is deep-copied, so the copy has its own random generator, margin
    tracker and episode state; the model is stateless between calls and shared.
    """
    memo = {id(proto.model): proto.model}
    new = object.__new__(type(proto))
    for key, value in proto.__dict__.items():
        new.__dict__[key] = copy.deepcopy(value, memo)
    return new


class SubEnvVectorEnv(VectorEnv):
    """What the native vector environments share: a list ``envs`` of ordinary single
    environments stepped together, ``NEXT_STEP`` autoreset bookkeeping, seeding and reset
    masks, episode limits, the vector ``info`` and attribute access.

    Subclasses build ``envs`` and call :meth:`_setup`, then implement ``step`` (through
    :meth:`_finish_step`) on their batched model.
    """

    #: What a sub-environment is called in error messages.
    unit = "sub-environment"

    def _setup(self, envs: list, max_episode_steps: int | None, render_mode: Any) -> None:
        """Spaces, limits and autoreset state for the sub-environments ``envs``."""
        if max_episode_steps is not None and max_episode_steps != -1:
            max_episode_steps = integer("max_episode_steps", max_episode_steps, lo=1)
        else:
            max_episode_steps = None
        n = len(envs)
        proto = envs[0]
        self.envs = envs
        self.num_envs = n
        self.max_episode_steps = max_episode_steps
        self.metadata = dict(type(self).metadata)
        self.render_mode = render_mode
        self.single_action_space = proto.action_space
        self.single_observation_space = proto.observation_space
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=np.bool_)
        self._started = np.zeros(n, dtype=np.bool_)
        self._obs = np.zeros((n, *self.single_observation_space.shape), dtype=np.float32)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the sub-environments (all, or those of ``options["reset_mask"]``).

        Parameters
        ----------
        seed : int or sequence, optional
            ``int``: sub-environment ``i`` gets ``seed + i``; a sequence: one seed (or None)
            per sub-environment; None: no seeding.
        options : dict, optional
            Reset options for every sub-environment; ``"reset_mask"`` (bool array of shape
            ``(num_envs,)``) resets only the marked ones.

        Returns
        -------
        tuple
            ``(observations, infos)``; observations of sub-environments not reset are their
            last ones.
        """
        n, unit = self.num_envs, self.unit
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(
                    f"seed: a list of seeds needs one per {unit} ({n}), got {len(seeds)}"
                )
        opts = dict(options) if options is not None else None
        mask = np.ones(n, dtype=np.bool_)
        if opts is not None and "reset_mask" in opts:
            mask = opts.pop("reset_mask")
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,)):
                raise ValueError(
                    f"options['reset_mask']: must be a bool array of shape ({n},), got {mask!r}"
                )
            if not mask.any():
                raise ValueError(f"options['reset_mask']: must mark at least one {unit}")
            if not mask.all() and not self._started[~mask].all():
                raise gym.error.ResetNeeded(
                    f"options['reset_mask']: the first reset must reset every {unit}"
                )
        pairs = []
        for i in np.flatnonzero(mask).tolist():
            obs, info = self._reset_env(i, seeds[i], opts)
            self._obs[i] = obs
            pairs.append((i, info))
        return self._obs.copy(), self._merge(pairs)

    def _reset_env(
        self, i: int, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Reset sub-environment ``i`` (its step counter too)."""
        obs, info = self.envs[i].reset(seed=seed, options=options)
        self._elapsed[i] = 0
        self._autoreset[i] = False
        self._started[i] = True
        return obs, info

    # ------------------------------------------------------------------ step
    def _check_started(self) -> None:
        if not self._started.all():
            raise gym.error.ResetNeeded("call reset() before step()")

    def _checked_actions(self, actions: Any) -> np.ndarray:
        """``actions`` as an array of shape ``(num_envs, 1)``, the envs started; else the
        error, before anything is stepped."""
        a = np.asarray(actions)
        if a.dtype.kind not in "iuf":
            raise ArgumentTypeError(f"actions: must be real numbers, got dtype {a.dtype}")
        if a.shape != (self.num_envs, 1):
            raise ValueError(f"actions: must have shape ({self.num_envs}, 1), got {a.shape}")
        self._check_started()
        return a

    def _checked_currents(self, currents: Any) -> np.ndarray:
        """``currents`` as ``num_envs`` finite float64 numbers, the envs started; else the
        error, before anything is stepped."""
        c = np.asarray(currents)
        if c.dtype.kind not in "iuf":
            raise ArgumentTypeError(f"currents: must be real numbers, got dtype {c.dtype}")
        if c.size != self.num_envs:
            raise ValueError(f"currents: must hold {self.num_envs} numbers")
        c = c.astype(np.float64).reshape(-1)
        if not np.isfinite(c).all():
            raise ValueError("currents: must be finite")
        self._check_started()
        return c

    def _count_step(self, i: int, truncated: bool) -> bool:
        """Count a step of sub-environment ``i``; its ``truncated`` with the episode limit
        applied, as ``gym.make``'s ``TimeLimit`` does."""
        self._elapsed[i] += 1
        limit = self.max_episode_steps
        if limit is not None and self._elapsed[i] >= limit:
            return True
        return truncated

    def _finish_step(self, results: dict[int, tuple]):
        """The vector step's return from each running sub-environment's ``(obs, reward,
        terminated, truncated, info)`` (``results``, by index, counted by
        :meth:`_count_step`; the others autoreset now)."""
        n = self.num_envs
        rewards = np.zeros(n, dtype=np.float64)
        terms = np.zeros(n, dtype=np.bool_)
        truncs = np.zeros(n, dtype=np.bool_)
        pairs = []
        obs_buf = self._obs
        for i in range(n):
            if self._autoreset[i]:  # NEXT_STEP autoreset: this step is the reset
                obs, info = self._reset_env(i)
            else:
                obs, rewards[i], terms[i], truncs[i], info = results[i]
            obs_buf[i] = obs
            pairs.append((i, info))
        self._autoreset = terms | truncs
        return obs_buf.copy(), rewards, terms, truncs, self._merge(pairs)

    def _merge(self, pairs: list[tuple[int, dict]]) -> dict[str, Any]:
        """The vector info of ``pairs`` (:func:`merge_infos`; ``_add_info`` when irregular)."""
        try:
            return merge_infos(self.num_envs, pairs)
        except Exception:  # irregular infos: Gymnasium's own loop, and its own errors
            infos: dict[str, Any] = {}
            for i, info in pairs:
                infos = self._add_info(infos, info, i)
            return infos

    # ------------------------------------------------------------------ access
    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``getattr(env, name)`` of every sub-environment."""
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        """Set ``name`` on every sub-environment (one value, or a list of ``num_envs``)."""
        if not isinstance(values, list | tuple):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"values: need {self.num_envs} values, got {len(values)}")
        for env, v in zip(self.envs, values, strict=True):
            setattr(env, name, v)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call method ``name`` of every sub-environment (attributes are returned as is)."""
        out = []
        for env in self.envs:
            f = getattr(env, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def close_extras(self, **kwargs: Any) -> None:
        """Close the sub-environments."""
        for env in self.envs:
            env.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_envs={self.num_envs}, env={self.envs[0]!r})"


class _CellPlan:
    """The arithmetic of :meth:`CellEnv.step_current` over many cells of one task, as arrays.

    Every operation is the single env's own, in the same order on the same float64 values,
    so each cell's observation, reward, costs and statistics are bit for bit those of its
    sub-environment. The plan covers the common periods only: a cell whose period fails or
    ends its episode (a task end, the time limit, a violation with ``terminate_on_violation``)
    is stepped by its own environment instead (see :meth:`CellVectorEnv._fast_period`).

    Parameters
    ----------
    proto : CellEnv
        The first sub-environment; :meth:`signature` of the others must equal its own.
    """

    #: The task environment class the plan reproduces (exactly this type).
    env_type: type = CellEnv

    def __init__(self, proto: CellEnv) -> None:
        self.sig = self.signature(proto)
        terms = proto._tracker._terms  # (k, name, output, sign, limit, cost key, 1/s, hard)
        self.names = [t[1] for t in terms]
        self.cost_keys = [t[5] for t in terms]
        self.rows = np.array([_NAMES.index(t[2]) for t in terms], dtype=np.intp)
        self.signs = np.array([[t[3]] for t in terms], dtype=np.float64).reshape(-1, 1)
        self.limits = np.array([[t[4]] for t in terms], dtype=np.float64).reshape(-1, 1)
        self.inv = np.array([t[6] for t in terms], dtype=np.float64).reshape(-1, 1)
        self.hard = np.array([t[7] for t in terms], dtype=np.bool_)
        self.n_con = len(terms)
        e = proto
        self.lo, self.hi = e.current_range
        self.i_mid, self.i_half = e._i_mid, e._i_half
        self.i_plus, self.i_minus = e._i_plus_one, e._i_minus_one
        self.one_c, self.T_amb = e.one_c, e._T_amb
        self.obs_lo, self.obs_hi = list(e._obs_lo), list(e._obs_hi)
        self.obs_lo_a, self.obs_hi_a = np.array(self.obs_lo), np.array(self.obs_hi)
        self.full = e.observation_mode == "full"
        if self.full:
            self.full_off, self.full_inv = e._full_off, e._full_inv
            self.full_lo, self.full_hi = e._full_lo, e._full_hi
        self.time_limit = e.time_limit_s
        self.term_on_violation = e.terminate_on_violation
        self.cost_weight = e.cost_weight
        self.substeps, self.h = e.substeps, e._h

    @classmethod
    def applies(cls, env: CellEnv) -> bool:
        """Whether this plan reproduces ``env``'s steps (its type and options)."""
        return (
            type(env) is cls.env_type
            and env.sensor is None
            and env.render_mode is None
            and env._reward_fn is None
            and env.observation_mode in ("measured", "full")
        )

    def signature(self, env: CellEnv) -> tuple:
        """The options of ``env`` that the plan's arithmetic depends on."""
        return (
            type(env),
            env.sensor is None,
            env.render_mode,
            env._reward_fn,
            env.observation_mode,
            env.current_range,
            env._i_mid,
            env._i_half,
            env._i_plus_one,
            env._i_minus_one,
            env.one_c,
            env._T_amb,
            tuple(env._obs_lo),
            tuple(env._obs_hi),
            env.time_limit_s,
            env.terminate_on_violation,
            env.cost_weight,
            env.failure_penalty,
            env.substeps,
            env._h,
            env._tracker._terms,
            self._task_signature(env),
        )

    def _task_signature(self, env: CellEnv) -> tuple:
        return ()

    # -------------------------------------------------------------- per-cell task state
    def task_arrays(self, n: int) -> dict[str, np.ndarray]:
        """The task's per-cell episode state as arrays (none here)."""
        return {}

    def load(self, env: CellEnv, i: int, arrays: dict[str, np.ndarray]) -> None:
        """Copy ``env``'s task state into row ``i`` of ``arrays``."""

    def flush(self, env: CellEnv, i: int, arrays: dict[str, np.ndarray]) -> None:
        """Write row ``i`` of ``arrays`` into ``env``'s task state."""

    def begin(self, arrays: dict[str, np.ndarray], run: np.ndarray) -> dict[str, Any]:
        """``_begin_period`` of cells ``run``: the period's task values (not committed)."""
        return {}

    def commit(self, arrays: dict[str, np.ndarray], ctx: dict[str, Any], fast: np.ndarray):
        """Adopt the period's task values ``ctx`` for the cells ``fast``."""

    # -------------------------------------------------------------- per step
    def currents(self, v: np.ndarray) -> np.ndarray:
        """:meth:`CellEnv.action_to_current` of finite float64 actions ``v``."""
        i = self.i_mid + self.i_half * v
        i = np.where(v >= 1.0, self.i_plus, np.where(v <= -1.0, self.i_minus, i))
        return self.clip(i)

    def clip(self, i: np.ndarray) -> np.ndarray:
        """Currents clipped to the range, as ``step_current`` clips them."""
        lo, hi = self.lo, self.hi
        return np.where(i < lo, lo, np.where(i > hi, hi, i))

    def reward(
        self,
        prev: np.ndarray,
        mat: np.ndarray,
        elapsed: float,
        cost_int: np.ndarray,
        ctx: dict[str, Any],
    ) -> np.ndarray:
        """``CellEnv._task_reward`` per cell (``prev``, ``mat``: output matrices; ``ctx``:
        the period's task values, ``"e0"``/``"e1"`` the energy counters before/after)."""
        return 0.0 - self.cost_weight * cost_int

    def ends(self, mat: np.ndarray, ctx: dict[str, Any]) -> np.ndarray:
        """Cells whose ``_task_end`` ends the episode (they are stepped by their env)."""
        return np.zeros(mat.shape[1], dtype=np.bool_)

    def task_info(self, info: dict[str, Any], fast: np.ndarray, ctx: dict[str, Any]) -> None:
        """``_task_info`` of a running period's info, as vector entries (``fast`` cells)."""

    def extra_obs(self, ctx: dict[str, Any]) -> list[np.ndarray]:
        """``_extra_obs`` per cell after the period (none here)."""
        return []

    def observation(self, mat: np.ndarray, bs: Any, ctx: dict[str, Any]) -> np.ndarray:
        """``CellEnv._observation`` of every cell (``"measured"`` / ``"full"``)."""
        cols = [
            mat[_ROW["voltage"]],
            mat[_ROW["current"]] / self.one_c,
            mat[_ROW["temperature"]] - self.T_amb,
            mat[_ROW["soc"]],
        ] + self.extra_obs(ctx)
        # clipped into the box by the env's own comparisons (a -0.0 stays -0.0), float32
        v = np.stack(cols, axis=1)
        lo, hi = self.obs_lo_a, self.obs_hi_a
        obs = np.where(v < lo, lo, np.where(v > hi, hi, v)).astype(np.float32)
        if not self.full:
            return obs
        y = np.concatenate([bs.x, bs.z], axis=1)
        y -= self.full_off
        y *= self.full_inv
        np.clip(y, self.full_lo, self.full_hi, out=y)
        return np.concatenate([obs, y.astype(np.float32)], axis=1)


class _FastChargePlan(_CellPlan):
    """:class:`_CellPlan` of :class:`FastChargeEnv` (its reward, target and info keys)."""

    env_type = FastChargeEnv

    def __init__(self, proto: FastChargeEnv) -> None:
        super().__init__(proto)
        self.soc_weight, self.time_weight = proto.soc_weight, proto.time_weight
        self.target = proto.target_soc

    def _task_signature(self, env: FastChargeEnv) -> tuple:
        return (env.soc_weight, env.time_weight, env.target_soc)

    def reward(self, prev, mat, elapsed, cost_int, ctx):
        soc = _ROW["soc"]
        return (
            self.soc_weight * 100.0 * (mat[soc] - prev[soc])
            - self.time_weight * elapsed / 60.0
            - self.cost_weight * cost_int
        )

    def ends(self, mat, ctx):
        return mat[_ROW["soc"]] >= self.target

    def task_info(self, info, fast, ctx):
        # a running episode: not yet a success (FastChargeEnv._success is set at its end)
        info["is_success"] = np.zeros(fast.shape[0], dtype=np.bool_)
        info["target_soc"] = np.where(fast, self.target, 0.0)


class _DriveCyclePlan(_CellPlan):
    """:class:`_CellPlan` of :class:`DriveCycleEnv`: the reference of each period, the
    tracking and loss terms of the reward and their episode sums, the reference entries of
    the observation. Each cell's profile is a row of one zero-padded matrix (a reference
    past the profile's end reads 0, as the env's does)."""

    env_type = DriveCycleEnv
    _STATE = ("k", "ref", "track_abs", "track_sq", "loss", "e0")

    def __init__(self, proto: DriveCycleEnv) -> None:
        super().__init__(proto)
        self.tracking_weight, self.loss_weight = proto.tracking_weight, proto.loss_weight
        self.preview = proto.reference_preview
        refs = proto._refs
        width = max(r.size for r in refs) + self.preview + 1
        self.refs = np.zeros((len(refs), width))
        for j, r in enumerate(refs):
            self.refs[j, : r.size] = r
        self.lengths = np.array([r.size for r in refs], dtype=np.int64)
        self.profile_names = np.array([p.name for p in proto.profiles] + [None], dtype=object)[:-1]

    def _task_signature(self, env: DriveCycleEnv) -> tuple:
        return (
            env.tracking_weight,
            env.loss_weight,
            env.reference_preview,
            tuple(p.name for p in env.profiles),
            tuple(r.tobytes() for r in env._refs),
        )

    def task_arrays(self, n):
        out = {k: np.zeros(n) for k in self._STATE}
        out["k"] = np.zeros(n, dtype=np.int64)
        out["p"] = np.zeros(n, dtype=np.int64)
        return out

    def load(self, env, i, arrays):
        arrays["p"][i] = env._p
        arrays["k"][i] = env._k
        arrays["ref"][i] = env._ref_applied
        arrays["track_abs"][i] = env._track_abs
        arrays["track_sq"][i] = env._track_sq
        arrays["loss"][i] = env._loss
        arrays["e0"][i] = env._e0

    def flush(self, env, i, arrays):
        env._k = int(arrays["k"][i])
        env._ref_applied = float(arrays["ref"][i])
        env._track_abs = float(arrays["track_abs"][i])
        env._track_sq = float(arrays["track_sq"][i])
        env._loss = float(arrays["loss"][i])
        env._e0 = float(arrays["e0"][i])

    def begin(self, arrays, run):
        p, k = arrays["p"], arrays["k"]
        return {"ref": self.refs[p, k], "k": k + run, "p": p}

    def commit(self, arrays, ctx, fast):
        for key in ("k", "ref", "track_abs", "track_sq", "loss"):
            np.copyto(arrays[key], ctx[key], where=fast)
        np.copyto(arrays["e0"], ctx["e0"], where=fast)

    def reward(self, prev, mat, elapsed, cost_int, ctx):
        cur, ocv = mat[_ROW["current"]], _ROW["ocv"]
        ref = ctx["ref"]
        err = np.abs(cur - ref) / self.one_c
        loss = 0.5 * (prev[ocv] + mat[ocv]) * cur * elapsed - (ctx["e1"] - ctx["e0"])
        arrays = ctx["arrays"]
        ctx["track_abs"] = arrays["track_abs"] + err * elapsed
        ctx["track_sq"] = arrays["track_sq"] + err * err * elapsed
        ctx["loss"] = arrays["loss"] + loss
        return (
            -self.tracking_weight * err * elapsed
            - self.loss_weight * loss / self.one_c
            - self.cost_weight * cost_int
        )

    def ends(self, mat, ctx):
        return ctx["k"] >= self.lengths[ctx["p"]]

    def extra_obs(self, ctx):
        inv = 1.0 / self.one_c
        p, k = ctx["p"], ctx["k"]
        return [self.refs[p, k + j] * inv for j in range(self.preview + 1)]

    def task_info(self, info, fast, ctx):
        ref = np.where(fast, ctx["ref"], 0.0)
        info["reference_current"] = ref
        info["tracking_error"] = np.where(fast, info["current"] - ref, 0.0)
        names = self.profile_names[ctx["p"]]
        names[~fast] = None
        info["profile"] = names


def row_sums(a: np.ndarray) -> np.ndarray:
    """Column sums of a 2-D array, adding its rows in order (``((a[0] + a[1]) + a[2]) ...``).

    That is the order of a Python ``sum`` over each column, the single env's (whose start,
    the integer 0, differs only on a column of ``-0.0``: the env's sums are of costs >= 0
    and of outputs tested for finiteness). NumPy
    reduces the outer axis of a C-contiguous array row by row (pairwise summation applies
    only along the contiguous axis); ``tests/test_vector_fast.py`` holds it to the loop.
    """
    if a.shape[0] == 0:
        return np.zeros(a.shape[1:])
    return np.add.reduce(np.ascontiguousarray(a), axis=0)


def _plan_for(proto: CellEnv) -> _CellPlan | None:
    """The vectorised plan of ``proto``'s task and options, or None (every step per env)."""
    for cls in (_FastChargePlan, _DriveCyclePlan, _CellPlan):
        if cls.applies(proto):
            return cls(proto)
    return None


class CellVectorEnv(SubEnvVectorEnv):
    """N cells of one battery_env task, stepped together (the ids' ``vector_entry_point``).

    Parameters
    ----------
    num_envs : int
        Number of sub-environments (>= 1).
    max_episode_steps : int, optional
        Truncate a sub-environment after this many steps (``gym.make_vec`` passes the id's
        ``spec.max_episode_steps``); ``None`` or ``-1``: only the task's own limits.
    batch_backend : {"compiled", "loop"}, optional
        Backend of the :class:`~battery_env.model.BatchDFN` (default its own, compiled).
    batch_threads : int, optional
        Its threads over cells (default its own: ``BATTERY_ENV_THREADS``, else the cores).
    **kwargs
        Arguments of the task environment (:attr:`env_class`), the same for every cell.

    Attributes
    ----------
    envs : list of CellEnv
        The sub-environments (``envs[i].state``, ``.last_outputs``, ... as for single envs).
    model : DFN
        The model they share.

    Notes
    -----
    See the module docstring for the semantics. :meth:`step_currents` steps with physical
    currents (the vector form of ``CellEnv.step_current``), for governors and packs.

    Where it can, a step runs as array operations over the cells (the fast path): the
    cells' states, outputs, constraint statistics and charge counters live in arrays, and
    :class:`_CellPlan` computes observations, rewards, costs and the vector ``info`` with
    the single env's arithmetic. The sub-environments then lag behind; reading
    :attr:`envs` (or ``get_attr``, ``call``, ...) brings every one up to date first, and the
    next step runs per sub-environment (so that anything done to them, an offered period
    say, is honoured); the step after that returns to the arrays. A cell whose period fails
    or ends is always stepped by its own environment, from its state at the period start
    with the batched sub-steps offered, so reasons, ``model_error`` and ``summary`` are its
    own. The fast path covers ``CellEnv``, ``FastChargeEnv`` and ``DriveCycleEnv`` without
    sensor, custom reward or rendering, in the ``"measured"`` and ``"full"`` observation
    modes, on the compiled model; everything else steps per sub-environment as before.
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array"],
        "render_fps": 30,
    }
    #: The task environment of every cell.
    env_class: type[CellEnv] = CellEnv

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int | None = None,
        batch_backend: str | None = None,
        batch_threads: int | None = None,
        **kwargs: Any,
    ) -> None:
        n = integer("num_envs", num_envs, lo=1)
        proto = self.env_class(**kwargs)
        self._envs: list[CellEnv] = []
        self._setup([proto] + [clone_env(proto) for _ in range(n - 1)], max_episode_steps,
                    proto.render_mode)  # fmt: skip
        self.model = proto.model
        self._h = proto.dt / proto.substeps
        self.stepper = BatchStepper(self.model, n, backend=batch_backend, threads=batch_threads)
        self._substeps = proto.substeps
        plan = _plan_for(proto)
        if self.stepper.batch is None or self.stepper.batch.backend != "compiled":
            plan = None
        self._plan = plan
        # fast-path bookkeeping: which side holds each cell's truth
        self._valid = False  # the arrays hold every cell (else reload before a fast step)
        self._touched = False  # the sub-envs were handed out: the next step runs per env
        self._stale = np.zeros(n, dtype=np.bool_)  # sub-env i lags the arrays
        self._pending: set[int] = set()  # sub-envs changed by a reset: load into the arrays
        self._differ = False  # a sub-env's options differ from the plan's (or it has an offer)

    # ------------------------------------------------------------------ sub-envs
    @property
    def envs(self) -> list[CellEnv]:
        """The sub-environments, brought up to date (the next step then runs per env)."""
        self._flush()
        self._touched = True
        return self._envs

    @envs.setter
    def envs(self, value: list[CellEnv]) -> None:
        self._envs = value

    def _reset_env(
        self, i: int, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Reset sub-environment ``i`` (its step counter too); the arrays follow."""
        obs, info = self._envs[i].reset(seed=seed, options=options)
        self._elapsed[i] = 0
        self._autoreset[i] = False
        self._started[i] = True
        self._stale[i] = False
        self._pending.add(i)
        return obs, info

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``getattr(env, name)`` of every sub-environment (brought up to date; reading does
        not move the next step off the arrays)."""
        self._flush()
        return tuple(getattr(env, name) for env in self._envs)

    def _flush(self, idx: Sequence[int] | None = None) -> None:
        """Bring sub-environments ``idx`` (default: every stale one) up to the arrays."""
        if idx is None:
            if not self._stale.any():
                return
            idx = np.flatnonzero(self._stale).tolist()
        else:
            idx = [i for i in idx if self._stale[i]]
            if not idx:
                return
        bm = self.stepper.batch
        plan, task = self._plan, self._task
        states = bm._row_states(self.stepper._bs, idx)
        cols = self._mat.T[idx].tolist()
        rows = self.stepper._rows
        models, pidx = bm.models, bm.param_index
        worst, tiv = self._worst.T[idx].tolist(), self._tiv.T[idx].tolist()
        tvt, chg, eng = self._tvt.tolist(), self._chg.tolist(), self._eng.tolist()
        for k, i in enumerate(idx):
            env, st = self._envs[i], states[k]
            d = dict(zip(_NAMES, cols[k], strict=True))
            env._state = st
            env._out = Outputs(d.copy(), profile_fn=partial(models[pidx[i]]._profiles, st))
            env._prev_dict = d
            tr = env._tracker
            tr.worst, tr.time_in_violation = worst[k], tiv[k]
            tr.total_violation_time = tvt[i]
            env._charge, env._energy = chg[i], eng[i]
            plan.flush(env, i, task)
            rows[i] = st
            self._stale[i] = False

    def _load(self, idx: Sequence[int]) -> None:
        """Copy sub-environments ``idx`` (up to date) into the arrays."""
        if not idx:
            return
        envs = self._envs
        plan, task = self._plan, self._task
        self.stepper._sync(idx, [envs[i]._state for i in idx])
        for i in idx:
            env = envs[i]
            d = env._prev_dict
            self._mat[:, i] = [d[k] for k in _NAMES]
            tr = env._tracker
            self._worst[:, i] = tr.worst
            self._tiv[:, i] = tr.time_in_violation
            self._tvt[i] = tr.total_violation_time
            self._chg[i] = env._charge
            self._eng[i] = env._energy
            self._t0[i] = env._t0
            plan.load(env, i, task)
            self._stale[i] = False

    def _fast_ready(self) -> bool:
        """Whether this step can run on the arrays (loading them if they lag)."""
        plan = self._plan
        if plan is None:
            return False
        if self._touched:  # the sub-envs were handed out: honour them for one step
            self._touched = False
            self._valid = False
            self._differ = False  # they may have changed: check them again
            return False
        envs = self._envs
        if not self._valid:
            if self._differ:
                return False  # options changed apart: per env until handed out again
            if any(e._offer is not None or plan.signature(e) != plan.sig for e in envs):
                self._differ = True
                return False
            n, k = self.num_envs, plan.n_con
            self._mat = np.empty((len(_NAMES), n))
            self._worst, self._tiv = np.empty((k, n)), np.empty((k, n))
            self._tvt, self._chg = np.empty(n), np.empty(n)
            self._eng, self._t0 = np.empty(n), np.empty(n)
            self._task = plan.task_arrays(n)
            self._pending.clear()
            self._load(list(range(n)))
            self._valid = True
        elif self._pending:
            idx = sorted(self._pending)
            self._pending.clear()
            self._load(idx)
        return True

    # ------------------------------------------------------------------ step
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-environment with its action (rows of ``actions``).

        Raises
        ------
        ValueError
            ``actions`` is not an array of shape ``(num_envs, 1)``, or an action is not
            finite (nothing is stepped then).
        """
        a = self._checked_actions(actions)
        run = ~self._autoreset
        if self._fast_ready():
            v = a[:, 0].astype(np.float64)
            bad = run & ~np.isfinite(v)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(f"action: must be finite, got {float(v[i])!r}")
            cur = np.where(run, self._plan.currents(np.where(run, v, 0.0)), 0.0)
            return self._fast_step(run, cur)
        envs = self._envs
        currents = [
            0.0 if self._autoreset[i] else envs[i].action_to_current(a[i])
            for i in range(self.num_envs)
        ]
        return self._step(currents)

    def step_currents(
        self, currents: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step with physical currents [A/m^2, + = discharge], one per sub-environment.

        The vector form of :meth:`CellEnv.step_current` (currents are clipped to each
        sub-environment's ``current_range``; autoresetting sub-environments ignore theirs).

        Raises
        ------
        ValueError
            ``currents`` is not ``num_envs`` finite numbers (nothing is stepped then).
        """
        c = self._checked_currents(currents)
        if self._fast_ready():
            run = ~self._autoreset
            return self._fast_step(run, np.where(run, self._plan.clip(c), 0.0))
        return self._step(c.tolist())

    def _fast_step(self, run: np.ndarray, cur: np.ndarray):
        """The vector step on the arrays: cells ``run`` at currents ``cur`` (clipped), the
        others autoreset."""
        res = self._fast_period(run, cur)
        obs, rewards, terms, truncs, fast, info, slow = res
        pairs = [(i, slow[i][4]) for i in sorted(slow)]
        if not run.all():
            for i in np.flatnonzero(~run).tolist():  # NEXT_STEP autoreset: the reset
                o, inf = self._reset_env(i)
                obs[i] = o
                pairs.append((i, inf))
            pairs.sort(key=lambda p: p[0])
        self._autoreset = terms | truncs
        self._obs[:] = obs
        return obs, rewards, terms, truncs, self._combine(info, fast, pairs)

    def _fast_period(self, run: np.ndarray, cur: np.ndarray):
        """One control period of the cells ``run`` on the arrays.

        Returns ``(obs, rewards, terminated, truncated, fast, info, slow)``: per-cell arrays
        (``truncated`` with the episode limit applied), the mask ``fast`` of the cells done
        here, their vector ``info`` entries (valid at ``fast``), and ``slow``, the step
        results ``{i: (obs, reward, terminated, truncated, info)}`` of the cells stepped by
        their own environment (a failure or an episode end). Cells outside ``run`` are left
        alone (their entries are zeros).
        """
        plan = self._plan
        stepper = self.stepper
        bm = stepper.batch
        n, h = self.num_envs, plan.h
        bs0 = stepper._bs
        mat0 = self._mat
        worst, tiv = self._worst.copy(), self._tiv.copy()
        tvt, chg, eng = self._tvt.copy(), self._chg.copy(), self._eng.copy()
        K = plan.n_con
        rows, signs, limits, inv, hard = plan.rows, plan.signs, plan.limits, plan.inv, plan.hard
        costs = np.zeros((K, n))
        m = np.zeros((K, n))
        cost_int = np.zeros(n)
        viol_any = np.zeros(n, dtype=np.bool_)
        elapsed = 0.0
        alive = run.copy()
        n_good = np.zeros(n, dtype=np.int64)  # sub-steps done
        n_made = np.zeros(n, dtype=np.int64)  # sub-steps the batch made (offered on)
        hist: list[tuple[Any, np.ndarray]] = []
        bs, mat = bs0, mat0
        p_row = _ROW["power"]
        ctx = plan.begin(self._task, run)
        ctx["arrays"], ctx["e0"] = self._task, self._eng.copy()
        with np.errstate(invalid="ignore", over="ignore"):
            for k in range(plan.substeps):
                if not alive.any():
                    break
                bs, out = bm.step(bs, cur, h, alive)
                mat = out.matrix
                # made: what BatchStepper hands an env (a voltage the single model takes);
                # good: also finite (else the env reports the non-finite output)
                made = alive & (out.status <= _RESCUED) & (mat[_V_ROW] > 0.0)
                good = made & np.isfinite(row_sums(mat))  # step_current's test, its order
                alive = good
                n_made += made
                n_good += good
                hist.append((bs, mat))
                # MarginTracker.update, per constraint in the set's order. Cells that fail
                # are stepped by their env below, so nothing here is masked by `good`
                m = signs * (mat[rows] - limits)
                viol = ~(m >= 0.0)
                c = np.where(viol, -m, 0.0)
                costs = c if k == 0 else np.maximum(costs, c)
                # the normalised cost: the violations over their scales, summed in the
                # set's order (the satisfied ones add an exact 0.0)
                ncost = row_sums(c * inv)
                np.minimum(worst, m, out=worst)
                tiv += viol * h  # h where violated, an exact 0.0 elsewhere
                hv = viol[hard].any(axis=0)
                tvt += hv * h
                elapsed += h
                cost_int += ncost * h
                chg += cur * h
                eng += mat[p_row] * h
                viol_any |= hv
        done = run & (n_good == plan.substeps)  # every sub-step of the period stepped
        t_env = bs.time - self._t0
        slow = run & ~done
        ctx["e1"] = eng
        slow |= done & plan.ends(mat, ctx)
        if plan.term_on_violation:
            slow |= done & viol_any
        tl = plan.time_limit
        if tl is not None:
            slow |= done & (t_env >= tl - 1e-9 * tl)
        fast = done & ~slow
        rewards = np.where(fast, plan.reward(mat0, mat, elapsed, cost_int, ctx), 0.0)
        obs = plan.observation(mat, bs, ctx)
        obs[~fast] = 0.0
        terms = np.zeros(n, dtype=np.bool_)
        truncs = np.zeros(n, dtype=np.bool_)
        # the cells that fail or end: their own env steps them from the period start,
        # with the batched sub-steps that succeeded offered (its step_current takes them)
        results: dict[int, tuple] = {}
        slow_idx = np.flatnonzero(slow).tolist()
        if slow_idx:
            self._flush(slow_idx)  # still the period start: nothing is committed yet
            models, pidx = bm.models, bm.param_index
            for i in slow_idx:
                env = self._envs[i]
                c_i = float(cur[i])
                steps = []
                for bs_k, mat_k in hist[: int(n_made[i])]:
                    st = bm._row_states(bs_k, [i])[0]
                    d = dict(zip(_NAMES, mat_k[:, i].tolist(), strict=True))
                    prof = partial(models[pidx[i]]._profiles, st)
                    steps.append((st, Outputs(d, profile_fn=prof)))
                env._offer = (env._state, c_i, tuple(steps))
                o, r, te, tr, inf = env.step_current(c_i)
                obs[i], rewards[i], terms[i], truncs[i] = o, r, te, tr
                results[i] = (o, r, te, tr, inf)
        # commit the fast cells' period
        self._mat = np.where(fast, mat, mat0)
        np.copyto(self._worst, worst, where=fast)
        np.copyto(self._tiv, tiv, where=fast)
        np.copyto(self._tvt, tvt, where=fast)
        np.copyto(self._chg, chg, where=fast)
        np.copyto(self._eng, eng, where=fast)
        plan.commit(self._task, ctx, fast)
        stepper._bs = bs
        self._stale |= fast
        # the env's own end state (a failed cell's last good one) goes into the arrays before
        # the next fast step, with the autoresets' (one replace_cells call for them all)
        self._pending.update(slow_idx)
        # the episode limit (TimeLimit), on every stepped cell
        el = self._elapsed
        el += run
        if self.max_episode_steps is not None:
            truncs |= run & (el >= self.max_episode_steps)
        for i in slow_idx:
            o, r, te, tr, inf = results[i]
            results[i] = (o, r, te, bool(truncs[i]), inf)
        # the vector info of the fast cells: CellEnv.step_current's keys, in its order
        info: dict[str, Any] = {}
        vals = np.where(fast, mat, 0.0)
        for k, name in enumerate(_NAMES):
            info[name] = vals[k]
        mg = np.where(fast, m, 0.0)
        info["margins"] = {name: mg[k] for k, name in enumerate(plan.names)}
        cs = np.where(fast, costs, 0.0)
        info["cost"] = row_sums(cs)  # float(sum(costs.values())), in the set's order
        for k, key in enumerate(plan.cost_keys):
            info[key] = cs[k]
        info["violation"] = viol_any & fast
        info["termination_reason"] = np.full(n, None, dtype=object)
        plan.task_info(info, fast, ctx)
        return obs, rewards, terms, truncs, fast, info, results

    def _combine(
        self, info: dict[str, Any], fast: np.ndarray, pairs: list[tuple[int, dict]]
    ) -> dict[str, Any]:
        """The vector info of the fast cells' entries ``info`` (valid at ``fast``) and the
        sub-environment infos ``pairs``: what :func:`merge_infos` gives on every cell's info
        in order (falls back to building every cell's dict when the two disagree)."""
        n = self.num_envs
        vec = _masked(info, fast)
        if not pairs:
            return vec
        if fast.any():
            try:
                extras = _fill(vec, pairs)
                more = merge_infos(n, extras) if extras else {}
            except (_Irregular, _Mismatch):
                pass
            else:
                # keys in order of first appearance over the cells, as merge_infos has them
                first_fast = int(np.argmax(fast))
                order: dict[str, None] = {}
                put_fast = False
                for i, d in pairs:
                    if not put_fast and i > first_fast:
                        order.update(dict.fromkeys(info))
                        put_fast = True
                    order.update(dict.fromkeys(d))
                if not put_fast:
                    order.update(dict.fromkeys(info))
                out: dict[str, Any] = {}
                for k in order:
                    src = vec if k in vec else more
                    out[k], out[f"_{k}"] = src[k], src[f"_{k}"]
                return out
        # no fast cell, or a rare mix (a key of another type in some cell): every cell's
        # dict, merged
        cells = dict(pairs)
        idx = np.flatnonzero(fast).tolist()
        cells.update(zip(idx, cell_infos(info, idx), strict=True))
        return self._merge(sorted(cells.items()))

    def _step(self, currents: list[float]):
        run = [i for i in range(self.num_envs) if not self._autoreset[i]]
        results = self._advance(run, [currents[i] for i in run])
        self._stale[:] = False
        return self._finish_step(dict(zip(run, results, strict=True)))

    def _finish_step(self, results: dict[int, tuple]):
        # the sub-envs are the truth after a step per env: the arrays reload before the next
        # fast step
        self._valid = False
        return super()._finish_step(results)

    def _advance(self, idx: list[int], currents: list[float]) -> list[tuple]:
        """Step the sub-environments ``idx`` (running, not autoresetting) one period, each
        by its own ``step_current`` (the per-env path).

        Returns their ``(obs, reward, terminated, truncated, info)``, with the episode limit
        applied as ``TimeLimit`` does.
        """
        self._flush()
        self._valid = False
        envs = self._envs
        applied = []
        for i, c in zip(idx, currents, strict=True):
            lo, hi = envs[i].current_range  # step_current clips to the range
            applied.append(lo if c < lo else (hi if c > hi else c))
        self._simulate(idx, applied)
        out = []
        for i, c in zip(idx, applied, strict=True):
            obs, r, te, tr, info = envs[i].step_current(c)
            out.append((obs, r, te, self._count_step(i, tr), info))
        return out

    def _simulate(self, idx: list[int], currents: list[float]) -> None:
        """Simulate the coming period of the envs ``idx`` in one batch; offer it to each.

        An env holding an offer that its ``step_current`` will take (a governor simulated
        the period: same start state, current within the float32 round-off of an action,
        see :meth:`CellEnv.offer_transition`) keeps it and is not simulated here.
        """
        envs = self._envs
        todo, todo_cur = [], []
        for i, c in zip(idx, currents, strict=True):
            env = envs[i]
            offer = env._offer
            if offer is not None and offer[0] is env.state:
                # CellEnv.step_current's acceptance test of an offer
                lo, hi = env.current_range
                o_cur = offer[1]
                if abs(c - o_cur) <= 1e-6 * max(abs(o_cur), env.one_c) and lo <= o_cur <= hi:
                    continue
            todo.append(i)
            todo_cur.append(c)
        if not todo:
            return
        starts = [envs[i].state for i in todo]
        steps = self.stepper.period(todo, starts, todo_cur, self._h, self._substeps)
        for i, s, c, st in zip(todo, starts, todo_cur, steps, strict=True):
            # CellEnv.offer_transition without its argument checks: the stepper made these
            # (State, Outputs) pairs of this env's model, at most `substeps` of them
            envs[i]._offer = (s, c, tuple(st))

    # ------------------------------------------------------------------ access
    def render(self) -> tuple[np.ndarray | None, ...]:
        """Each sub-environment's frame (``render_mode="rgb_array"``)."""
        return tuple(env.render() for env in self.envs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_envs={self.num_envs}, env={self._envs[0]!r})"


class _Mismatch(Exception):
    """A key of the fast cells' info with another dtype or kind in a sub-environment's info."""


def _n_keys(info: dict[str, Any]) -> int:
    """Number of keys of a (nested) info dict, nested ones included."""
    return sum(1 + (_n_keys(v) if type(v) is dict else 0) for v in info.values())


def _masked(info: dict[str, Any], fast: np.ndarray) -> dict[str, Any]:
    """The fast cells' entries as a vector info: each key with its own mask ``fast`` (rows
    of one array, made in one call)."""
    masks = iter(np.repeat(fast[None], _n_keys(info), axis=0))
    return _masked_from(info, masks)


def _masked_from(info: dict[str, Any], masks: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in info.items():
        out[k] = _masked_from(v, masks) if type(v) is dict else v
        out[f"_{k}"] = next(masks)
    return out


#: Values that a fast-path info array of dtype object must not take: numbers and arrays
#: would give the key another dtype in merge_infos, were their cell the first reporter.
_NOT_OBJECT = (int, float, bool, np.number, np.ndarray, dict)


def _fill(vec: dict[str, Any], pairs: list[tuple[int, dict]], nested: bool = False) -> list:
    """Write the values of the infos ``pairs`` into the fast cells' vector info ``vec`` (in
    place, masks too), where they make what :func:`merge_infos` would.

    Returns the ``(i, {key: value})`` of the keys ``vec`` lacks (to merge apart); raises
    :class:`_Mismatch` where a value's type would give its key another dtype.
    """
    extras = []
    for i, d in pairs:
        ex: dict[str, Any] = {}
        for k, v in d.items():
            arr = vec.get(k)
            if arr is None:
                if nested:
                    raise _Mismatch(k)
                ex[k] = v
                continue
            if type(arr) is dict:
                if type(v) is not dict:
                    raise _Mismatch(k)
                _fill(arr, [(i, v)], nested=True)
            else:
                kind = arr.dtype.kind
                if kind == "f":
                    ok = type(v) is float
                elif kind == "b":
                    ok = type(v) is bool
                else:
                    ok = not isinstance(v, _NOT_OBJECT)
                if not ok:
                    raise _Mismatch(k)
                arr[i] = v
            vec[f"_{k}"][i] = True
        if ex:
            extras.append((i, ex))
    return extras


def cell_infos(info: dict[str, Any], idx: list[int]) -> list[dict[str, Any]]:
    """Cells ``idx``'s info dicts from vector entries (the inverse of the vector info):
    Python values as the sub-environment gives them (``float``, ``bool``, ``None``), nested
    dicts likewise, keys in the entries' order."""
    keys = list(info)
    cols = []
    for k in keys:
        v = info[k]
        cols.append(cell_infos(v, idx) if type(v) is dict else v[idx].tolist())
    return [dict(zip(keys, vals, strict=True)) for vals in zip(*cols, strict=True)]


class FastChargeVectorEnv(CellVectorEnv):
    """N :class:`~battery_env.envs.FastChargeEnv` cells (``battery_env/FastCharge-v0``)."""

    env_class = FastChargeEnv


class DriveCycleVectorEnv(CellVectorEnv):
    """N :class:`~battery_env.envs.DriveCycleEnv` cells (``battery_env/DriveCycle-v0``)."""

    env_class = DriveCycleEnv
