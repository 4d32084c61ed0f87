"""Long steps (``DFN.step`` with ``dt`` above ``long_step_above``) and ``DFN.simulate_until``
(issue 13 item 5): error-controlled adaptive internal steps against 1 s stepping, event stops
at the voltage cut-off and at a constraint, unchanged short steps and failure behaviour.

Measured at the default tolerances (rtol 5e-3, vtol 0.7 mV), against 1 s stepping of the
same model (both with the lumped thermal model): the paper cell's 1C discharge as one 1500 s
step 0.15 mV, 6e-14 SOC, 6 mK, in 68 internal steps (+2 rejected); chen2020 (default
15/5/15 mesh, 12 finite-volume shells) as one 3000 s step 0.02 mV, 8 mK, in 66 (+2); full
1C discharges and charges to the cut-off on every set within 0.67 mV (prada2013's
discharge 3.6 mV before the voltage row of the error test, 0.45 mV with it); voltage
cut-off events of
full 1C discharges and charges within 0.006 s (chen2020 discharge, 76 steps) and 0.38 s
(chen2020 charge from 10 %, 49 steps; paper charge from 25 %: 0.23 s, 40 steps) of the
interpolated 1 s crossing: a charge's voltage rises slowly at the cut-off.
"""

from __future__ import annotations

import numpy as np
import pytest

from battery_env import DFN, constraints
from battery_env.model import longstep
from battery_env.model.errors import ModelDomainError, SolverError

# (set, start SOC, C-rate, duration of the one long step [s]: before any cut-off or domain edge)
_LONG = {
    "paper": (1.0, 1.0, 1500.0),
    "chen2020": (1.0, 1.0, 3000.0),
}


def _one_second(model, state, current, n):
    """``n`` 1 s steps; the outputs after each."""
    out = []
    s = state
    for _ in range(n):
        s, o = model.step(s, current, 1.0)
        out.append(o)
    return s, out


def _first_crossing(model, state, current, margin, n_max):
    """The interpolated time at which ``margin(outputs)`` first turns negative in 1 s steps."""
    s, prev = state, margin(model.outputs(state))
    for k in range(1, n_max + 1):
        s, o = model.step(s, current, 1.0)
        g = margin(o)
        if g < 0.0:
            return (k - 1) + prev / (prev - g)
        prev = g
    raise AssertionError("no crossing")


@pytest.fixture(scope="module")
def models():
    return {name: DFN(name) for name in _LONG}


@pytest.mark.parametrize("name", sorted(_LONG))
def test_one_long_step_matches_1s_stepping(models, name):
    """A 1C discharge as one long step: within 1 mV, 1e-4 SOC and 20 mK of 1 s stepping,
    in at most 80 internal steps (measured: paper 68 steps, 0.15 mV, 6 mK; chen2020 66,
    0.02 mV, 8 mK)."""
    m = models[name]
    soc, c_rate, T = _LONG[name]
    s0 = m.initial_state(soc=soc)
    current = c_rate * m.one_c
    _, ref = _one_second(m, s0, current, int(T))
    s1, out = m.step(s0, current, T)
    assert out.time == pytest.approx(T, abs=1e-9)
    assert abs(out.voltage - ref[-1].voltage) < 1e-3
    assert abs(out.soc - ref[-1].soc) < 1e-4
    assert abs(out.temperature - ref[-1].temperature) < 2e-2
    seg = m.simulate_until(s0, current, T)
    assert seg.event is None and seg.n_steps <= 80
    # step() is the same integration: the same end state
    assert np.array_equal(seg.state.x, s1.x) and np.array_equal(seg.state.z, s1.z)
    # the trajectory: start plus every internal step, times increasing to T
    t = seg.trajectory["time"]
    assert t.size == seg.n_steps + 1 and t[0] == 0.0 and t[-1] == pytest.approx(T)
    assert np.all(np.diff(t) > 0)
    # the state carries the last internal step as its BDF history
    assert s1.dt_prev == pytest.approx(t[-1] - t[-2])
    # and 1 s stepping continues from it as from any state
    _, o2 = m.step(s1, current, 1.0)
    assert abs(o2.voltage - ref[-1].voltage) < 2e-3


@pytest.mark.parametrize("name", ["paper", "chen2020"])
def test_short_steps_take_todays_path(models, name, monkeypatch):
    """dt <= long_step_above (60 s) is one BDF step, exactly as before: the same transition as
    a model with long steps switched off, bit for bit."""
    m = models[name]
    off = DFN(name, long_step_above=np.inf)
    s_on = s_off = m.initial_state(soc=0.6)
    for dt, c in ((1.0, 1.0), (1.0, -2.0), (10.0, 0.5), (60.0, 1.0)):
        s_on, o_on = m.step(s_on, c * m.one_c, dt)
        s_off, o_off = off.step(s_off, c * m.one_c, dt)
        assert np.array_equal(s_on.x, s_off.x) and np.array_equal(s_on.z, s_off.z)
        assert o_on.voltage == o_off.voltage
    calls = []
    bdf = m._bdf_step
    monkeypatch.setattr(m, "_bdf_step", lambda *a, **k: calls.append(a[2]) or bdf(*a, **k))
    # the compiled engine's internal steps run in one kernel call (the segment loop)
    run = longstep._seg.run
    monkeypatch.setattr(longstep._seg, "run", lambda *a: calls.append("loop") or run(*a))
    m.step(s_on, m.one_c, 60.0)
    assert calls == [60.0]
    calls.clear()
    s1, _ = m.step(s_on, m.one_c, 1.0)
    calls.clear()
    s2, _ = m.step(s1, m.one_c, 61.0)
    assert calls == ["loop"]
    seg = m.simulate_until(s1, m.one_c, 61.0)  # the same integration, with its trajectory
    assert np.array_equal(seg.state.x, s2.x)
    h = np.diff(seg.trajectory["time"])
    assert h.size > 1 and h.max() < 61.0  # error-controlled internal steps


# (set, start SOC, C-rate): full 1C discharges and charges to the voltage cut-off
_CUTOFF = [
    ("chen2020", 1.0, 1.0),
    ("chen2020", 0.1, -1.0),
    ("paper", 0.25, -1.0),
]


@pytest.mark.parametrize("name, soc, c_rate", _CUTOFF)
def test_voltage_cutoff_event_within_1s_of_1s_stepping(models, name, soc, c_rate):
    m = models[name]
    p = m.params
    s0 = m.initial_state(soc=soc)
    current = c_rate * m.one_c
    discharge = current > 0

    def margin(o):
        return o.voltage - p.v_min if discharge else p.v_max - o.voltage

    t_ref = _first_crossing(m, s0, current, margin, 20000)
    seg = m.simulate_until(s0, current, 20000.0, stop="voltage")
    assert seg.event == ("voltage_min" if discharge else "voltage_max")
    assert abs(seg.time - t_ref) < 1.0
    assert margin(seg.outputs) >= 0.0 and margin(seg.outputs) < 2e-3
    assert seg.n_steps <= 100 and seg.n_event_steps <= 20
    assert seg.trajectory["voltage"][-1] == seg.outputs.voltage


def test_constraint_event_plating_onset_in_a_charge(models):
    """A ConstraintSet as the stop: chen2020's 1C charge from 10 % plates (eta_sr < 0, as
    PyBaMM's DFN does). eta_sr approaches zero slowly (50 uV/s), so its onset time is
    sensitive to the tolerance: within 5 s of 1 s stepping at the default rtol (measured
    2.1 s, an eta_sr error of 0.1 mV), within 1 s at rtol 5e-4 (0.6 s, 92 steps)."""
    m = models["chen2020"]
    s0 = m.initial_state(soc=0.1)
    cs = constraints.plating()
    t_ref = _first_crossing(m, s0, -m.one_c, lambda o: o.eta_sr, 5000)
    seg = m.simulate_until(s0, -m.one_c, 5000.0, stop=cs)
    assert seg.event == "eta_sr_min"
    assert abs(seg.time - t_ref) < 5.0
    seg = m.simulate_until(s0, -m.one_c, 5000.0, stop=cs, rtol=5e-4)
    assert seg.event == "eta_sr_min"
    assert abs(seg.time - t_ref) < 1.0
    assert 0.0 <= seg.outputs.eta_sr < 1e-3
    # the same with a single Constraint and a bounded internal step
    seg2 = m.simulate_until(s0, -m.one_c, 5000.0, stop=cs["eta_sr_min"], max_step=100.0)
    assert seg2.event == "eta_sr_min" and abs(seg2.time - t_ref) < 5.0
    assert np.max(np.diff(seg2.trajectory["time"])) <= 100.0 + 1e-9


def test_constraint_violated_at_start_is_watched_once_it_holds(models):
    """paper at 100 % SOC violates its theta_n <= 0.9 limit at rest; the discharge still
    stops where a constraint that held is reached (theta_p at the separator, 1.56e3 s)."""
    m = models["paper"]
    s0 = m.initial_state(soc=1.0)
    cs = constraints.default_for(m)
    assert cs.margins(m.outputs(s0))["theta_n_x0_max"] < 0
    seg = m.simulate_until(s0, m.one_c, 20000.0, stop=cs)
    assert seg.event == "theta_p_xLnLs_max"
    assert 1400.0 < seg.time < 1700.0
    assert cs.margins(seg.outputs)["theta_p_xLnLs_max"] >= 0.0


def test_failures_unchanged_and_state_untouched(models):
    """Leaving the domain raises ModelDomainError, a Newton that cannot converge SolverError,
    as a 1 s step does; the input state is unchanged."""
    m = models["chen2020"]
    s0 = m.initial_state(soc=0.3)
    x0, z0 = s0.x.copy(), s0.z.copy()
    with pytest.raises(ModelDomainError):
        m.step(s0, 2.0 * m.one_c, 7200.0)  # far past empty
    with pytest.raises(ModelDomainError):
        m.simulate_until(s0, 2.0 * m.one_c, 7200.0)
    assert np.array_equal(s0.x, x0) and np.array_equal(s0.z, z0)
    weak = DFN("paper", max_newton=1)
    with pytest.raises(SolverError):
        weak.step(weak.initial_state(soc=0.5), 67.0, 600.0)


def test_bad_arguments_are_named(models):
    m = models["paper"]
    s0 = m.initial_state(soc=0.5)
    for kwargs, word in (
        (dict(duration=-1.0), "duration"),
        (dict(duration=float("nan")), "duration"),
        (dict(duration=10.0, stop="volts"), "stop"),
        (dict(duration=10.0, rtol=0.0), "rtol"),
        (dict(duration=10.0, rtol=0.5), "rtol"),
        (dict(duration=10.0, max_step=0.0), "max_step"),
        (dict(duration=10.0, event_tol=-1.0), "event_tol"),
    ):
        with pytest.raises(ValueError, match=word):
            m.simulate_until(s0, 10.0, **kwargs)
    with pytest.raises(TypeError, match="stop"):
        m.simulate_until(s0, 10.0, 10.0, stop=3)
    with pytest.raises(ValueError, match="stop"):
        m.simulate_until(s0, 10.0, 10.0, stop=constraints.ConstraintSet())
    with pytest.raises(ValueError, match="long_step_above"):
        DFN("paper", long_step_above=-1.0)
    with pytest.raises(ValueError, match="long_step_rtol"):
        DFN("paper", long_step_rtol=0.0)
    with pytest.raises(ValueError, match="long_step_vtol"):
        DFN("paper", long_step_vtol=-1e-3)
    with pytest.raises(ValueError, match="vtol"):
        m.simulate_until(s0, 10.0, 10.0, vtol=0.0)
    with pytest.raises(ValueError, match="vtol"):
        m.simulate_until(s0, 10.0, 10.0, vtol=float("nan"))


def test_error_estimate_constants():
    """The estimate's factor is C_c / (C_c + C_p): 2/11 for equal BDF2 steps, and the
    backward-Euler bound h / (2h + h_prev) with two points."""
    f, order = longstep._error_factor([0.0, 1.0, 2.0], 1.0)
    assert order == 3 and f == pytest.approx(2.0 / 11.0, rel=1e-12)
    f, order = longstep._error_factor([0.0, 1.0], 1.0)
    assert order == 2 and f == pytest.approx(1.0 / 3.0, rel=1e-12)
    # the quadratic predictor is exact on quadratics
    ts = [0.0, 1.5, 2.0]
    xs = [np.array([t * t - t + 1.0]) for t in ts]
    assert longstep._predict(ts, xs, 3.7)[0] == pytest.approx(3.7**2 - 3.7 + 1.0, rel=1e-12)


def test_numpy_engine_takes_the_same_long_steps():
    """The readable NumPy engine runs the same error control: the same internal steps and
    the same voltage to within the Newton tolerance of the internal steps (the compiled
    engine reuses its factorised Newton matrix across them, the NumPy one refactorises:
    measured 0.6 uV and 2.4 uK apart after 600 s at 1C on the paper cell; with the same
    Newton both agreed to 6e-13 V)."""
    fast, ref = DFN("paper"), DFN("paper", backend="numpy")
    a = fast.simulate_until(fast.initial_state(soc=0.8), 67.0, 600.0, stop="voltage")
    b = ref.simulate_until(ref.initial_state(soc=0.8), 67.0, 600.0, stop="voltage")
    assert a.n_steps == b.n_steps and a.event is b.event is None
    assert abs(a.outputs.voltage - b.outputs.voltage) < 1e-5
    assert abs(a.outputs.temperature - b.outputs.temperature) < 1e-4


def _full(model, soc, c_rate, stop="voltage", **kw):
    """A full 1C charge or discharge as one ``simulate_until`` and the largest voltage
    difference [V] from 1 s stepping (interpolated) over its internal steps."""
    s0 = model.initial_state(soc=soc)
    current = c_rate * model.one_c
    seg = model.simulate_until(s0, current, 30000.0, stop=stop, **kw)
    s, v = s0, [model.outputs(s0).voltage]
    while len(v) <= int(seg.time) + 1:
        s, o = model.step(s, current, 1.0)
        v.append(o.voltage)
    t = seg.trajectory["time"]
    dev = np.abs(seg.trajectory["voltage"] - np.interp(t, np.arange(len(v)), v))
    return seg, float(np.max(dev))


def test_voltage_error_control_on_a_flat_ocp():
    """prada2013 (LFP, flat OCP) 1C discharge from 100 % as one simulate_until: the voltage
    row of the error test (long_step_vtol, 0.7 mV) keeps it within 1 mV of 1 s stepping
    (measured 0.45 mV, 78 steps); the concentrations and temperature alone (vtol = inf, the
    error control before it) leave it 3.6 mV away, one 558 s internal step running off the
    end of the plateau (30 steps)."""
    m = DFN("prada2013")
    seg, dv = _full(m, 1.0, 1.0)  # the default options
    assert seg.event == "voltage_min"
    assert dv < 1e-3
    assert m.long_step_vtol == longstep.DEFAULT_VTOL == 7e-4
    seg_nv, dv_nv = _full(m, 1.0, 1.0, vtol=np.inf)
    assert dv_nv > 2e-3 and seg_nv.n_steps < seg.n_steps
    assert np.max(np.diff(seg_nv.trajectory["time"])) > 500.0


def test_paper_1c_discharge_leaves_the_domain_before_v_min():
    """The paper cell's 1C discharge from 100 % leaves the model domain (theta_surf_p -> 1
    at 1765 s, V = 3.04 V above v_min = 2.8 V) before its voltage cut-off, in 1 s steps and
    in a long step alike: the 'domain error at t = 1765 s' of a benchmark run over every
    set (scripts/bench_long_steps.py now stops it at theta_p_xL <= 0.99 as well)."""
    m = DFN("paper", thermal=False)
    s0 = m.initial_state(soc=1.0)
    with pytest.raises(ModelDomainError, match="theta_surf_p") as long_err:
        m.simulate_until(s0, m.one_c, 30000.0, stop="voltage")
    s, t = s0, 0
    with pytest.raises(ModelDomainError, match="theta_surf_p") as short_err:
        while t < 2000:
            s, o = m.step(s, m.one_c, 1.0)
            t += 1
            assert o.voltage > m.params.v_min
    assert abs(long_err.value.time - short_err.value.time) < 2.0
    assert 1700.0 < short_err.value.time < 1800.0
    p_max = constraints.paper()["theta_p_xL_max"]
    seg = m.simulate_until(s0, m.one_c, 30000.0, stop=p_max)
    assert seg.event == "theta_p_xL_max" and seg.time < short_err.value.time


_ALL = [
    (name, thermal, soc, c_rate)
    for name in ("chen2020", "fastdfn", "marquis2019", "paper", "prada2013")
    for thermal in (False, True)
    for soc, c_rate in ((1.0, 1.0), (0.1, -1.0))
    if not (thermal and name == "prada2013")  # no thermal parameters
]


@pytest.mark.slow
@pytest.mark.parametrize("name, thermal, soc, c_rate", _ALL)
def test_every_set_within_1mv_of_1s_stepping(name, thermal, soc, c_rate):
    """Full 1C discharges from 100 % and charges from 10 % (paper: from its lowest SOC,
    15.2 %; its discharge to theta_p_xL <= 0.99, before the domain edge) as one
    simulate_until, default options: within 1 mV of 1 s stepping on every set, isothermal
    and thermal (measured 0.11-0.67 mV; before the voltage row up to 3.6 mV)."""
    m = DFN(name, thermal=thermal)
    soc = max(soc, float(np.ceil(m.soc_window[0] * 1e3) / 1e3))
    stop = constraints.voltage_only(m.params.v_min, m.params.v_max)
    if name == "paper":
        stop = constraints.ConstraintSet(list(stop) + [constraints.paper()["theta_p_xL_max"]])
    seg, dv = _full(m, soc, c_rate, stop=stop)
    assert seg.event is not None
    assert dv < 1e-3


@pytest.mark.parametrize("name", ["paper", "chen2020"])
def test_rest_sensitivity_is_the_step_derivative(name, monkeypatch):
    """The first internal step's predictor from a state without history,
    ``kernel_reuse.step_sensitivity`` (dy/dI of a backward-Euler step at the state's own
    current), equals the central difference of ``model.step`` in the current (measured
    relative error 2.4e-5 paper, 1.7e-5 chen2020, the difference's own Newton noise;
    h = 1 s), and the first step it guesses lands on the closed loop's solution to the
    Newton tolerance."""

    from battery_env.model import kernel_reuse

    m = DFN(name, thermal=False)
    s = m.initial_state(soc=0.5)
    keep = longstep._new_keep(m)
    sens = np.empty(m.n)
    eng = m._engine
    st = kernel_reuse.step_sensitivity_call(
        s.x, s.z, 0.0, 1.0, eng.thermal, sens, *keep.cond, *eng.kd
    )
    assert st == 0
    dI = 1e-3 * m.one_c
    up, _ = m.step(s, dI, 1.0)
    dn, _ = m.step(s, -dI, 1.0)
    fd = (np.concatenate([up.x, up.z]) - np.concatenate([dn.x, dn.z])) / (2 * dI)
    scale = np.maximum(np.abs(fd), 1e-6 * np.max(np.abs(fd)))
    assert np.max(np.abs(sens - fd) / scale) < 1e-4
    for flag in (False, True):
        monkeypatch.setattr(longstep, "REST_SENSITIVITY", flag)
        a = longstep._first_step(m, s, m.one_c, 1.0, longstep._new_keep(m))
        b, _ = m.step(s, m.one_c, 1.0)
        assert np.max(np.abs(a.x - b.x) / np.maximum(np.abs(b.x), 1.0)) < 1e-8


def _random_events(seed: int, n: int) -> tuple[int, int, int]:
    """``n`` seeded random ``simulate_until`` runs with a stop (every set, any SOC,
    0.1-5C either way, the voltage or the default constraints): each located event ends
    with the named margin >= 0 within the iteration limit. Returns (events, re-steps, most
    re-steps of one event)."""
    rng = np.random.default_rng(seed)
    models: dict = {}
    events = total = worst = 0
    for _ in range(n):
        name = ("paper", "marquis2019", "chen2020", "prada2013", "fastdfn")[rng.integers(5)]
        thermal = bool(rng.integers(2)) and name != "prada2013"
        m = models.setdefault((name, thermal), DFN(name, thermal=thermal))
        soc = float(rng.uniform(*m.soc_window))
        c = float(rng.choice([-1, 1]) * np.exp(rng.uniform(np.log(0.1), np.log(5.0))))
        cs = constraints.default_for(m) if rng.integers(2) else None
        try:
            seg = m.simulate_until(
                m.initial_state(soc=soc), c * m.one_c, 20000.0, stop=cs or "voltage"
            )
        except (ModelDomainError, SolverError):
            continue
        if seg.event is None:
            continue
        o = seg.outputs
        if cs is not None:
            g = cs.margins(o)[seg.event]
        else:
            g = min(o.voltage - m.params.v_min, m.params.v_max - o.voltage)
        assert g >= 0.0, (name, thermal, soc, c, seg.event, g)
        assert seg.n_event_steps < longstep.MAX_EVENT_ITERATIONS
        events += 1
        total += seg.n_event_steps
        worst = max(worst, seg.n_event_steps)
    return events, total, worst


def test_event_location_random_events_short():
    """40 random events: feasible ends, 4.5 re-steps per event at most on average
    (measured 3.9 over 223 events, seed 5; 5.1 with the former regula falsi)."""
    events, total, worst = _random_events(seed=11, n=40)
    assert events >= 25
    assert total <= 4.5 * events and worst <= 30


@pytest.mark.slow
def test_event_location_random_events_long():
    events, total, worst = _random_events(seed=5, n=300)
    assert events >= 200
    assert total <= 4.2 * events and worst <= 30
