"""The sensor model, the EKF and the sigma-point UKF on the DFN (battery_env.estimation):
figures, not smoke."""

from __future__ import annotations

import numpy as np
import pytest

from battery_env.estimation import (
    EKF,
    UKF,
    EKFEstimate,
    GaussianSum,
    Measurement,
    Sensor,
    StateEstimate,
)
from battery_env.model import DFN


@pytest.fixture(scope="module")
def paper():
    return DFN("paper")


@pytest.fixture(scope="module")
def marquis():
    return DFN("marquis2019")


def pulse_current(model, k):
    """1C discharge in 30 s pulses alternating with 0.3C (the test profile)."""
    return model.one_c if (k // 30) % 2 == 0 else 0.3 * model.one_c


def run(model, seed, soc_true=0.6, soc_guess=0.4, steps=300, sensor=None, cls=EKF, sign=1.0):
    """Truth and a filter side by side on 1C/0.3C pulses (``sign`` -1: charge); returns
    arrays of SOC error, soc_std, eta_sr error and std, and the filter."""
    sensor = Sensor() if sensor is None else sensor
    rng = np.random.default_rng(seed)
    truth = model.initial_state(soc=soc_true)
    ekf = cls(model, initial_state=model.initial_state(soc=soc_guess), sensor=sensor)
    err, std, eta_err, eta_std = [], [], [], []
    for k in range(steps):
        truth, out = model.step(truth, sign * pulse_current(model, k), 1.0)
        est = ekf.step(sensor.measure(out, rng), 1.0)
        err.append(est.soc - out.soc)
        std.append(est.soc_std)
        eta_err.append(est.outputs["eta_sr"] - out.eta_sr)
        eta_std.append(est.output_std["eta_sr"])
    return np.array(err), np.array(std), np.array(eta_err), np.array(eta_std), ekf


# ------------------------------------------------------------------------------ sensor
def test_sensor_noise_statistics_match_parameters():
    s = Sensor(sigma_v=3e-3, sigma_i_rel=0.01, sigma_i_abs=0.1, current_offset=0.5,
               current_gain_error=0.01, sigma_t=0.5, v_step=0, i_step=0, t_step=0)  # fmt: skip
    rng = np.random.default_rng(1)
    true = {"voltage": 3.8, "current": 50.0, "temperature": 300.0}
    ms = [s.measure(true, rng) for _ in range(20000)]
    v = np.array([m.voltage for m in ms])
    i = np.array([m.current for m in ms])
    t = np.array([m.temperature for m in ms])
    # standard errors of the mean / std for N = 20000 are sigma/141 and sigma/200
    assert abs(v.mean() - 3.8) < 4 * 3e-3 / 141
    assert abs(v.std() / 3e-3 - 1) < 0.03
    assert abs(i.mean() - (1.01 * 50.0 + 0.5)) < 4 * 0.6 / 141  # gain and offset
    assert abs(i.std() / (0.01 * 50 + 0.1) - 1) < 0.03
    assert abs(t.mean() - 300.0) < 4 * 0.5 / 141
    assert abs(t.std() / 0.5 - 1) < 0.03


def test_sensor_quantises_and_is_seeded(paper):
    s = Sensor()
    out = paper.step(paper.initial_state(soc=0.5), paper.one_c, 1.0)[1]
    a = s.measure(out, np.random.default_rng(7))
    b = s.measure(out, np.random.default_rng(7))
    assert a == b
    assert abs(a.voltage / 1e-3 - round(a.voltage / 1e-3)) < 1e-9
    assert abs(a.temperature / 0.1 - round(a.temperature / 0.1)) < 1e-9
    assert abs(a.voltage - out.voltage) < 5 * 2e-3 + 1e-3


@pytest.mark.parametrize(
    ("kwargs", "name", "exc"),
    [
        ({"sigma_v": -1e-3}, "sigma_v", ValueError),
        ({"sigma_i_rel": "big"}, "sigma_i_rel", TypeError),
        ({"sigma_t": float("nan")}, "sigma_t", ValueError),
        ({"current_gain_error": -1.0}, "current_gain_error", ValueError),
        ({"v_step": True}, "v_step", TypeError),
    ],
)
def test_sensor_bad_arguments_named(kwargs, name, exc):
    with pytest.raises(exc, match=name):
        Sensor(**kwargs)


def test_sensor_measure_bad_input_named():
    s = Sensor()
    good = {"voltage": 3.8, "current": 1.0, "temperature": 300.0}
    with pytest.raises(TypeError, match="rng"):
        s.measure(good, None)
    with pytest.raises(ValueError, match="temperature"):
        s.measure({"voltage": 3.8, "current": 1.0}, np.random.default_rng(0))
    with pytest.raises(ValueError, match="voltage"):
        s.measure({**good, "voltage": float("nan")}, np.random.default_rng(0))


# ------------------------------------------------------------------------------ EKF
def test_lithium_weights_are_the_models_inventory(paper):
    ekf = EKF(paper, initial_state=paper.initial_state(soc=0.5))
    s = paper.initial_state(soc=0.5)
    for _ in range(20):
        s, _ = paper.step(s, 2 * paper.one_c, 1.0)
    total = paper.lithium_inventory(s)["total"]
    assert abs(ekf.lithium_weights @ s.x / total - 1) < 1e-13


def test_step_sensitivity_matches_finite_differences(paper):
    """F = (I - h (A11 - A12 A22^-1 A21))^-1 against central differences of model.step."""
    s = paper.initial_state(soc=0.7)
    for _ in range(5):
        s, _ = paper.step(s, paper.one_c, 1.0)
    ekf = EKF(paper, initial_state=s)
    x0 = ekf.estimate.state
    ekf.predict(paper.one_c, 1.0)
    F = ekf.last_sensitivity
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(3):
        d = ekf._Pi @ (rng.standard_normal(paper.nx) * ekf._scale) * 1e-6
        d[-1] = 1e-4 * rng.standard_normal()
        xs = []
        for sign in (1, -1):
            p = ekf._consistent(x0.x + sign * d, x0.z, x0.current, x0.time)
            xs.append(paper.step(p, paper.one_c, 1.0)[0].x)
        fd = (xs[0] - xs[1]) / 2
        worst = max(worst, np.max(np.abs(fd - F @ d)) / np.max(np.abs(F @ d)))
    assert worst < 1e-7, worst  # measured 8e-10 at this perturbation size


@pytest.mark.parametrize("name", ["paper", "marquis", "marquis_isothermal"])
def test_converges_from_wrong_soc(name, paper, marquis):
    """True SOC 0.6, guess 0.4, 1C/0.3C pulses, default sensor noise (seed 0). Measured SOC
    error after 60 s / 300 s: 1.2e-3 / 4.0e-4 (paper), 7.3e-4 / 1.1e-3 (marquis2019);
    asserted below 2 % / 1 %. eta_sr error over the last minute: 0.56 / 0.20 mV. Isothermal
    marquis2019 (voltage only): 5e-5 / 1.1e-3."""
    if name == "marquis_isothermal":
        model = DFN("marquis2019", thermal=False)
    else:
        model = paper if name == "paper" else marquis
    err, std, eta_err, _, _ = run(model, seed=0)
    assert abs(err[59]) < 0.02, err[59]
    assert abs(err[-1]) < 0.01, err[-1]
    assert np.max(np.abs(err[-60:])) < 0.01
    assert np.max(np.abs(eta_err[-60:])) < 5e-3  # eta_sr within 5 mV over the last minute


@pytest.mark.parametrize("name", ["paper", "marquis"])
def test_ekf_converges_from_an_soc_guess_too_high(name, paper, marquis):
    """True SOC 0.4, guess 0.6 (+20 %), 1C/0.3C pulses, seed 0. Measured SOC error after
    60 s / 300 s: -1.8e-3 / -3.3e-4 (paper), -4.9e-4 / 8.9e-4 (marquis2019); eta_sr error
    over the last minute 0.60 / 0.17 mV; |error| <= 3 soc_std in 100 % of the steps.
    Asserted below 2 % / 1 %, 5 mV, 95 %."""
    model = paper if name == "paper" else marquis
    err, std, eta_err, _, _ = run(model, 0, soc_true=0.4, soc_guess=0.6)
    assert abs(err[59]) < 0.02 and abs(err[-1]) < 0.01, (err[59], err[-1])
    assert np.max(np.abs(eta_err[-60:])) < 5e-3
    assert np.mean(np.abs(err) <= 3 * std) >= 0.95


def test_update_conserves_lithium(paper):
    """The projected correction leaves the total lithium unchanged (measured ~1e-15 relative,
    asserted 1e-9) while moving the SOC by a 50 mV innovation; over 300 filter cycles from a
    wrong SOC the estimate keeps the guess's inventory to 1e-12 (measured ~3e-14)."""
    err, _, _, _, ekf = run(paper, seed=1, steps=300)
    w = ekf.lithium_weights
    n0 = paper.lithium_inventory(paper.initial_state(soc=0.4))["total"]
    assert abs(w @ ekf.estimate.state.x / n0 - 1) < 1e-12
    ekf.predict(paper.one_c, 1.0)
    n_pred = w @ ekf._state.x
    soc_pred = paper.outputs(ekf._state).soc
    v = paper.outputs(ekf._state).voltage
    est = ekf.update(Measurement(v + 0.05, paper.one_c, 298.15))  # a 50 mV surprise
    assert abs(est.soc - soc_pred) > 1e-4  # the update moved the SOC (measured 2.4e-4)
    assert abs(w @ est.state.x / n_pred - 1) < 1e-9
    assert abs(paper.lithium_inventory(est.state)["total"] / n_pred - 1) < 1e-9
    P = est.covariance  # no variance along the inventory
    assert np.abs(w @ P @ w) < 1e-12 * np.abs(w) @ np.abs(P) @ np.abs(w)


def test_soc_std_consistent_with_actual_error(paper):
    """|SOC error| < 3 soc_std in >= 95 % of the steps, over three seeds.

    Measured: 100 % of the steps (paper and marquis2019, seeds 10-12, 200 s each).
    """
    inside = []
    for seed in (10, 11, 12):
        err, std, _, _, _ = run(paper, seed=seed, steps=200)
        inside.append(np.abs(err) < 3 * std)
    frac = np.mean(np.concatenate(inside))
    assert frac >= 0.95, frac


def test_reports_std_of_every_constrained_output(paper):
    ekf = EKF(paper, initial_state=paper.initial_state(soc=0.5))
    est = ekf.estimate
    want = {"eta_sr", "ce_x0", "ce_xL", "temperature", *paper.layout.theta_faces}
    assert want <= set(est.output_std)
    assert all(np.isfinite(v) and v >= 0 for v in est.output_std.values())
    assert est.output_std["temperature"] == pytest.approx(1.0, rel=1e-6)
    assert est.soc_std == pytest.approx(0.2, rel=0.05)
    assert est.covariance.shape == (paper.nx, paper.nx)
    assert paper.check_state(est.state) is est.state


def test_initial_guess_from_first_voltage(paper):
    """No initial_state: the first (rest) measurement starts the filter by OCV inversion."""
    s = Sensor()
    rng = np.random.default_rng(5)
    truth = paper.initial_state(soc=0.55)
    ekf = EKF(paper, sensor=s)
    assert not ekf.started
    est = ekf.step(s.measure(paper.outputs(truth), rng))
    assert abs(est.soc - 0.55) < 0.02
    est = ekf.step(s.measure(paper.step(truth, paper.one_c, 1.0)[1], rng))
    assert np.isfinite(est.soc_std)


def test_ekf_bad_arguments_named(paper, marquis):
    with pytest.raises(TypeError, match="model"):
        EKF("paper")
    with pytest.raises(ValueError, match="soc_std0"):
        EKF(paper, soc_std0=-0.1)
    with pytest.raises(TypeError, match="sensor"):
        EKF(paper, sensor={"sigma_v": 1})
    with pytest.raises(ValueError, match="initial_state"):
        EKF(paper, initial_state=marquis.initial_state(soc=0.5))
    ekf = EKF(paper)
    with pytest.raises(ValueError, match="no estimate"):
        _ = ekf.estimate
    with pytest.raises(TypeError, match="measurement"):
        ekf.step((3.8, 1.0, 300.0))
    ekf = EKF(paper, initial_state=paper.initial_state(soc=0.5))
    with pytest.raises(ValueError, match="dt"):
        ekf.predict(1.0, dt=0.0)
    with pytest.raises(ValueError, match="measurement.voltage"):
        ekf.update(Measurement(float("nan"), 1.0, 300.0))


def charge_error(model, soc_true, soc_guess, seed, steps=300, cls=EKF, cc=False, out=None, **kw):
    """SOC error after ``steps`` s of 1C/0.3C charge pulses (``cc``: constant 1C charge);
    guess None = BMS start at rest. ``out`` (a list) receives the filter."""
    sensor = Sensor()
    rng = np.random.default_rng(seed)
    truth = model.initial_state(soc=soc_true)
    if soc_guess is None:
        ekf = cls(model, sensor=sensor, **kw)
        ekf.step(sensor.measure(model.outputs(truth), rng))  # rest-voltage inversion
    else:
        guess = model.initial_state(soc=soc_guess)
        ekf = cls(model, initial_state=guess, sensor=sensor, **kw)
    for k in range(steps):
        current = -model.one_c if cc else -pulse_current(model, k)
        truth, o = model.step(truth, current, 1.0)
        est = ekf.step(sensor.measure(o, rng), 1.0)
    if out is not None:
        out.append(ekf)
    return est.soc - o.soc


def test_charge_from_rest_start_converges(paper):
    """A BMS start (rest voltage -> SOC, measured error 0.6 %) then 1C/0.3C charge pulses:
    measured SOC error after 300 s -3.7e-4 (paper, true SOC 0.4, seed 1); asserted < 1 %."""
    assert abs(charge_error(paper, 0.4, None, seed=1)) < 0.01


@pytest.mark.xfail(
    strict=True,
    reason="known limitation of the EKF (the UKF passes, next test): on the paper cell the "
    "1C-charge voltage is not monotonic in SOC over 0.25-0.45 (3.940, 3.932, 3.924, 3.921, "
    "3.924 V 1 s into a 1C charge from rest), so from a guess of 0.3 the (iterated) EKF locks "
    "onto the wrong SOC branch (error -0.36 after 300 s, with an over-confident soc_std)",
)
def test_ekf_charge_from_wrong_soc_on_a_non_monotonic_branch(paper):
    assert abs(charge_error(paper, 0.5, 0.3, seed=1)) < 0.01


def test_ukf_charge_from_wrong_soc_on_a_non_monotonic_branch(paper):
    """The sigma points see the voltage over the whole SOC spread, not its local slope: from
    the guess 0.3 (true 0.5) on the non-monotonic 1C-charge branch the UKF converges.
    Measured SOC error after 300 s (seed 1): -9.2e-4 (EKF: -0.36); asserted < 1 %."""
    assert abs(charge_error(paper, 0.5, 0.3, seed=1, cls=UKF)) < 0.01


# ------------------------------------------------------------------------------ GaussianSum
def test_ukf_constant_charge_from_wrong_side_of_the_voltage_minimum(paper):
    """Constant 1C charge of the paper cell from SOC 0.2 with the guess 0.4. With n_Li derived
    from the paper's 96 % equilibrium (issue 14) the UKF alone converges: measured -9.9e-4
    after 300 s (with the earlier n_Li it locked on at +0.149; the plain EKF still does,
    +0.13, which GaussianSum fixes). Asserted < 1 %."""
    assert abs(charge_error(paper, 0.2, 0.4, seed=0, cls=UKF, cc=True)) < 0.01


@pytest.mark.parametrize(
    ("member", "soc_true", "soc_guess", "cc", "seed"),
    [("EKF", 0.5, 0.3, False, 1), ("UKF", 0.2, 0.4, True, 0), ("EKF", 0.2, 0.4, True, 1),
     ("EKF", 0.3, 0.5, True, 1), ("UKF", 0.28, 0.48, True, 0)],
)  # fmt: skip
def test_gaussian_sum_leaves_the_wrong_branch(member, soc_true, soc_guess, cc, seed, paper):
    """The multi-hypothesis start on the cases where a single filter locks onto the wrong
    side of the paper cell's charge-voltage extrema (n_Li from the 96 % equilibrium: 1 s
    into a 1C charge a maximum at SOC 0.25, a minimum at 0.37-0.40). Measured SOC error
    after 300 s (default 7 members, each with SOC std half the 0.1 spacing), and others':
    EKF members, 0.5/0.3 pulses -7.0e-4 (plain EKF -0.36 with the earlier n_Li);
    UKF members, 0.2/0.4 constant 1C -1.0e-3 (plain UKF -9.9e-4 now, +0.149 before);
    EKF members, 0.2/0.4 constant 1C, seed 1: -1.6e-3 (plain EKF +0.131, the wrong branch);
    EKF members, 0.3/0.5 constant 1C, seed 1: -1.1e-3 (plain EKF +1.25e-2; the earlier
    5 members, spacing 0.15, put none on the narrow middle branch: -0.209);
    UKF members, 0.28/0.48 constant 1C, seed 0: -1.1e-3 (7 members each with the full
    spacing as std: the member on the true SOC wanders onto the low branch, -0.196).
    The bank is one filter again within 30 s (measured 2-27 s). Asserted < 1 %."""
    out = []
    err = charge_error(paper, soc_true, soc_guess, seed, cls=GaussianSum, cc=cc, out=out,
                       filter=member)  # fmt: skip
    bank = out[0]
    assert abs(err) < 0.01, err
    assert len(bank.members) == 1
    assert isinstance(bank.members[0], EKF if member == "EKF" else UKF)
    assert abs(err) <= 3 * bank.estimate.soc_std


def test_gaussian_sum_start_interface_and_bad_arguments(paper, marquis):
    """Members spread over the prior, one lithium inventory, weights summing to one, the
    spread of the members in soc_std; named errors."""
    s = Sensor()
    rng = np.random.default_rng(2)
    truth = paper.initial_state(soc=0.5)
    bank = GaussianSum(paper, initial_state=paper.initial_state(soc=0.4), sensor=s)
    assert len(bank.members) == 7  # spacing 0.1, the lowest clipped into the SOC window
    lo = paper.soc_window[0]
    socs = [f.estimate.soc for f in bank.members]
    assert np.allclose(socs, [lo + 1e-3 * (1 - lo), 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], atol=1e-6)
    stds = [f.estimate.soc_std for f in bank.members]  # half the spacing
    assert np.allclose(stds, 0.05, rtol=0.05), stds
    n0 = [paper.lithium_inventory(f.estimate.state)["total"] for f in bank.members]
    assert np.ptp(n0) < 1e-12 * n0[0]
    truth, out = paper.step(truth, paper.one_c, 1.0)
    est = bank.step(s.measure(out, rng))
    assert abs(bank.weights.sum() - 1) < 1e-12
    best = bank.members[int(np.argmax(bank.weights))].estimate
    assert est.soc == best.soc and est.soc_std >= best.soc_std
    assert set(est.output_std) == set(best.output_std)
    cold = GaussianSum(paper, filter=UKF, sensor=s)  # a BMS start: first rest voltage
    assert not cold.started
    first = cold.step(s.measure(paper.outputs(paper.initial_state(soc=0.6)), rng))
    assert cold.started and len(cold.members) == 7 and abs(first.soc - 0.6) < 0.02
    with pytest.raises(ValueError, match="filter"):
        GaussianSum(paper, filter="XKF")
    with pytest.raises(TypeError, match="filter"):
        GaussianSum(paper, filter=dict)
    with pytest.raises(ValueError, match="n_hypotheses"):
        GaussianSum(paper, n_hypotheses=0)
    with pytest.raises(ValueError, match="prune"):
        GaussianSum(paper, prune=2.0)
    with pytest.raises(ValueError, match="interval"):
        GaussianSum(paper, filter="UKF", interval=-1.0)
    with pytest.raises(ValueError, match="initial_state"):
        GaussianSum(paper, initial_state=marquis.initial_state(soc=0.5))
    with pytest.raises(ValueError, match="no estimate"):
        _ = GaussianSum(paper).estimate
    before = bank.estimate
    with pytest.raises(ValueError, match="measurement.voltage"):
        bank.step(Measurement(float("nan"), 1.0, 298.15))
    assert bank.estimate is before


@pytest.mark.slow
@pytest.mark.parametrize("member", ["EKF", "UKF"])
def test_gaussian_sum_sweep_of_wrong_branch_starts(member, paper):
    """Constant 1C charge from true SOCs around the paper cell's charge-voltage extrema with
    a +-20 % guess, seeds 0, 2, 3 (15 runs per member). Measured worst |SOC error| after
    300 s: EKF members 2.6e-3, UKF members 3.8e-3 (with the earlier 5 members, full-spacing
    std: 3 of 15 EKF runs and 3 of 15 UKF runs above 1 %, up to 0.21). Asserted < 1 %."""
    errs = [charge_error(paper, t, g, seed, cls=GaussianSum, cc=True, filter=member)
            for t, g in ((0.3, 0.5), (0.2, 0.4), (0.28, 0.48), (0.32, 0.52), (0.36, 0.16))
            for seed in (0, 2, 3)]  # fmt: skip
    assert np.max(np.abs(errs)) < 0.01, errs


# ------------------------------------------------------------------------------ UKF
@pytest.mark.parametrize(
    ("name", "soc_true", "soc_guess", "sign"),
    [("paper", 0.6, 0.4, 1.0), ("paper", 0.4, 0.6, 1.0), ("marquis", 0.6, 0.4, 1.0),
     ("marquis", 0.3, 0.5, -1.0)],
)  # fmt: skip
def test_ukf_converges_from_wrong_soc(name, soc_true, soc_guess, sign, paper, marquis):
    """+-20 % SOC error, 1C/0.3C pulses (sign -1: charge), default sensor noise, seed 0.
    Measured SOC error after 60 s / 300 s: paper -20 %: -1.4e-3 / 3.9e-4; paper +20 %:
    -1.8e-3 / -3.2e-4; marquis2019 -20 %: -1.6e-3 / 7.0e-4; marquis2019 +20 % charge:
    -3.3e-3 / 3.0e-4; eta_sr error over the last minute 0.6 (paper), 0.2 mV (marquis2019);
    |error| <= 3 soc_std in 99.7-100 % of the steps. Asserted below 2 % / 1 %, 5 mV, 95 %."""
    model = paper if name == "paper" else marquis
    err, std, eta_err, _, ukf = run(model, 0, soc_true, soc_guess, cls=UKF, sign=sign)
    assert abs(err[59]) < 0.02, err[59]
    assert abs(err[-1]) < 0.01, err[-1]
    assert np.max(np.abs(eta_err[-60:])) < 5e-3
    assert np.mean(np.abs(err) <= 3 * std) >= 0.95
    assert isinstance(ukf.estimate, StateEstimate)


def test_ukf_conserves_lithium(paper):
    """Every sigma direction is P c with w^T P = 0 and the gain is projected: over 150 cycles
    from a wrong SOC the estimate keeps the guess's inventory (measured 4e-16 relative,
    asserted 1e-9), and the covariance has no variance along the inventory."""
    err, _, _, _, ukf = run(paper, seed=2, steps=150, cls=UKF)
    n0 = paper.lithium_inventory(paper.initial_state(soc=0.4))["total"]
    est = ukf.estimate
    assert abs(paper.lithium_inventory(est.state)["total"] / n0 - 1) < 1e-9
    w = ukf.lithium_weights
    P = est.covariance
    assert np.abs(w @ P @ w) < 1e-12 * np.abs(w) @ np.abs(P) @ np.abs(w)
    assert abs(err[-1]) < 0.01


def test_ukf_prediction_matches_linearisation_when_nearly_linear(paper):
    """With a tiny covariance the sigma points see a linear map: the UKF's predicted mean
    and covariance equal the EKF's step and F P F^T + Q (measured: mean within 2e-11 of the
    unknowns' scale, covariance within 1.3e-10 relative; asserted 1e-9 and 1e-7)."""
    s = paper.initial_state(soc=0.5)
    for _ in range(5):
        s, _ = paper.step(s, paper.one_c, 1.0)
    tiny = {"soc_std0": 1e-5, "temperature_std0": 1e-3, "ce_rel_std0": 1e-5,
            "particle_rel_std0": 1e-6}  # fmt: skip
    ukf = UKF(paper, initial_state=s, **tiny)
    ekf = EKF(paper, initial_state=s, **tiny)
    ukf.predict(paper.one_c, 1.0)
    ekf.predict(paper.one_c, 1.0)
    x_ukf = ukf._sig[3]
    dx = np.abs(x_ukf - ekf._state.x) / ekf._scale
    assert np.max(dx) < 1e-9, np.max(dx)
    Pu, Pe = ukf._P, ekf._P
    assert np.max(np.abs(Pu - Pe)) < 1e-7 * np.max(np.abs(Pe)), np.max(np.abs(Pu - Pe))


def test_output_rows_are_state_independent_and_match_finite_differences(paper):
    """The cached V/T/SOC rows equal output_linearization at a state under current, and the
    manifold rows H = Cx - (A22^-T Cz^T)^T A21 of every reported output equal central
    differences of the outputs along consistent states (z re-solved); measured worst
    relative difference 5.4e-9 over all ten outputs, asserted 1e-6."""
    s = paper.initial_state(soc=0.3)
    for _ in range(8):
        s, _ = paper.step(s, 1.5 * paper.one_c, 1.0)
    f = EKF(paper, initial_state=s)
    ol = paper.output_linearization(s, names=("voltage", "temperature", "soc"))
    assert np.array_equal(ol.Cx[:2], f._Cy) and np.array_equal(ol.Cz[:2], f._Dzy)
    assert np.array_equal(ol.Cx[2], f._c_soc)
    st = f._consistent(s.x, s.z, s.current, s.time)
    olall = paper.output_linearization(st, names=f._all_names)
    H = f._rows(olall.Cx, olall.Cz)
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(3):
        d = f._Pi @ (rng.standard_normal(paper.nx) * f._scale) * 1e-7
        d[-1] = 1e-5 * rng.standard_normal()
        ys = []
        for sign in (1, -1):
            p = f._consistent(st.x + sign * d, st.z, st.current, st.time)
            sc = paper.outputs(p).as_dict()
            ys.append(np.array([sc[n] for n in f._all_names]))
        fd = (ys[0] - ys[1]) / 2
        worst = max(worst, np.max(np.abs(fd - H @ d) / (np.abs(H) @ np.abs(d) + 1e-300)))
    assert worst < 1e-6, worst


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_estimate_is_a_consistent_state(cls, paper):
    """The one-iteration z re-solve: after 40 cycles from a wrong SOC the algebraic residual
    at the estimate is at round-off (measured 5e-12 (EKF), 3e-12 (UKF) of its scale;
    asserted 1e-9)."""
    _, _, _, _, f = run(paper, seed=3, steps=40, cls=cls)
    st = f.estimate.state
    _, g = paper.residual(st.x, st.z, st.current)
    scale = paper.layout.res_scale[paper.nx :]
    assert np.max(np.abs(g) * scale) < 1e-9, np.max(np.abs(g) * scale)
    assert paper.check_state(st) is st


def test_ukf_interface_and_bms_start(paper):
    """Factory use as a BMS: no initial_state, the first (rest) measurement starts it."""
    s = Sensor()
    rng = np.random.default_rng(5)
    truth = paper.initial_state(soc=0.55)
    ukf = UKF(paper, sensor=s)
    assert not ukf.started
    est = ukf.step(s.measure(paper.outputs(truth), rng))
    assert ukf.started and abs(est.soc - 0.55) < 0.02
    for _ in range(5):
        truth, out = paper.step(truth, paper.one_c, 1.0)
        est = ukf.step(s.measure(out, rng))
    assert EKFEstimate is StateEstimate and isinstance(est, StateEstimate)
    want = {"eta_sr", "ce_x0", "ce_xL", "temperature", "voltage", *paper.layout.theta_faces}
    assert want == set(est.outputs) == set(est.output_std)
    assert all(np.isfinite(v) and v > 0 for v in est.output_std.values())
    assert abs(est.soc - out.soc) < 3 * est.soc_std
    assert len(ukf.sigma_intervals) == 4  # SOC, voltage and 2 leading directions
    # two predictions in a row (the first mean becomes the estimate), then one update; an
    # update right after the start (no prediction: the iterated EKF update)
    n0 = paper.lithium_inventory(est.state)["total"]
    ukf.predict(out.current, 1.0)
    ukf.predict(out.current, 1.0)
    truth, out = paper.step(truth, paper.one_c, 2.0)
    est = ukf.update(s.measure(out, rng))
    assert abs(est.soc - out.soc) < 3 * est.soc_std
    assert abs(paper.lithium_inventory(est.state)["total"] / n0 - 1) < 1e-9
    fresh = UKF(paper, initial_state=paper.initial_state(soc=0.5), sensor=s)
    est = fresh.update(s.measure(paper.outputs(paper.initial_state(soc=0.52)), rng))
    assert 0.5 < est.soc < 0.55 and est.soc_std < 0.2


def test_ukf_bad_arguments_named(paper, marquis):
    with pytest.raises(TypeError, match="model"):
        UKF("paper")
    with pytest.raises(ValueError, match="n_directions"):
        UKF(paper, n_directions=-1)
    with pytest.raises(TypeError, match="n_directions"):
        UKF(paper, n_directions=1.5)
    with pytest.raises(ValueError, match="interval"):
        UKF(paper, interval=0.0)
    with pytest.raises(ValueError, match="initial_state"):
        UKF(paper, initial_state=marquis.initial_state(soc=0.5))
    ukf = UKF(paper)
    with pytest.raises(ValueError, match="no estimate"):
        _ = ukf.estimate
    with pytest.raises(ValueError, match="predict before"):
        ukf.predict(1.0)
    ukf = UKF(paper, initial_state=paper.initial_state(soc=0.5))
    before = ukf.estimate
    with pytest.raises(ValueError, match="dt"):
        ukf.step(Measurement(3.8, 1.0, 298.15), dt=-1.0)
    with pytest.raises(ValueError, match="measurement.voltage"):
        ukf.step(Measurement(float("inf"), 1.0, 298.15))
    with pytest.raises(TypeError, match="measurement"):
        ukf.update({"voltage": 3.8})
    assert ukf.estimate is before  # state untouched by the refused calls


# ------------------------------------------------------------------------------ slow
@pytest.mark.slow
@pytest.mark.parametrize("cls", [EKF, UKF])
@pytest.mark.parametrize("name", ["paper", "marquis2019"])
def test_seeded_campaign_from_wrong_soc(cls, name):
    """10 seeds x +-20 % initial SOC error (discharge pulses, true SOC 0.5 +- 0.1 by seed):
    SOC error below 1 % after 300 s in every run, |error| <= 3 soc_std in >= 95 % of the
    steps overall. Measured worst |error| after 300 s (RMS over the 20 runs), fraction
    within 3 sigma: paper EKF 2.0e-3 (1.0e-3), 99.97 %; paper UKF 2.1e-3 (1.1e-3), 99.95 %;
    marquis2019 EKF 2.5e-3 (1.6e-3), 100 %; marquis2019 UKF 2.5e-3 (1.6e-3), 100 %."""
    model = DFN(name)
    inside, finals = [], []
    for seed in range(10):
        soc_true = 0.45 + 0.02 * seed
        for d in (0.2, -0.2):
            err, std, _, _, _ = run(model, seed, soc_true, soc_true + d, cls=cls)
            inside.append(np.abs(err) <= 3 * std)
            finals.append(err[-1])
    assert np.max(np.abs(finals)) < 0.01, finals
    assert np.mean(np.concatenate(inside)) >= 0.95


@pytest.mark.slow
@pytest.mark.parametrize("cls", [EKF, UKF])
def test_parameter_mismatch_bias_is_bounded_but_not_in_the_std(cls):
    """Plant with D_s_n +10 %, D_s_p -10 %, k_n +20 %, k_p -20 % against the nominal paper
    model (-20 % guess, 1C/0.3C discharge pulses, seed 0). Measured (EKF and UKF alike):
    SOC error -2.3e-2 after 60 s, -1.4e-2 after 300 s; eta_sr error up to 10.3 mV over the
    last minute. The reported standard deviations cover only the state uncertainty
    (soc_std 1e-3, eta_sr std 0.2 mV): a parameter error is not a state error, so a governor
    back-off under mismatch needs a model-error margin of its own. Asserted: the bias stays
    bounded (SOC < 3 %, eta_sr < 15 mV) and the std does not claim to cover it."""
    import dataclasses

    p = DFN("paper").params
    pp = dataclasses.replace(p, D_s_n=p.D_s_n * 1.1, D_s_p=p.D_s_p * 0.9, k_n=p.k_n * 1.2,
                             k_p=p.k_p * 0.8)  # fmt: skip
    plant, model = DFN(pp), DFN("paper")
    sensor = Sensor()
    rng = np.random.default_rng(0)
    truth = plant.initial_state(soc=0.6)
    f = cls(model, initial_state=model.initial_state(soc=0.4), sensor=sensor)
    err, std, eta = [], [], []
    for k in range(300):
        truth, out = plant.step(truth, pulse_current(model, k), 1.0)
        est = f.step(sensor.measure(out, rng), 1.0)
        err.append(est.soc - out.soc)
        std.append(est.soc_std)
        eta.append(est.outputs["eta_sr"] - out.eta_sr)
    err, std = np.array(err), np.array(std)
    assert 0.005 < abs(err[-1]) < 0.03, err[-1]
    assert np.max(np.abs(eta[-60:])) < 15e-3
    assert np.mean(np.abs(err) <= 3 * std) < 0.5  # over-confident under mismatch
