"""Long steps: error-controlled adaptive sub-steps and event stops at constant current.

:meth:`DFN.step <battery_env.model.dfn.DFN.step>` with ``dt`` above the model's
``long_step_above`` (60 s by default) and :meth:`DFN.simulate_until
<battery_env.model.dfn.DFN.simulate_until>` integrate a constant-current segment with the
model's own variable-step BDF2, choosing the internal step sizes from a local error estimate,
so that a whole charge or discharge costs a few dozen internal steps instead of thousands.

Error control
-------------
The first internal step after a change of current (or from a state without a history of at
least 1 s) is one step of ``min(duration, 1 s)``, the closed loop's ``model.step(state,
current, 1.0)`` (on the compiled engine the same BDF step, guess and Newton tolerance solved
first with the condensed matrix below, to the Newton tolerance the same state; the closed
loop's step with all its rescues when that fails). Every later step of
length ``h`` is checked: Newton starts from the polynomial extrapolation ``x_pred`` of the
last accepted points at this current (quadratic through three points, linear through two;
``z`` likewise, from points after the current change only), and its BDF2 solution ``x``
(differential unknowns: electrolyte and particle concentrations, temperature) is compared
with that predictor. For smooth solutions ``x - x_pred = (C_c + C_p) x'''`` with the
corrector's and the predictor's error constants for the actual (variable) step sizes, so the
local error of the step is estimated as ``e = C_c / (C_c + C_p) (x - x_pred)`` (with two
points only, the larger first-order estimate ``h / (2 h + h_prev) (x - x_pred)`` of backward
Euler, a conservative bound). Measured against fine sub-stepping from the same state, the
estimate is 0.2 to 5 times the true local error (marquis2019 and chen2020 at 1C, steps of 20
to 300 s). The step is accepted when

    ``err = max(max(|e_c| / c_e0, |e_surf| / c_max, |e_mean| / c_max, |e_T| / 1 K) / rtol,
    |e_V| / vtol) <= 1``

over all cells: electrolyte concentrations, each particle's surface and mean concentrations
(the combinations the kinetics and the outputs see; a Pade particle's internal states are
not concentrations), the temperature, and the terminal voltage ``V`` (an algebraic output:
the difference of the solid potentials at the two collectors plus a term of the current,
so its local error ``e_V`` is the same combination of ``z - z_pred``, the algebraic
unknowns' corrector minus their predictor, with the same factor; not on the first checked
step after a current change, whose ``z`` has one point only, nor on steps of at most 1 s,
:data:`V_FLOOR`, as accurate as the 1 s stepping they are measured against: where a cell
runs empty the voltage collapses faster than any step of 1 ms would pass). The default
``rtol = 5e-3`` bounds the local error of each step by 0.5 % of c_e0 and of c_max, and 5 mK;
``vtol = 7e-4`` (``DFN(long_step_vtol=...)``, :data:`DEFAULT_VTOL`) by 0.7 mV. The
concentration test alone does not bound the voltage where the open-circuit potential is
flat or steep or the temperature feeds back: measured against 1 s stepping
(``scripts/bench_long_steps.py``, full 1C discharges from 100 % and charges from 10 %),
it left prada2013's (LFP) discharge at 3.6 mV (one 558 s internal step at the end of its
flat OCP) and fastdfn's thermal discharge at 2.4 mV, every other set within 0.65 mV; with
the voltage row every set and case is within 0.67 mV (prada2013 0.45 / 0.23 mV, fastdfn
thermal 0.67 / 0.15 mV, paper 0.26-0.52 mV, marquis2019 and chen2020 0.11-0.24 mV), for
8-32 % more internal steps and 3-13 % more CPU time on marquis2019 and chen2020 (measured
interleaved with ``vtol = inf`` in one run, ``scripts/bench_long_steps.py --compare-vtol``,
results/long_steps/bench_long_steps_vtol.txt; on prada2013, fastdfn thermal, marquis2019 and
chen2020 ``vtol = 5e-4``: 0.59 mV at most, 15-23 %
more CPU; ``1e-3``: 0.88 mV). Cut-off events of full 1C discharges and charges land
within 0.4 s of the 1 s-stepped crossing (tests/test_long_steps.py). The next step is
``h * 0.9 err^(-0.7/3) err_prev^(0.4/3)`` (a PI controller), between 0.2 h and 2 h (a growth
of at most 2 keeps BDF2's step ratio inside its zero-stable range), not growing right after a
rejection, and capped by ``max_step``; a rejected step is retried shorter by
``0.9 err^(-1/3)`` (0.2x to 0.9x). The steps of a 1C segment's first minutes are held by
the error test (mostly its voltage row), not by the growth limit: on chen2020's discharge
the error stays near the controller's fixed point ``0.9^(3 / 0.3) = 0.35`` and the step grows
5-20 % per step from 2 s at 8 s to 40 s at 260 s; an integral controller (``KI = 1, KP = 0``)
or ``KI, KP = 0.8, 0.3`` took 5-14 % fewer accepted steps over chen2020 and marquis2019's
1C charges and discharges but more rejections and Newton iterations per step (no less CPU)
and up to 0.64 mV (chen2020's charge, 0.27 mV now). Variable-step BDF3 (on steps at most
1.5x the last, from four accepted points at this current, with the cubic predictor and its
error constant) took as many internal steps or more at these tolerances (chen2020's 1C
discharge 78 -> 75, charge 49 -> 72) and 3-16 % more CPU on chen2020 and marquis2019's 1C
charges and discharges (isothermal, interleaved, median of 25 pairs); only at ``rtol =
1e-3`` was it 5 % faster (chen2020), so the steps stay BDF2. Newton solves the checked steps to
``max(newton_tol, 0.1 rtol)`` (its error at most a tenth of the local error allowed, as
CVODE's default nonlinear-convergence coefficient; 1e-2 rtol before: on chen2020's 1C
discharge 30 % more iterations, its largest voltage difference from 1 s stepping 0.183 mV
against 0.181 mV now; every set within 0.69 mV of 1 s stepping either way, the paper set's
discharge 0.52 -> 0.69 mV the largest change); on the compiled engine and isothermal models
Newton's early stop tests the pore-wall fluxes to 10x that tolerance
(:data:`FLUX_TOL_FACTOR`: algebraic
unknowns that neither the error test nor the voltage reads, scaled by the 1C flux, they
were the largest scaled correction in 95 % of the iterations of chen2020's 1C discharge and
held most steps to a second or third iteration): there 217 -> 158 Newton iterations, 222 ->
164 residual assemblies, 38 -> 31 factorisations, 1.25x less CPU (chen2020's charge 1.04x,
marquis2019's discharge and charge 1.04-1.13x; interleaved with ``FLUX_TOL_FACTOR = 1`` in
one process, two runs of 9 and 11 pairs), every
isothermal set and case within 0.6 mV of 1 s stepping (paper 0.69 -> 0.60 mV, prada2013's
discharge 0.32 -> 0.52, chen2020's charge 0.27 -> 0.34, marquis2019's 0.13 -> 0.10;
0.61 mV at most with the first-correction rule above); with
the thermal model too it held every case within 0.68 mV, but the heat source reads the
fluxes and the paper cell's temperature after 600 s at 1C moved 0.17 mK from the NumPy
engine's (0.002 mK with the fluxes at the tolerance), so thermal models test them alike.
Newton runs first without
the compiled engine's flux projection (it globalises Newton for Pade particles at extreme
currents, but stops steps of minutes from converging), then with it. On the compiled engine
the whole loop of internal steps runs in one kernel call (:mod:`~battery_env.model.segment`;
Python only locates events), the factorised Newton matrix is kept across the internal steps
of a segment and reused while the BDF coefficient stays within 30 %
(:mod:`~battery_env.model.kernel_reuse`), with the particle unknowns condensed out of it
(:mod:`~battery_env.model.condensed`: chen2020's 490 banded unknowns of bandwidth 17 + 16
become 130 of 5 + 4 and 30 tridiagonal blocks), and Newton stops on a correction whose
estimated error is below tolerance without evaluating the residual at the new point (the
first correction, from the kept matrix or a fresh one, estimated with the last contraction
rate measured, at least 0.1; before, only from a kept one: on chen2020's 1C discharge, with
the fluxes' rule above, 158 -> 146 iterations, 164 -> 151 assemblies, 31 -> 30
factorisations, every set within 0.69 mV of 1 s stepping, prada2013's discharge 0.52 ->
0.61 mV the largest change).
Measured on full 1C discharges and charges (``scripts/bench_long_steps.py``, interleaved in
one process): chen2020 (491 unknowns) 2.7-3.0x, marquis2019 2.0-2.1x, fastdfn 2.1-2.5x and
prada2013 2.7-3.2x less CPU than a fresh factorisation in every solve, the former Newton
tolerance and a Python loop over the internal steps (``REUSE_FACTORISATION = False``), with
the same voltages against 1 s stepping to 0.005 mV; against the kept (full banded) matrix
with one kernel call per internal step, chen2020 1.5-1.75x and marquis2019 1.4-1.5x
(``scripts/bench_scale.py --sections trajectory``, main before and after).
A step whose Newton iteration still fails is retried 4x shorter,
down to 1 ms; then the model's usual :class:`~battery_env.model.errors.ModelDomainError` or
:class:`~battery_env.model.errors.SolverError` is raised (the input state is never modified:
states are immutable).

Events
------
With ``stop`` (a :class:`~battery_env.constraints.Constraint` or
:class:`~battery_env.constraints.ConstraintSet`, or ``"voltage"`` for the set's
``[v_min, v_max]`` cut-offs) the margins are evaluated at every accepted internal step. The
constraints that hold at the start are watched; one that is violated at the start (such as
``voltage_max`` at rest at exactly 100 % SOC) is watched from the first accepted point where
it holds. When the smallest watched margin turns negative (or NaN) between two accepted
points, the crossing is located by re-stepping from the last feasible point. Each trial
estimates the zero of that margin as a function of the step length (the quadratic through
the bracket's ends and one more point, at first the accepted point before the bracket, or,
when the three are spread unevenly, the line through the closest two) and aims just before
it (:data:`AIM_BEFORE`), or just past it once the feasible end lies within the polish band
(:data:`AIM_PAST`), so that two trials after the first usually close the bracket. It
bisects after a failed or NaN re-step, after a trial aimed past the zero that is still
feasible or two trials on one side (a margin that jumps or sits on a plateau), and from the
sixth trial on when the bracket does not halve in three. Over the 18 cases of
``scripts/bench_long_steps.py`` this takes 59 re-steps (71 with the Illinois regula falsi
before, 80 with its plain secant first trial); over 223 seeded random events (every set,
any SOC, 0.1-5C either way, the voltage or the default constraints as the stop) 3.9 per
event instead of 5.1, at most 21 instead of 60 (the iteration limit). The location
stops once the bracket is at most ``event_tol`` seconds wide (default 0.01 s), or once more
when the secant through the bracket's ends
puts the crossing more than a tenth of that after its feasible end (:data:`POLISH_FRACTION`;
without it the end voltage depended on where the bracket happened to close: up to 0.02 mV
above the cut-off on chen2020's slope, 10 uV at most now on chen2020's and marquis2019's 1C
discharges). The segment ends at the bracket's feasible end: every watched margin is
``>= 0`` there and the crossing lies at most ``event_tol`` later. Margins are only looked at
on accepted points, so an excursion shorter than one internal step can be missed: bound the
internal step with ``max_step`` when that matters.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import condensed as _cd
from . import kernel as _kernel
from . import kernel_reuse as _kr
from . import segment as _seg
from .compiled import CompiledEngine, KeptFactorisation
from .errors import ModelError, NewtonFailure, SolverError
from .outputs import SCALAR_OUTPUTS, Outputs
from .state import State

if TYPE_CHECKING:  # pragma: no cover
    from .dfn import DFN

#: Default relative local-error tolerance of a long step (see the module docstring).
DEFAULT_RTOL = 5e-3
#: Default local-error tolerance of the terminal voltage in a long step [V].
DEFAULT_VTOL = 7e-4
#: Steps longer than this [s] are error-controlled by default (``DFN(long_step_above=...)``).
DEFAULT_LONG_STEP_ABOVE = 60.0
#: Temperature scale of the error norm [K].
T_SCALE = 1.0
#: Default event-location tolerance [s].
DEFAULT_EVENT_TOL = 1e-2
#: The first step after a current change [s] (a closed-loop step).
FIRST_STEP = 1.0
#: Smallest internal step [s] before the segment gives up.
MIN_STEP = 1e-3
#: The voltage row of the error test checks internal steps longer than this [s] only: a
#: step of at most the closed loop's 1 s is as accurate as the 1 s stepping it is measured
#: against, and where the voltage collapses (a cell run empty) no step of 1 ms would pass.
V_FLOOR = FIRST_STEP
#: Step-size controller: safety factor, largest growth and shrink factors, and the PI
#: exponents (Gustafsson's controller as in Hairer and Wanner: ``err^(-KI/k) err_prev^(KP/k)``).
SAFETY, GROW, SHRINK = 0.9, 2.0, 0.2
KI, KP = 0.7, 0.4
#: Newton tolerance of the checked internal steps: this fraction of ``rtol`` (or the model's
#: ``newton_tol`` if larger), a tenth of the local error the step is allowed (CVODE's
#: default; 1e-2 before, 1e-4 before the kept factorisation).
NEWTON_TOL_FACTOR = 1e-1
#: Newton's early stop on the checked internal steps of isothermal models tests the pore-wall
#: fluxes (algebraic unknowns, scaled by the 1C flux, that neither the error test nor the
#: voltage reads) to this multiple of its tolerance, every other unknown to the tolerance
#: (:data:`~battery_env.model.kernel_reuse.KEEP_JTOL`; 1: all alike, the rule before and
#: that of thermal models).
FLUX_TOL_FACTOR = 10.0
#: Event location: once the bracket is at most ``event_tol`` wide, one more re-step when the
#: secant through its ends puts the crossing more than this fraction of ``event_tol`` after
#: its feasible end.
POLISH_FRACTION = 0.1
#: Event location: a trial aims this fraction of ``event_tol`` before the estimated zero
#: (to land feasible within the polish band) ...
AIM_BEFORE = 0.05
#: ... and, once the feasible end is within the polish band, this fraction past it (to
#: close the bracket; at most 0.9 ``event_tol`` past the feasible end).
AIM_PAST = 0.5
#: Event location: the zero is estimated from the quadratic through three margins when the
#: smallest distance between two of them is at least this fraction of the largest.
QUADRATIC_SPREAD = 0.1
#: Event location: most re-steps before giving up on a bracket width.
MAX_EVENT_ITERATIONS = 60
#: Keep the factorised Newton matrix across a segment's internal steps (compiled engine,
#: :mod:`~battery_env.model.kernel_reuse`); False refactorises in every solve as closed-loop
#: steps do (the previous behaviour, for comparisons).
REUSE_FACTORISATION = True
#: Solve the Newton systems of the kept factorisation with the particle unknowns condensed
#: out (:mod:`~battery_env.model.condensed`); False: the full banded LU (for comparisons).
CONDENSE = True
#: Stop Newton on a correction whose estimated error is below tolerance, without the residual
#: at the new point (the last contraction rate measured estimates the first one's).
EARLY_STOP = True

_NAMES = tuple(SCALAR_OUTPUTS)


@dataclass(frozen=True)
class Segment:
    """The result of :meth:`DFN.simulate_until <battery_env.model.dfn.DFN.simulate_until>`.

    Attributes
    ----------
    state : State
        The state at the end of the segment (the event or the end of the duration).
    outputs : Outputs
        Its outputs.
    event : str or None
        Name of the constraint whose margin reached zero first (``"voltage_min"``, ...), or
        None when the whole duration ran.
    trajectory : dict of str to numpy.ndarray
        Every scalar output (:data:`~battery_env.model.outputs.SCALAR_OUTPUTS`) at the start
        state and at each accepted internal step, the segment's end last.
    n_steps : int
        Accepted internal steps (including the located event step).
    n_rejected : int
        Rejected internal steps (error too large or Newton failure).
    n_event_steps : int
        Re-steps spent locating the event.
    """

    state: State
    outputs: Outputs
    event: str | None
    trajectory: dict[str, np.ndarray] = field(repr=False)
    n_steps: int
    n_rejected: int
    n_event_steps: int

    @property
    def time(self) -> float:
        """End time of the segment [s] (``state.time``)."""
        return float(self.state.time)


class _Stop:
    """Margins of a constraint set from the model's scalar-output vector."""

    def __init__(self, stop: Any, model: DFN):
        from .. import constraints as _c

        if isinstance(stop, str):
            if stop != "voltage":
                raise ValueError(f"stop: 'voltage' or a Constraint/ConstraintSet, got {stop!r}")
            p = model.params
            stop = _c.voltage_only(p.v_min, p.v_max)
        elif isinstance(stop, _c.Constraint):
            stop = _c.ConstraintSet([stop])
        if not isinstance(stop, _c.ConstraintSet):
            raise TypeError(
                f"stop: a Constraint, a ConstraintSet, 'voltage' or None, got {type(stop).__name__}"
            )
        if len(stop) == 0:
            raise ValueError("stop: the constraint set is empty")
        unknown = [o for o in stop.outputs if o not in SCALAR_OUTPUTS]
        if unknown:
            raise ValueError(f"stop: unknown outputs {unknown}; known: {list(_NAMES)}")
        self.cs = stop
        # margin k = sign_k (value of output row_k - limit_k), from the scalar-output vector
        out_rows = np.array([_NAMES.index(o) for o in stop.outputs], dtype=int)
        self.rows = out_rows[stop.index]
        self.signs, self.limits = stop.signs.astype(float), stop.limits.astype(float)

        self.active = np.ones(len(stop), dtype=bool)
        # the same margins in Python floats, for the per-step checks (a few constraints:
        # cheaper than NumPy's per-call overhead; the same IEEE operations)
        self._terms = list(
            zip(self.rows.tolist(), self.signs.tolist(), self.limits.tolist(), strict=True)
        )
        self._watch = [True] * len(stop)
        self._last: list[float] = []

    def margins(self, vec: np.ndarray) -> np.ndarray:
        m = self.signs * (vec[self.rows] - self.limits)
        m[np.isnan(m)] = -np.inf  # an undefined output counts as violated
        return m

    def start(self, vec: np.ndarray) -> None:
        """Watch the constraints that hold at the start (the others once they hold)."""
        self.active = self.margins(vec) >= 0.0
        self._watch = self.active.tolist()

    def g(self, vec: np.ndarray) -> float:
        """The smallest margin of the watched constraints (``inf`` if none is watched)."""
        v = vec.tolist()
        last = []
        g = np.inf
        for (r, sign, limit), watched in zip(self._terms, self._watch, strict=True):
            m = sign * (v[r] - limit)
            if m != m:
                m = -np.inf  # an undefined output counts as violated
            last.append(m)
            if watched and m < g:
                g = m
        self._last = last
        return float(g)

    def accept(self) -> None:
        """The last point given to :meth:`g` is accepted and feasible: start watching the
        constraints that hold there."""
        for k, m in enumerate(self._last):
            if m >= 0.0 and not self._watch[k]:
                self._watch[k] = True
                self.active[k] = True

    def first(self, vec: np.ndarray) -> str:
        """Name of the watched constraint with the smallest margin at ``vec``."""
        m = np.where(self.active, self.margins(vec), np.inf)
        return self.cs.names[int(np.argmin(m))]


class _ErrorNorm:
    """Scaled max-norm of a local error of the differential unknowns: c_e / c_e0, the
    particles' surface and mean concentrations / c_max (the combinations the outputs and the
    kinetics see; a Pade particle's internal states are not concentrations), T / T_SCALE.
    One matrix-vector product: the rows of those combinations, scaled."""

    def __init__(self, model: DFN):
        lay = model.layout
        N, Ne, nx = lay.N, lay.Ne, model.nx
        M = np.zeros((N + 2 * Ne + 1, nx))
        M[np.arange(N), lay.i_c] = 1.0 / model.params.c_e0
        rows = np.arange(Ne)[:, None]
        M[N + rows, lay.i_P] = lay.C0_e / lay.cmax_e[:, None]
        M[N + Ne + rows, lay.i_P] = lay.w_e / lay.cmax_e[:, None]
        M[-1, lay.i_T] = 1.0 / T_SCALE
        self.M = M
        #: the terminal voltage is ``z[iv1] - z[iv0]`` (solid potentials at the collectors)
        #: plus a term of the current
        self.iv0, self.iv1 = N, N + Ne - 1

    def voltage(self, dz: np.ndarray) -> float:
        """The terminal voltage's change for a change ``dz`` of ``z`` at the same current."""
        return float(dz[self.iv1] - dz[self.iv0])

    def __call__(self, e: np.ndarray) -> float:
        return float(np.max(np.abs(self.M @ e)))


def _scalars(model: DFN, s: State) -> np.ndarray:
    """The scalar outputs of ``s`` as a vector in :data:`SCALAR_OUTPUTS` order."""
    eng = model._engine
    if isinstance(eng, CompiledEngine):  # the kernel fills them in this order
        vec = np.empty(len(_NAMES))
        _kernel.scalar_outputs_call(s.x, s.z, float(s.current), float(s.time), vec, *eng.od)
        return vec
    d = eng.scalars(s.x, s.z, s.current, s.time)
    return np.fromiter((d[n] for n in _NAMES), dtype=float, count=len(_NAMES))


def _error_factor(ts: Sequence[float], h: float) -> tuple[float, int]:
    """``(C_c / (C_c + C_p), order)`` of the local error estimate for the next step ``h``.

    ``ts`` are the times of the accepted points at this current, newest last (at least two);
    :func:`~battery_env.model.segment.error_factor` (the compiled loop's) on the last three.
    """
    k = min(len(ts), 3)
    f, order = _seg.error_factor(ts[-3] if k == 3 else 0.0, ts[-2], ts[-1], k, h)
    return float(f), int(order)


def _predict(ts: Sequence[float], xs: Sequence[np.ndarray], t: float) -> np.ndarray:
    """Lagrange extrapolation of the last two or three points to ``t``."""
    if len(ts) >= 3:
        t0, t1, t2 = ts[-3], ts[-2], ts[-1]
        l0 = (t - t1) * (t - t2) / ((t0 - t1) * (t0 - t2))
        l1 = (t - t0) * (t - t2) / ((t1 - t0) * (t1 - t2))
        l2 = (t - t0) * (t - t1) / ((t2 - t0) * (t2 - t1))
        return l0 * xs[-3] + l1 * xs[-2] + l2 * xs[-1]
    t0, t1 = ts[-2], ts[-1]
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * xs[-2] + w * xs[-1]


def integrate(
    model: DFN,
    state: State,
    current: float,
    duration: float,
    *,
    rtol: float = DEFAULT_RTOL,
    vtol: float = DEFAULT_VTOL,
    max_step: float = np.inf,
    stop: Any = None,
    event_tol: float = DEFAULT_EVENT_TOL,
    record: bool = False,
) -> Segment | State:
    """Advance ``state`` by up to ``duration`` s at ``current`` with error control.

    The engine behind :meth:`DFN.step` for long steps (``record=False``, ``stop=None``:
    returns the final :class:`State`) and :meth:`DFN.simulate_until` (returns a
    :class:`Segment`). Arguments are checked by the callers; see the module docstring for
    the algorithm and its tolerances.
    """
    norm = model.__dict__.get("_error_norm")
    if norm is None:  # built once per model
        norm = model.__dict__["_error_norm"] = _ErrorNorm(model)
    t0 = float(state.time)
    t_end = t0 + duration
    ev = None if stop is None else _Stop(stop, model)
    rows: list[np.ndarray] = []
    if record or ev is not None:
        vec0 = _scalars(model, state)
        rows.append(vec0)
        if ev is not None:
            ev.start(vec0)

    # the accepted points of the smooth solution piece at this current: x is continuous
    # across a current change, z jumps (its points start after the change)
    s = state
    n_steps = n_rej = 0
    keep = None
    if state.current == current and state.x_prev is not None and state.dt_prev >= FIRST_STEP:
        ts = [t0 - float(state.dt_prev), t0]
        xs = [state.x_prev, state.x]
        same = state.current_prev == current
        tz, zs = (ts[:], [state.z_prev, state.z]) if same else ([t0], [state.z])
        h = min(GROW * float(state.dt_prev), max_step)
    else:  # the first step: a closed-loop step (fully rescued)
        h = min(FIRST_STEP, duration, max_step)
        keep = _new_keep(model)
        s = model._trusted(_first_step(model, s, current, h, keep))
        n_steps = 1
        ts, xs = [t0, s.time], [state.x, s.x]
        tz, zs = [s.time], [s.z]
        h = min(GROW * h, max_step)
        if rows:
            vec = _scalars(model, s)
            rows.append(vec)
            if ev is not None:
                if ev.g(vec) < 0.0:
                    return _locate(model, state, s, current, ev, rows, n_steps, n_rej, event_tol)
                ev.accept()
    newton_tol = max(model.newton_tol, NEWTON_TOL_FACTOR * rtol)
    if keep is None:
        keep = _new_keep(model)
    if keep is not None:  # compiled: the whole loop in one kernel call
        # the checked steps' Newton tests the fluxes looser (isothermal; not the first step)
        keep.meta[_kr.KEEP_JTOL] = 1.0 if model._engine.thermal else FLUX_TOL_FACTOR
        fast = _FastStep(model, norm, keep, newton_tol, rtol / vtol)
        return _compiled_loop(
            model, s, current, t_end, rtol, max_step, ev, rows, record, (ts, xs, tz, zs), h,
            n_steps, n_rej, fast, event_tol,
        )  # fmt: skip
    nx = model.nx
    guess = np.empty(model.n)
    err_prev, rejected = 1.0, False
    while True:
        h, done = _seg.clamp(h, s.time, t_end)
        if done:
            break
        t_new = s.time + h
        factor, order = _error_factor(ts, h)
        # Newton starts from the predictor (fewer iterations than a linear guess)
        guess[:nx] = _predict(ts, xs, t_new)
        guess[nx:] = _predict(tz, zs, t_new) if len(zs) > 1 else zs[-1]
        try:
            new = _checked_step(model, s, current, h, guess, newton_tol)
        except NewtonFailure as err:
            n_rej += 1
            h *= 0.25
            if h < MIN_STEP:
                _give_up(model, s, current, h, err)
            continue
        err = max(norm(factor * (new.x - guess[:nx])) / rtol, 1e-10)
        if len(zs) > 1 and h > V_FLOOR:  # the voltage row (z from two points or more)
            err = max(err, abs(factor * norm.voltage(new.z - guess[nx:])) / vtol)
        if err > 1.0:
            n_rej += 1
            rejected = True
            h *= min(max(SHRINK, SAFETY * err ** (-1.0 / order)), 0.9)
            if h < MIN_STEP:
                _give_up(model, s, current, h, None)
            continue
        h_next = _seg.next_step(
            h, err, err_prev, order, rejected, max_step, SAFETY, GROW, SHRINK, KI, KP
        )
        err_prev, rejected = err, False
        prev = s
        s = model._trusted(new)
        n_steps += 1
        for t_list, v_list, v in ((ts, xs, s.x), (tz, zs, s.z)):
            t_list.append(s.time)
            v_list.append(v)
            if len(t_list) > 3:
                del t_list[0], v_list[0]
        h = h_next
        if rows:
            vec = _scalars(model, s)
            rows.append(vec)
            if ev is not None:
                if ev.g(vec) < 0.0:
                    guess_at = _guesser(model, ts, xs, tz, zs)

                    def restep(a, tau, guess_at=guess_at):
                        g = guess_at(a.time + tau)
                        return _checked_step(model, a, current, tau, g, newton_tol)

                    return _locate(
                        model, prev, s, current, ev, rows, n_steps, n_rej, event_tol, restep
                    )
                ev.accept()
    if not (record or ev is not None):
        return s
    return _segment(model, s, rows, n_steps, n_rej, 0)


#: rows of scalar outputs the compiled loop records before it returns to Python
REC_ROWS = 512


def _compiled_loop(
    model: DFN, s: State, current, t_end, rtol, max_step, ev, rows, record, pts, h, n_steps,
    n_rej, fast: _FastStep, event_tol,
):  # fmt: skip
    """The internal steps of :func:`integrate` on the compiled engine: one
    :func:`~battery_env.model.segment.run` call (more when its output buffer fills), the
    event located from its last two points, failures raised as the Python loop raises them."""
    eng, keep = model._engine, fast.keep
    nx, nz, n = model.nx, model.nz, model.n
    ts, xs, tz, zs = pts
    tx, tzz = np.zeros(3), np.zeros(3)
    X, Z = np.empty((3, nx)), np.empty((3, nz))
    kx, kz = len(xs), len(zs)
    tx[:kx], X[:kx] = ts, xs
    tzz[:kz], Z[:kz] = tz, zs
    npts = np.array([kx, kz], dtype=np.int64)
    # state records: 0 the newest accepted point, 1 and 2 the two before (x and z only for 2)
    SX, SZ, SS, SF = np.empty((3, nx)), np.empty((3, nz)), np.zeros((3, n)), np.zeros((3, 3))
    SX[0], SZ[0], SX[1] = s.x, s.z, s.x_prev
    SZ[1] = s.z if s.z_prev is None else s.z_prev
    if s.sens is not None:
        SS[0] = s.sens
    SF[0] = (s.time, s.dt_prev, s.sens is not None)
    ctl = np.array([h, 1.0, 0.0, 0.0, 0.0])
    cnt = np.array([n_steps, n_rej, 0, 0, 0], dtype=np.int64)
    y = np.empty(n)
    on = ev is not None or record
    rec = np.empty((REC_ROWS if on else 0, len(_NAMES)))
    if ev is not None:
        ev_rows, ev_signs, ev_limits = ev.rows.astype(np.int64), ev.signs, ev.limits
        watch = np.array(ev._watch, dtype=np.bool_)
    else:
        ev_rows, ev_signs, ev_limits = np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        watch = np.zeros(0, dtype=np.bool_)
    ctl_c = np.array([SAFETY, GROW, SHRINK, KI, KP, MIN_STEP, V_FLOOR])
    n0 = n_steps
    while True:
        code = _seg.run(
            current, t_end, rtol, max_step, eng.thermal, fast.tol, model.max_newton,
            bool(eng.project), keep.matrix, keep.pivots, keep.meta, keep.gam_tol,
            keep.max_rate, keep.far, fast.m_ptr, fast.m_idx, fast.m_val, tx, X, tzz, Z, npts,
            SX, SZ, SS, SF, ctl, cnt, y, rec, record, ev is not None, ev_rows, ev_signs,
            ev_limits, watch, ctl_c, eng.kd, eng.od, keep.cond, fast.iv0, fast.iv1,
            fast.v_scale,
        )  # fmt: skip
        k = int(cnt[_seg.N_REC])
        rows.extend(rec[:k].copy())
        cnt[_seg.N_REC] = 0
        if code != _seg.FULL:
            break
    n_steps, n_rej = int(cnt[_seg.N_STEPS]), int(cnt[_seg.N_REJ])
    if ev is not None:
        ev._watch = watch.tolist()
        ev.active = watch.copy()

    def state(r: int) -> State:
        """Record ``r`` as a State (its own copies)."""
        arrs = [SX[r].copy(), SZ[r].copy(), SX[r + 1].copy(), SZ[r + 1].copy()]
        sens = SS[r].copy() if SF[r, _seg.R_SENS] else None
        for a in arrs + ([sens] if sens is not None else []):
            a.setflags(write=False)
        x, z, xp, zp = arrs
        t, dt = float(SF[r, _seg.R_T]), float(SF[r, _seg.R_DT])
        return model._trusted(State(t, current, x, z, xp, dt, zp, current, sens, model.signature))

    last = s if n_steps == n0 else state(0)
    if code == _seg.DONE:
        return last if not on else _segment(model, last, rows, n_steps, n_rej, 0)
    if code == _seg.EVENT:
        prev = s if n_steps == n0 + 1 else state(1)
        pts = (tx[: npts[0]].tolist(), list(X[: npts[0]].copy()))
        pts += (tzz[: npts[1]].tolist(), list(Z[: npts[1]].copy()))

        def restep(a, tau, pts=pts):
            return fast.step(a, current, tau, a.time + tau, *pts)[0]

        return _locate(model, prev, last, current, ev, rows, n_steps, n_rej, event_tol, restep)
    if code == _seg.INTERNAL:
        raise SolverError("internal error: kernel arrays do not match the model layout")
    h = float(ctl[_seg.C_H])
    if code == _seg.FAILED:
        try:
            eng._fail(int(cnt[_seg.F_STATUS]), int(cnt[_seg.F_INDEX]), ctl[3], y, ctl[4])
        except NewtonFailure as err:
            _give_up(model, last, current, h, err)
    _give_up(model, last, current, h, None)


class _FastStep:
    """The checked internal step of the compiled engine in one kernel call
    (:func:`~battery_env.model.kernel_reuse.checked_step`): the predictor, Newton with the
    segment's kept factorisation (without, then with the flux projection, as
    :func:`_checked_step`) and the error norm's matrix-vector product."""

    def __init__(self, model: DFN, norm: _ErrorNorm, keep, tol: float, v_scale: float):
        self.model = model
        self.iv0, self.iv1, self.v_scale = norm.iv0, norm.iv1, float(v_scale)
        self.eng = model._engine
        self.keep = keep
        self.tol = tol
        csr = model.__dict__.get("_error_norm_csr")
        if csr is None:  # the error-norm rows in CSR form, once per model
            M = norm.M
            rows, cols = np.nonzero(M)
            csr = (
                np.searchsorted(rows, np.arange(M.shape[0] + 1)).astype(np.int64),
                cols.astype(np.int64),
                np.ascontiguousarray(M[rows, cols]),
            )
            model.__dict__["_error_norm_csr"] = csr
        self.m_ptr, self.m_idx, self.m_val = csr
        self.xpred = np.empty(model.nx)

    def step(self, s: State, current: float, h: float, t_new: float, ts, xs, tz, zs):
        """``(new state, max |M (x - x_pred)|)``; NewtonFailure as ``_bdf_step`` raises it."""
        m, eng, keep = self.model, self.eng, self.keep
        kx, kz = len(xs), len(zs)
        tx = np.array(ts[-3:] + [0.0] * (3 - kx))
        tzz = np.array(tz[-3:] + [0.0] * (3 - kz))
        X = xs + [xs[-1]] * (3 - kx)
        Z = zs + [zs[-1]] * (3 - kz)
        y = np.empty(m.n)
        sens = np.empty(m.n)
        st, idx, val, enorm = _kr.checked_step_call(
            tx, kx, X[0], X[1], X[2], tzz, kz, Z[0], Z[1], Z[2], t_new, s.x, s.x_prev,
            float(s.dt_prev), h, current, eng.thermal, self.tol, m.max_newton,
            bool(eng.project), keep.matrix, keep.pivots, keep.meta, keep.gam_tol,
            keep.max_rate, keep.far, self.m_ptr, self.m_idx, self.m_val, y, sens, self.xpred,
            keep.cond, self.iv0, self.iv1, self.v_scale, *eng.kd,
        )  # fmt: skip
        if st != 0:
            eng._fail(st, idx, val, y, t_new)
        nx = m.nx
        x_new, z_new = y[:nx], y[nx:]
        x_new.setflags(write=False)
        z_new.setflags(write=False)
        sens.setflags(write=False)
        new = State(t_new, current, x_new, z_new, s.x, h, s.z, s.current, sens, m.signature)
        return new, enorm


def _first_step(model: DFN, s: State, current: float, h: float, keep) -> State:
    """The first internal step after a current change: the closed loop's step
    (:meth:`DFN._advance <battery_env.model.dfn.DFN._advance>`, with every rescue). On the
    compiled engine (``keep``) the same BDF step (coefficients, guess, flux projection,
    Newton tolerance and full Newton while the update exceeds 1e-3, as
    :func:`~battery_env.model.kernel.newton_step`) is tried first with the condensed
    matrix, kept for the next steps (the result equals the closed loop's to the Newton
    tolerance; a step from rest with a full LU in every iteration cost as much as a dozen
    internal steps on chen2020); the closed loop's step when that Newton fails."""
    if keep is not None:
        eng = model._engine
        hist_ok = s.x_prev is not None
        use_sens = s.sens is not None and current != s.current and s.dt_prev == h
        sens_in = s.sens if use_sens else model._no_sens
        if not hist_ok and current != s.current and REST_SENSITIVITY:
            # a state without history (a new or reset cell): its own step's sensitivity
            # makes the guess (from rest on chen2020: 0.78 -> 0.45 ms for this step, 1-3.5 %
            # less CPU for a whole 1C charge or discharge)
            rs = np.empty(model.n)
            if _kr.step_sensitivity_call(
                s.x, s.z, float(s.current), h, eng.thermal, rs, *keep.cond, *eng.kd
            ) == 0:  # fmt: skip
                sens_in, use_sens = rs, True
        y, sens = np.empty(model.n), np.empty(model.n)
        st, _, _, _ = _kr.bdf_step_call(
            s.x, s.x_prev if hist_ok else s.x, s.z, s.z_prev if hist_ok else s.z,
            sens_in, float(s.dt_prev) if hist_ok else 0.0,
            current == s.current == s.current_prev, current - s.current if use_sens else 0.0,
            h, current, eng.thermal, model.newton_tol, model.max_newton, bool(eng.project),
            keep.matrix, keep.pivots, keep.meta, keep.gam_tol, keep.max_rate, FIRST_FAR, y,
            sens, keep.cond, *eng.kd,
        )  # fmt: skip
        if st == 0:
            nx = model.nx
            for a in (y, sens):
                a.setflags(write=False)
            return State(
                s.time + h, current, y[:nx], y[nx:], s.x, h, s.z, s.current, sens,
                model.signature,
            )  # fmt: skip
    return model._advance(s, current, h)


#: the first step's Newton refactorises while the scaled update exceeds this (as
#: :func:`~battery_env.model.kernel.newton_step`)
FIRST_FAR = 1e-3

#: The first internal step from a state without history (a new or reset cell) guesses with
#: the state's own current sensitivity (:func:`~battery_env.model.kernel_reuse.step_sensitivity`,
#: one factorisation); False: with the state itself, as the closed loop does.
REST_SENSITIVITY = True


def _new_keep(model: DFN):
    """A kept factorisation for the internal steps of one segment (compiled engine), else
    None (the NumPy engine refactorises as always): a
    :class:`~battery_env.model.compiled.KeptFactorisation` of the condensed Newton matrix
    (:mod:`~battery_env.model.condensed`; the full banded one without :data:`CONDENSE`),
    its maps as ``cond``."""
    eng = model._engine
    if not REUSE_FACTORISATION or not isinstance(eng, CompiledEngine):
        return None
    cond = model.__dict__.get("_condensation") if CONDENSE else _cd.band_only()
    if cond is None:  # built once per model
        cond = model.__dict__["_condensation"] = _cd.build(model.layout)
    keep = _Kept(cond, *_kr.keep_arrays(eng.kd, cond))
    keep.meta[_kr.KEEP_EARLY] = 1.0 if EARLY_STOP else 0.0
    return keep


class _Kept(KeptFactorisation):
    """A :class:`~battery_env.model.compiled.KeptFactorisation` with its linear algebra:
    ``cond``, the :class:`~battery_env.model.condensed.Condensation` its arrays are sized
    for."""

    def __init__(self, cond: _cd.Condensation, *arrays: np.ndarray):
        super().__init__(*arrays)
        self.cond = cond


def _checked_step(
    model: DFN, s: State, current: float, h: float, guess: np.ndarray, tol: float
) -> State:
    """One internal BDF2 step from the predictor, Newton without the compiled engine's flux
    projection first (the projection globalises Newton for Pade particles at extreme currents
    but stops it converging on steps of minutes: measured on marquis2019 at 1C, no step of
    200 s or more converged with it, every one up to 600 s without), then with it. A fresh
    Newton matrix in every solve: the path without a kept factorisation (the NumPy engine,
    or ``REUSE_FACTORISATION`` off); :class:`_FastStep` is the compiled engine's."""
    eng = model._engine
    project = getattr(eng, "project", False)
    if project:
        eng.project = False
        try:
            return model._bdf_step(s, current, h, guess, tol)
        except NewtonFailure as err:
            if err.domain is not None:
                raise
        finally:
            eng.project = project
    return model._bdf_step(s, current, h, guess, tol)


def _give_up(model: DFN, s: State, current: float, h: float, err: Exception | None):
    """Raise the model's error for a segment that cannot advance past ``s``."""
    dom = getattr(err, "domain", None)
    if dom is not None:
        raise dom
    raise SolverError(
        f"long step: no internal step of at least {MIN_STEP:g} s is accepted at t = "
        f"{s.time:.6g} s, I = {current:.6g} A/m^2" + (f": {err}" if err is not None else "")
    )


def _segment(model: DFN, s: State, rows: list, n_steps, n_rej, n_event, event=None) -> Segment:
    traj = np.array(rows).T
    trajectory = {name: traj[i].copy() for i, name in enumerate(_NAMES)}
    return Segment(s, model._outputs(s), event, trajectory, n_steps, n_rej, n_event)


def _guesser(model: DFN, ts, xs, tz, zs):
    """Newton guesses ``[x; z]`` at a time between accepted points: the interpolant of the
    last accepted points (copies of the lists, which the caller goes on changing)."""
    ts, xs, tz, zs = list(ts), list(xs), list(tz), list(zs)
    nx = model.nx

    def guess_at(t: float) -> np.ndarray:
        y = np.empty(model.n)
        y[:nx] = _predict(ts, xs, t)
        y[nx:] = _predict(tz, zs, t) if len(zs) > 1 else zs[-1]
        return y

    return guess_at


def _bracket_root(g0: float, g1: float, w: float, t2: float, g2: float) -> float:
    """An estimate of the zero in ``(0, w)`` of a margin known at ``(0, g0)``, ``(w, g1)``
    (``g0 > 0 > g1``) and ``(t2, g2)``: the quadratic through the three when they are spread
    evenly (the smallest distance between two of them at least :data:`QUADRATIC_SPREAD` of
    the largest), else the line through the closest two (the local slope: a margin of
    re-steps is not a polynomial over a whole internal step), else the secant."""
    sec = w * g0 / (g0 - g1)
    if not (np.isfinite(t2) and np.isfinite(g2)) or t2 == 0.0 or t2 == w:
        return sec
    spans = (w, abs(t2), abs(t2 - w))
    if min(spans) < QUADRATIC_SPREAD * max(spans):
        ta, ga, tb, gb = (0.0, g0, t2, g2) if spans[1] <= spans[2] else (w, g1, t2, g2)
        if spans[0] <= min(spans[1], spans[2]) or ga == gb:
            return sec
        r = ta - ga * (tb - ta) / (gb - ga)
        return float(r) if 0.0 < r < w else sec
    d1 = (g1 - g0) / w
    c = ((g2 - g0) / t2 - d1) / (t2 - w)
    B = d1 - c * w  # c s^2 + B s + g0 = 0
    disc = B * B - 4.0 * c * g0
    if c == 0.0 or not np.isfinite(c) or disc < 0.0:
        return sec
    q = -0.5 * (B + np.copysign(np.sqrt(disc), B))
    for r in (q / c, g0 / q if q != 0.0 else np.nan):
        if 0.0 < r < w:
            return float(r)
    return sec


def _locate(model: DFN, a: State, b: State, current, ev: _Stop, rows, n_steps, n_rej, tol,
            restep=None):  # fmt: skip
    """Find the first zero of the smallest margin between the accepted states ``a`` and
    ``b`` (``rows[-2]``, ``rows[-1]`` their outputs) by re-stepping from ``a``
    (``restep(a, tau)``: the checked step from the predictor of the accepted points, when
    given); the segment ends at the feasible end of the final bracket."""
    va, vb = rows[-2], rows[-1]
    it = _NAMES.index("time")
    lo, hi = 0.0, float(b.time - a.time)
    g_lo, g_hi = ev.g(va), ev.g(vb)  # the margins at the bracket's ends
    s_lo, vec_lo, vec_hi = a, va, vb
    n_event = 0
    side = [0, 0]  # the sides the trials landed on: 1 feasible, -1 not
    aimed_past = False  # the last trial aimed past the estimated zero
    width = hi - lo
    polish = True  # one more step when the crossing is estimated far from the feasible end
    # the third point of the estimate: the accepted point before a (a cut-off's margin
    # bends), then the bracket end last replaced
    third = (rows[-3][it] - a.time, ev.g(rows[-3])) if len(rows) >= 3 else (np.nan, np.nan)

    def far_from_lo() -> bool:
        if not (np.isfinite(g_hi) and g_lo > 0.0):
            return False
        return (hi - lo) * g_lo / (g_lo - g_hi) > POLISH_FRACTION * tol

    while n_event < MAX_EVENT_ITERATIONS:
        if hi - lo <= tol:
            if not (polish and far_from_lo()):
                break
            polish = False
        # bisection when a failed or NaN step ends the bracket, or from the sixth trial on
        # when the bracket did not halve in three
        stalled = n_event >= 5 and n_event % 3 == 2 and hi - lo > 0.5 * width
        if n_event % 3 == 2:
            width = hi - lo
        if stalled or not np.isfinite(g_hi):
            tau, past = 0.5 * (lo + hi), False
        else:  # aim just before the estimated zero, or just past it once lo is close
            est = lo + _bracket_root(g_lo, g_hi, hi - lo, third[0] - lo, third[1])
            past = False
            if (aimed_past and side[-1] == 1) or (
                est - lo > POLISH_FRACTION * tol and side[-1] == side[-2] != 0
            ):  # aimed past the zero and still feasible, or two trials on one side: the
                tau = 0.5 * (lo + hi)  # estimate does not hold there (a jump, a plateau)
            elif est - lo <= POLISH_FRACTION * tol:
                tau, past = min(est + AIM_PAST * tol, lo + 0.9 * tol), True
            else:
                tau = est - AIM_BEFORE * tol
            eps = 1e-3 * min(hi - lo, tol)  # strictly inside the bracket
            tau = min(max(tau, lo + eps), hi - eps)
        n_event += 1
        aimed_past = past
        try:
            # re-step from a: after a current change rescued like a closed-loop step
            if restep is not None:
                s = restep(a, tau)
            elif a.current == current:
                s = model._bdf_step(a, current, tau)
            else:
                s = model._advance(a, current, tau)
            vec = _scalars(model, s)
            g = ev.g(vec)
        except (ModelError, NewtonFailure):  # no step there: treat as past the event
            s, vec, g = None, None, -np.inf
        side.append(1 if g >= 0.0 else -1)
        if np.isfinite(g):
            third = (lo, g_lo) if g >= 0.0 else (hi, g_hi)
        if g >= 0.0:
            lo, g_lo, s_lo, vec_lo = tau, g, model._trusted(s), vec
        else:
            hi, g_hi = tau, g
            if vec is not None:
                vec_hi = vec
    name = ev.first(vec_hi)
    if s_lo is a:  # the crossing is within tol of a: end there
        rows.pop()
        n_steps -= 1
    else:
        rows[-1] = vec_lo
    return _segment(model, s_lo, rows, n_steps, n_rej, n_event, event=name)
