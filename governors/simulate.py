"""Closed loops on the bare model: govern any policy outside an environment.

:func:`simulate` runs ``n_steps`` control steps of ``dt`` from a state: at each step the policy
gives a reference current, the governor (if any) scales it, and the model advances. A policy
is any of:

- a number: a constant reference current [A/m^2];
- a function ``policy(t, outputs) -> i_ref`` of the time [s] and the present
  :class:`~battery_env.Outputs` (e.g. a pulse train or a drive-cycle profile);
- an object with SB3's ``predict(obs, state=None, episode_start=None, deterministic=True)``
  (a stable-baselines3 model or a baseline of :mod:`agents.baselines`), with ``observe(state,
  outputs) -> obs`` and ``action_to_current(action) -> i_ref`` to translate (for a policy
  trained on an environment ``env``: ``env.unwrapped.observe`` and
  ``env.unwrapped.action_to_current``).

>>> from battery_env import DFN
>>> from governors import MRG, simulate
>>> model = DFN("paper")
>>> pulse = lambda t, out: -201.0 if t % 20 < 10 else 0.0      # the paper's 3C pulses
>>> traj = simulate(model, model.initial_state(ocv=3.88), pulse, 20, governor=MRG(model))
>>> bool(traj.outputs["eta_sr"][1:].min() >= 0.0)
True
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from battery_env import DFN, ModelError, State
from battery_env._checks import ArgumentTypeError, boolean, integer
from battery_env.constraints import ConstraintSet
from battery_env.estimation import Sensor
from battery_env.model.outputs import SCALAR_OUTPUTS

from .base import Governor, check_dt, check_state
from .feedback import (
    check_backoff,
    feed_estimator,
    govern_estimate,
    make_estimator,
    start_estimator,
)

__all__ = ["Trajectory", "reference_from_policy", "simulate"]

Reference = Callable[[State, Any], float]


def reference_from_policy(
    policy: Any,
    observe: Callable[[State, Any], Any] | None = None,
    action_to_current: Callable[[Any], float] | None = None,
    deterministic: bool = True,
) -> Reference:
    """A function ``(state, outputs) -> i_ref`` from any kind of policy (see the module notes).

    Raises
    ------
    ValueError
        A ``predict`` policy without ``observe`` or ``action_to_current`` (named), or a
        policy of no supported kind.
    """
    if hasattr(policy, "predict"):
        if observe is None:
            raise ValueError("observe: a predict() policy needs observe(state, outputs) -> obs")
        if action_to_current is None:
            raise ValueError(
                "action_to_current: a predict() policy needs action_to_current(action) -> A/m^2"
            )
        memory = {"state": None, "start": np.array([True])}

        def ref(state: State, out: Any) -> float:
            action, memory["state"] = policy.predict(
                observe(state, out),
                state=memory["state"],
                episode_start=memory["start"],
                deterministic=deterministic,
            )
            memory["start"] = np.array([False])
            return float(np.asarray(action_to_current(action), dtype=float).reshape(-1)[0])

        return ref
    if isinstance(policy, int | float | np.integer | np.floating) and not isinstance(policy, bool):
        value = float(policy)
        return lambda state, out: value
    if callable(policy):
        return lambda state, out: float(policy(float(state.time), out))
    raise ValueError(
        f"policy: expected a number, a function (t, outputs) -> A/m^2 or an object with "
        f"predict(), got {type(policy).__name__}"
    )


@dataclass
class Trajectory:
    """The record of a closed loop.

    Per-step arrays (length ``n``, one per control step taken) describe the decision at the
    start of the step; ``outputs`` has ``n + 1`` entries per name, the first for the initial
    state.

    Attributes
    ----------
    time : ndarray (n + 1,)
    outputs : dict[str, ndarray (n + 1,)]
        Every scalar output of :data:`battery_env.SCALAR_OUTPUTS`.
    i_ref, current, beta : ndarray (n,)
        Reference and applied current [A/m^2], and ``beta`` (1 without a governor).
    n_forward_sims : ndarray (n,) of int
    limiting : list of (str or None), length n
    feasible : ndarray (n,) of bool
    current_limit, power_capacity : ndarray (n,) or None
        When the governor gives them (LMRG).
    final_state : State
    error : str or None
        The model error that ended the run early, if any (the step it happened in is not
        recorded).
    cpu_governor, cpu_model : float
        Process time [s] spent in the governor and in the plant's own model steps (when the
        governor already simulated the step the plant takes, that step is reused and costs
        the plant nothing).
    cpu_step : ndarray (n,)
        Process time [s] of each control step (policy, governor, plant and estimator).
    soc_estimate, soc_std : ndarray (n + 1,) or None
        With an estimator in the loop: the estimated SOC and its standard deviation after
        each measurement (the first from the initial reading); the true SOC is
        ``outputs["soc"]``.
    estimate_outputs, estimate_std : dict[str, ndarray (n + 1,)] or None
        With an estimator: the estimated value and standard deviation of every output the
        estimator reports (``eta_sr``, ``ce_x0``, ``ce_xL``, the ``theta_*`` faces,
        ``temperature``, ``voltage``).
    cpu_estimator : ndarray (n,)
        Process time [s] of each estimator update (empty without an estimator).
    backoff : float
        The back-off (multiple of each constrained output's standard deviation) used.
    violation_time : float or None
        With a governor: time [s] the TRUE plant spent in violation of a hard constraint of
        the governor's nominal set, checked at the end of every control step (each
        violating step counts ``dt``); see :meth:`time_in_violation`.
    """

    time: np.ndarray
    outputs: dict[str, np.ndarray]
    i_ref: np.ndarray
    current: np.ndarray
    beta: np.ndarray
    n_forward_sims: np.ndarray
    limiting: list
    feasible: np.ndarray
    current_limit: np.ndarray | None
    power_capacity: np.ndarray | None
    final_state: State
    error: str | None = None
    cpu_governor: float = 0.0
    cpu_model: float = 0.0
    cpu_step: np.ndarray = field(default_factory=lambda: np.zeros(0))
    soc_estimate: np.ndarray | None = None
    soc_std: np.ndarray | None = None
    estimate_outputs: dict[str, np.ndarray] | None = None
    estimate_std: dict[str, np.ndarray] | None = None
    cpu_estimator: np.ndarray = field(default_factory=lambda: np.zeros(0))
    backoff: float = 0.0
    violation_time: float | None = None

    @property
    def n_steps(self) -> int:
        """Control steps taken."""
        return int(self.i_ref.size)

    def margins(self, constraints: ConstraintSet) -> np.ndarray:
        """Margins ``(n_constraints, n + 1)`` of every recorded state."""
        return constraints.margins_array(self.outputs)

    def time_in_violation(self, constraints: ConstraintSet, hard_only: bool = True) -> float:
        """Time [s] the recorded (true) states violate ``constraints`` (hard ones by default).

        Every recorded state after the first that violates some constraint (a NaN output
        counts) adds the length of the step that led to it.
        """
        cs = constraints.hard if hard_only else constraints
        if len(cs) == 0 or self.n_steps == 0:
            return 0.0
        bad = ~(self.margins(cs)[:, 1:] >= 0.0).all(axis=0)
        return float(np.diff(self.time)[bad].sum())

    def violations(self, constraints: ConstraintSet, skip_initial: bool = True) -> list[str]:
        """Names of the constraints violated at some recorded state (after the first one)."""
        m = self.margins(constraints)
        if skip_initial:
            m = m[:, 1:]
        bad = ~(m >= 0.0).all(axis=1)
        return [n for n, b in zip(constraints.names, bad, strict=True) if b]


def simulate(
    model: DFN,
    state: State,
    policy: Any,
    n_steps: int,
    governor: Governor | None = None,
    dt: float | None = None,
    observe: Callable[[State, Any], Any] | None = None,
    action_to_current: Callable[[Any], float] | None = None,
    stop_on_error: bool = True,
    *,
    estimator: Any = None,
    sensor: Sensor | None = None,
    backoff: float = 0.0,
    seed: int = 0,
) -> Trajectory:
    """Run a (governed) closed loop of ``policy`` on ``model`` from ``state``.

    Parameters
    ----------
    model : DFN
        The plant.
    state : State
        Initial state (not modified).
    policy
        Number, function ``(t, outputs) -> i_ref`` or ``predict()`` object (module notes).
    n_steps : int
        Control steps.
    governor : Governor, optional
        Scales each reference; ``None`` applies it unchanged. Its memory is reset first. It may
        predict with a different model than the plant (model-mismatch studies).
    dt : float, optional
        Control step [s]; defaults to the governor's (1 s without one) and must equal it.
    observe, action_to_current : callable, optional
        Needed for ``predict()`` policies.
    stop_on_error : bool
        End the run (recording ``error``) when the plant's model (or the estimator) fails;
        else re-raise.
    estimator : estimator or callable, optional
        Output feedback: an estimator (e.g. ``EKF(model)``) or a factory ``f(model) ->
        estimator`` (e.g. ``EKF``), made with the governor's model (the plant's without a
        governor; see :func:`governors.feedback.make_estimator`). It is fed a ``sensor``
        reading of the plant at the start and after every step; the governor and the policy
        act on its estimate, never on the plant's state (a function policy gets the outputs
        of the estimated state, a ``predict()`` policy observes the estimated state). An
        instance is copied, so it can be reused.
    sensor : Sensor, optional
        What reads the plant for the estimator (default ``Sensor()``); only with
        ``estimator``.
    backoff : float
        With an estimator and a governor: tighten each constraint by ``backoff`` standard
        deviations of its estimated output (a one-sided Gaussian confidence level
        ``Phi(backoff)`` per constraint, e.g. 1.645 ~ 95 %; see :mod:`governors.feedback`).
        Default 0 (certainty equivalence).
    seed : int
        Seed of the sensor's noise (default 0).

    Returns
    -------
    Trajectory

    Raises
    ------
    TypeError, ValueError
        An argument of the wrong kind or out of range (named): ``model`` not a DFN, ``state``
        not one of its states, ``n_steps`` not an integer >= 0, ``governor`` not a
        :class:`Governor`, ``dt`` not > 0 or not the governor's, a policy of no supported kind,
        ``sensor`` / ``backoff`` without an estimator, ``backoff`` negative, an estimator
        of another model than the governor's.

    Examples
    --------
    The plant a perturbed copy of the cell, the governor and the EKF on the nominal model:

    >>> from battery_env import params
    >>> from battery_env.estimation import EKF, Sensor
    >>> from governors import MRG
    >>> model = DFN("paper")
    >>> plant = DFN(params.perturb(params.get("paper"), diffusivity=1.1, capacity=0.95))
    >>> traj = simulate(plant, plant.initial_state(soc=0.3), -67.0, 5, governor=MRG(model),
    ...                 estimator=EKF, sensor=Sensor(), backoff=1.645, seed=1)
    >>> traj.soc_estimate.shape, traj.violation_time
    ((6,), 0.0)
    """
    if not isinstance(model, DFN):
        raise ArgumentTypeError(f"model must be a battery_env DFN, got {type(model).__name__}")
    state = check_state(model, state)
    n_steps = integer("n_steps", n_steps, lo=0)
    if governor is not None and not isinstance(governor, Governor):
        raise ArgumentTypeError(f"governor must be a Governor, got {type(governor).__name__}")
    stop_on_error = boolean("stop_on_error", stop_on_error)
    ref = reference_from_policy(policy, observe, action_to_current)
    if dt is None:
        dt = governor.dt if governor is not None else 1.0
    dt, _ = check_dt(dt)
    if governor is not None:
        if abs(governor.dt - dt) > 1e-12 * dt:
            raise ValueError(
                f"dt: {dt:g} s differs from the governor's control step {governor.dt:g} s"
            )
        governor.reset()
    backoff = check_backoff(backoff)
    seed = integer("seed", seed, lo=0)
    est = None
    if estimator is None:
        if sensor is not None:
            raise ValueError("sensor: only used with an estimator (pass estimator=...)")
        if backoff != 0.0:
            raise ValueError("backoff: only used with an estimator (pass estimator=...)")
    else:
        if sensor is None:
            sensor = Sensor()
        if not isinstance(sensor, Sensor):
            raise ArgumentTypeError(f"sensor must be a Sensor, got {type(sensor).__name__}")
        est_model = governor.model if governor is not None else model
        est = make_estimator(estimator, est_model, sensor)
        rng = np.random.default_rng(seed)
    # the governor's own first trial step is the plant's step only if it is the same model
    # and it predicted from the plant's own state (never with an estimator)
    reuse = governor is not None and governor.model is model and est is None
    out = model.outputs(state)
    rec = [out.as_dict()]
    soc_est, soc_sd, est_rec, est_sd, cpu_est = [], [], [], [], []

    def record(e) -> None:
        soc_est.append(float(e.soc))
        soc_sd.append(float(e.soc_std))
        est_rec.append(dict(e.outputs))
        est_sd.append(dict(e.output_std))

    if est is not None:
        estimate = start_estimator(est, sensor.measure(out, rng))
        record(estimate)
        est_out = est.model.outputs(estimate.state)
    i_refs, cur, betas, nfs, lims, feas, clim, pcap, cpu = [], [], [], [], [], [], [], [], []
    cpu_gov = cpu_model = 0.0
    error = None
    s = state
    for _ in range(n_steps):
        t_start = _time.process_time()
        # the policy sees the estimate when there is one, never the plant's state
        i_ref = ref(s, out) if est is None else ref(estimate.state, est_out)
        nxt = None
        if governor is None:
            res_cur, beta, nf, lim, ok = i_ref, 1.0, 0, None, True
        else:
            t0 = _time.process_time()
            if est is None:
                res = governor(s, i_ref)
            else:
                res = govern_estimate(governor, estimate, i_ref, backoff)
            cpu_gov += _time.process_time() - t0
            res_cur, beta, nf, lim, ok = (
                res.current,
                res.beta,
                res.n_forward_sims,
                res.limiting,
                res.feasible,
            )
            if res.current_limit is not None:
                clim.append(res.current_limit)
                pcap.append(res.power_capacity)
            if reuse and res.steps:
                nxt = res.steps[0]
        if nxt is None:  # the governor did not simulate this step already
            t0 = _time.process_time()
            try:
                nxt = model.step(s, res_cur, dt)
            except ModelError as err:
                cpu_model += _time.process_time() - t0
                if not stop_on_error:
                    raise
                error = f"{type(err).__name__}: {err}"
                if clim and len(clim) > len(i_refs):
                    clim.pop()
                    pcap.pop()
                break
            cpu_model += _time.process_time() - t0
        if est is not None:
            meas = sensor.measure(nxt[1], rng)
            t0 = _time.process_time()
            try:
                new_estimate = feed_estimator(est, meas, dt)
                new_out = est.model.outputs(new_estimate.state)
            except (ModelError, ValueError, RuntimeError, ArithmeticError,
                    np.linalg.LinAlgError) as err:  # fmt: skip
                if not stop_on_error:
                    raise
                error = f"estimator: {type(err).__name__}: {err}"
                if clim and len(clim) > len(i_refs):
                    clim.pop()
                    pcap.pop()
                break
            cpu_est.append(_time.process_time() - t0)
            estimate, est_out = new_estimate, new_out
            record(estimate)
        s, out = nxt
        cpu.append(_time.process_time() - t_start)
        rec.append(out.as_dict())
        i_refs.append(i_ref)
        cur.append(res_cur)
        betas.append(beta)
        nfs.append(nf)
        lims.append(lim)
        feas.append(ok)
    outputs = {k: np.array([r[k] for r in rec]) for k in SCALAR_OUTPUTS}
    if governor is not None and governor.nominal_constraints is not None:
        governor.tighten(None)  # leave the governor as it was given: nominal constraints
    est_fields: dict[str, Any] = {}
    if est is not None:
        names = list(est_rec[0])
        est_fields = {
            "soc_estimate": np.array(soc_est),
            "soc_std": np.array(soc_sd),
            "estimate_outputs": {k: np.array([r[k] for r in est_rec]) for k in names},
            "estimate_std": {k: np.array([r[k] for r in est_sd]) for k in names},
            "cpu_estimator": np.array(cpu_est, dtype=float),
        }
    traj = Trajectory(
        time=outputs["time"].copy(),
        outputs=outputs,
        i_ref=np.array(i_refs, dtype=float),
        current=np.array(cur, dtype=float),
        beta=np.array(betas, dtype=float),
        n_forward_sims=np.array(nfs, dtype=int),
        limiting=lims,
        feasible=np.array(feas, dtype=bool),
        current_limit=np.array(clim, dtype=float) if clim else None,
        power_capacity=np.array(pcap, dtype=float) if pcap else None,
        final_state=s,
        error=error,
        cpu_governor=cpu_gov,
        cpu_model=cpu_model,
        cpu_step=np.array(cpu, dtype=float),
        backoff=backoff,
        **est_fields,
    )
    if governor is not None and governor.nominal_constraints is not None:
        traj.violation_time = traj.time_in_violation(governor.nominal_constraints)
    return traj
