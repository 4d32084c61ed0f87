"""The linearised modified reference governor of a pack: every cell linearised, one program.

:class:`PackLMRG` is the :class:`~governors.LMRG` of a whole pack
(:class:`~battery_env.envs.PackEnv`): each cell is linearised at its own state (its own
parameters, :class:`~governors.batch_lmrg.BatchLMRG` on the pack's batched model: one
compiled call for all cells), which gives each cell's outputs at the checked times of the
horizon as affine functions of a constant cell current, ``y_k(t_j) = P_k(t_j) + Q_k(t_j)
i_k``. The pack connects them:

* **series**: every group carries the pack current ``I``;
* **parallel**: the cells of a group share one terminal voltage and their currents add up
  to ``I``. As :class:`~battery_env.envs.pack.PackModel` splits the current so that the
  cells end each step at the same voltage, the governor splits it so that the cells'
  *predicted* voltages agree at each checked time ``t_j``: with ``r_k = -dV_k/di_k`` (the
  voltage row of ``Q_k(t_j)``, > 0), ``i_k = a_k + b_k I``, ``b_k = (1/r_k) / sum_g 1/r``,
  ``a_k = (V_k^0 - Vbar_g) / r_k`` with ``V_k^0`` the voltage row of ``P_k(t_j)`` and
  ``Vbar_g`` its ``1/r``-weighted mean over the group (the balancing currents at ``I = 0``).

So every output of every cell is affine in the pack current, ``y_k(t_j) = P_k + Q_k a_k +
Q_k b_k I``, and each constraint of each cell at each checked time is one row of the LMRG's
1-D linear program (:func:`~governors.lmrg.solve_beta_lp`): the most limiting cell decides
``beta``, and the limiting row names the cell (``limiting_cell``) and the constraint. A
``1s1p`` pack is its cell: the result equals the single LMRG's on that cell bit for bit.

The split holds constant over the horizon in the prediction, while the pack model re-splits
every step: a modelling approximation of the same order as the linearisation (the governed
packs of the tests stay within 2 mV of the voltage and plating limits).

**Power control** (``control="power"``): the reference is a pack power ``P_ref``; the
pack delivers ``beta P_ref`` with its own solve for the current, so the governed power must
not ask for more current than the program admits, ``|I_lim|``. The governor converts with a
voltage estimate ``V_est`` that does not exceed the pack's voltage at that current: in
discharge the predicted pack voltage over the first step, affine in ``I``
(``V(I) = A + B I``, the sum over groups of their common voltage; the tangent of the
convex discharge curve lies below it), in charge ``min(A, V_now)`` (the voltage at zero
current after one step or the present one; charging raises the voltage above them). The
reference current is ``I_ref`` with ``V_est(I_ref) I_ref = P_ref`` (discharge: the root of
the quadratic nearest ``P_ref / A``, the current of the largest power past it), the program
gives ``beta_I`` for it and ``beta = V_est(beta_I I_ref) beta_I I_ref / P_ref``.

:class:`BatchPackLMRG` is N of them over the packs of a native pack vector env: every cell
of every governed pack linearised in ONE compiled call; equal to N single ones.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from battery_env._checks import ArgumentTypeError, integer, real
from battery_env.envs.pack import PackEnv
from battery_env.model import BatchDFN, BatchState

from .base import MODEL_ERROR, check_reference
from .batch import PackGovernorResult
from .batch_lmrg import BatchLMRG
from .lmrg import LMRG, solve_beta_lp

__all__ = ["BatchPackLMRG", "PackLMRG", "pack_program", "parallel_split"]


def _pack_base(env: Any) -> PackEnv:
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, PackEnv):
        raise ArgumentTypeError(f"env: must be a PackEnv, got {type(env).__name__}")
    return base


def parallel_split(
    Pv: np.ndarray, Qv: np.ndarray, n_series: int, n_parallel: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """The predicted split ``i_k = a_k + b_k I`` of the pack current among parallel cells.

    Parameters
    ----------
    Pv, Qv : ndarray, shape (n_cells, n_checks)
        The cells' predicted voltages ``V_k = Pv_k + Qv_k i_k`` at the checked times.
    n_series, n_parallel : int
        The configuration.

    Returns
    -------
    a, b : ndarray, shape (n_cells, n_checks)
        At each checked time, the constant cell currents under which the cells of a group
        end at one voltage: ``b_k = (1/r_k) / sum_group 1/r``, ``a_k = (Pv_k - Vbar) / r_k``
        with ``r_k = -Qv_k`` and ``Vbar`` the ``1/r``-weighted group mean of ``Pv``; ``a``
        sums to 0 and ``b`` to 1 over every group.
    bad : int
        The first cell whose ``r_k`` is not a positive finite number (no split), or -1.
    """
    N, nt = Pv.shape
    S, Pn = n_series, n_parallel
    r = -Qv.reshape(S, Pn, nt)
    good = np.isfinite(r) & (r > 0.0)
    if not good.all():
        return np.zeros((N, nt)), np.zeros((N, nt)), int(np.flatnonzero(~good.all(axis=2))[0])
    g = 1.0 / r
    gsum = g.sum(axis=1, keepdims=True)
    vbar = (Pv.reshape(S, Pn, nt) * g).sum(axis=1, keepdims=True) / gsum
    a = ((Pv.reshape(S, Pn, nt) - vbar) * g).reshape(N, nt)  # the balancing currents at I = 0
    b = (g / gsum).reshape(N, nt)  # the share of the pack current
    return a, b, -1


def pack_program(
    govs: Sequence[LMRG],
    n_series: int,
    n_parallel: int,
    P: np.ndarray,
    Q: np.ndarray,
    v_now: np.ndarray,
    ok: np.ndarray,
    ref: float,
    one_c: float,
    control: str = "current",
) -> PackGovernorResult:
    """The pack's linear program from its cells' predictions, and its result.

    Parameters
    ----------
    govs : sequence of LMRG
        The cells' governors (constraint signs and limits, output rows), in pack order.
    n_series, n_parallel : int
        The configuration (cell ``g * n_parallel + p`` is cell ``p`` of group ``g``).
    P, Q : ndarray, shape (n_cells, n_checks, n_outputs)
        The cells' predictions ``y = P + Q i`` (:meth:`BatchLMRG.predict`).
    v_now : ndarray, shape (n_cells,)
        Their linearised present voltages.
    ok : ndarray of bool, shape (n_cells,)
        Cells with a linear model.
    ref : float
        The pack reference: current [A/m^2] or, with ``control="power"``, power [W/m^2].
    one_c : float
        The pack's 1C [A/m^2] (the direction of the limits at rest).
    control : {"current", "power"}

    Returns
    -------
    PackGovernorResult
        See the module docstring; ``n_forward_sims = 0``.
    """
    return _pack_program(govs, n_series, n_parallel, P, Q, v_now, ok, ref, one_c, control)[0]


def _pack_program(
    govs: Sequence[LMRG],
    n_series: int,
    n_parallel: int,
    P: np.ndarray,
    Q: np.ndarray,
    v_now: np.ndarray,
    ok: np.ndarray,
    ref: float,
    one_c: float,
    control: str = "current",
) -> tuple[PackGovernorResult, float]:
    """:func:`pack_program` and the governed pack current (with power control the current
    of the governed power on the governor's voltage estimate; NaN without a model)."""
    g0 = govs[0]
    nc = len(g0.constraints)
    iv = g0._iv
    S, Pn = n_series, n_parallel
    N, nt, _ = P.shape
    fail = 0.0 * ref
    if not ok.all():
        cell = int(np.flatnonzero(~ok)[0])
        res = PackGovernorResult(0.0, fail, ref, MODEL_ERROR, cell, 0, False, 0.0, 0.0, control)
        return res, math.nan
    if Pn == 1:  # series only: every cell carries the pack current
        Pp, Qp = P, Q
    else:
        a, b, bad = parallel_split(P[:, :, iv], Q[:, :, iv], S, Pn)
        if bad >= 0:
            res = PackGovernorResult(0.0, fail, ref, MODEL_ERROR, bad, 0, False, 0.0, 0.0, control)
            return res, math.nan
        Pp = P + Q * a[:, :, None]
        Qp = Q * b[:, :, None]
    v_pack = float(v_now.reshape(S, Pn).mean(axis=1).sum())
    if control == "power":
        # V(I) = A + B I over the first step (the groups' common voltages, summed)
        A = float(Pp[:, 0, iv].reshape(S, Pn).mean(axis=1).sum())
        B = float(Qp[:, 0, iv].reshape(S, Pn).mean(axis=1).sum())
        v_charge = min(A, v_pack)
        i_ref = _power_to_current(ref, A, B, v_charge)
        if not math.isfinite(i_ref):
            res = PackGovernorResult(0.0, fail, ref, MODEL_ERROR, None, 0, False, 0.0, 0.0, control)
            return res, math.nan
    else:
        i_ref = ref
    i_dir = i_ref if i_ref != 0.0 else one_c
    s, sel = g0._signs, g0._sel
    lim = np.array([gv.constraints.limits for gv in govs])  # (N, n_constraints)
    F = (-s * Qp[:, :, sel] * i_dir).ravel()  # rows: cell, then time, then constraint
    G = (s * (Pp[:, :, sel] - lim[:, None, :])).ravel()
    sol = solve_beta_lp(F, G)
    lim_cur = i_dir * max(sol.upper, 0.0) if sol.feasible else 0.0
    p_cap = lim_cur * v_pack
    names = g0.constraints.names
    if i_ref == 0.0:
        beta = 1.0
        feasible = bool(np.all(G >= 0.0))
        row = None if feasible else int(np.argmin(np.nan_to_num(G, nan=-np.inf)))
    else:
        beta, feasible = sol.beta, sol.feasible
        row = None if sol.limiting is None or (feasible and beta >= 1.0) else sol.limiting
    limiting = None if row is None else names[row % nc]
    cell = None if row is None else row // (nt * nc)
    i_gov = beta * i_ref
    if control == "power" and ref != 0.0 and beta < 1.0:
        v_gov = A + B * i_gov if i_ref > 0.0 else v_charge
        beta = min(max(v_gov * i_gov / ref, 0.0), 1.0)
    res = PackGovernorResult(
        beta=float(beta),
        current=float(beta) * ref,
        i_ref=ref,
        limiting=limiting,
        limiting_cell=cell,
        n_forward_sims=0,
        feasible=feasible,
        current_limit=float(lim_cur),
        power_capacity=float(p_cap),
        control=control,
    )
    return res, float(i_gov)


def _power_to_current(power: float, A: float, B: float, v_charge: float) -> float:
    """The pack current of pack power ``power`` on the governor's voltage estimate.

    Discharge (``power > 0``): the root of ``(A + B I) I = power`` nearest ``power / A``
    (``B < 0``; past the largest deliverable power, the current of that power). Charge:
    ``power / v_charge``.
    """
    if power == 0.0:
        return 0.0
    if power < 0.0:
        return power / v_charge
    disc = A * A + 4.0 * B * power
    if disc < 0.0:  # beyond the peak of V I: the peak's current
        return -A / (2.0 * B) if B != 0.0 else math.nan
    return 2.0 * power / (A + math.sqrt(disc))


def _cell_governors(
    batch: BatchDFN,
    h: float,
    own_constraints: Any,
    constraints: Any,
    horizon: float,
    threads: int | None,
    relinearize: float | None,
    kwargs: dict[str, Any],
    owner: str,
) -> tuple[BatchLMRG, float | None]:
    """The checked options of :class:`PackLMRG` and :class:`BatchPackLMRG` (one place):
    the cells' :class:`BatchLMRG` on ``batch`` with sub-step ``h`` and the re-linearisation
    threshold. ``owner`` names who sets ``dt`` and ``n_cells`` in the error."""
    for bad in ("dt", "n_cells"):
        if bad in kwargs:
            raise TypeError(f"{bad}: set by {owner} (the sub-step, the cells)")
    if relinearize is not None:
        relinearize = real("relinearize", relinearize, lo=0.0)
    cs = own_constraints if constraints is None else constraints
    cells = BatchLMRG(batch, threads=threads, constraints=cs, horizon=horizon, dt=h, **kwargs)
    return cells, relinearize


def _lin_pack_current(govs: Sequence[LMRG], states: Sequence[Any], n_series: int) -> float:
    """The pack current at the cells' coming linearisation points (before a prediction
    moves their memory on): each group's cell currents summed, averaged over the groups."""
    cur = [g._lin_point(s).current for g, s in zip(govs, states, strict=True)]
    return float(np.asarray(cur, dtype=float).reshape(n_series, -1).sum(axis=1).mean())


def _wants_relinearization(
    res: PackGovernorResult, i_gov: float, i_lin: float, one_c: float, relinearize: float | None
) -> bool:
    """Whether the governed pack current ``i_gov`` is more than ``relinearize`` C away from
    the linearisation point's ``i_lin`` (a usable, feasible, nonzero first answer)."""
    return (
        relinearize is not None
        and res.feasible
        and res.limiting != MODEL_ERROR
        and res.i_ref != 0.0
        and math.isfinite(i_gov)
        and i_gov != 0.0
        and abs(i_gov - i_lin) > relinearize * abs(one_c)
    )


def _trial_currents(
    P: np.ndarray, Q: np.ndarray, iv: int, n_series: int, n_parallel: int, i_pack: float
) -> np.ndarray:
    """The cell currents of pack current ``i_pack`` over the first sub-step: the predicted
    split (:func:`parallel_split` at the first checked time), every cell ``i_pack`` in
    series."""
    if n_parallel == 1:
        return np.full(P.shape[0], i_pack)
    a, b, _ = parallel_split(P[:, :1, iv], Q[:, :1, iv], n_series, n_parallel)
    return a[:, 0] + b[:, 0] * i_pack


def _trial_usable(out: Any) -> bool:
    """Every cell of a trial sub-step stepped, with a positive voltage."""
    return bool(not out.failed.any() and (out.voltage > 0.0).all())


def _second_answer(first: PackGovernorResult, second: PackGovernorResult) -> PackGovernorResult:
    """The re-linearised answer if its program has a solution, else the first one."""
    return second if second.feasible and second.limiting != MODEL_ERROR else first


class PackLMRG:
    """The linearised reference governor of a pack: the most limiting cell decides.

    Parameters
    ----------
    env : PackEnv
        The pack (``env.unwrapped``): its batched model (every cell its own parameters),
        constraints, sub-step and control (``"current"`` or ``"power"``).
    horizon : float, default 5.0
        Prediction horizon [s], a whole number of the pack's sub-steps.
    constraints : ConstraintSet, optional
        Default: the pack's.
    threads : int, optional
        Threads of the cells' batched prediction (:class:`BatchLMRG`).
    relinearize : float or None, default 0.25
        Re-linearise once when the governed pack current is more than this many C (of the
        pack's 1C) away from the current of the cells' linearisation points; None: never
        (the paper's LMRG, and a ``1s1p`` pack then is its cell's :class:`~governors.LMRG`
        bit for bit). See Notes.
    **kwargs
        :class:`~governors.LMRG` options common to the cells (``linearize_at``, ``check``,
        ``drift``, ``expm``, ``tol``).

    Attributes
    ----------
    cells : BatchLMRG
        The cells' governors (their linearisation points).
    n_relinearized : int
        Calls so far that re-linearised.

    Notes
    -----
    **Re-linearisation.** The cells are linearised at their previous (or present) state,
    i.e. at the current they last carried. After rest, or any large change of the current,
    that point is far from the current the governor is about to allow, and a linear model
    of the Butler-Volmer kinetics at zero current over-predicts the overpotentials at high
    current: the first governed step of a 12C charge of a 2s2p pack from rest got
    ``beta = 0.37`` where the warm LMRG a few steps later allows 0.68 and the pack MRG
    0.63. So, when the first program's pack current ``I_1 = beta_1 I_ref`` lies more than
    ``relinearize`` C from the linearisation point's pack current, the cells are stepped
    one sub-step at ``I_1`` (one batched model call; the split of the first program's
    prediction), linearised at those states (each a consistent state of the DAE at its
    share of ``I_1``; their offset from the present state enters as the affine term, as
    with the paper's previous-state point) and the program is solved again; its answer is
    taken when it has a solution (else the first one, also when the trial sub-step fails).
    The default threshold, 0.25C, also catches the warm LMRG's steps right after such a
    jump (with 1C, one of them overshot the plating limit by 0.3 mV in that 12C charge).
    As the tangent of the concave overpotential-current curve at ``I_1 < I`` still lies
    above the curve at ``I``, the second answer stays on the cautious side of the linear
    fixed point (the same 12C step: 0.69; iterating further would give 0.745, above the
    MRG's 0.63). The trial is one sub-step, not a horizon: ``n_forward_sims`` stays 0.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import battery_env
    >>> env = gym.make("battery_env/Pack-v0", n_series=2, n_parallel=2).unwrapped
    >>> _ = env.reset(seed=0)
    >>> res = PackLMRG(env)(env.state, -10 * env.one_c)  # 10C charge: cut
    >>> res.beta < 1.0, res.feasible, res.limiting_cell in range(4)
    (True, True, True)
    """

    def __init__(
        self,
        env: Any,
        horizon: float = 5.0,
        constraints: Any = None,
        threads: int | None = None,
        relinearize: float | None = 0.25,
        **kwargs: Any,
    ) -> None:
        base = _pack_base(env)
        self.env = base
        self.cells, self.relinearize = _cell_governors(
            base.batch, base._h, base.constraints, constraints, horizon, threads, relinearize,
            kwargs, "the pack",
        )  # fmt: skip
        self.constraints = self.cells.constraints
        self.dt, self.n_steps, self.horizon = self.cells.dt, self.cells.n_steps, self.cells.horizon
        self.n_relinearized = 0

    def reset(self) -> None:
        """Forget the cells' linearisation points (at the start of an episode)."""
        self.cells.reset()

    def __call__(
        self,
        state: BatchState,
        ref: float,
        guess: np.ndarray | None = None,
        v_now: float | None = None,
    ) -> PackGovernorResult:
        """Govern the pack reference ``ref`` (current [A/m^2], or power [W/m^2] with
        ``control="power"``) from the cells' ``state``.

        ``guess`` and ``v_now`` (the split and pack voltage the MRG's trials start from) are
        accepted for :class:`~governors.batch.PackMRG`'s interface and not needed.
        """
        env = self.env
        state = env.batch.check_state(state, "state")
        ref = check_reference(ref)
        S, Pn = env.n_series, env.n_parallel
        states = env.batch._row_states(state, range(env.n_cells))
        govs = self.cells.governors
        i_lin = _lin_pack_current(govs, states, S)
        P, Q, vn, ok = self.cells.predict(states)
        args = (S, Pn)
        res, i_gov = _pack_program(govs, *args, P, Q, vn, ok, ref, env.one_c, env.control)
        if not _wants_relinearization(res, i_gov, i_lin, env.one_c, self.relinearize):
            return res
        cur = _trial_currents(P, Q, govs[0]._iv, S, Pn, i_gov)
        bs, out = env.batch.step(state, cur, env._h)
        if not _trial_usable(out):
            return res
        self.n_relinearized += 1
        lin = env.batch._row_states(bs, range(env.n_cells))
        P, Q, vn, ok = self.cells.predict(states, lin_states=lin)
        res2, _ = _pack_program(govs, *args, P, Q, vn, ok, ref, env.one_c, env.control)
        return _second_answer(res, res2)

    def __repr__(self) -> str:
        return (
            f"PackLMRG({self.env!r}, {self.cells.governors[0]!r}, relinearize={self.relinearize})"
        )


class BatchPackLMRG:
    """N :class:`PackLMRG` over the packs of a native pack vector env, predicted together.

    Every cell of every governed pack is linearised and predicted in one compiled call
    (:class:`BatchLMRG` over the cells of all packs, each with its parameters); each pack's
    program is then :func:`pack_program`. The packs that re-linearise (``relinearize``, see
    :class:`PackLMRG`) take their trial sub-steps in one batched model call and their second
    prediction in one more compiled call. Results equal N single ``PackLMRG`` bit for bit.

    Parameters
    ----------
    env : PackVectorEnv
        ``gym.make_vec("battery_env/Pack-v0", num_envs=N)``.
    horizon, constraints, threads, relinearize, **kwargs
        As for :class:`PackLMRG`.

    Attributes
    ----------
    n_calls : int
        Batched calls of the last call: the prediction, plus the trial step and the second
        prediction when a pack re-linearised.
    n_relinearized : ndarray of int
        Per pack, its calls so far that re-linearised.
    """

    def __init__(
        self,
        env: Any,
        horizon: float = 5.0,
        constraints: Any = None,
        threads: int | None = None,
        relinearize: float | None = 0.25,
        **kwargs: Any,
    ) -> None:
        from .batch_pack import _pack_env

        base = _pack_env(env)
        self.env = base
        e0 = base.envs[0]
        big: BatchDFN = base.batcher.batch
        self.cells, self.relinearize = _cell_governors(
            big, e0._h, e0.constraints, constraints, horizon, threads, relinearize, kwargs,
            "the packs",
        )  # fmt: skip
        self.n_packs = base.num_envs
        self.m = e0.n_cells
        self.constraints = self.cells.constraints
        self.dt, self.n_steps, self.horizon = self.cells.dt, self.cells.n_steps, self.cells.horizon
        self.n_calls = 0
        self.n_relinearized = np.zeros(self.n_packs, dtype=np.int64)

    def reset(self, packs: Iterable[int] | None = None) -> None:
        """Forget the linearisation points of the cells of ``packs`` (default all)."""
        idx = range(self.n_packs) if packs is None else packs
        m = self.m
        self.cells.reset([k * m + c for k in idx for c in range(m)])

    def __call__(
        self,
        states: Sequence[BatchState],
        refs: Sequence[float],
        guesses: Any = None,
        packs: Iterable[int] | None = None,
        v_now: Any = None,
    ) -> list[PackGovernorResult]:
        """Govern reference ``refs[j]`` from ``states[j]`` for pack ``packs[j]`` (default
        all, in order); ``guesses`` and ``v_now`` as for :class:`PackLMRG` (not needed)."""
        n, m = self.n_packs, self.m
        states = list(states)
        if packs is None:
            idx = list(range(n))
        else:
            idx = [integer("packs", k, lo=0, hi=n - 1) for k in packs]
            if len(set(idx)) != len(idx):
                raise ValueError(f"packs: indices must be distinct, got {idx}")
        refs = [check_reference(r) for r in refs]
        for name, seq in (("states", states), ("refs", refs)):
            if len(seq) != len(idx):
                raise ValueError(f"{name}: {len(seq)} given for {len(idx)} packs")
        small = self.env.batcher.small
        cells, rows = [], []
        for k, s in zip(idx, states, strict=True):
            small.check_state(s, "states")
            rows += small._row_states(s, range(m))
            cells += range(k * m, (k + 1) * m)
        self.n_calls = 1 if idx else 0
        if not idx:
            return []
        govs_all = self.cells.governors
        envs = self.env.envs
        i_lin = [
            _lin_pack_current(
                [govs_all[c] for c in cells[j * m : (j + 1) * m]], rows[j * m : (j + 1) * m],
                envs[k].n_series,
            )
            for j, k in enumerate(idx)
        ]  # fmt: skip
        P, Q, vn, ok = self.cells.predict(rows, cells=cells)
        out, again = [], {}
        for j, (k, r) in enumerate(zip(idx, refs, strict=True)):
            env = envs[k]
            sl = slice(j * m, (j + 1) * m)
            govs = govs_all[k * m : (k + 1) * m]
            res, i_gov = _pack_program(
                govs, env.n_series, env.n_parallel, P[sl], Q[sl], vn[sl], ok[sl], r,
                env.one_c, env.control,
            )  # fmt: skip
            out.append(res)
            if _wants_relinearization(res, i_gov, i_lin[j], env.one_c, self.relinearize):
                cur = _trial_currents(
                    P[sl], Q[sl], govs[0]._iv, env.n_series, env.n_parallel, i_gov
                )
                again[j] = (states[j], cur, env._h)
        if not again:
            return out
        trials = self.env.batcher.call({idx[j]: req for j, req in again.items()})
        self.n_calls += 1
        redo = [j for j in again if _trial_usable(trials[idx[j]][1])]
        if not redo:
            return out
        cells2, rows2, lin2 = [], [], []
        for j in redo:
            k = idx[j]
            cells2 += range(k * m, (k + 1) * m)
            rows2 += rows[j * m : (j + 1) * m]
            lin2 += small._row_states(trials[k][0], range(m))
        P, Q, vn, ok = self.cells.predict(rows2, cells=cells2, lin_states=lin2)
        self.n_calls += 1
        for t, j in enumerate(redo):
            k, env = idx[j], envs[idx[j]]
            self.n_relinearized[k] += 1
            sl = slice(t * m, (t + 1) * m)
            res2, _ = _pack_program(
                govs_all[k * m : (k + 1) * m], env.n_series, env.n_parallel, P[sl], Q[sl],
                vn[sl], ok[sl], refs[j], env.one_c, env.control,
            )  # fmt: skip
            out[j] = _second_answer(out[j], res2)
        return out

    def __repr__(self) -> str:
        return (
            f"BatchPackLMRG(n_packs={self.n_packs}, {self.cells.governors[0]!r}, "
            f"relinearize={self.relinearize})"
        )
