"""A battery pack: cells in parallel and in series on the batched model, ``battery_env/Pack-v0``.

The model
---------
An ``SsPp`` pack is ``n_series`` groups connected in series, each group ``n_parallel`` cells
connected in parallel; cell ``k = g * n_parallel + p`` is cell ``p`` of group ``g``. Every
cell is a DFN of the same layout with, optionally, its own parameters
(:class:`~battery_env.model.BatchDFN` ``cell_params``: a parameter spread). Currents are
densities [A/m^2] of one cell's plate area (all cells have the same plate area), + =
discharge.

- **Series:** every group carries the pack current ``I``; the pack voltage is the sum of
  the group voltages, ``V = sum_g V_g``.
- **Parallel:** the cells of a group share one terminal voltage ``V_g`` and their currents
  add up to the group's current, ``sum_p i_{g,p} = I``. How ``I`` splits follows from the
  cells: over each model step of length ``h`` the split is the one for which every cell of a
  group ends the step at the same terminal voltage (the implicit step's algebraic condition
  for parallel connection, ideal interconnects). :class:`PackModel` solves for it by Newton
  iterations on the cells' voltage-current response, one batched model call per iteration
  (chord slopes ``dV_k/di_k`` from a batched finite difference, refreshed by secants), to
  ``|V_k - V_j| <= split_tol`` (default 1e-9 V) within every group; the last cell of a group
  takes ``I - sum(others)``, so the currents add up to the pack current to round-off. Cells
  that differ (capacity, resistance, SOC) carry different currents, and at zero pack current
  they exchange charge (balancing currents).

Power control: the pack power ``P = V I`` [W/m^2 of one cell's plate area] is met by solving
``V(I) I = P`` for ``I`` (secant iterations over whole pack steps, to ``1e-9`` relative).
"""

from __future__ import annotations

import math
from collections.abc import Generator, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import constraints as _constraints
from .._checks import ArgumentTypeError, boolean, choice, integer, real
from ..constraints import ConstraintSet
from ..model import CELL_PARAMS, BatchDFN, BatchOutputs, BatchState, SolverError
from .cell import _range_arg, _soc_arg, default_cost_scale

__all__ = [
    "PackEnv",
    "PackModel",
    "PackStepError",
    "Requests",
    "parameter_spread",
    "run_requests",
]


class PackStepError(Exception):
    """A pack step failed: a cell's model error, or no current split found.

    Attributes
    ----------
    reason : str
        ``"model_domain"``, ``"solver_failure"`` or ``"split_failure"``.
    cell : int or None
        The failing cell (None for a split failure).
    """

    def __init__(self, reason: str, message: str, cell: int | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.cell = cell


def parameter_spread(
    params: Any, n_cells: int, spread: Mapping[str, float], seed: int | None = 0
) -> dict[str, np.ndarray]:
    """Per-cell parameter values with a relative normal spread (cell-to-cell variation).

    Parameters
    ----------
    params : str or ParameterSet
        The base set.
    n_cells : int
        Number of cells.
    spread : Mapping[str, float]
        ``{name: relative standard deviation}`` for names in
        :data:`~battery_env.model.CELL_PARAMS` (e.g. ``{"c_max_n": 0.02, "R_f_n": 0.1}``).
    seed : int, optional
        Seed of the draw.

    Returns
    -------
    dict
        ``{name: (n_cells,) array}``: ``base * (1 + std * z)`` with ``z`` standard normal,
        truncated to ``|z| <= 3``.
    """
    from ..params import get

    p = get(params)
    rng = np.random.default_rng(seed)
    out = {}
    for name, std in spread.items():
        if name not in CELL_PARAMS:
            raise ValueError(f"spread: {name!r} is not a per-cell parameter ({CELL_PARAMS})")
        std = real(f"spread[{name!r}]", std, lo=0.0, hi=0.3)
        z = np.clip(rng.standard_normal(n_cells), -3.0, 3.0)
        out[name] = float(getattr(p, name)) * (1.0 + std * z)
    return out


#: A generator of model calls: yields ``(BatchState, currents (N,), dt)``, is sent the
#: ``(BatchState, BatchOutputs)`` of ``BatchDFN.step`` on them, returns its result.
Requests = Generator[tuple[BatchState, np.ndarray, float], tuple[BatchState, BatchOutputs], Any]


def run_requests(gen: Requests, batch: BatchDFN) -> Any:
    """Drive a generator of model calls (:meth:`PackModel.step_requests`) with ``batch``.

    Every yielded ``(state, currents, dt)`` is answered with ``batch.step(state, currents,
    dt)``; the generator's return value is returned, its exceptions propagate.
    """
    try:
        req = next(gen)
        while True:
            req = gen.send(batch.step(*req))
    except StopIteration as stop:
        return stop.value


class PackModel:
    """The electrical connection of N batched cells as ``n_series`` groups of ``n_parallel``.

    Parameters
    ----------
    batch : BatchDFN
        The cells (``n_cells == n_series * n_parallel``).
    n_series, n_parallel : int
        The configuration.
    split_tol : float
        Terminal-voltage agreement [V] within a parallel group.
    max_split_iter : int
        Newton iterations allowed for the split.
    """

    def __init__(
        self,
        batch: BatchDFN,
        n_series: int,
        n_parallel: int,
        split_tol: float = 1e-9,
        max_split_iter: int = 30,
    ) -> None:
        self.batch = batch
        self.n_series = integer("n_series", n_series, lo=1)
        self.n_parallel = integer("n_parallel", n_parallel, lo=1)
        if batch.n_cells != self.n_series * self.n_parallel:
            raise ValueError(
                f"batch: {batch.n_cells} cells, the pack needs n_series * n_parallel = "
                f"{self.n_series * self.n_parallel}"
            )
        self.split_tol = real("split_tol", split_tol, lo=0.0, lo_open=True)
        self.max_split_iter = integer("max_split_iter", max_split_iter, lo=1)
        self.n_cells = batch.n_cells
        self.one_c = float(np.mean(batch.one_c)) * self.n_parallel  # the pack's 1C
        self.n_model_calls = 0

    def step(
        self, state: BatchState, current: float, dt: float, guess: np.ndarray | None = None
    ) -> tuple[BatchState, BatchOutputs, np.ndarray]:
        """Advance the pack by ``dt`` at pack current ``current`` [A/m^2].

        Parameters
        ----------
        state : BatchState
            The cells' state.
        current : float
            Pack (= group) current.
        dt : float
            Step [s].
        guess : ndarray, optional
            Starting split (N,), e.g. the last step's currents.

        Returns
        -------
        (BatchState, BatchOutputs, ndarray)
            The new cell states, their outputs and the cell currents (N,): in each group
            they sum to ``current`` and the terminal voltages agree to ``split_tol``.

        Raises
        ------
        PackStepError
            A cell's model failed, or the split did not converge.
        """
        return run_requests(self.step_requests(state, current, dt, guess), self.batch)

    def step_requests(
        self, state: BatchState, current: float, dt: float, guess: np.ndarray | None = None
    ) -> Requests:
        """:meth:`step` as a generator of its model calls (for batching packs together).

        Yields ``(state, cell currents, dt)``: a call of ``batch.step`` it needs; is sent
        that call's ``(BatchState, BatchOutputs)``; returns what :meth:`step` returns
        (:func:`run_requests` drives it with this pack's batch, the pack vector env with one
        batch of many packs). Raises :class:`PackStepError` as :meth:`step` does.
        """
        bm = self.batch
        S, P = self.n_series, self.n_parallel
        current = real("current", current)
        if P == 1:
            i = np.full(S, current)
            bs, out = yield from self._call(state, i, dt)
            return bs, out, i
        if guess is not None and guess.shape == (self.n_cells,) and np.isfinite(guess).all():
            i = guess.reshape(S, P).copy()
            g_sum = i.sum(axis=1, keepdims=True)
            i += (current - g_sum) / P  # shift to the new group current
        else:
            i = np.full((S, P), current / P)
        i[:, -1] = current - i[:, :-1].sum(axis=1)
        bs, out = yield from self._call(state, i.ravel(), dt)
        V = out.voltage.reshape(S, P).copy()
        if self._converged(V):
            return bs, out, i.ravel()
        # chord slopes dV/di per cell from one batched finite difference
        delta = 1e-4 * max(bm.one_c.max(), abs(current) / P)
        _, out_d = yield from self._call(state, i.ravel() + delta, dt)
        R = (out_d.voltage.reshape(S, P) - V) / delta
        if not (np.isfinite(R).all() and (R < 0).all()):
            raise PackStepError(
                "split_failure", "the cells' voltage does not fall with current (no split)"
            )
        for _ in range(self.max_split_iter):
            # linear model V_k + R_k (i_k' - i_k) = Vg, sum_k i_k' = current, per group
            inv = 1.0 / R
            Vg = (current - (i - V * inv).sum(axis=1)) / inv.sum(axis=1)
            i_new = i + (Vg[:, None] - V) * inv
            i_new[:, -1] = current - i_new[:, :-1].sum(axis=1)
            bs, out = yield from self._call(state, i_new.ravel(), dt)
            V_new = out.voltage.reshape(S, P).copy()
            di = i_new - i
            dV = V_new - V
            with np.errstate(divide="ignore", invalid="ignore"):
                sec = dV / di
            ok = np.isfinite(sec) & (sec < 0) & (np.abs(di) > 1e-9 * max(abs(current), 1.0))
            R = np.where(ok, sec, R)
            i, V = i_new, V_new
            if self._converged(V):
                return bs, out, i.ravel()
        spread = float((V.max(axis=1) - V.min(axis=1)).max())
        raise PackStepError(
            "split_failure",
            f"no current split with equal group voltages after {self.max_split_iter} "
            f"iterations (spread {spread:.3g} V)",
        )

    def _converged(self, V: np.ndarray) -> bool:
        return bool(((V.max(axis=1) - V.min(axis=1)) <= self.split_tol).all())

    def _call(self, state, i, dt):
        """One model call (a request), its failures raised as :class:`PackStepError`."""
        self.n_model_calls += 1
        bs, out = yield state, i, dt
        fail = np.flatnonzero(out.failed | ~(out.voltage > 0.0))
        if fail.size:
            k = int(fail[0])
            err = out.errors[k]
            reason = "solver_failure" if isinstance(err, SolverError) else "model_domain"
            msg = str(err) if err is not None else f"voltage {out.voltage[k]:.4g} V"
            raise PackStepError(reason, f"cell {k}: {msg}", k)
        return bs, out

    def voltage(self, out: BatchOutputs) -> float:
        """Pack voltage: the sum over groups of the group voltage (mean over its cells)."""
        return float(out.voltage.reshape(self.n_series, self.n_parallel).mean(axis=1).sum())


class PackEnv(gym.Env[np.ndarray, np.ndarray]):
    """A pack of DFN cells in series and parallel, driven by its current or power.

    ## Description

    ``n_series`` groups in series of ``n_parallel`` cells in parallel (see
    :mod:`battery_env.envs.pack` for the electrical model and the current split), with an
    optional cell-to-cell parameter spread. Every step reports every cell's constraint
    margins; the pack's margin of a constraint is the smallest over its cells (the most
    limiting cell decides).

    ## Action Space

    ``Box(-1, 1, (1,), float32)`` mapped linearly onto ``c_rate_range`` times the pack's 1C
    (``n_parallel`` times the cells' mean 1C [A/m^2]) with ``control="current"``, or onto
    ``power_range`` [W/m^2 of one cell's plate area] with ``control="power"``.

    ## Observation Space

    ``Box`` of shape ``(6,)``, ``float32``: pack voltage / ``n_series`` [V], pack current /
    pack 1C, largest temperature rise [K], mean, smallest and largest cell SOC.

    ## Rewards

    ``r = -cost_weight * sum_k h * sum_i cost_i(k) / s_i`` with ``cost_i`` the largest
    violation of constraint ``i`` over the cells (``-failure_penalty`` on a failed step).
    With ``target_soc``: plus ``100 * (mean SOC gain)`` minus ``dt / 60`` (charge fast).

    ## Episode End

    Termination: a cell's model fails (``"model_domain"``, ``"solver_failure"``; ``info``
    names the cell), no current split (``"split_failure"``), the mean SOC reaches
    ``target_soc`` (``"target_reached"``), or with ``terminate_on_violation`` a hard
    violation. Truncation: ``time_limit_s`` (``"time_limit"``).
    ``info["model_error"]`` then gives ``type`` (the reason), ``message`` and ``cell`` (the
    failing cell, ``-1`` for a split failure).

    ## Info

    ``voltage`` (pack), ``current`` (pack), ``power``, ``soc`` (mean), ``temperature``
    (largest), ``time``; ``margins`` (per constraint, smallest over cells), ``cost``,
    ``cost_<name>``, ``violation``, ``limiting_cell`` (the cell with the smallest normalised
    margin); per cell (arrays of shape (N,)): ``cell_margins`` ({name: array}),
    ``cell_current``, ``cell_voltage``, ``cell_soc``, ``cell_temperature``;
    ``termination_reason``; ``summary`` at the end (``elapsed_s``, ``charge_Ah_m2``: the
    pack's net discharge, ``cell_charge_Ah_m2``: each cell's, ``worst_margins``,
    ``time_in_violation_s``).

    ## Arguments

    params : str or ParameterSet, default "paper"
    n_series, n_parallel : int, default 2, 2
    cell_params : dict, optional
        ``{name: (N,) array}`` per-cell values (see :class:`~battery_env.model.BatchDFN`).
    spread : dict, optional
        ``{name: relative std}``, drawn with ``spread_seed`` (:func:`parameter_spread`);
        ignored when ``cell_params`` is given.
    control : {"current", "power"}
    c_rate_range : (float, float), default (-3, 3)
    power_range : (float, float), optional
        Default: ``c_rate_range`` times pack 1C times ``n_series * 3.7 V``.
    dt : float, default 1.0
        Control period (sub-stepped in 1 s steps).
    initial_soc : float or (float, float), default (0.3, 0.7)
    soc_spread : float, default 0.0
        Standard deviation of the cells' start SOC around the drawn one.
    constraints : ConstraintSet, optional
        Default :func:`battery_env.constraints.default_for` of the set.
    target_soc : float, optional
    time_limit_s : float, default 3600
    cost_weight, failure_penalty, terminate_on_violation, split_tol
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        params: Any = "paper",
        *,
        n_series: int = 2,
        n_parallel: int = 2,
        cell_params: Mapping[str, Any] | None = None,
        spread: Mapping[str, float] | None = None,
        spread_seed: int | None = 0,
        thermal: bool | None = None,
        mesh: tuple | None = None,
        particle: Any = None,
        control: str = "current",
        c_rate_range: tuple[float, float] = (-3.0, 3.0),
        power_range: tuple[float, float] | None = None,
        dt: float = 1.0,
        initial_soc: float | tuple[float, float] = (0.3, 0.7),
        soc_spread: float = 0.0,
        constraints: ConstraintSet | None = None,
        target_soc: float | None = None,
        time_limit_s: float | None = 3600.0,
        cost_weight: float = 1.0,
        failure_penalty: float = 10.0,
        terminate_on_violation: bool = False,
        split_tol: float = 1e-9,
        batch_backend: str | None = None,
    ) -> None:
        S = integer("n_series", n_series, lo=1)
        P = integer("n_parallel", n_parallel, lo=1)
        N = S * P
        if cell_params is None and spread:
            cell_params = parameter_spread(params, N, spread, spread_seed)
        kw = {} if batch_backend is None else {"backend": batch_backend}
        bm = BatchDFN(
            params,
            N,
            cell_params=cell_params,
            thermal=thermal,
            mesh=mesh,
            particle=particle,
            **kw,
        )
        self.pack = PackModel(bm, S, P, split_tol=split_tol)
        self.batch = bm
        self.n_series, self.n_parallel, self.n_cells = S, P, N
        self.control = choice("control", control, ("current", "power"))
        self.one_c = self.pack.one_c
        lo, hi = _range_arg(c_rate_range, "c_rate_range")
        self.current_range = (lo * self.one_c, hi * self.one_c)
        if power_range is None:
            power_range = (lo * self.one_c * S * 3.7, hi * self.one_c * S * 3.7)
        self.power_range = _range_arg(power_range, "power_range")
        self.dt = real("dt", dt, lo=0.0, lo_open=True)
        self.substeps = max(1, math.ceil(self.dt - 1e-9))
        self._h = self.dt / self.substeps
        self._initial_soc = _soc_arg(initial_soc, "initial_soc")
        self.soc_spread = real("soc_spread", soc_spread, lo=0.0, hi=0.2)
        if constraints is None:
            constraints = _constraints.default_for(bm.params)
        if not isinstance(constraints, ConstraintSet):
            raise ValueError(
                f"constraints: must be a ConstraintSet, got {type(constraints).__name__}"
            )
        self.constraints = constraints
        self._inv_scale = np.array(
            [1.0 / default_cost_scale(c, float(bm.one_c[0])) for c in constraints]
        )
        self._hard = np.array([c.hard for c in constraints])
        self.target_soc = None if target_soc is None else real("target_soc", target_soc, hi=1.0)
        if time_limit_s is not None:
            time_limit_s = real("time_limit_s", time_limit_s, lo=0.0, lo_open=True)
        self.time_limit_s = time_limit_s
        self.cost_weight = real("cost_weight", cost_weight)
        self.failure_penalty = real("failure_penalty", failure_penalty)
        self.terminate_on_violation = boolean("terminate_on_violation", terminate_on_violation)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        i_lo, i_hi = self.current_range
        low = np.array([0.0, i_lo / self.one_c, -100.0, 0.0, 0.0, 0.0], dtype=np.float32)
        high = np.array([6.0, i_hi / self.one_c, 200.0, 1.0, 1.0, 1.0], dtype=np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_names = (
            "voltage_per_group",
            "current_c_rate",
            "temperature_rise_max",
            "soc_mean",
            "soc_min",
            "soc_max",
        )
        self._T_amb = float(np.mean([m.params.T_amb for m in bm.models]))
        self.state: BatchState | None = None
        self.last_outputs: BatchOutputs | None = None

    # ------------------------------------------------------------------ actions
    def action_to_current(self, action: Any) -> float:
        """The pack current [A/m^2] an action asks for (``control="current"``)."""
        try:
            a = np.asarray(action, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ArgumentTypeError(f"action: must be one real number, got {action!r}") from None
        if a.size != 1 or not np.isfinite(a[0]):
            raise ValueError(f"action: must be one finite number, got {action!r}")
        v = min(max(float(a[0]), -1.0), 1.0)
        lo, hi = self.current_range if self.control == "current" else self.power_range
        return lo + 0.5 * (v + 1.0) * (hi - lo)

    def current_to_action(self, current: float) -> np.ndarray:
        """The action whose pack current is ``current`` (``control="current"``)."""
        lo, hi = self.current_range
        return np.array([2.0 * (real("current", current) - lo) / (hi - lo) - 1.0], np.float32)

    # ------------------------------------------------------------------ episode
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start with every cell at rest (SOC drawn once, plus ``soc_spread`` per cell).

        ``options={"soc": s}`` fixes the SOC.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        if options.get("soc") is not None:
            soc = _soc_arg(options["soc"], "options['soc']")[0]
        else:
            lo, hi = self._initial_soc
            soc = lo if lo == hi else float(self.np_random.uniform(lo, hi))
        socs = np.full(self.n_cells, soc)
        if self.soc_spread > 0:
            socs = np.clip(socs + self.soc_spread * self.np_random.standard_normal(socs.size), 0, 1)
        bs = self.batch.initial_state(soc=socs)
        idle = np.zeros(self.n_cells, dtype=bool)
        _, out = self.batch.step(bs, 0.0, 1.0, active=idle)  # the start's outputs (no step)
        self.state, self.last_outputs = bs, out
        self._split = np.zeros(self.n_cells)
        self._pending_current = None
        self.time = 0.0
        self._charge = 0.0
        self._cell_charge = np.zeros(self.n_cells)
        n_c = len(self.constraints)
        self._worst = np.full(n_c, np.inf)
        self._viol_time = np.zeros(n_c)
        self._reason = None
        info = self._info(out, 0.0, np.zeros(n_c), False)
        info["termination_reason"] = None
        return self._observation(out, 0.0), info

    def step(self, action: Any):
        """Apply the action's pack current (or power) for one control period.

        After :meth:`apply_next`, this step applies that current instead of the action's.
        """
        pending, self._pending_current = getattr(self, "_pending_current", None), None
        if pending is not None:
            if self.control == "power":
                return self.step_power(pending)
            return self.step_current(pending)
        value = self.action_to_current(action)
        if self.control == "power":
            return self._step(None, value)
        return self._step(value, None)

    def apply_next(self, value: float) -> None:
        """Make the next :meth:`step` apply pack current ``value`` [A/m^2] (clipped as by
        :meth:`step_current`) or, with ``control="power"``, pack power ``value`` [W/m^2]
        (clipped as by :meth:`step_power`), whatever its action.

        A pack governor calls this and then steps the wrapper chain, so the wrappers between
        it and the pack (``TimeLimit``, ``RecordEpisodeStatistics``, ...) see the step.
        """
        self._pending_current = real("value", value)

    def step_current(self, current: float):
        """Step with a pack current [A/m^2] (clipped to ``current_range``)."""
        lo, hi = self.current_range
        c = real("current", current)
        return self._step(min(max(c, lo), hi), None)

    def step_power(self, power: float):
        """Step with a pack power [W/m^2 of one cell's plate area] (clipped to
        ``power_range``), whatever ``control`` is."""
        lo, hi = self.power_range
        p = real("power", power)
        return self._step(None, min(max(p, lo), hi))

    def simulate(self, state: BatchState, current: float, n_steps: int, guess=None):
        """Pack steps of ``h`` from ``state`` at constant ``current``, without changing the env.

        Yields ``(BatchState, BatchOutputs, cell currents)`` per step; raises
        :class:`PackStepError` on a failure.
        """
        for _ in range(n_steps):
            state, out, guess = self.pack.step(state, current, self._h, guess)
            yield state, out, guess

    def _power_current(self, state, power):
        """:meth:`power_requests` from the env's present state, voltage and split."""
        return (
            yield from self.power_requests(
                state, power, self.pack.voltage(self.last_outputs), self._split
            )
        )

    def power_requests(
        self, state: BatchState, power: float, v_now: float, guess: np.ndarray | None = None
    ) -> Requests:
        """The pack current whose pack power over the next sub-step from ``state`` is
        ``power``, as a generator of model calls (see :meth:`PackModel.step_requests`).

        ``v_now`` is the pack voltage at ``state`` (the first guess is ``power / v_now``),
        ``guess`` the last split. Returns ``(current, (BatchState, BatchOutputs, split))``
        of the step that delivers it; raises :class:`PackStepError` when none does.
        """
        i0 = power / v_now
        bs, out, split = yield from self.pack.step_requests(state, i0, self._h, guess)
        f0 = self.pack.voltage(out) * i0 - power
        i1 = power / self.pack.voltage(out)
        for _ in range(20):
            bs, out, split = yield from self.pack.step_requests(state, i1, self._h, split)
            f1 = self.pack.voltage(out) * i1 - power
            if abs(f1) <= 1e-9 * max(abs(power), 1.0):
                return i1, (bs, out, split)
            if f1 == f0:
                break
            i0, i1, f0 = i1, i1 - f1 * (i1 - i0) / (f1 - f0), f1
        raise PackStepError("split_failure", f"no pack current delivers {power:g} W/m^2")

    def _step(self, current: float | None, power: float | None):
        return run_requests(self.step_requests(current, power), self.batch)

    def step_requests(self, current: float | None, power: float | None) -> Requests:
        """One control period at pack ``current`` or ``power`` (one of them None), as a
        generator of its model calls (see :meth:`PackModel.step_requests`); returns
        ``step``'s ``(obs, reward, terminated, truncated, info)``. The pack vector env
        drives many of these together on one batched model."""
        if self.state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        cs = self.constraints
        n_c = len(cs)
        costs = np.zeros(n_c)
        cost_int = 0.0
        violation = False
        error: PackStepError | None = None
        soc0 = float(np.mean(self.last_outputs.soc))
        elapsed = 0.0
        applied = 0.0 if current is None else current
        for _ in range(self.substeps):
            try:
                if power is not None:
                    applied, (bs, out, split) = yield from self._power_current(self.state, power)
                else:
                    bs, out, split = yield from self.pack.step_requests(
                        self.state, applied, self._h, self._split
                    )
            except PackStepError as err:
                error = err
                break
            h = self._h
            M = cs.margins_batch(out)  # (N, n_c)
            m_pack = M.min(axis=0)
            c = np.maximum(-m_pack, 0.0)
            costs = np.maximum(costs, c)
            cost_int += float((c * self._inv_scale).sum()) * h
            bad = m_pack < 0.0
            self._viol_time += h * bad
            violation = violation or bool((bad & self._hard).any())
            np.minimum(self._worst, m_pack, out=self._worst)
            self._charge += applied * h
            self._cell_charge += split * h
            self.state, self.last_outputs, self._split = bs, out, split
            self.time += h
            elapsed += h
        out = self.last_outputs
        info = self._info(out, applied, costs, violation)
        terminated = truncated = False
        reason = None
        if error is not None:
            terminated, reason = True, error.reason
            # cell -1: no one cell failed (a split failure); an int always, so that the
            # infos of packs failing differently in one vector step merge into one array
            cell = -1 if error.cell is None else error.cell
            info["model_error"] = {"type": error.reason, "message": str(error), "cell": cell}
            reward = -self.failure_penalty
        else:
            reward = -self.cost_weight * cost_int
            soc = info["soc"]
            if self.target_soc is not None:
                reward += 100.0 * (soc - soc0) - elapsed / 60.0
                if soc >= self.target_soc:
                    terminated, reason = True, "target_reached"
            if not terminated and self.terminate_on_violation and violation:
                terminated, reason = True, "constraint_violation"
            if not terminated and self.time_limit_s is not None:
                if self.time >= self.time_limit_s * (1 - 1e-9):
                    truncated, reason = True, "time_limit"
        info["termination_reason"] = reason
        if terminated or truncated:
            self._reason = reason
            info["summary"] = self.episode_summary()
        return self._observation(out, info["current"]), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ reporting
    def _observation(self, out: BatchOutputs, current: float) -> np.ndarray:
        v = self.pack.voltage(out) / self.n_series
        vals = np.array(
            [
                v,
                current / self.one_c,
                float(out.temperature.max()) - self._T_amb,
                float(out.soc.mean()),
                float(out.soc.min()),
                float(out.soc.max()),
            ]
        )
        sp = self.observation_space
        return np.clip(vals, sp.low, sp.high).astype(np.float32)

    def _info(self, out: BatchOutputs, current: float, costs: np.ndarray, violation: bool):
        cs = self.constraints
        M = cs.margins_batch(out)
        m_pack = M.min(axis=0)
        norm = (M * self._inv_scale).min(axis=1)
        v = self.pack.voltage(out)
        info: dict[str, Any] = {
            "time": self.time,
            "current": float(current),
            "voltage": v,
            "power": v * float(current),
            "soc": float(out.soc.mean()),
            "temperature": float(out.temperature.max()),
            "margins": dict(zip(cs.names, m_pack.tolist(), strict=True)),
            "cost": float(costs.sum()),
        }
        for name, c in zip(cs.names, costs.tolist(), strict=True):
            info[f"cost_{name}"] = c
        info["violation"] = violation
        info["limiting_cell"] = int(np.argmin(norm))
        info["cell_margins"] = {name: M[:, k].copy() for k, name in enumerate(cs.names)}
        info["cell_current"] = np.asarray(self._split, dtype=float).copy()
        info["cell_voltage"] = out.voltage.copy()
        info["cell_soc"] = out.soc.copy()
        info["cell_temperature"] = out.temperature.copy()
        return info

    def episode_summary(self) -> dict[str, Any]:
        """Statistics of the episode so far (the final ``info["summary"]``)."""
        names = self.constraints.names
        return {
            "elapsed_s": self.time,
            "charge_Ah_m2": self._charge / 3600.0,
            "cell_charge_Ah_m2": self._cell_charge / 3600.0,
            "worst_margins": dict(zip(names, self._worst.tolist(), strict=True)),
            "time_in_violation_s": dict(zip(names, self._viol_time.tolist(), strict=True)),
            "termination_reason": self._reason,
        }

    def __repr__(self) -> str:
        return (
            f"PackEnv({self.n_series}s{self.n_parallel}p, params={self.batch.params.name!r}, "
            f"control={self.control!r})"
        )
