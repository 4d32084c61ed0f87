"""The pack governor over N packs at once, and the governed native pack vector environment.

:class:`BatchPackMRG` is N :class:`~governors.batch.PackMRG` (the most limiting cell of each
pack decides its ``beta``) whose trial horizons are simulated together: each pack's search is
a generator of model calls (every pack step of every trial, with its current-split Newton
iterations, is a ``BatchDFN.step`` of the pack's cells), and the pack vector env's
:class:`~battery_env.envs.pack_vector.PackBatcher` answers the pending calls of all
still-searching packs with ONE batched model call per round. Each pack's search is
``PackMRG``'s (beta = 1 first, then bisection, then rest), so its result equals a single
``PackMRG``'s on the same state and reference bit for bit (tested).

:class:`GovernedPackVectorEnv` is :class:`~governors.batch.GovernedPackEnv` for the native
pack vector env ``gym.make_vec("battery_env/Pack-v0", num_envs=N)``: every pack's search and
then its governed control period run as one generator, all packs' generators driven together
on the batched model (a pack whose search ends early steps while the others still search),
and the model calls of a governed period that the governor's trial at the governed current
already made are answered from it (``reuse``). It equals a ``SyncVectorEnv`` of
``GovernedPackEnv(gym.make("battery_env/Pack-v0"))`` with the same seeds (tested, autoreset
and failing packs included). It also runs the linearised pack governor
(:class:`~governors.pack_lmrg.BatchPackLMRG`, ``governor="lmrg"``) and packs with
``control="power"`` (both governors scale the pack power then).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from battery_env._checks import ArgumentTypeError, boolean, integer
from battery_env.envs.pack import PackStepError, Requests
from battery_env.envs.pack_vector import PackVectorEnv
from battery_env.model import BatchOutputs, BatchState

from .base import MODEL_ERROR, check_reference
from .batch import PackGovernorResult, PackMRG, pick_pack_governor

__all__ = ["BatchPackMRG", "GovernedPackVectorEnv", "pack_mrg_requests"]

#: Model calls of a governor's trials and their answers, by (state id, step, currents).
Memo = dict[tuple[int, float, bytes], tuple[BatchState, tuple[BatchState, BatchOutputs]]]


def _key(req: tuple[BatchState, np.ndarray, float]) -> tuple[int, float, bytes]:
    state, currents, dt = req
    return id(state), float(dt), np.asarray(currents, dtype=np.float64).tobytes()


def _recording(gen: Requests, memo: Memo) -> Requests:
    """Drive ``gen``, recording every model call and its answer in ``memo``."""
    try:
        req = next(gen)
        while True:
            ans = yield req
            memo[_key(req)] = (req[0], ans)  # the state kept: its id stays unique
            req = gen.send(ans)
    except StopIteration as stop:
        return stop.value


def _answering(gen: Requests, memo: Memo, hits: list[int]) -> Requests:
    """Drive ``gen``, answering the model calls ``memo`` holds (the same state object, the
    same currents bit for bit, the same step) from it; ``hits[0]`` counts them."""
    try:
        req = next(gen)
        while True:
            entry = memo.get(_key(req))
            if entry is not None and entry[0] is req[0]:
                hits[0] += 1
                ans = entry[1]
            else:
                ans = yield req
            req = gen.send(ans)
    except StopIteration as stop:
        return stop.value


def _trial_requests(
    gov: PackMRG,
    state: BatchState,
    current: float,
    guess: Any,
    memo: Memo | None = None,
    record: int = 0,
    v_now: float | None = None,
) -> Requests:
    """One trial horizon of ``gov`` as a generator of model calls; returns ``(ok, limiting,
    cell)`` (``PackMRG._trial`` drives it for one pack).

    The pack steps are ``env.pack.step_requests`` with the env's sub-step, each step's
    split the next one's guess; with ``control="power"``, ``current`` is a pack power and
    each step is ``env.power_requests`` (the current that delivers it, from the previous
    step's pack voltage, ``v_now`` at ``state``: the env's own steps). The first step with
    a negative (or NaN) margin of any cell ends the trial infeasible, its limiting cell and
    constraint the smallest normalised margin; a failed pack step
    (:class:`~battery_env.envs.pack.PackStepError`) is infeasible with ``"model_error"``
    and the failing cell. The model calls of the first ``record`` pack steps go into
    ``memo``.
    """
    env = gov.env
    cs = gov.constraints
    power = env.control == "power"
    try:
        for k in range(gov.n_steps):
            if power:
                gen = _stepped(env.power_requests(state, current, v_now, guess))
            else:
                gen = env.pack.step_requests(state, current, env._h, guess)
            if memo is not None and k < record:
                gen = _recording(gen, memo)
            state, out, guess = yield from gen
            if power:
                v_now = env.pack.voltage(out)
            M = cs.margins_batch(out)
            M = np.where(np.isnan(M), -np.inf, M)
            if (M < 0.0).any():
                cell, j = np.unravel_index(np.argmin(M / gov._scales), M.shape)
                return False, cs.names[int(j)], int(cell)
    except PackStepError as err:
        return False, MODEL_ERROR, err.cell
    return True, None, None


def _stepped(gen: Requests) -> Requests:
    """``PackEnv.power_requests`` returning its step only (as ``step_requests`` does)."""
    _, step = yield from gen
    return step


def pack_mrg_requests(
    gov: PackMRG,
    state: BatchState,
    i_ref: float,
    guess: np.ndarray | None = None,
    memo: Memo | None = None,
    record: int = 0,
    v_now: float | None = None,
) -> Requests:
    """``gov(state, i_ref, guess)`` as a generator of model calls.

    Parameters
    ----------
    gov : PackMRG
        The pack's governor.
    state : BatchState
        The pack's cells' state.
    i_ref : float
        The pack reference current [A/m^2]; with ``control="power"`` the pack power
        [W/m^2] (the trials then deliver ``beta`` times it).
    guess : ndarray, optional
        The last current split (the env's ``_split``).
    memo : dict, optional
        Receives the model calls (and their answers) of the first ``record`` pack steps of
        every trial: the env's control period at the governed current makes the same calls
        (see :class:`GovernedPackVectorEnv`'s ``reuse``).
    record : int, default 0
        Pack steps per trial recorded in ``memo``.
    v_now : float, optional
        The pack voltage at ``state`` (``env.pack.voltage(env.last_outputs)``): needed with
        ``control="power"`` (the first guess of each trial's current, as the env's step).

    Returns
    -------
    Requests
        A generator that yields the ``(state, cell currents, dt)`` model calls of the
        search, is sent each call's ``(BatchState, BatchOutputs)``, and returns the
        :class:`~governors.batch.PackGovernorResult` that ``gov`` returns (same trials in
        the same order: ``beta = 1``, bisection to ``tol`` within ``max_iter`` trials, then
        rest when nothing positive was feasible). Drive it with
        :func:`battery_env.envs.pack.run_requests` (one pack) or a
        :class:`~battery_env.envs.pack_vector.PackBatcher` (many).
    """
    i_ref = check_reference(i_ref)
    ctl = gov.env.control
    if ctl == "power":
        if v_now is None or not (isinstance(v_now, int | float) and v_now > 0.0):
            raise ValueError(
                f"v_now: the pack voltage at the state (> 0) is needed with control='power', "
                f"got {v_now!r}"
            )
        v_now = float(v_now)
    args = (guess, memo, record, v_now)
    ok, lim, cell = yield from _trial_requests(gov, state, i_ref, *args)
    n = 1
    if ok:
        return PackGovernorResult(1.0, i_ref, i_ref, None, None, n, True, control=ctl)
    lo, hi, found = 0.0, 1.0, False
    while hi - lo > gov.tol and n < gov.max_iter:
        t = 0.5 * (lo + hi)
        ok, lim_t, cell_t = yield from _trial_requests(gov, state, t * i_ref, *args)
        n += 1
        if ok:
            lo, found = t, True
        else:
            hi, lim, cell = t, lim_t, cell_t
    if found:
        return PackGovernorResult(lo, lo * i_ref, i_ref, lim, cell, n, True, control=ctl)
    ok0, _, _ = yield from _trial_requests(gov, state, 0.0 * i_ref, *args)
    return PackGovernorResult(0.0, 0.0 * i_ref, i_ref, lim, cell, n + 1, ok0, control=ctl)


def _pack_env(env: Any, what: str = "env") -> PackVectorEnv:
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, PackVectorEnv):
        raise ArgumentTypeError(
            f"{what}: must be a battery_env PackVectorEnv (gym.make_vec('battery_env/Pack-v0', "
            f"num_envs=N)), got {type(env).__name__}"
        )
    return base


class BatchPackMRG:
    """N pack governors (:class:`~governors.batch.PackMRG`) whose trials run batched.

    Each pack gets its own ``beta`` by ``PackMRG``'s search: the pack is simulated for the
    horizon at the constant pack current ``beta * i_ref`` (every cell, the current split at
    every step), ``beta = 1`` when that keeps every constraint of every cell, else bisection
    to ``tol``; the most limiting cell decides, and a failed pack step (a cell's model
    error, no current split) is infeasible for that pack only. The trials of all packs
    still searching are simulated together: every round, the next model call of each pack
    (a sub-step or a split iteration of its current trial) goes into one call of the pack
    vector env's batched model. Results equal N single ``PackMRG`` calls bit for bit.

    Parameters
    ----------
    env : PackVectorEnv
        The native pack vector env (``gym.make_vec("battery_env/Pack-v0", num_envs=N)``)
        whose packs are governed; its batched model simulates the trials.
    horizon : float, default 5.0
        Prediction horizon [s], a whole number of the packs' sub-steps.
    tol : float, default 0.005
        Resolution of ``beta``.
    max_iter : int, default 25
        Trial horizons per pack and call at most.
    constraints : ConstraintSet, optional
        Default: each pack's own.

    Attributes
    ----------
    governors : list of PackMRG
        Pack ``k``'s governor (its settings; ``PackMRG`` keeps no memory between calls).
    n_packs : int
        Number of packs N.
    n_calls : int
        Batched model calls of the last call (rounds: the most model calls any pack's
        search made).

    Examples
    --------
    >>> import gymnasium as gym
    >>> import battery_env
    >>> venv = gym.make_vec("battery_env/Pack-v0", num_envs=2, n_series=1, n_parallel=2)
    >>> _ = venv.reset(seed=0)
    >>> gov = BatchPackMRG(venv)
    >>> states = [e.state for e in venv.envs]
    >>> res = gov(states, [-10 * e.one_c for e in venv.envs])  # 10C charge: cut
    >>> [(r.beta < 1.0, r.feasible, r.limiting_cell in (0, 1)) for r in res]
    [(True, True, True), (True, True, True)]
    """

    def __init__(
        self,
        env: Any,
        horizon: float = 5.0,
        tol: float = 0.005,
        max_iter: int = 25,
        constraints: Any = None,
    ) -> None:
        base = _pack_env(env)
        self.env = base
        self.governors = [PackMRG(e, horizon, tol, max_iter, constraints) for e in base.envs]
        g0 = self.governors[0]
        self.n_packs = base.num_envs
        self.constraints = g0.constraints
        self.dt, self.n_steps, self.horizon = g0.dt, g0.n_steps, g0.horizon
        self.tol, self.max_iter = g0.tol, g0.max_iter
        self.n_calls = 0

    def requests(
        self,
        pack: int,
        state: BatchState,
        i_ref: float,
        guess: np.ndarray | None = None,
        memo: Memo | None = None,
        record: int = 0,
        v_now: float | None = None,
    ) -> Requests:
        """Pack ``pack``'s governor call as a generator of model calls
        (:func:`pack_mrg_requests` of its :class:`~governors.batch.PackMRG`)."""
        return pack_mrg_requests(self.governors[pack], state, i_ref, guess, memo, record, v_now)

    def reset(self, packs: Iterable[int] | None = None) -> None:
        """Nothing to forget (the pack MRG keeps no memory); for the wrappers."""

    def __call__(
        self,
        states: Sequence[BatchState],
        i_refs: Sequence[float],
        guesses: Sequence[np.ndarray | None] | None = None,
        packs: Iterable[int] | None = None,
        v_now: Sequence[float] | None = None,
    ) -> list[PackGovernorResult]:
        """Govern reference ``i_refs[j]`` from ``states[j]`` for pack ``packs[j]``.

        Parameters
        ----------
        states : sequence of BatchState
            One state of a pack's cells per governed pack (made by the packs' batch, e.g.
            ``env.envs[k].state``).
        i_refs : sequence of float
            Their pack reference currents [A/m^2].
        guesses : sequence of ndarray or None, optional
            Their last current splits (``env.envs[k]._split``), as ``PackMRG``'s ``guess``.
        packs : iterable of int, optional
            Which packs these are (distinct); default all, in order.
        v_now : sequence of float, optional
            Their pack voltages (``env.envs[k].pack.voltage(env.envs[k].last_outputs)``),
            needed with ``control="power"``.

        Returns
        -------
        list of PackGovernorResult
            Per pack, what its ``PackMRG`` returns.

        Raises
        ------
        TypeError, ValueError
            Bad ``packs``, a count that does not match, a non-finite reference or a state
            the packs' batch did not make (nothing is simulated then).
        """
        n = self.n_packs
        states = list(states)
        if packs is None:
            idx = list(range(n))
        else:
            idx = [integer("packs", k, lo=0, hi=n - 1) for k in packs]
            if len(set(idx)) != len(idx):
                raise ValueError(f"packs: indices must be distinct, got {idx}")
        refs = [check_reference(r) for r in i_refs]
        gs = [None] * len(idx) if guesses is None else list(guesses)
        vs = [None] * len(idx) if v_now is None else list(v_now)
        for name, seq in (("states", states), ("i_refs", refs), ("guesses", gs), ("v_now", vs)):
            if len(seq) != len(idx):
                raise ValueError(f"{name}: {len(seq)} given for {len(idx)} packs")
        small = self.env.batcher.small
        for s in states:
            small.check_state(s, "states")
        gens = {
            k: self.requests(k, s, r, g, v_now=v)
            for k, s, r, g, v in zip(idx, states, refs, gs, vs, strict=True)
        }
        batcher = self.env.batcher
        calls = batcher.n_calls
        results = batcher.run(gens)
        self.n_calls = batcher.n_calls - calls
        return [results[k] for k in idx]

    def __repr__(self) -> str:
        g = self.governors[0]
        return (
            f"BatchPackMRG(n_packs={self.n_packs}, horizon={g.horizon:g}, tol={g.tol:g}, "
            f"max_iter={g.max_iter})"
        )


class GovernedPackVectorEnv(gym.vector.VectorWrapper):
    """N governed packs on one batched model: :class:`~governors.batch.GovernedPackEnv`,
    vectorised.

    The action of each pack is its reference: ``i_ref = envs[k].action_to_current(a_k)``
    (a pack power with ``control="power"``). Each pack's :class:`BatchPackMRG` search and
    then its control period at the governed pack current (clipped to ``current_range``; the
    governed power, clipped to ``power_range``) run as one generator of model calls; the
    packs' generators are driven together, one batched model call per round over all packs
    (a pack whose search ended steps while others still search). With the linearised
    :class:`~governors.pack_lmrg.BatchPackLMRG` (``governor="lmrg"``) every cell of every
    governed pack is predicted in one compiled call first (no trials), then the periods run.
    ``info`` gains, in Gymnasium's vector convention (an array per key and a ``_key`` mask
    of the packs that stepped), ``beta``, ``i_ref``, ``i_applied`` (``p_ref``,
    ``p_applied`` with power control), ``n_forward_sims``, ``limiting`` (``""`` when
    ``beta == 1``, ``"model_error"`` when only failed pack steps were seen),
    ``limiting_cell`` (``-1``: none) and ``governor_feasible`` (and the LMRG's
    ``current_limit``, ``power_capacity``). Everything else is the pack vector env's:
    ``NEXT_STEP`` autoreset (a pack that autoresets is not governed in that step, and its
    governor is reset), packs that fail end their episode alone, ``reset(seed=s)`` seeds
    pack ``k`` with ``s + k``.

    The trajectories (observations, rewards, flags, the info with the governor's entries)
    equal those of ``SyncVectorEnv`` of ``GovernedPackEnv(gym.make("battery_env/Pack-v0",
    ...), PackMRG or PackLMRG)`` with the same seeds and actions, bit for bit (tested, both
    governors, current and power control), up to ``max_episode_steps``: the pack vector
    env truncates there (``gym.make_vec`` passes the id's 3600), while ``GovernedPackEnv``
    steps the bare pack below ``gym.make``'s ``TimeLimit``, which then never counts.

    ``gym.make_vec("battery_env/GovernedPack-v0", num_envs=N, governor="lmrg", ...)`` (the
    registered governed pack, :mod:`governors.pack_env`) builds it on a new pack vector env.

    Parameters
    ----------
    env : PackVectorEnv
        ``gym.make_vec("battery_env/Pack-v0", num_envs=N, ...)``, not wrapped (the governed
        step drives its batched model directly; wrap the governed env instead).
    governor : {"mrg", "lmrg"}, BatchPackMRG, BatchPackLMRG or callable, optional
        A batched pack governor of ``env``, or a factory ``f(env)`` of one (e.g.
        ``functools.partial(BatchPackMRG, horizon=10.0)``); default ``BatchPackMRG(env)``
        (``GovernedPackEnv``'s default ``PackMRG``: horizon 5 s, tol 0.005); ``"lmrg"``:
        ``BatchPackLMRG(env)``.
    reuse : bool, default True
        Answer the model calls of each governed period from the MRG's trial at the
        governed current where they are the same calls (the same state, the same cell
        currents bit for bit, the same step: the trial's first pack steps, when the
        governor's horizon covers the period), instead of simulating them again
        (``GovernedPackEnv`` simulates them again; the results are the same objects, so
        the trajectories are the same either way). The LMRG has no trials to reuse.

    Attributes
    ----------
    governor : BatchPackMRG or BatchPackLMRG
        The governors of the packs.
    n_reused : ndarray of int
        Per pack, the model calls of its last period answered from the governor's trials
        (``reuse``); ``governor.n_calls`` counts the batched calls of the last step (the
        LMRG's: its one prediction call).

    Raises
    ------
    TypeError
        ``env`` is not a pack vector env, or ``governor`` not a batched pack governor
        (factory).
    ValueError
        ``env`` is wrapped, ``governor`` is an unknown name or governs another env.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import numpy as np
    >>> import battery_env
    >>> venv = gym.make_vec("battery_env/Pack-v0", num_envs=4, n_series=2, n_parallel=2)
    >>> env = GovernedPackVectorEnv(venv)
    >>> _ = env.reset(seed=0)
    >>> obs, reward, term, trunc, info = env.step(np.full((4, 1), -1.0, np.float32))
    >>> info["beta"].shape, info["limiting_cell"].dtype.kind
    ((4,), 'i')
    """

    def __init__(
        self,
        env: Any,
        governor: BatchPackMRG | Callable[[PackVectorEnv], BatchPackMRG] | None = None,
        *,
        reuse: bool = True,
    ) -> None:
        base = _pack_env(env)
        if env is not base:
            raise ValueError(
                f"env: must be the PackVectorEnv itself, got it wrapped in {type(env).__name__} "
                "(the governed step drives its batched model; wrap GovernedPackVectorEnv instead)"
            )
        super().__init__(env)
        from .pack_lmrg import BatchPackLMRG

        governor = pick_pack_governor(base, governor, BatchPackMRG, BatchPackLMRG)
        self.governor = governor
        self._linear = isinstance(governor, BatchPackLMRG)
        self.reuse = boolean("reuse", reuse)
        self.n_reused = np.zeros(base.num_envs, dtype=np.int64)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None):
        """Reset the packs (all, or ``options["reset_mask"]``) and their governors."""
        mask = None if options is None else options.get("reset_mask")
        out = self.env.reset(seed=seed, options=options)
        self.governor.reset(None if mask is None else np.flatnonzero(np.asarray(mask)).tolist())
        return out

    def _governed(self, k: int, ref: float, res: PackGovernorResult | None = None) -> Requests:
        """Pack ``k``'s search (unless its result ``res`` is given), then its period at the
        governed current or power (one generator)."""
        env = self.env.unwrapped.envs[k]
        memo: Memo | None = {} if self.reuse and res is None else None
        if res is None:
            v = env.pack.voltage(env.last_outputs) if env.control == "power" else None
            res = yield from self.governor.requests(
                k, env.state, ref, env._split, memo, env.substeps, v
            )
        c = float(res.current)
        if env.control == "power":
            lo, hi = env.power_range
            step = env.step_requests(None, min(max(c, lo), hi))
        else:
            lo, hi = env.current_range
            step = env.step_requests(min(max(c, lo), hi), None)
        if memo is None:
            return res, (yield from step)
        hits = [0]
        out = yield from _answering(step, memo, hits)
        self.n_reused[k] = hits[0]
        return res, out

    def step(self, actions: Any):
        """Treat each row of ``actions`` as its pack's reference; step with the governed ones.

        Raises
        ------
        ValueError
            ``actions`` is not an array of shape ``(num_envs, 1)``, or an action is not
            finite (nothing is stepped then).
        """
        base: PackVectorEnv = self.env.unwrapped
        a = base._checked_actions(actions)
        envs = base.envs
        run = [k for k in range(base.num_envs) if not base._autoreset[k]]
        refs = {k: envs[k].action_to_current(a[k]) for k in run}  # all checked first
        resetting = [k for k in range(base.num_envs) if base._autoreset[k]]
        if resetting:  # their episodes start afresh (GovernedPackEnv.reset in a sync env)
            self.governor.reset(resetting)
        if self._linear:  # every pack's cells predicted in one compiled call, then the steps
            states = [envs[k].state for k in run]
            lin = self.governor(states, [refs[k] for k in run], packs=run)  # [] if none
            gens = {k: self._governed(k, refs[k], r) for k, r in zip(run, lin, strict=True)}
        else:
            gens = {k: self._governed(k, refs[k]) for k in run}
        self.n_reused[:] = 0
        calls = base.batcher.n_calls
        done = base.batcher.run(gens)
        if not self._linear:
            self.governor.n_calls = base.batcher.n_calls - calls
        results = {}
        for k, (res, (obs, r, te, tr, info)) in done.items():
            info.update(res.info())
            results[k] = (obs, r, te, base._count_step(k, tr), info)
        return base._finish_step(results)

    def __repr__(self) -> str:
        return f"GovernedPackVectorEnv({self.env!r}, {self.governor!r}, reuse={self.reuse})"
