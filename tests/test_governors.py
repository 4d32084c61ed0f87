"""Tests for the reference governors (MRG, LMRG, voltage-only, CC-CV) and their wrapper.

The paper's two pulse scenarios (Perez et al. 2015, Figs. 2, 3, 6, 7): 3C charge pulses
(-201 A/m^2, 10 s on / 10 s off) from OCV 3.88 V, which plate lithium (eta_sr < 0) without a
governor, and 7C discharge pulses (+469 A/m^2) from OCV 3.765 V, which deplete the electrolyte
at the positive collector (ce_xL -> 0, the model fails). "ACTIVE" is the constraint set the
paper's pulse runs enforced (fastDFN bisection_dfn_fnew.m, spec 9.3); the guarantee is also
checked on the full paper set.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import linprog

import battery_env  # noqa: F401  (registers the environments)
from battery_env import DFN, ModelDomainError, State, constraints
from battery_env.constraints import Constraint, ConstraintSet
from governors import (
    CCCV,
    LMRG,
    MRG,
    GovernorResult,
    GovernorWrapper,
    VoltageOnly,
    simulate,
    solve_beta_lp,
)
from governors.base import forward_sim

PULSE_S = 120
ACTIVE = constraints.paper().select("ce_x0_min", "ce_xL_min", "eta_sr_min")
SCENARIOS = {"plating": (3.88, -201.0), "depletion": (3.765, 469.0)}


def pulses(amplitude: float):
    """The paper's 10 s on / 10 s off pulse train as a reference function of time."""
    return lambda t, out: amplitude if (t % 20.0) < 10.0 else 0.0


@pytest.fixture(scope="module")
def model() -> DFN:
    return DFN("paper", thermal=True)


@pytest.fixture(scope="module")
def runs(model):
    """Every pulse run the tests compare, simulated once."""
    out = {}
    for name, (ocv, amp) in SCENARIOS.items():
        s0 = model.initial_state(ocv=ocv)
        ref = pulses(amp)
        out[name, "none"] = simulate(model, s0, ref, PULSE_S)
        out[name, "mrg"] = simulate(model, s0, ref, PULSE_S, governor=MRG(model, ACTIVE))
        out[name, "mrg_paper"] = simulate(
            model, s0, ref, PULSE_S, governor=MRG(model, constraints.paper())
        )
        out[name, "lmrg"] = simulate(model, s0, ref, PULSE_S, governor=LMRG(model, ACTIVE))
        out[name, "lmrg_eq29"] = simulate(
            model, s0, ref, PULSE_S, governor=LMRG(model, ACTIVE, check="end", drift=False)
        )
    return out


def charged_state(model, ocv=3.88, amp=-201.0, seconds=14) -> State:
    """``seconds`` of ``amp`` from rest at ``ocv``: by default 14 s of 3C from 3.88 V, 5 s
    before eta_s(L-) crosses 0 (at 19 s; the paper set's n_Li derived from its 96 %
    equilibrium puts 3.88 V at 76 % SOC), so the MRG's 5 s horizon binds."""
    s = model.initial_state(ocv=ocv)
    for _ in range(seconds):
        s, _ = model.step(s, amp)
    return s


# ----------------------------------------------------------------------------- MRG semantics
def test_mrg_beta_one_when_feasible(model):
    s = model.initial_state(ocv=3.88)
    res = MRG(model, ACTIVE)(s, -0.5 * model.one_c)
    assert res.beta == 1.0 and res.current == -0.5 * model.one_c
    assert res.limiting is None and res.n_forward_sims == 1 and res.feasible


def test_mrg_zero_reference_checks_rest(model):
    res = MRG(model)(model.initial_state(ocv=3.8), 0.0)
    assert (res.beta, res.current, res.n_forward_sims, res.feasible) == (1.0, 0.0, 1, True)
    assert len(res.steps) == 5 and res.steps[0][1].current == 0.0
    # 10C charge from SOC 0.8 until the next second would cross theta_n(L-) <= 0.9: rest
    # then crosses it at once (the surface stoichiometry follows the current step to zero)
    cs = constraints.paper().select("theta_n_xLn_max")
    s = model.initial_state(soc=0.8)
    while True:
        nxt, out = model.step(s, -10.0 * model.one_c)
        if cs.margins(out)["theta_n_xLn_max"] < 0.0:
            break
        s = nxt
    assert cs.margins(model.outputs(s))["theta_n_xLn_max"] >= 0.0
    _, rest = model.step(s, 0.0)
    assert cs.margins(rest)["theta_n_xLn_max"] < 0.0
    res = MRG(model, cs, recover=False)(s, 0.0)
    assert res.beta == 1.0 and res.current == 0.0 and not res.feasible
    assert res.limiting == "theta_n_xLn_max" and len(res.steps) == 1  # stopped at the violation
    # the LMRG reports rest from its linear prediction: infeasible once in violation
    s_rest, _ = model.step(s, 0.0)
    lin = LMRG(model, cs, horizon=2.0)(s_rest, 0.0)
    assert lin.beta == 1.0 and not lin.feasible and lin.limiting == "theta_n_xLn_max"
    assert LMRG(model, cs)(model.initial_state(soc=0.5), 0.0).feasible


def test_mrg_result_is_feasible_and_within_tolerance(model):
    s = charged_state(model)
    mrg = MRG(model, ACTIVE, tol=0.005)
    res = mrg(s, -201.0)
    assert 0.0 < res.beta < 1.0 and res.limiting == "eta_sr_min" and res.feasible
    assert res.current == res.beta * -201.0
    assert res.n_forward_sims < 9  # the paper's bisection needs >= 9 when active
    # independent check: beta feasible, beta + tol infeasible
    ok = forward_sim(model, ACTIVE, s, res.current, 1.0, 5)
    assert ok.feasible and ok.n_steps == 5
    above = forward_sim(model, ACTIVE, s, (res.beta + 0.005) * -201.0, 1.0, 5)
    assert not above.feasible
    # the plant ends where the governor's first trial step ended
    s1, _ = model.step(s, res.current)
    np.testing.assert_array_equal(s1.x, res.next_state.x)


def test_mrg_tolerance_controls_resolution(model):
    s = charged_state(model)
    fine = MRG(model, ACTIVE, tol=0.0005)(s, -201.0)
    coarse = MRG(model, ACTIVE, tol=0.05)(s, -201.0)
    assert abs(fine.beta - coarse.beta) <= 0.05
    assert coarse.beta <= fine.beta + 0.0005
    assert not forward_sim(model, ACTIVE, s, (fine.beta + 0.0005) * -201.0, 1.0, 5).feasible


def test_mrg_warm_start_changes_cost_not_answer(model):
    s = charged_state(model)
    cold = MRG(model, ACTIVE, warm_start=False)(s, -201.0)
    warm_gov = MRG(model, ACTIVE)
    warm_gov(charged_state(model, seconds=13), -201.0)  # memory from the previous step
    warm = warm_gov(s, -201.0)
    assert abs(warm.beta - cold.beta) <= 0.005
    warm_gov.reset()
    assert warm_gov._roots == []


def test_mrg_warm_start_across_sub_stepped_periods(model):
    """Calls one 10 s period apart (a governor predicting 1 s sub-steps around an env with
    dt = 10 s): the roots of evenly spaced calls are extrapolated as for dt-spaced calls, and
    the answer stays that of a cold search to the tolerance."""
    runs = {}
    for warm in (True, False):
        gov = MRG(model, ACTIVE, horizon=10.0, dt=1.0, warm_start=warm)
        s = model.initial_state(soc=0.6)
        runs[warm] = []
        for _ in range(6):
            res = gov(s, -5.0 * model.one_c)
            runs[warm].append(res.beta)
            s = res.steps[9][0]  # the state one period later
    assert sum(b < 1.0 for b in runs[False]) >= 5  # active from the second call on
    np.testing.assert_allclose(runs[True], runs[False], atol=0.005)
    gov = MRG(model, ACTIVE, horizon=10.0, dt=1.0)
    gov._roots = [(0.0, -100.0), (10.0, -110.0), (20.0, -125.0)]
    pred = 3.0 * -125.0 - 3.0 * -110.0 + -100.0  # quadratic through three evenly spaced roots
    lo, hi = gov._warm_guesses(30.0, -201.0)
    assert lo == pytest.approx(pred / -201.0 - 0.45 * gov.tol)
    assert hi - lo == pytest.approx(0.99 * gov.tol)
    lo, _ = gov._warm_guesses(35.0, -201.0)  # not one spacing later: the last root only
    assert lo == pytest.approx(-125.0 / -201.0 - 0.45 * gov.tol)


def test_mrg_monotone_in_reference(model):
    s = charged_state(model)
    refs = -np.array([50.0, 100.0, 150.0, 201.0, 300.0, 400.0])
    mrg = MRG(model, ACTIVE)
    res = [mrg(s, r) for r in refs]
    betas = np.array([r.beta for r in res])
    applied = -np.array([r.current for r in res])
    tol = 0.005
    assert np.all(np.diff(betas) <= tol)  # beta non-increasing in |i_ref|
    assert np.all(np.diff(applied) >= -tol * -refs[1:])  # applied current non-decreasing
    sat = betas < 1.0
    assert sat.sum() >= 2  # saturated at the admissible current, to the tolerance
    assert np.ptp(applied[sat]) <= tol * -refs[sat].min() + 1e-9 + tol * 400


def test_mrg_fallback_when_nothing_positive_is_feasible(model):
    s = model.initial_state(ocv=3.8)
    no_discharge = ConstraintSet([Constraint.at_most("current", 0.0)])
    res = MRG(model, no_discharge)(s, 100.0)
    assert res.beta == 0.0 and res.current == 0.0 and res.feasible
    assert res.limiting == "current_max"
    impossible = constraints.plating().with_limits(eta_sr_min=5.0)
    # violated from the start: without recovery nothing positive is feasible
    res = MRG(model, impossible, recover=False)(s, 100.0)
    assert res.beta == 0.0 and not res.feasible and res.limiting == "eta_sr_min"
    assert res.n_forward_sims <= 25 + 1


def test_mrg_model_failure_counts_as_infeasible(model):
    # 7C from a low state of charge leaves the model's domain within the horizon
    s = model.initial_state(ocv=3.65)
    full = forward_sim(model, constraints.voltage_only(), s, 469.0, 1.0, 5)
    assert full.model_error and not full.feasible and full.limiting is None
    res = MRG(model, constraints.voltage_only())(s, 469.0)
    assert res.beta < 1.0 and res.feasible and res.limiting == "model_error"
    assert forward_sim(model, constraints.voltage_only(), s, res.current, 1.0, 5).feasible


GOVERNORS = {
    "MRG": lambda m, **kw: MRG(m, ACTIVE, **kw),
    "LMRG": lambda m, **kw: LMRG(m, ACTIVE, **kw),
    "VoltageOnly": lambda m, **kw: VoltageOnly(m, **kw),
    "CCCV": lambda m, **kw: CCCV(m, **kw),
}

# (governor, keyword, bad value, error type); ArgumentTypeError is both TypeError and ValueError
BAD_ARGUMENTS = (
    [
        (g, "dt", v, e)
        for g in GOVERNORS
        for v, e in [
            (0.0, ValueError),
            (-1.0, ValueError),
            (math.nan, ValueError),
            ("1", TypeError),
        ]
    ]
    + [
        (g, "horizon", v, e)
        for g in ("MRG", "LMRG", "VoltageOnly")
        for v, e in [
            (0.0, ValueError),
            (math.inf, ValueError),
            (2.5, ValueError),  # not a whole number of steps of 1 s
            ("5", TypeError),
            (None, TypeError),
        ]
    ]
    + [
        ("MRG", "tol", 0.0, ValueError),
        ("MRG", "tol", 1.0, ValueError),
        ("MRG", "tol", math.nan, ValueError),
        ("MRG", "tol", "0.005", TypeError),
        ("MRG", "max_iter", 0, ValueError),
        ("MRG", "max_iter", 2.5, TypeError),
        ("MRG", "max_iter", True, TypeError),
        ("MRG", "warm_start", "no", TypeError),
        ("MRG", "recover", 1, TypeError),
        ("VoltageOnly", "v_min", "2.8", TypeError),
        ("VoltageOnly", "v_max", math.nan, ValueError),
        ("VoltageOnly", "v_min", 4.0, ValueError),  # not below v_max = 3.9
        ("LMRG", "tol", 0.1, ValueError),
        ("LMRG", "tol", -1e-12, ValueError),
        ("LMRG", "expm", "pade", ValueError),
        ("LMRG", "check", "middle", ValueError),
        ("LMRG", "linearize_at", "next", ValueError),
        ("LMRG", "drift", "yes", TypeError),
        ("CCCV", "v_max", "4.2", TypeError),
        ("CCCV", "v_max", math.inf, ValueError),
        ("CCCV", "v_min", math.nan, ValueError),
        ("CCCV", "v_tol", 0.0, ValueError),
        ("CCCV", "max_iter", 1, ValueError),
        ("CCCV", "max_iter", 3.0, TypeError),
    ]
)


@pytest.mark.parametrize(("kind", "arg", "value", "error"), BAD_ARGUMENTS)
def test_governor_constructor_arguments(model, kind, arg, value, error):
    with pytest.raises(error, match=arg):
        GOVERNORS[kind](model, **{arg: value})


@pytest.mark.parametrize("kind", list(GOVERNORS))
def test_governor_model_and_constraints_arguments(model, kind):
    with pytest.raises(TypeError, match="model"):
        GOVERNORS[kind]("paper")
    if kind in ("MRG", "LMRG"):
        cls = MRG if kind == "MRG" else LMRG
        with pytest.raises(TypeError, match="constraints"):
            cls(model, "paper")
        with pytest.raises(ValueError, match="constraints"):
            cls(model, ACTIVE.select())


@pytest.mark.parametrize("kind", list(GOVERNORS))
def test_governor_call_arguments(model, kind):
    """``MRG(...)("x", 10.0)`` and friends: TypeError / ValueError naming the argument, and a
    state of another model (parameter set, mesh) is refused by name."""
    gov = GOVERNORS[kind](model)
    s = model.initial_state(soc=0.5)
    for bad in ("x", None, s.x, 3.0):
        with pytest.raises(TypeError, match="state"):
            gov(bad, -10.0)
    foreign = DFN("marquis2019").initial_state(soc=0.5)
    with pytest.raises(ValueError, match="state"):
        gov(foreign, -10.0)
    with pytest.raises(ValueError, match="state"):
        gov(DFN("paper", thermal=True, mesh=(5, 3, 5)).initial_state(soc=0.5), -10.0)
    for bad, error in [
        ("x", TypeError),
        (None, TypeError),
        (True, TypeError),
        ([1.0, 2.0], TypeError),
        (math.nan, ValueError),
        (math.inf, ValueError),
    ]:
        with pytest.raises(error, match="i_ref"):
            gov(s, bad)
    # the argument checks leave the governor usable
    assert 0.0 <= gov(s, np.float64(-10.0)).beta <= 1.0


# ----------------------------------------------------------------------------- the guarantee
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_ungoverned_pulses_violate(runs, scenario):
    run = runs[scenario, "none"]
    assert run.violations(ACTIVE)
    if scenario == "plating":
        assert run.outputs["eta_sr"].min() < -0.05
    else:
        assert run.outputs["ce_xL"].min() < 150.0
        assert run.error is not None and "ModelDomainError" in run.error


@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("cset", ["mrg", "mrg_paper"])
def test_mrg_guarantee_on_pulses(runs, scenario, cset):
    run = runs[scenario, cset]
    cs = ACTIVE if cset == "mrg" else constraints.paper()
    assert run.error is None and run.n_steps == PULSE_S
    assert run.violations(cs) == []
    assert run.feasible.all()
    assert (run.beta < 1.0).any()  # the governor did act
    active = run.beta < 1.0
    assert run.n_forward_sims[active].mean() < 6.0  # paper: >= 9 per active step


# ----------------------------------------------------------------------------- LMRG
def brute_force_lp(F, G):
    """max beta in [0, 1] s.t. F beta <= G, by scipy's LP solver (None if infeasible)."""
    r = linprog(c=[-1.0], A_ub=F[:, None], b_ub=G, bounds=[(0.0, 1.0)], method="highs")
    return r.x[0] if r.status == 0 else None


def test_lmrg_lp_against_brute_force():
    rng = np.random.default_rng(4)
    n_feasible = n_infeasible = 0
    for trial in range(200):
        n = int(rng.integers(1, 12))
        F = rng.normal(size=n) * rng.choice([0.1, 1.0, 10.0])
        G = rng.normal(size=n) + rng.choice([0.0, 0.5, 2.0])
        if trial % 7 == 0:
            F[rng.integers(n)] = 0.0  # a row independent of beta
        sol = solve_beta_lp(F, G)
        ref = brute_force_lp(F, G)
        if ref is None:
            n_infeasible += 1
            assert not sol.feasible and sol.beta == 0.0 and sol.limiting is not None
        else:
            n_feasible += 1
            assert sol.feasible
            assert sol.beta == pytest.approx(ref, abs=1e-9)
            assert np.all(F * sol.beta <= G + 1e-12)
            grid = np.linspace(0.0, 1.0, 2001)
            ok = np.all(F[:, None] * grid[None, :] <= G[:, None], axis=0)
            assert grid[ok].max() <= sol.beta + 1e-12
            if sol.beta < 1.0:
                assert sol.limiting is not None and F[sol.limiting] > 0
    assert n_feasible > 50 and n_infeasible > 10


def test_lmrg_lp_signs_and_clamping():
    # a lower bound from F < 0 must not act as an upper bound (the authors' bug)
    assert solve_beta_lp([-2.0], [-0.4]).beta == 1.0
    assert solve_beta_lp([1.0, -1.0], [0.7, -0.2]).beta == pytest.approx(0.7)
    sol = solve_beta_lp([1.0], [-0.3])  # needs beta <= -0.3: clamped at 0 -> infeasible
    assert not sol.feasible and sol.beta == 0.0 and sol.upper == pytest.approx(-0.3)
    sol = solve_beta_lp([1.0, -1.0], [0.3, -0.5])  # lower 0.5 > upper 0.3
    assert not sol.feasible and sol.limiting == 1
    assert solve_beta_lp([0.0], [-1.0]).feasible is False
    assert solve_beta_lp([0.0, 3.0], [1.0, 6.0]).beta == 1.0
    assert not solve_beta_lp([np.nan], [1.0]).feasible


def test_lmrg_result_fields_and_memory(model):
    # from 4.0 V (85 % SOC) 3C plates after 7 s, so the 5 s horizon binds from the 3rd second
    s_prev = charged_state(model, ocv=4.0, seconds=4)
    s = charged_state(model, ocv=4.0, seconds=5)
    lmrg = LMRG(model, ACTIVE)
    lmrg(s_prev, -201.0)
    res = lmrg(s, -201.0)
    assert 0.0 < res.beta < 1.0 and res.limiting == "eta_sr_min" and res.n_forward_sims == 0
    assert res.current == res.beta * -201.0
    assert res.current_limit == pytest.approx(-201.0 * res.beta, rel=1e-9)
    out = model.outputs(s)
    assert res.power_capacity == pytest.approx(res.current_limit * out.voltage, rel=1e-3)
    # rest reference: beta = 1, limits still reported (discharge direction)
    rest = lmrg(s, 0.0)
    assert rest.beta == 1.0 and rest.current == 0.0 and rest.current_limit > 0.0
    lmrg.reset()
    assert lmrg._prev is None


def test_lmrg_prediction_is_a_consistent_linearisation(model):
    """Prediction errors vs the finely stepped model are second order: in the horizon (drift
    at the linearisation current) and in the current step (instantaneous algebraic part)."""
    s = charged_state(model, seconds=3)
    assert LMRG(model, ACTIVE).predict(s)[2] == pytest.approx(model.outputs(s).voltage, abs=1e-9)
    names = list(LMRG(model, ACTIVE).output_names)
    rows = [names.index("eta_sr"), names.index("voltage")]

    def error(dt, cur):
        lmrg = LMRG(model, ACTIVE, linearize_at="current", dt=dt, horizon=dt)
        P, Q, _ = lmrg.predict(s)
        st = s
        for _ in range(20):
            st, out = model.step(st, cur, dt / 20)
        true = np.array([out.as_dict()[n] for n in lmrg.output_names])
        return np.abs(P[0] + Q[0] * cur - true)[rows]

    e1, e01 = error(1.0, s.current), error(0.1, s.current)
    assert np.all(e1 < 3e-3) and np.all(e01 < e1 / 30.0)
    d50, d25 = error(0.05, s.current + 50.0), error(0.05, s.current + 25.0)
    assert np.all(d50 < 5e-3) and np.all(d25 < d50 / 2.5)


@pytest.mark.parametrize("check, drift", [("all", True), ("end", False)])
def test_lmrg_exponential_action_equals_dense_expm(model, check, drift):
    """The default LMRG applies the augmented exponential by a Chebyshev series; it must give
    the dense ``scipy.linalg.expm`` prediction (the readable reference) to ~1e-12."""
    for ocv, amp in SCENARIOS.values():
        prev = charged_state(model, ocv=ocv, amp=amp, seconds=4)
        s = model.step(prev, amp)[0]
        fast = LMRG(model, ACTIVE, check=check, drift=drift)
        ref = LMRG(model, ACTIVE, check=check, drift=drift, expm="dense")
        (Pa, Qa, va), (Pd, Qd, vd) = fast.predict(s, prev), ref.predict(s, prev)
        assert fast.n_dense_fallbacks == 0
        scale = np.abs(Pd).max(axis=0)
        np.testing.assert_allclose(Pa, Pd, rtol=0, atol=1e-11 * scale.max())
        np.testing.assert_allclose(Qa, Qd, rtol=1e-10, atol=1e-13 * np.abs(Qd).max())
        assert va == pytest.approx(vd, abs=1e-12)


def test_lmrg_exponential_action_on_other_models():
    """Finite-volume particles, another cell, a finer mesh, all 15 constraints."""
    for m in (DFN("marquis2019", particle=("fv", 6)), DFN("paper", mesh=(20, 10, 20))):
        prev = charged_state(m, ocv=3.9, amp=-2.5 * m.one_c, seconds=4)
        s = m.step(prev, -2.5 * m.one_c)[0]
        fast = LMRG(m, constraints.paper())
        (Pa, Qa, _), (Pd, Qd, _) = (
            fast.predict(s, prev),
            LMRG(m, constraints.paper(), expm="dense").predict(s, prev),
        )
        assert fast.n_dense_fallbacks == 0
        np.testing.assert_allclose(Pa, Pd, rtol=0, atol=1e-11 * np.abs(Pd).max())
        np.testing.assert_allclose(Qa, Qd, rtol=1e-9, atol=1e-12 * np.abs(Qd).max())


def test_lmrg_falls_back_to_the_dense_exponential(model, monkeypatch):
    import governors._lmrg_kernel as kern

    s = charged_state(model, seconds=5)
    ref = LMRG(model, ACTIVE, expm="dense")(s, -201.0)
    monkeypatch.setattr(kern, "chebyshev_action", lambda *a: (None, -1))
    lmrg = LMRG(model, ACTIVE)
    res = lmrg(s, -201.0)
    assert lmrg.n_dense_fallbacks == 1 and res.beta == ref.beta


@pytest.mark.parametrize("expm", ["action", "dense"])
def test_lmrg_without_a_finite_linear_model_falls_back_to_zero(model, monkeypatch, expm):
    s = charged_state(model, seconds=5)
    lmrg = LMRG(model, ACTIVE, expm=expm)
    real = model.linearize

    def broken(state, current=None, sparse=True):
        lin = real(state, current, sparse)
        lin.A11[0, 0] = np.inf if expm == "action" else np.nan
        return lin

    monkeypatch.setattr(model, "linearize", broken)
    res = lmrg(s, -201.0)
    assert res.beta == 0.0 and res.current == 0.0 and not res.feasible
    assert res.limiting == "model_error"

    def outside(state, current=None, sparse=True):  # the point left the model's domain
        raise ModelDomainError("theta_surf_p", 130e-6, 1.2, window=(0.35, 0.9999))

    monkeypatch.setattr(model, "linearize", outside)
    res = lmrg(s, -201.0)
    assert (res.beta, res.feasible, res.limiting) == (0.0, False, "model_error")


def test_chebyshev_action_kernel_against_expm():
    import scipy.linalg as sla
    from scipy.special import ive

    from governors import _lmrg_kernel as kern

    rng = np.random.default_rng(3)
    x = np.array([0.0, 0.3, 5.0, 40.0, 120.0])
    out = np.empty(201)
    for xi in x:
        kern.bessel_ive_series(xi, 200, out)
        np.testing.assert_allclose(out, ive(np.arange(201), xi), rtol=1e-12, atol=1e-300)
    n = 30  # a non-normal matrix with real spectrum in [-40, 0] and badly scaled states
    S = np.diag(10.0 ** rng.uniform(-3, 3, n))
    Q = rng.normal(size=(n, n))
    A = S @ Q @ np.diag(-rng.uniform(0.0, 40.0, n)) @ np.linalg.inv(Q) @ np.linalg.inv(S)
    d = kern.balance(A, n)
    rho = kern.scaled_norm(A, n, d)
    assert rho >= np.abs(np.linalg.eigvals(A)).max() and rho < np.abs(A).sum(0).max()
    V = rng.normal(size=(n, 2))
    C = rng.normal(size=(3, n))
    times = np.array([0.1, 0.5, 1.0])
    Y, k = kern.chebyshev_action(A, V, C, times, -rho, 0.0, 1e-12, 400)
    assert 0 < k < 400
    for j, t in enumerate(times):
        ref = C @ sla.expm(A * t) @ V
        np.testing.assert_allclose(Y[j], ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    # a spectrum far outside the interval is detected, not silently wrong
    assert kern.chebyshev_action(A + 30.0 * np.eye(n), V, C, times, -rho, 0.0, 1e-12, 60)[1] == -1


def test_lmrg_vs_mrg_on_plating(runs):
    """Paper Fig. 6: the LMRG stays clear of eta_sr = 0 (conservative)."""
    mrg, lmrg = runs["plating", "mrg"], runs["plating", "lmrg"]
    assert lmrg.violations(ACTIVE) == []
    eta_m, eta_l = mrg.outputs["eta_sr"][1:].min(), lmrg.outputs["eta_sr"][1:].min()
    # both stay clear of 0; with the paper set's derived n_Li the MRG's minimum is 0.3 mV above
    # the LMRG's (12.2 vs 11.9 mV), so "more conservative" holds to 1 mV only
    assert 0.0 <= eta_m < 0.02 and 0.0 <= eta_l and eta_l >= eta_m - 1e-3
    charge_m, charge_l = -mrg.current.sum(), -lmrg.current.sum()
    assert charge_l <= 1.02 * charge_m and charge_l >= 0.85 * charge_m


def test_lmrg_vs_mrg_on_depletion(runs):
    """Paper Fig. 7 reports a small overshoot of c_e(0+) by its LMRG (eq. 29, no drift, end of
    horizon only): reproduced by that variant. With the affine drift and every step checked
    (the default) the LMRG keeps the limit here."""
    mrg, lmrg, eq29 = (runs["depletion", k] for k in ("mrg", "lmrg", "lmrg_eq29"))
    ce_m = mrg.outputs["ce_xL"][1:].min()
    assert 150.0 <= ce_m < 200.0
    assert lmrg.error is None and lmrg.outputs["ce_xL"][1:].min() >= 150.0 - 1.0
    ce_29 = eq29.outputs["ce_xL"][1:].min()
    assert eq29.error is None and 0.0 < ce_29 < 150.0  # overshoot, but the model survives
    assert eq29.current.sum() > mrg.current.sum()  # too optimistic


# ----------------------------------------------------------------------------- VO and CC-CV
def test_voltage_only_keeps_window(model):
    lo, hi = 2.8, 3.9
    cs = constraints.voltage_only(lo, hi)
    for ocv, amp in ((3.88, -201.0), (3.7, 469.0)):
        ref = pulses(amp)
        free = simulate(model, model.initial_state(ocv=ocv), ref, 40)
        v = free.outputs["voltage"]
        # ungoverned, the pulses leave the window (or the model's domain, on the way down)
        assert v.max() > hi or v.min() < lo or free.error is not None
        run = simulate(
            model, model.initial_state(ocv=ocv), ref, 40, governor=VoltageOnly(model, lo, hi)
        )
        assert run.error is None and run.violations(cs) == []
        v = run.outputs["voltage"][1:]
        assert v.min() >= lo and v.max() <= hi


def test_cccv_holds_voltage(model):
    cccv = CCCV(model, v_max=4.2)
    run = simulate(model, model.initial_state(soc=0.75), -model.one_c, 700, governor=cccv)
    assert run.error is None
    cv = np.array([lim == "voltage_max" for lim in run.limiting])
    assert cv.sum() > 100 and not cv[0]
    first = int(np.argmax(cv))
    assert np.all(cv[first:])  # once in CV, it stays there
    v = run.outputs["voltage"][1:]
    assert np.abs(v[cv] - 4.2).max() < 1e-3
    assert v[~cv].max() <= 4.2 + 1e-5
    assert np.all(run.current[~cv] == -model.one_c)
    i_cv = run.current[cv]
    assert np.all(i_cv < 0) and abs(i_cv[-1]) < 0.5 * abs(i_cv[0])  # the current tapers
    assert run.n_forward_sims[cv].mean() <= 6


def test_cccv_passes_discharge_and_rest(model):
    s = model.initial_state(ocv=3.8)
    cccv = CCCV(model)
    assert cccv(s, 100.0).beta == 1.0 and cccv(s, 100.0).n_forward_sims == 0
    assert cccv(s, 0.0).current == 0.0
    low = CCCV(model, v_max=4.2, v_min=3.7)
    res = low(s, 469.0)
    assert res.limiting == "voltage_min"
    _, out = model.step(s, res.current)
    assert out.voltage == pytest.approx(3.7, abs=1e-4)


# ----------------------------------------------------------------------------- wrapper
def test_wrapper_info_keys_and_applied_current():
    env = GovernorWrapper(gym.make("battery_env/FastCharge-v0"), MRG)
    obs, _ = env.reset(seed=0, options={"soc": 0.78})
    base = env.unwrapped
    betas = []
    for _ in range(12):
        action = np.array([1.0], dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        for key in ("beta", "i_ref", "i_applied", "n_forward_sims", "limiting"):
            assert key in info
        assert info["i_ref"] == pytest.approx(base.action_to_current(action))
        assert info["i_applied"] == info["beta"] * info["i_ref"]
        assert info["current"] == pytest.approx(info["i_applied"])
        assert "current_limit" not in info
        betas.append(info["beta"])
        if terminated or truncated:
            break
    assert min(betas) < 1.0  # 3C charge at high SOC: the governor acts
    env.close()


def test_wrapper_with_lmrg_reports_limits_and_resets():
    env = GovernorWrapper(gym.make("battery_env/Cell-v0"), LMRG)
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.5], dtype=np.float32))
    assert math.isfinite(info["current_limit"]) and math.isfinite(info["power_capacity"])
    assert info["n_forward_sims"] == 0
    assert env.governor._prev is not None
    env.reset(seed=2)
    assert env.governor._prev is None


def test_wrapper_runs_time_limit_and_refuses_action_wrappers():
    # TimeLimit (from gym.make) sits inside the wrapper and truncates by itself
    env = GovernorWrapper(gym.make("battery_env/Cell-v0", max_episode_steps=3), MRG)
    env.reset(seed=0)
    flags = [env.step(np.array([0.0], dtype=np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    base_env = gym.make("battery_env/Cell-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # ClipAction is the identity on governed actions
        GovernorWrapper(gym.wrappers.ClipAction(base_env), MRG)
    rescaled = gym.wrappers.RescaleAction(base_env, np.float32(-2.0), np.float32(2.0))
    with pytest.raises(ValueError, match="RescaleAction.*around the GovernorWrapper"):
        GovernorWrapper(rescaled, MRG)
    with pytest.raises(TypeError, match="battery_env"):
        GovernorWrapper(gym.make("CartPole-v1"), MRG)
    with pytest.raises(TypeError, match="governor"):
        GovernorWrapper(base_env, "mrg")
    with pytest.raises(TypeError, match="factory returned"):
        GovernorWrapper(base_env, lambda m: None)


def test_wrapper_warns_only_when_prediction_differs_from_transition():
    # env dt 10 s in 10 sub-steps of 1 s; the governor predicts 1 s steps over >= 10 s
    env = gym.make("battery_env/Cell-v0", dt=10.0)
    m = env.unwrapped.model
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        GovernorWrapper(env, MRG(m, horizon=10.0, dt=1.0))
        GovernorWrapper(env, MRG(m, horizon=20.0, dt=1.0))
        GovernorWrapper(env, LMRG(m, horizon=10.0, dt=1.0))
        GovernorWrapper(env, MRG(DFN("paper", thermal=True), horizon=10.0))  # an equal model
    with pytest.warns(UserWarning, match="steps of 10 s.*use dt=1"):
        GovernorWrapper(env, MRG(m, horizon=10.0, dt=10.0))
    with pytest.warns(UserWarning, match="horizon 5 s is shorter"):
        GovernorWrapper(env, MRG(m, horizon=5.0, dt=1.0))
    with pytest.warns(UserWarning, match="model mismatch.*parameter set 'marquis2019'"):
        GovernorWrapper(env, MRG(DFN("marquis2019"), horizon=10.0))
    with pytest.warns(UserWarning, match="model mismatch.*thermal"):
        GovernorWrapper(env, MRG(DFN("paper", thermal=False), horizon=10.0))


def test_wrapper_guarantee_in_env():
    """The MRG's guarantee carries over to the environment's own transitions."""
    cs = ACTIVE
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = GovernorWrapper(
            gym.make("battery_env/Cell-v0", constraints=cs, c_rate_range=(-3.0, 3.0)),
            lambda m: MRG(m, cs),
        )
    env.reset(seed=0, options={"soc": 0.8})
    for _ in range(25):
        _, _, terminated, truncated, info = env.step(np.array([-1.0], dtype=np.float32))
        assert min(info["margins"].values()) >= 0.0 and not terminated
    env.close()


def test_wrapper_passes_the_env_checkers():
    from gymnasium.utils.env_checker import check_env

    env = GovernorWrapper(gym.make("battery_env/Cell-v0").unwrapped, MRG)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*different from the unwrapped.*")
        check_env(env, skip_render_check=True)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(GovernorWrapper(gym.make("battery_env/FastCharge-v0").unwrapped, MRG))


# ----------------------------------------------------------------------------- SB3
def test_govern_an_sb3_model(model):
    sb3 = pytest.importorskip("stable_baselines3")
    env = GovernorWrapper(gym.make("battery_env/FastCharge-v0"), lambda m: MRG(m, ACTIVE))
    agent = sb3.PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu")
    obs, _ = env.reset(seed=0, options={"soc": 0.75})
    for _ in range(5):
        action, _ = agent.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        assert 0.0 <= info["beta"] <= 1.0
        assert min(info["margins"][n] for n in ACTIVE.names) >= 0.0
    # outside an environment: the same agent through simulate()
    base = env.unwrapped
    run = simulate(
        model,
        model.initial_state(soc=0.8),
        agent,
        5,
        governor=MRG(model, ACTIVE),
        observe=base.observe,
        action_to_current=base.action_to_current,
    )
    assert run.n_steps == 5 and run.violations(ACTIVE) == []
    env.close()


def test_simulate_policy_kinds_and_errors(model):
    s = model.initial_state(ocv=3.8)
    const = simulate(model, s, 10.0, 3)
    np.testing.assert_array_equal(const.current, [10.0, 10.0, 10.0])
    func = simulate(model, s, lambda t, out: 5.0 * (t + 1.0), 3)
    np.testing.assert_allclose(func.i_ref, [5.0, 10.0, 15.0])
    assert func.outputs["voltage"].shape == (4,) and func.time[-1] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="observe"):
        simulate(model, s, type("P", (), {"predict": lambda self, o: (0, None)})(), 1)
    with pytest.raises(ValueError, match="policy"):
        simulate(model, s, "fast", 1)
    with pytest.raises(ValueError, match="dt"):
        simulate(model, s, 1.0, 1, governor=MRG(model), dt=2.0)
    res = GovernorResult(0.5, 1.0, 2.0)
    assert res.info()["i_applied"] == 1.0 and "current_limit" not in res.info()


def test_mrg_recovers_from_a_state_that_already_violates():
    # paper cell at SOC 0.16: theta_p = 0.994 > 0.99 at rest; only charging relieves it (with
    # n_Li derived from the paper's 96 % equilibrium, SOC 0.2 has theta_p = 0.968, feasible)
    from battery_env import DFN, constraints
    from governors import MRG

    model = DFN("paper")
    cs = constraints.paper()
    state = model.initial_state(soc=0.16)
    assert min(cs.margins(model.outputs(state)).values()) < 0.0
    stuck = MRG(model, cs, recover=False)(state, -201.0)
    assert stuck.beta == 0.0 and not stuck.feasible
    mrg = MRG(model, cs)
    res = mrg(state, -201.0)
    assert res.beta > 0.5 and not res.feasible  # charges, and says the state was in violation
    for _ in range(20):
        res = mrg(state, -201.0)
        state, out = model.step(state, res.current, 1.0)
    assert min(cs.margins(out).values()) >= 0.0  # the violation is cleared


def test_lmrg_compile_notice_once_and_only_when_compiling(model, monkeypatch, capsys):
    from types import SimpleNamespace

    from governors import _lmrg_kernel as kern

    def kernel(signatures, index):
        cache = SimpleNamespace(_cache_file=SimpleNamespace(_load_index=lambda: index))
        return SimpleNamespace(signatures=signatures, _cache=cache)

    cases = [
        ((kernel([], {}),), True),  # nothing compiled, no (fresh) cache: numba will compile
        ((kernel([], {"sig": "data"}),), False),  # a fresh on-disk cache: a quick load
        ((kernel(["float64()"], {}),), False),  # already compiled in this process
        (kern._KERNELS, False),  # the real kernels, compiled or loaded just below
    ]
    LMRG(model)(model.initial_state(soc=0.5), -10.0)
    capsys.readouterr()  # a real notice, if this process compiled the kernel just now
    for kernels, expect in cases:
        monkeypatch.setattr(kern, "_KERNELS", kernels)
        monkeypatch.setattr(kern, "_announced", False)
        kern.announce_compilation()
        kern.announce_compilation()  # once per process
        err = capsys.readouterr().err
        assert err.count("compiling the LMRG kernel") == (1 if expect else 0)
