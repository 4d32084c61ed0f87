"""Governors over N cells at once, and the governed native vector environment.

:class:`BatchMRG` runs N modified reference governors (each cell its own ``beta``, its own
warm-start memory) whose trial horizons are simulated together: every round of the search
simulates one trial per still-searching cell in batched model calls
(:meth:`~battery_env.model.BatchDFN.step` with an ``active`` mask), one call per step of the
horizon, each trial stopping at its first violating step as in
:func:`~governors.base.forward_sim`. Every round starts from one batch state of the call's
start states, the margins of all stepping cells are computed in one array operation, and
a trial's steps become single ``(State, Outputs)`` only for the trial whose steps the result
returns; a round of one trial uses the single model (no batched call over N rows). Each
cell's search is exactly :class:`~governors.MRG`'s (the same trials in the same order:
beta = 1 first, the warm-started bracket, regula falsi and bisection), so its result equals
a single MRG's on the same state and reference bit for bit (tested), while the model work
of N searches is done N cells per call. Built on a
:class:`~battery_env.model.BatchDFN` with per-cell parameters, governor ``i`` is the MRG of
cell ``i``'s own model and the trials run on that batch (equal to single MRGs on each
cell's model, tested).

:class:`BatchLMRG` (:mod:`governors.batch_lmrg`, imported here) is N LMRGs predicted in two
compiled calls over the cells, bit-identical to N single LMRGs.

:class:`GovernedVectorEnv` is :class:`~governors.GovernorWrapper` for the native vector
environments: the action of every sub-environment is its reference, the batched governor
scales all of them at once, the MRG's simulated periods are handed to the sub-environments
(not simulated again), and ``info`` gains the governor's entries for every sub-environment
that stepped. It equals a ``SyncVectorEnv`` of ``GovernorWrapper(gym.make(id), MRG)``
environments (tested). With ``estimator=EKF`` (output feedback) a
:class:`~battery_env.estimation.BatchEKF` over the cells is fed the sub-environments'
sensor readings and the governor acts on its estimates, each cell's constraints backed off
by ``backoff`` estimated standard deviations (the :class:`BatchMRG` trials then compare each
cell's own tightened limits); equal to a ``SyncVectorEnv`` of ``GovernorWrapper(env, MRG,
estimator=EKF, backoff=k)`` environments (tests/test_batch_estimation.py).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Generator, Iterable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np

from battery_env import DFN, State
from battery_env._checks import ArgumentTypeError, integer, real
from battery_env.envs.pack import PackEnv, run_requests
from battery_env.envs.vector import BatchStepper, CellVectorEnv, merge_infos
from battery_env.estimation import Measurement
from battery_env.model import SCALAR_OUTPUTS, BatchDFN, BatchState, CellStatus, Outputs

from .base import (
    ForwardSim,
    GovernorResult,
    check_dt,
    check_reference,
    check_state,
    margin_scales,
)
from .batch_lmrg import BatchLMRG, cell_models
from .feedback import BatchFeedback, check_backoff
from .mrg import MRG

__all__ = [
    "BatchLMRG",
    "BatchMRG",
    "GovernedPackEnv",
    "GovernedVectorEnv",
    "PackGovernorResult",
    "PackMRG",
]

Search = Generator[float, ForwardSim, GovernorResult]
_NAMES = tuple(SCALAR_OUTPUTS)
_V_ROW = _NAMES.index("voltage")


def _cells(n_cells: int, cells: Iterable[int] | None, n_given: int | None = None) -> list[int]:
    """The governor indices ``cells`` (default: all), checked."""
    if cells is None:
        idx = list(range(n_cells))
    else:
        idx = [integer("cells", c, lo=0, hi=n_cells - 1) for c in cells]
        if len(set(idx)) != len(idx):
            raise ValueError(f"cells: indices must be distinct, got {idx}")
    if n_given is not None and n_given != len(idx):
        raise ValueError(f"states: {n_given} states for {len(idx)} cells")
    return idx


class BatchMRG:
    """N modified reference governors whose trial horizons are simulated together.

    Parameters
    ----------
    model : DFN or BatchDFN
        The cell model of every cell (predictions use it, batched), or a batched model whose
        cells have their own parameters (``cell_params``): governor ``i`` is then the MRG of
        ``model.model_of(i)`` and the trials run on ``model`` itself.
    n_cells : int, optional
        Number of cells N; governor ``i`` keeps cell ``i``'s warm-start memory. Required
        with a DFN; with a BatchDFN its ``n_cells`` (the default).
    constraints, horizon, dt, tol, max_iter, warm_start, recover
        As for :class:`~governors.MRG` (common to all cells).
    batch_backend : {"compiled", "loop"}, optional
        Backend of the :class:`~battery_env.model.BatchDFN` of the trials (with a DFN
        model; a given BatchDFN keeps its own).
    min_batch : int, default 2
        A round with fewer trials than this simulates them with the single model
        (:func:`~governors.base.forward_sim`, as :class:`~governors.MRG` does) instead of
        a batched call over all N rows.

    Attributes
    ----------
    governors : list of MRG
        The per-cell governors (their settings and memory), each on its cell's model.
    model : DFN
        Cell 0's model (with a DFN: that model).
    n_rounds : int
        Batched trial rounds of the last call (the largest number of trials any cell used).
    round_sizes : list of int
        The number of trials (searching cells) in each round of the last call.

    Examples
    --------
    >>> from battery_env import DFN
    >>> model = DFN("paper")
    >>> gov = BatchMRG(model, 2)
    >>> s = model.initial_state(soc=0.5)
    >>> [round(r.beta, 3) for r in gov([s, s], [-67.0, -1000.0])][0]
    1.0
    """

    def __init__(
        self,
        model: DFN | BatchDFN,
        n_cells: int | None = None,
        constraints: Any = None,
        horizon: float = 5.0,
        dt: float = 1.0,
        tol: float = 0.005,
        max_iter: int = 25,
        warm_start: bool = True,
        recover: bool = True,
        batch_backend: str | None = None,
        min_batch: int = 2,
    ) -> None:
        models, pidx = cell_models(model, n_cells)
        self.n_cells = len(pidx)
        self.governors = [
            MRG(models[p], constraints, horizon, dt, tol, max_iter, warm_start, recover)
            for p in pidx.tolist()
        ]
        g0 = self.governors[0]
        self.model = models[pidx[0]]
        self.constraints = g0.constraints
        self.dt, self.n_steps, self.horizon = g0.dt, g0.n_steps, g0.horizon
        if isinstance(model, BatchDFN):  # the cells' own parameters: trials on that batch
            self.stepper = None
            self._bm: BatchDFN | None = model
            # a start state of every row's own model (rows without a trial hold one)
            rest = model.initial_state(soc=0.5)
            self._fillers: list[State] | None = [
                model.cell_state(rest, i) for i in range(self.n_cells)
            ]
        else:
            self.stepper = BatchStepper(model, self.n_cells, backend=batch_backend)
            self._bm = self.stepper.batch
            self._fillers = None
        self.min_batch = integer("min_batch", min_batch, lo=1)
        self._scales = np.array([g._scales for g in self.governors])
        self._floors = np.zeros((self.n_cells, len(self.constraints)))
        cs = self.constraints
        # margin rows of BatchOutputs.matrix (ConstraintSet.margins_batch), for per-cell limits
        self._rows = [_NAMES.index(cs.outputs[k]) for k in cs.index.tolist()]
        self._limits = np.tile(np.asarray(cs.limits, dtype=float), (self.n_cells, 1))
        self.n_rounds = 0
        self.round_sizes: list[int] = []

    def reset(self, cells: Iterable[int] | None = None) -> None:
        """Forget the warm-start memory of ``cells`` (default all)."""
        for i in _cells(self.n_cells, cells):
            self.governors[i].reset()

    def __call__(
        self,
        states: Sequence[State],
        i_refs: Sequence[float],
        cells: Iterable[int] | None = None,
    ) -> list[GovernorResult]:
        """Govern reference ``i_refs[k]`` from ``states[k]`` for cell ``cells[k]``.

        Parameters
        ----------
        states : sequence of State
            One state per governed cell (of :attr:`model`).
        i_refs : sequence of float
            Their reference currents [A/m^2].
        cells : iterable of int, optional
            Which cells (governors) these are; default all, in order.

        Returns
        -------
        list of GovernorResult
            Per cell, what :class:`~governors.MRG` returns for it (``steps`` included).

        Raises
        ------
        TypeError, ValueError
            A state of another model, a non-finite reference, bad ``cells`` (nothing is
            governed then).
        """
        states = list(states)
        idx = _cells(self.n_cells, cells, len(states))
        refs = [check_reference(r) for r in i_refs]
        if len(refs) != len(idx):
            raise ValueError(f"i_refs: {len(refs)} references for {len(idx)} cells")
        for i, s in zip(idx, states, strict=True):
            check_state(self.governors[i].model, s)
        searches: dict[int, Search] = {}
        trial: dict[int, float] = {}
        results: dict[int, GovernorResult] = {}
        start = dict(zip(idx, states, strict=True))
        for i, s, r in zip(idx, states, refs, strict=True):
            g = self.governors[i].search(s, r)
            searches[i] = g
            trial[i] = next(g)  # the first trial never returns: beta = 1 or rest
        floors = self._floors
        floors[:] = 0.0  # x - 0.0 == x: no floor
        for i in idx:
            f = self.governors[i]._floor  # set by the search's start (recovery)
            if f is not None:
                floors[i] = f
        bs0 = self._start(idx, states) if self._bm is not None else None
        rounds = 0
        self.round_sizes = []
        while trial:
            rounds += 1
            self.round_sizes.append(len(trial))
            if bs0 is None or len(trial) < self.min_batch:
                # the single model: each trial is exactly the single MRG's forward_sim
                sims = {i: self.governors[i]._trial(start[i], c, 1.0) for i, c in trial.items()}
            else:
                sims = self._trials(bs0, list(trial), list(trial.values()))
            nxt: dict[int, float] = {}
            for i, sim in sims.items():
                try:
                    nxt[i] = searches[i].send(sim)
                except StopIteration as stop:
                    results[i] = stop.value
            trial = nxt
        self.n_rounds = rounds
        return [results[i] for i in idx]

    def _start(self, idx: list[int], states: list[State]) -> BatchState:
        """The batch state whose rows ``idx`` hold ``states`` (the others: any start state);
        every round of the call starts its trials from it (batch states are immutable)."""
        bm = self._bm
        full = [states[0]] * bm.n_cells if self._fillers is None else list(self._fillers)
        for i, s in zip(idx, states, strict=True):
            full[i] = s
        return bm.stack(full)

    def _trials(
        self, bs: BatchState, idx: list[int], currents: list[float]
    ) -> dict[int, ForwardSim]:
        """:func:`~governors.base.forward_sim` of every cell's trial, batched per step.

        The margins of all stepping cells are computed at once (the same element-wise
        operations as ``forward_sim``'s, so the same numbers); the trial's steps are kept as
        rows of the batch states and made into single ``(State, Outputs)`` only when read.
        """
        bm = self._bm
        N = bm.n_cells
        cs = self.constraints
        cells = np.asarray(idx, dtype=np.intp)
        cur = np.zeros(N)
        cur[cells] = currents
        alive = np.zeros(N, dtype=np.bool_)
        alive[cells] = True
        worst = np.full((N, len(cs)), np.inf)
        cell_lims = self._cell_limits(idx)
        trail: list[tuple[BatchState, np.ndarray]] = []
        done: dict[int, ForwardSim] = {}
        for k in range(self.n_steps):
            a = np.flatnonzero(alive)
            if a.size == 0:
                break
            bs, out = bm.step(bs, cur, self.dt, alive)
            mat = out.matrix
            good = (out.status[a] <= CellStatus.RESCUED) & (mat[_V_ROW, a] > 0.0)
            for i in a[~good].tolist():  # a failed forward simulation is infeasible
                steps = _Steps(bm, trail[:k], i)
                done[i] = ForwardSim(
                    cur[i].item(), False, worst[i].copy(), None, True, k + 1, steps
                )
                alive[i] = False
            trail.append((bs, mat))
            a = a[good]
            if cell_lims is None:
                m = cs.margins_batch(out)[a] - self._floors[a]
            else:  # backed-off governors: each cell's own limits, ConstraintSet's formula
                sel = mat[self._rows][:, a]
                m = ((sel - cell_lims[a].T) * cs.signs[:, None]).T - self._floors[a]
            m[np.isnan(m)] = -np.inf
            worst[a] = np.minimum(worst[a], m)
            bad = m.min(axis=1) < 0.0
            if bad.any():
                lims = np.argmin(m[bad] / self._scales[a[bad]], axis=1).tolist()
                for i, lim in zip(a[bad].tolist(), lims, strict=True):
                    steps = _Steps(bm, trail[:], i)
                    done[i] = ForwardSim(
                        cur[i].item(), False, worst[i].copy(), lim, False, k + 1, steps
                    )
                    alive[i] = False
        for i in np.flatnonzero(alive).tolist():
            steps = _Steps(bm, trail, i)
            done[i] = ForwardSim(
                cur[i].item(), True, worst[i].copy(), None, False, len(steps), steps
            )
        return done

    def _cell_limits(self, idx: list[int]) -> np.ndarray | None:
        """Per-cell constraint limits (N, n_constraints) when a governor of ``idx`` enforces
        a tightened set (a back-off, :meth:`~governors.base.Governor.tighten`), else None.

        A tightened set's margins are ``sign * (y - limit')`` with its own limits
        ``limit'``, the numbers the single MRG's trials compare.
        """
        gs, nominal = self.governors, self.constraints
        if all(gs[i].constraints is nominal for i in idx):
            return None
        lims = self._limits
        for i in idx:
            lims[i] = gs[i].constraints.limits
        return lims

    def __repr__(self) -> str:
        g = self.governors[0]
        return f"BatchMRG(n_cells={self.n_cells}, {g!r})"


class _Steps(Sequence):
    """The steps of one cell's trial, as rows of the trial's batch states and outputs.

    Reads as the list of ``(State, Outputs)`` that :func:`~governors.base.forward_sim` makes
    (made on first access, as :class:`~battery_env.envs.vector.BatchStepper` makes them), so
    trials whose steps nobody reads cost no per-cell objects.
    """

    __slots__ = ("_bm", "_trail", "_i", "_made")

    def __init__(self, bm: BatchDFN, trail: list[tuple[BatchState, np.ndarray]], i: int):
        self._bm, self._trail, self._i = bm, trail, i
        self._made: list[tuple[State, Outputs]] | None = None

    def _steps(self) -> list[tuple[State, Outputs]]:
        if self._made is None:
            bm, i = self._bm, self._i
            prof = bm.models[bm.param_index[i]]._profiles
            made = []
            for bs, mat in self._trail:
                st = bm._row_states(bs, [i])[0]
                out = Outputs(
                    dict(zip(_NAMES, mat[:, i].tolist(), strict=True)), profile_fn=partial(prof, st)
                )
                made.append((st, out))
            self._made = made
        return self._made

    def __len__(self) -> int:
        return len(self._trail)

    def __getitem__(self, k):
        return self._steps()[k]

    def __iter__(self):
        return iter(self._steps())


BatchGovernor = BatchMRG | BatchLMRG


class GovernedVectorEnv(gym.vector.VectorWrapper):
    """Govern every sub-environment of a native vector environment (GovernorWrapper, batched).

    Parameters
    ----------
    env : CellVectorEnv
        A native vector environment (``gym.make_vec(id, num_envs=N)``).
    governor : BatchMRG or BatchLMRG or callable
        A batched governor over ``env.num_envs`` cells of ``env.unwrapped.model``, or a
        factory ``f(model, n_cells)`` (e.g. the class :class:`BatchMRG`, or
        ``functools.partial(BatchMRG, horizon=10.0)``).
    estimator : optional
        Output feedback, as :class:`~governors.GovernorWrapper`'s ``estimator`` for every
        sub-environment: ``EKF`` or ``functools.partial(EKF, **options)`` (made a
        :class:`~battery_env.estimation.BatchEKF` over the cells with those options),
        ``BatchEKF`` or a partial of it, or a ``BatchEKF`` instance (see
        :func:`~governors.feedback.make_batch_estimator`); likewise ``UKF``, a partial of
        it, ``BatchUKF``, a partial of it or a ``BatchUKF`` instance (made a
        :class:`~battery_env.estimation.BatchUKF`,
        :func:`~battery_env.estimation.batch_ukf.batch_ukf_from`). The environment needs a
        sensor (``sensor=``); the filters assume it unless the factory binds its own.
    backoff : float
        With an estimator: tighten each cell's constraints by ``backoff`` standard
        deviations of its estimated outputs (see :mod:`governors.feedback`). Default 0.

    Raises
    ------
    TypeError
        ``env`` is not a native vector env, ``governor`` not a batched governor (or factory
        of one), ``estimator`` not an EKF- or UKF-family estimator (no batched form).
    ValueError
        ``backoff`` negative or without an estimator; an estimator on an env without a
        sensor; a governor or estimator over another number of cells or another model.

    Notes
    -----
    ``step(actions)``: the reference of sub-environment ``i`` is
    ``envs[i].action_to_current(actions[i])``; the governor scales all references from the
    sub-environments' states in one batched call; the governed currents go down as actions
    (``current_to_action``) with the MRG's simulated periods offered to the sub-environments,
    so nothing is simulated twice. ``info`` gains ``beta``, ``i_ref``, ``i_applied``,
    ``n_forward_sims``, ``limiting``, ``governor_feasible`` (and the LMRG's
    ``current_limit``, ``power_capacity``) for every sub-environment that stepped (masks
    ``_beta``, ...). A sub-environment's governor memory is reset with its episode
    (autoreset included). Warns at construction when the governor's prediction is not the
    environment's transition (its ``dt`` is not the sub-step, or its horizon is shorter than
    the control period), as :class:`~governors.GovernorWrapper` does.

    **Output feedback** (``estimator=``), as the single wrapper does per environment: a
    sub-environment's filter starts afresh at its reset (autoreset included) from the reset's
    sensor reading, and after every step all stepped filters are fed the readings in one
    batched filter step (:class:`~battery_env.estimation.BatchEKF`: one batched model call
    for the predictions; :class:`~battery_env.estimation.BatchUKF`: one for all the cells'
    sigma points); the governor acts on the estimated states with each cell's
    constraints backed off, nothing of the environments' states reaches it and no simulated
    periods are offered. ``info`` (reset and step) gains ``soc_estimate`` and ``soc_std``.
    Equal to a ``SyncVectorEnv`` of ``GovernorWrapper(env, MRG, estimator=EKF, backoff=k)``
    (or ``estimator=UKF``) with the same seeds (tested). A filter failure is raised, naming
    the sub-environment.
    """

    def __init__(
        self,
        env: CellVectorEnv,
        governor: BatchGovernor | Callable[[DFN, int], BatchGovernor],
        estimator: Any = None,
        backoff: float = 0.0,
    ) -> None:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, CellVectorEnv):
            raise ArgumentTypeError(
                f"env: must be a battery_env native vector env, got {type(env).__name__}"
            )
        super().__init__(env)
        backoff = check_backoff(backoff)
        if estimator is None and backoff != 0.0:
            raise ValueError("backoff: only used with an estimator (pass estimator=...)")
        if not isinstance(governor, BatchMRG | BatchLMRG):
            if not callable(governor):
                raise ArgumentTypeError(
                    f"governor: expected a BatchMRG/BatchLMRG or a factory f(model, n_cells), "
                    f"got {type(governor).__name__}"
                )
            governor = governor(base.model, base.num_envs)
            if not isinstance(governor, BatchMRG | BatchLMRG):
                raise ArgumentTypeError(
                    f"governor: the factory returned {type(governor).__name__}, not a batched "
                    "governor"
                )
        if governor.n_cells != base.num_envs:
            raise ValueError(
                f"governor: governs {governor.n_cells} cells, the env has {base.num_envs}"
            )
        self.governor = governor
        e0 = base.envs[0]
        self.feedback: BatchFeedback | None = None
        if estimator is not None:
            if getattr(e0, "sensor", None) is None:
                raise ValueError(
                    "estimator: the environment has no sensor, so there is nothing to "
                    "estimate from; make it with sensor=battery_env.Sensor(...) (e.g. "
                    "gym.make_vec(id, num_envs=n, sensor=Sensor()))"
                )
            self.feedback = BatchFeedback(
                estimator, governor.model, base.num_envs, e0.sensor, backoff
            )
        self.backoff = backoff
        h = e0.dt / e0.substeps
        self._substeps = e0.substeps
        self._dt = float(e0.dt)
        same = governor.model is base.model
        if not math.isclose(governor.dt, h, rel_tol=1e-9):
            warnings.warn(
                f"GovernedVectorEnv: the governor predicts in steps of {governor.dt:g} s, the "
                f"environment steps its model in {h:g} s (use dt={h:g})",
                stacklevel=2,
            )
            same = False
        if governor.horizon < e0.dt * (1.0 - 1e-9):
            warnings.warn(
                f"GovernedVectorEnv: the governor's horizon {governor.horizon:g} s is shorter "
                f"than the environment's control period {e0.dt:g} s",
                stacklevel=2,
            )
            same = False
        # offered periods would carry the estimate into the plant: only on the true state
        self._reuse = same and self.feedback is None

    @property
    def estimator(self) -> Any:
        """The batched estimator (``None`` without output feedback)."""
        return None if self.feedback is None else self.feedback.estimator

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ):
        """Reset the sub-environments (all, or ``options["reset_mask"]``) and their governors
        (and start their filters afresh from the reset readings)."""
        mask = None if options is None else options.get("reset_mask")
        cells = None if mask is None else np.flatnonzero(np.asarray(mask)).tolist()
        obs, infos = self.env.reset(seed=seed, options=options)
        self.governor.reset(cells)
        if self.feedback is not None:
            idx = list(range(self.env.unwrapped.num_envs)) if cells is None else cells
            self._start(idx, infos)
        return obs, infos

    def _start(self, cells: list[int], infos: dict[str, Any]) -> None:
        fb = self.feedback
        fb.start(cells, _measurements(infos, cells), "GovernedVectorEnv.reset")
        _add_infos(infos, fb.info(cells), self.env.unwrapped.num_envs)

    def step(self, actions: Any):
        """Treat each action as its sub-environment's reference; step with the governed ones."""
        base = self.env.unwrapped
        a = np.asarray(actions)
        if a.dtype.kind not in "iuf" or a.shape != (base.num_envs, 1):
            raise ValueError(f"actions: must be real numbers of shape ({base.num_envs}, 1)")
        base._check_started()
        envs = base.envs
        auto = base._autoreset
        n = base.num_envs
        run = [i for i in range(n) if not auto[i]]
        refs = [envs[i].action_to_current(a[i]) for i in run]
        fb = self.feedback
        if fb is None:
            states = [envs[i].state for i in run]
            results = self.governor(states, refs, cells=run) if run else []
        else:
            results = fb.govern(self.governor, run, refs) if run else []
        governed = np.zeros((n, 1), dtype=np.float32)  # autoresets ignore theirs
        for k, (i, res) in enumerate(zip(run, results, strict=True)):
            if self._reuse and res.steps:
                envs[i].offer_transition(states[k], res.current, res.steps[: self._substeps])
            governed[i] = envs[i].current_to_action(res.current)
        resetting = [i for i in range(n) if auto[i]]
        if resetting:
            self.governor.reset(resetting)
        obs, rewards, terms, truncs, infos = self.env.step(governed)
        if fb is not None:
            failed = infos.get("_model_error")
            fed = [i for i in run if failed is None or not failed[i]]
            fb.feed(fed, _measurements(infos, fed), self._dt, self._substeps,
                    "GovernedVectorEnv.step")  # fmt: skip
            if resetting:
                fb.start(resetting, _measurements(infos, resetting), "GovernedVectorEnv.step")
            _add_infos(infos, fb.info(list(range(n))), n)
        extra = merge_infos(n, [(i, r.info()) for i, r in zip(run, results, strict=True)])
        infos.update(extra)
        return obs, rewards, terms, truncs, infos


def _measurements(infos: dict[str, Any], cells: list[int]) -> list[Measurement]:
    """The sensor readings of sub-environments ``cells`` in a vector ``info``."""
    try:
        v, c, t = (infos[k] for k in ("measured_voltage", "measured_current",
                                       "measured_temperature"))  # fmt: skip
    except KeyError as err:
        raise ValueError(
            f"estimator: the environment's info has no {err.args[0]!r}; make the environment "
            "with sensor=battery_env.Sensor(...)"
        ) from None
    return [Measurement(float(v[i]), float(c[i]), float(t[i])) for i in cells]


def _add_infos(infos: dict[str, Any], pairs: list[tuple[int, dict]], n: int) -> None:
    """Add the per-sub-environment entries ``pairs`` (keys the env does not report) to a
    vector ``info``, with their masks."""
    infos.update(merge_infos(n, pairs))


@dataclass(frozen=True)
class PackGovernorResult:
    """The pack governor's decision for one control period.

    Attributes
    ----------
    beta : float
        Scaling of the pack reference, in [0, 1].
    current : float
        The pack current to apply, ``beta * i_ref`` [A/m^2]; with ``control="power"`` the
        pack power to deliver [W/m^2].
    i_ref : float
        The reference (a power with ``control="power"``).
    limiting : str or None
        The constraint that limits (None when ``beta == 1``; ``"model_error"`` when only a
        failed pack step was seen).
    limiting_cell : int or None
        The cell that limits: the most limiting cell decides.
    n_forward_sims : int
        Trial horizons simulated (each a pack simulation with its current splits).
    feasible : bool
        The returned current was simulated feasible (every cell, every step); for the pack
        LMRG, the linear program had a solution.
    current_limit, power_capacity : float or None
        The pack LMRG's largest admissible pack current in the reference's direction and
        that times the present pack voltage (eq. 38-39; None for the MRG).
    control : {"current", "power"}
        What ``i_ref`` and ``current`` are.
    """

    beta: float
    current: float
    i_ref: float
    limiting: str | None
    limiting_cell: int | None
    n_forward_sims: int
    feasible: bool
    current_limit: float | None = None
    power_capacity: float | None = None
    control: str = "current"

    def info(self) -> dict[str, Any]:
        """The entries a governed pack adds to ``info`` (with ``control="power"``,
        ``p_ref`` and ``p_applied`` instead of ``i_ref`` and ``i_applied``; the LMRG's
        ``current_limit`` and ``power_capacity`` too)."""
        ref, applied = ("p_ref", "p_applied") if self.control == "power" else ("i_ref", "i_applied")
        info = {
            "beta": self.beta,
            ref: self.i_ref,
            applied: self.current,
            "n_forward_sims": self.n_forward_sims,
            "limiting": self.limiting or "",
            "limiting_cell": -1 if self.limiting_cell is None else self.limiting_cell,
            "governor_feasible": self.feasible,
        }
        if self.current_limit is not None:
            info["current_limit"] = self.current_limit
            info["power_capacity"] = self.power_capacity
        return info


class PackMRG:
    """Modified reference governor of a whole pack: the most limiting cell decides.

    A trial ``beta`` is feasible when the pack, simulated for the horizon at the constant
    pack current ``beta * i_ref`` (every cell, with the current split of
    :class:`~battery_env.envs.pack.PackModel` at every step), keeps every constraint of every
    cell at every step; a failed pack step is infeasible. The governor returns ``beta = 1``
    when 1 is feasible, else the bisection result (tolerance ``tol``): a ``beta`` simulated
    feasible with ``beta + tol`` or less simulated infeasible; ``beta = 0`` when nothing
    positive was feasible (``feasible`` then says whether rest is).

    With ``control="power"`` the reference is a pack power: a trial delivers ``beta`` times
    it at every step (the env's own power solve, from the previous step's pack voltage),
    and the result's ``current`` is the governed power.

    Parameters
    ----------
    env : PackEnv
        The pack (``env.unwrapped``): its model, constraints, sub-step and control.
    horizon : float
        Prediction horizon [s], a whole number of the pack's sub-steps.
    tol : float
        Resolution of ``beta``.
    max_iter : int
        Trial horizons per call at most.
    constraints : ConstraintSet, optional
        Default: the pack's.
    """

    def __init__(
        self,
        env: PackEnv,
        horizon: float = 5.0,
        tol: float = 0.005,
        max_iter: int = 25,
        constraints: Any = None,
    ) -> None:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, PackEnv):
            raise ArgumentTypeError(f"env: must be a PackEnv, got {type(env).__name__}")
        self.env = base
        self.constraints = base.constraints if constraints is None else constraints
        self.dt, self.n_steps = check_dt(base._h, horizon)
        self.horizon = self.dt * self.n_steps
        self.tol = real("tol", tol, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        self.max_iter = integer("max_iter", max_iter, lo=1)
        self._scales = margin_scales(self.constraints)

    def _trial(self, state, current, guess, v_now=None) -> tuple[bool, str | None, int | None]:
        # the generator form is the one implementation (it batches across packs too);
        # governors.batch_pack imports this module, hence the import here
        from .batch_pack import _trial_requests

        gen = _trial_requests(self, state, current, guess, v_now=v_now)
        return run_requests(gen, self.env.pack.batch)

    def reset(self) -> None:
        """Nothing to forget (the MRG keeps no memory between calls); for the wrappers."""

    def __call__(
        self,
        state: Any,
        i_ref: float,
        guess: np.ndarray | None = None,
        v_now: float | None = None,
    ):
        """Govern pack reference ``i_ref`` [A/m^2] (a power [W/m^2] with
        ``control="power"``) from the cells' ``state`` (BatchState).

        ``guess``: the last current split (the env's), to start each step's split solve;
        ``v_now``: the pack voltage at ``state``, needed with ``control="power"``.
        """
        from .batch_pack import pack_mrg_requests

        gen = pack_mrg_requests(self, state, i_ref, guess, v_now=v_now)
        return run_requests(gen, self.env.pack.batch)


def pick_pack_governor(base: Any, governor: Any, mrg: type, lmrg: type) -> Any:
    """``governor`` (``None`` or ``"mrg"``: ``mrg(base)``; ``"lmrg"``: ``lmrg(base)``; an
    instance of either class; or a factory ``f(base)`` returning one) as a governor of
    ``base``; errors name ``governor``."""
    kinds = (mrg, lmrg)
    names = f"{mrg.__name__}/{lmrg.__name__}"
    if governor is None or governor == "mrg":
        governor = mrg(base)
    elif governor == "lmrg":
        governor = lmrg(base)
    elif isinstance(governor, str):
        raise ValueError(f"governor: 'mrg', 'lmrg', a {names} or a factory, got {governor!r}")
    elif not isinstance(governor, kinds):
        if not callable(governor):
            raise ArgumentTypeError(
                f"governor: expected a {names} or a factory f(env), got {type(governor).__name__}"
            )
        governor = governor(base)
        if not isinstance(governor, kinds):
            raise ArgumentTypeError(
                f"governor: the factory returned {type(governor).__name__}, not a {names}"
            )
    if governor.env is not base:
        raise ValueError(f"governor: a {names} of another env (build it on this env)")
    return governor


def _pack_governor(base: PackEnv, governor: Any) -> Any:
    """``governor`` (``"mrg"``, ``"lmrg"``, a PackMRG / PackLMRG or a factory ``f(env)``)
    as a pack governor of ``base``."""
    from .pack_lmrg import PackLMRG

    return pick_pack_governor(base, governor, PackMRG, PackLMRG)


class GovernedPackEnv(gym.Wrapper):
    """A pack whose action is the reference of a pack governor (:class:`PackMRG` or
    :class:`~governors.pack_lmrg.PackLMRG`).

    ``step(action)``: ``ref = env.unwrapped.action_to_current(action)`` (a pack current,
    or with ``control="power"`` a pack power), the governor's current (power) is applied by
    the pack's next ``step`` (``PackEnv.apply_next``), stepped through the wrappers in
    between, so ``TimeLimit`` and the like see it; ``info`` gains ``beta``, ``i_ref``,
    ``i_applied`` (``p_ref``, ``p_applied`` with power control), ``n_forward_sims``,
    ``limiting``, ``limiting_cell`` and ``governor_feasible`` (and the LMRG's
    ``current_limit``, ``power_capacity``). The applied period is simulated again by the
    env (the MRG's trials are not reused). ``reset`` resets the governor (the LMRG's
    linearisation points) with the episode.

    The registered id ``battery_env/GovernedPack-v0`` is this wrapper around the pack,
    with the governor chosen by name: ``gym.make("battery_env/GovernedPack-v0",
    governor="lmrg", governor_kwargs={"horizon": 2.0}, n_series=2, n_parallel=2)`` equals
    ``GovernedPackEnv(gym.make("battery_env/Pack-v0", n_series=2, n_parallel=2),
    PackLMRG(env, horizon=2.0))`` bit for bit, under ``gym.make``'s ``TimeLimit`` (which
    then counts the governed steps); its ``vector_entry_point`` is
    :class:`~governors.batch_pack.GovernedPackVectorEnv` (:mod:`governors.pack_env`).

    Parameters
    ----------
    env : gymnasium.Env
        A ``battery_env/Pack-v0`` environment (``control="current"`` or ``"power"``).
    governor : {"mrg", "lmrg"}, PackMRG, PackLMRG or callable, optional
        Default ``PackMRG(env)``; ``"lmrg"``: ``PackLMRG(env)``; a factory
        ``f(env) -> PackMRG | PackLMRG`` also works.
    """

    def __init__(self, env: gym.Env, governor: Any = None) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, PackEnv):
            raise ArgumentTypeError(f"env: must be a PackEnv, got {type(base).__name__}")
        self.governor = _pack_governor(base, governor)

    def reset(self, **kwargs: Any):
        """Reset the pack and the governor."""
        out = self.env.reset(**kwargs)
        self.governor.reset()
        return out

    def step(self, action: Any):
        """Govern the action's pack current (power), then step with it."""
        base = self.env.unwrapped
        ref = base.action_to_current(action)
        v_now = base.pack.voltage(base.last_outputs)
        res = self.governor(base.state, ref, base._split, v_now)
        # through the wrapper chain (TimeLimit counts), the governed value applied exactly
        base.apply_next(res.current)
        obs, reward, terminated, truncated, info = self.env.step(action)
        info.update(res.info())
        return obs, reward, terminated, truncated, info
