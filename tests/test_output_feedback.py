"""Governors on estimates (issue 12, item 3): back-off, closed loops on an EKF, mismatch.

Every closed loop here is short (<= 150 steps of 1 s) and seeded; the whole file costs
about 15 s of CPU on the paper cell.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from battery_env import DFN, constraints, params
from battery_env.estimation import EKF, Sensor
from governors import LMRG, MRG, VoltageOnly, simulate
from governors.feedback import estimate_std, govern_estimate, make_estimator

ONE_C = 67.0  # the paper cell's 1C [A/m^2]


@pytest.fixture(scope="module")
def model() -> DFN:
    return DFN("paper")


@pytest.fixture(scope="module")
def plant_d11() -> DFN:
    """The paper cell with 10 % faster solid diffusion: the plant of a mismatch study."""
    return DFN(params.perturb(params.get("paper"), diffusivity=1.1))


# ------------------------------------------------------------------ ConstraintSet.tightened
def test_tightened_moves_every_margin_by_its_offset():
    cs = constraints.paper()
    y = {
        o: v
        for o, v in zip(cs.outputs, [0.5, 0.6, 0.7, 0.8, 1000.0, 900.0, 300.0, 0.01], strict=True)
    }
    off = np.linspace(0.001, 0.01, len(cs))
    tight = cs.tightened(off)
    m0, m1 = cs.margins(y), tight.margins(y)
    np.testing.assert_allclose([m0[n] - m1[n] for n in cs.names], off, rtol=0, atol=1e-12)
    assert tight.names == cs.names and (tight.hard_mask == cs.hard_mask).all()
    # lower limits rise, upper limits fall
    assert tight["eta_sr_min"].limit == pytest.approx(0.01)
    assert tight["theta_n_x0_max"].limit == pytest.approx(cs["theta_n_x0_max"].limit - off[1])
    # by name: only the named constraint moves
    t2 = cs.tightened({"eta_sr_min": 0.002})
    assert [c.limit for c in t2][:-1] == [c.limit for c in cs][:-1]
    assert t2["eta_sr_min"].limit == 0.002
    # zero offsets: the very same set (existing behaviour untouched)
    assert cs.tightened(np.zeros(len(cs))) is cs
    assert cs.tightened({}) is cs


@pytest.mark.parametrize(
    "offsets, match",
    [
        ([-0.1] + [0.0] * 14, "offsets: must be finite and >= 0"),
        ([0.0] * 3, "offsets: expected 15 numbers"),
        ({"nope": 0.1}, "offsets: unknown constraint"),
        ([np.nan] * 15, "offsets: must be finite"),
    ],
)
def test_tightened_refuses_bad_offsets(offsets, match):
    cs = constraints.paper()
    assert len(cs) == 15
    with pytest.raises(ValueError, match=match):
        cs.tightened(offsets)


def test_offsets_from_std_is_backoff_times_sigma_of_each_output():
    cs = constraints.paper()
    std = {o: 0.001 * (i + 1) for i, o in enumerate(cs.outputs)}
    off = cs.offsets_from_std(std, 1.645)
    for c, o in zip(cs, off, strict=True):
        assert o == pytest.approx(1.645 * std[c.output])
    assert not cs.offsets_from_std(std, 0.0).any()
    with pytest.raises(ValueError, match="std: no standard deviation"):
        cs.offsets_from_std({"eta_sr": 0.001}, 1.0)
    with pytest.raises(ValueError, match="backoff"):
        cs.offsets_from_std(std, -1.0)


# ------------------------------------------------------------------ governors
def test_backoff_zero_on_a_perfect_estimate_is_the_plain_governor(model):
    state = model.initial_state(soc=0.5)
    est = EKF(model, initial_state=state).estimate  # an estimate at the true state
    assert np.array_equal(est.state.x, state.x)
    i_ref = -3.0 * ONE_C
    for make in (MRG, LMRG, VoltageOnly):
        plain = make(model)(state, i_ref)
        g = make(model)
        res = govern_estimate(g, est, i_ref, 0.0)
        assert g.constraints is g.nominal_constraints
        assert res.beta == pytest.approx(plain.beta, abs=1e-12), make.__name__
        # a back-off tightens: never more current than without it
        tight = govern_estimate(g, est, i_ref, 3.0)
        assert abs(tight.current) <= abs(res.current) + 1e-12
        off = g.nominal_constraints.offsets_from_std(estimate_std(est), 3.0)
        np.testing.assert_allclose(
            g.nominal_constraints.limits + g.nominal_constraints.signs * off,
            g.constraints.limits,
        )


def test_backoff_binds_where_the_estimate_is_uncertain(model):
    """Near the plating limit, with the EKF's initial 20 % SOC doubt, the MRG at a 3-sigma
    back-off admits less charge current than at zero back-off."""
    state = model.initial_state(soc=0.5)
    est = EKF(model, initial_state=state).estimate
    assert est.soc_std == pytest.approx(0.2, rel=0.05)
    g = MRG(model)
    b0 = govern_estimate(g, est, -3.0 * ONE_C, 0.0).beta
    b3 = govern_estimate(g, est, -3.0 * ONE_C, 3.0).beta
    assert b3 < b0 - 0.05


def test_cccv_tightened_holds_the_lowered_voltage(model):
    """CC-CV with its v_max backed off by 50 mV holds 4.15 V instead of 4.2 V."""
    from governors import CCCV

    s = model.initial_state(ocv=4.12)
    g = CCCV(model, v_max=4.2)
    assert g(s, -ONE_C).steps[0][1].voltage == pytest.approx(4.2, abs=1e-5)
    g.tighten({"voltage_max": 0.05})
    res = g(s, -ONE_C)
    assert res.limiting == "voltage_max"
    assert res.steps[0][1].voltage == pytest.approx(4.15, abs=1e-5)
    g.tighten(None)
    assert g.constraints is g.nominal_constraints


def test_governor_tighten_refuses_bad_offsets(model):
    g = MRG(model)
    with pytest.raises(ValueError, match="offsets"):
        g.tighten([-1.0] * len(g.constraints))
    assert g.constraints is g.nominal_constraints  # untouched


# ------------------------------------------------------------------ closed loops
def test_charge_on_estimates_with_backoff_keeps_the_true_plant_feasible(model, plant_d11):
    """3C reference from SOC 0.35 for 150 s on a plant with 10 % faster diffusion than the
    EKF's and the MRG's model, BMS start (the EKF starts from the first voltage reading at
    rest), seeded sensor noise: without a back-off the true plant leaves the box (21 s on
    the current paper set), with 2 sigma it does not, at < 2 % less charge."""
    kw = dict(governor=MRG(model), estimator=EKF, sensor=Sensor(), seed=0)
    s0 = plant_d11.initial_state(soc=0.35)
    t0 = simulate(plant_d11, s0, -3.0 * ONE_C, 150, backoff=0.0, **kw)
    t2 = simulate(plant_d11, s0, -3.0 * ONE_C, 150, backoff=2.0, **kw)
    cs = constraints.default_for(model)
    assert t0.violation_time == t0.time_in_violation(cs) >= 10.0
    assert t2.violation_time == 0.0
    assert t2.error is None and t2.n_steps == 150
    gain0 = t0.outputs["soc"][-1] - 0.35
    gain2 = t2.outputs["soc"][-1] - 0.35
    assert 0.98 * gain0 < gain2 <= gain0
    # the estimate tracks the true SOC to < 1 % after 150 s and reports its doubt
    assert abs(t2.soc_estimate[-1] - t2.outputs["soc"][-1]) < 0.01
    assert t2.soc_estimate.shape == t2.soc_std.shape == (151,)
    assert t2.soc_std[0] > 10 * t2.soc_std[-1]
    assert set(t2.estimate_outputs) >= {"eta_sr", "ce_x0", "ce_xL", "temperature", "voltage"}
    assert t2.cpu_estimator.shape == (150,) and t2.backoff == 2.0


def test_policy_and_governor_never_see_the_truth(model):
    """A function policy is handed the outputs of the estimated state: its SOC is the
    estimate, not the plant's; the plant is stepped by itself (no reuse of governor steps,
    which started from the estimate)."""
    seen = []

    def policy(t, out):
        seen.append(out.soc)
        return -2.0 * ONE_C

    s0 = model.initial_state(soc=0.4)
    tr = simulate(model, s0, policy, 20, governor=MRG(model), estimator=EKF, seed=3)
    np.testing.assert_allclose(seen, tr.soc_estimate[:-1], atol=1e-12)
    assert np.max(np.abs(np.array(seen) - tr.outputs["soc"][:-1])) > 1e-3
    # the plant's states are its own: replaying the applied currents gives the same record
    s = s0
    for i, cur in enumerate(tr.current):
        s, out = model.step(s, cur, 1.0)
        assert out.voltage == pytest.approx(tr.outputs["voltage"][i + 1], abs=1e-12)


def test_estimator_instance_is_copied_and_seed_is_deterministic(model):
    s0 = model.initial_state(soc=0.4)
    ekf = EKF(model)
    a = simulate(model, s0, -ONE_C, 10, governor=MRG(model), estimator=ekf, seed=5)
    b = simulate(model, s0, -ONE_C, 10, governor=MRG(model), estimator=ekf, seed=5)
    c = simulate(model, s0, -ONE_C, 10, governor=MRG(model), estimator=EKF, seed=6)
    assert not ekf.started  # the given instance was copied, not run
    np.testing.assert_array_equal(a.soc_estimate, b.soc_estimate)
    assert np.abs(a.soc_estimate - c.soc_estimate).max() > 0.0
    # options through functools.partial
    d = simulate(model, s0, -ONE_C, 3, estimator=functools.partial(EKF, soc_std0=0.05), seed=5)
    assert d.soc_std[0] == pytest.approx(0.05, rel=0.05)
    assert d.violation_time is None  # no governor: no constraint set to check


def test_simulate_refuses_bad_output_feedback_arguments(model, plant_d11):
    s0 = model.initial_state(soc=0.4)
    with pytest.raises(ValueError, match="backoff"):
        simulate(model, s0, -ONE_C, 2, governor=MRG(model), estimator=EKF, backoff=-1.0)
    with pytest.raises(ValueError, match="backoff: only used with an estimator"):
        simulate(model, s0, -ONE_C, 2, governor=MRG(model), backoff=1.0)
    with pytest.raises(ValueError, match="sensor: only used with an estimator"):
        simulate(model, s0, -ONE_C, 2, governor=MRG(model), sensor=Sensor())
    with pytest.raises(TypeError, match="estimator: expected an estimator"):
        simulate(model, s0, -ONE_C, 2, governor=MRG(model), estimator=3)
    with pytest.raises(TypeError, match="sensor must be a Sensor"):
        simulate(model, s0, -ONE_C, 2, estimator=EKF, sensor="noisy")
    with pytest.raises(ValueError, match="estimator: it estimates with"):
        simulate(model, s0, -ONE_C, 2, governor=MRG(model), estimator=EKF(plant_d11))
    with pytest.raises(ValueError, match="seed"):
        simulate(model, s0, -ONE_C, 2, estimator=EKF, seed=-1)


def test_make_estimator_hands_the_sensor_to_a_factory_that_takes_one(model):
    s = Sensor(sigma_v=4e-3)
    assert make_estimator(EKF, model, s).sensor is s
    bound = Sensor(sigma_v=1e-3)
    assert make_estimator(functools.partial(EKF, sensor=bound), model, s).sensor is bound
    with pytest.raises(TypeError, match="estimator: the factory returned"):
        make_estimator(lambda m: 42, model, s)


# ------------------------------------------------------------------ parameter mismatch
def test_perturb_changes_exactly_the_named_parameters_by_the_named_factors():
    p = params.get("paper")
    q = params.perturb(p, diffusivity=1.1, reaction_rate=(0.8, 1.2), capacity=0.95)
    want = {
        "D_s_n": 1.1,
        "D_s_p": 1.1,
        "k_n": 0.8,
        "k_p": 1.2,
        "eps_s_n": 0.95,
        "eps_s_p": 0.95,
        "n_li": 0.95,
    }
    for f in dataclasses.fields(p):
        a, b = getattr(p, f.name), getattr(q, f.name)
        if f.name in want:
            assert b == pytest.approx(want[f.name] * a, rel=1e-14), f.name
        elif f.name != "notes":
            assert b is a or b == a, f.name
    assert "perturbed copy" in q.notes
    assert params.perturb(p) is p
    # the perturbed cell holds 5 % less cyclable lithium, and the same OCV at every SOC
    m, mq = DFN(p), DFN(q)
    li = [mm.lithium_inventory(mm.initial_state(soc=0.6))["solid"] for mm in (m, mq)]
    assert li[1] == pytest.approx(0.95 * li[0], rel=1e-9)
    v = [mm.outputs(mm.initial_state(soc=0.6)).voltage for mm in (m, mq)]
    assert v[1] == pytest.approx(v[0], abs=1e-9)


def test_perturb_random_is_seeded_and_inside_the_spread():
    p = params.get("chen2020")
    draws = [params.perturb_random(p, seed)[1] for seed in range(50)]
    again = params.perturb_random(p, 7)
    assert again[1] == draws[7]
    assert again[0].D_s_n == pytest.approx(p.D_s_n * draws[7]["D_s_n"])
    for name, lo, hi in (("D_s_n", 0.9, 1.1), ("k_p", 0.8, 1.2), ("capacity", 0.95, 1.0)):
        vals = np.array([d[name] for d in draws])
        assert lo <= vals.min() and vals.max() <= hi
        assert vals.max() - vals.min() > 0.5 * (hi - lo)  # actually spread


@pytest.mark.parametrize(
    "kw, exc, match",
    [
        (dict(diffusivity=0.0), ValueError, "diffusivity"),
        (dict(reaction_rate=(1.0,)), ValueError, "reaction_rate"),
        (dict(reaction_rate=(1.0, -2.0)), ValueError, r"reaction_rate\[1\]"),
        (dict(capacity=2.0), ValueError, "capacity"),
        (dict(capacity="0.9"), TypeError, "capacity"),
    ],
)
def test_perturb_refuses_bad_factors(kw, exc, match):
    with pytest.raises(exc, match=match):
        params.perturb(params.get("paper"), **kw)


def test_perturb_random_refuses_bad_arguments():
    p = params.get("paper")
    with pytest.raises(TypeError, match="seed"):
        params.perturb_random(p, 1.5)
    with pytest.raises(ValueError, match="capacity_fade"):
        params.perturb_random(p, 0, capacity_fade=1.0)
    with pytest.raises(TypeError, match="params"):
        params.perturb("paper", diffusivity=1.1)


# ------------------------------------------------------------------ the wrapper
class _RecordingMRG(MRG):
    """The MRG, recording the states it is asked to govern from."""

    def __init__(self, model: DFN) -> None:
        super().__init__(model)
        self.seen: list = []

    def __call__(self, state, i_ref):
        self.seen.append(state)
        return super().__call__(state, i_ref)


def test_wrapper_governs_the_estimate_of_a_sensor_env(model):
    """FastCharge on a plant with 10 % faster diffusion, observation='sensors', the MRG and
    the EKF on the nominal model, 2-sigma back-off: the policy gets only measurements, the
    governor only estimated states, info has the estimate next to the truth, and the true
    cell stays inside every hard constraint for 90 s of 3C reference."""
    import gymnasium as gym

    from governors import GovernorWrapper

    plant = params.perturb(params.get("paper"), diffusivity=1.1)
    env = gym.make(
        "battery_env/FastCharge-v0",
        params=plant,
        observation="sensors",
        sensor=Sensor(),
        initial_soc=0.3,
    )
    gov = _RecordingMRG(model)
    w = GovernorWrapper(env, gov, estimator=EKF, model=model, backoff=2.0)
    obs, info = w.reset(seed=0)
    assert obs.shape == env.observation_space.shape == env.unwrapped.observation_space.shape
    assert {"soc", "soc_estimate", "soc_std", "measured_voltage"} <= set(info)
    assert info["soc_std"] > 0.01  # the BMS start: the SOC from one rest voltage
    base = env.unwrapped
    errors, betas = [], []
    for _ in range(90):
        truth = base.state
        obs, r, term, trunc, info = w.step(np.array([1.0], dtype=np.float32))
        seen = gov.seen[-1]
        assert seen is not truth and seen.signature == model.signature
        assert not info["violation"], info["margins"]
        assert info["i_ref"] == pytest.approx(-3.0 * ONE_C)
        errors.append(info["soc_estimate"] - info["soc"])
        betas.append(info["beta"])
        assert obs in env.observation_space
        assert not (term or trunc)
    assert min(betas) < 0.98  # the (backed-off) constraints bound the 3C reference
    # SOC error after 90 s from the rest-voltage start: 1.1 % on the current paper set
    assert abs(errors[-1]) < 0.015 and info["soc_std"] < 0.005
    assert w.estimate.soc == info["soc_estimate"]


def test_wrapper_refuses_bad_output_feedback_arguments(model):
    import gymnasium as gym

    from governors import GovernorWrapper

    with pytest.raises(ValueError, match="estimator: the environment has no sensor.*sensor="):
        GovernorWrapper(gym.make("battery_env/FastCharge-v0"), MRG, estimator=EKF)
    env = gym.make("battery_env/FastCharge-v0", sensor=Sensor())
    with pytest.raises(ValueError, match="model: without an estimator"):
        GovernorWrapper(env, MRG, model=model)
    with pytest.raises(ValueError, match="backoff: only used with an estimator"):
        GovernorWrapper(env, MRG, backoff=1.0)
    with pytest.raises(ValueError, match="backoff"):
        GovernorWrapper(env, MRG, estimator=EKF, backoff=-0.5)
    with pytest.raises(TypeError, match="estimator: expected an estimator"):
        GovernorWrapper(env, MRG, estimator="EKF")
    with pytest.raises(TypeError, match="model must be a battery_env DFN"):
        GovernorWrapper(env, MRG, estimator=EKF, model="paper")
    w = GovernorWrapper(env, MRG, estimator=EKF)
    with pytest.raises(gym.error.ResetNeeded):
        w.step(np.array([0.0], dtype=np.float32))


# ------------------------------------------------------------------ model-error term
def _feed(f, model, n=20, seed=3):
    """``n`` seeded 1 s steps of a 1C charge from SOC 0.5 into filter ``f``."""
    rng = np.random.default_rng(seed)
    st, sensor = model.initial_state(soc=0.5), Sensor()
    for _ in range(n):
        st, out = model.step(st, -ONE_C, 1.0)
        est = f.step(sensor.measure(out, rng), 1.0)
    return est


def test_model_error_std_enters_output_std_in_quadrature(model):
    guess = model.initial_state(soc=0.45)
    sm = {"eta_sr": 2e-3, "theta_n_xLn": 0.01, "temperature": 0.3}
    plain = _feed(EKF(model, initial_state=guess), model)
    none = _feed(EKF(model, initial_state=guess, model_error_std=None), model)
    empty = _feed(EKF(model, initial_state=guess, model_error_std={}), model)
    cal = _feed(EKF(model, initial_state=guess, model_error_std=sm), model)
    # the default (and an empty mapping) changes nothing
    for e in (none, empty):
        assert e.output_std == plain.output_std and e.soc_std == plain.soc_std
    # the estimate itself is unchanged: the term is in the reported std only
    np.testing.assert_array_equal(cal.state.x, plain.state.x)
    np.testing.assert_array_equal(cal.covariance, plain.covariance)
    assert cal.outputs == plain.outputs and cal.soc_std == plain.soc_std
    for name, s0 in plain.output_std.items():
        s1 = cal.output_std[name]
        if name in sm:
            assert s1**2 == pytest.approx(s0**2 + sm[name] ** 2, rel=1e-12)
            assert s1 > sm[name] > 0.0
        else:
            assert s1 == s0
    # eta_sr: the state part is ~0.2 mV, so the total is dominated by the 2 mV term
    assert 2.0e-3 < cal.output_std["eta_sr"] < 2.1e-3
    # the governor's back-off follows: k * sqrt(sigma_x^2 + sigma_m^2)
    off = constraints.default_for(model).offsets_from_std(estimate_std(cal), 2.0)
    i = constraints.default_for(model).names.index("eta_sr_min")
    assert off[i] == pytest.approx(2.0 * np.hypot(plain.output_std["eta_sr"], 2e-3))


@pytest.mark.parametrize(
    "value, exc, match",
    [
        ({"nope": 1e-3}, ValueError, "model_error_std: unknown output"),
        ({"eta_sr": -1e-3}, ValueError, "model_error_std\\['eta_sr'\\]"),
        ({"eta_sr": float("nan")}, ValueError, "model_error_std\\['eta_sr'\\]"),
        ([1e-3], TypeError, "model_error_std must be a mapping"),
    ],
)
def test_model_error_std_refuses_bad_input(model, value, exc, match):
    with pytest.raises(exc, match=match):
        EKF(model, model_error_std=value)


def test_model_error_std_moment_estimate_recovers_the_extra_spread():
    from battery_env.estimation import model_error_std

    rng = np.random.default_rng(0)
    # 8 runs of 500 samples: state std 1 mV varying in time, model error 3 mV
    s = [np.full(500, 1e-3) * (1.0 + 0.5 * np.sin(np.arange(500) / 50.0)) for _ in range(8)]
    e = [rng.normal(0.0, np.sqrt(si**2 + 3e-3**2)) for si in s]
    # the first 100 samples of every run are a transient the covariance describes
    for ei, si in zip(e, s, strict=True):
        si[:100] = 0.05
        ei[:100] = rng.normal(0.0, 0.05, 100)
    got = model_error_std({"eta_sr": e}, {"eta_sr": s}, skip=100)
    assert got["eta_sr"] == pytest.approx(3e-3, rel=0.03)
    # errors inside the state std: no model error (clipped at zero, not NaN)
    small = model_error_std({"x": [0.1 * si for si in s]}, {"x": s}, skip=100)
    assert small == {"x": 0.0}
    with pytest.raises(ValueError, match="different outputs"):
        model_error_std({"a": e}, {"b": s})
    with pytest.raises(ValueError, match="no sample after skip=600"):
        model_error_std({"a": e}, {"a": s}, skip=600)
    with pytest.raises(ValueError, match="shaped like"):
        model_error_std({"a": [e[0]]}, {"a": [s[0][:10]]})
    with pytest.raises(ValueError, match="skip"):
        model_error_std({"a": e}, {"a": s}, skip=-1)
