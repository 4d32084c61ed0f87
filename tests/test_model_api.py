"""The public model API of DESIGN.md: names, states, outputs and every failure path."""

import pickle

import numpy as np
import pytest

from battery_env import DFN, SCALAR_OUTPUTS, ModelDomainError, SolverError, State
from battery_env.params import available, get


@pytest.fixture(scope="module")
def model():
    return DFN("marquis2019", thermal=True)


def test_parameter_sets_and_one_c():
    assert set(available()) == {"paper", "marquis2019", "fastdfn", "chen2020", "prada2013"}
    assert DFN("paper").one_c == 67.0
    assert DFN("chen2020").one_c == pytest.approx(5.0 / (0.065 * 1.58), rel=1e-15)
    assert DFN("prada2013").one_c == pytest.approx(2.3 / 0.18, rel=1e-15)
    assert DFN("marquis2019").one_c == pytest.approx(24.0, abs=1e-9)
    p = get("marquis2019")
    assert DFN(p).params is p
    with pytest.raises(ValueError, match="params"):
        DFN("lfp")


def test_marquis_soc_table(model):
    # PyBaMM's SOC scale (reference/marquis2019.md): OCV at 100/80/60/20 %
    for soc, ocv in ((1.0, 4.1), (0.8, 3.849027), (0.6, 3.764789), (0.2, 3.692064)):
        out = model.outputs(model.initial_state(soc=soc))
        assert out.voltage == pytest.approx(ocv, abs=2e-6)
        assert out.soc == pytest.approx(soc, abs=1e-12)


def test_paper_soc_is_bulk_negative_stoichiometry():
    m = DFN("paper")
    out = m.outputs(m.initial_state(ocv=3.88))
    assert out.voltage == pytest.approx(3.88, abs=1e-9)
    # n_Li is derived from the paper's 96 % at 4.2 V; with it the scripts' "80 %" (3.88 V) and
    # "60 %" (3.765 V) are 76.0 % and 56.5 % (they would need n_Li = 2.601 and 2.593 mol/m^2)
    assert out.soc == pytest.approx(0.760, abs=2e-3)
    out = m.outputs(m.initial_state(ocv=3.765))
    assert out.soc == pytest.approx(0.565, abs=2e-3)
    out = m.outputs(m.initial_state(ocv=4.2))
    assert out.soc == pytest.approx(0.96, abs=1e-3)  # the paper's equilibrium at 4.2 V


def test_initial_state_arguments(model):
    s = model.initial_state(theta_n=0.5, theta_p=0.7, c_e0=1200.0, T0=300.0)
    out = model.outputs(s)
    assert out.ce_x0 == pytest.approx(1200.0)
    assert out.temperature == 300.0
    for bad in (
        dict(),
        dict(soc=0.5, ocv=3.8),
        dict(soc=1.5),
        dict(soc=float("nan")),
        dict(ocv=5.0),
        dict(theta_n=1.2),
        dict(soc=0.5, c_e0=-1.0),
        dict(theta_p=0.5),
    ):
        with pytest.raises(ValueError):
            model.initial_state(**bad)


def test_outputs_fields(model):
    s, out = model.step(model.initial_state(soc=0.5), current=24.0, dt=1.0)
    d = out.as_dict()
    assert list(d) == list(SCALAR_OUTPUTS)
    assert all(np.isfinite(v) for v in d.values())
    assert out.time == 1.0 and out.current == 24.0
    assert out.power == pytest.approx(out.voltage * 24.0)
    d["voltage"] = 0.0
    assert out.voltage != 0.0  # as_dict is a copy
    with pytest.raises(AttributeError):
        out.voltage = 1.0
    assert out.c_e.shape == (model.N,) and not out.c_e.flags.writeable
    assert out.theta_surf_n.shape == (model.nn,)
    assert pickle.loads(pickle.dumps(out)).as_dict() == out.as_dict()


def test_step_never_mutates_state(model):
    s0 = model.initial_state(soc=0.5)
    s1, _ = model.step(s0, current=48.0, dt=1.0)
    x0, z0 = s0.x.copy(), s0.z.copy()
    s2, _ = model.step(s1, current=-48.0, dt=2.0)
    assert not s0.x.flags.writeable and not s1.z.flags.writeable
    np.testing.assert_array_equal(s0.x, x0)
    np.testing.assert_array_equal(s0.z, z0)
    # stepping the same state twice gives the same answer (pure function)
    s2b, _ = model.step(s1, current=-48.0, dt=2.0)
    np.testing.assert_array_equal(s2.x, s2b.x)
    assert pickle.loads(pickle.dumps(s2)).time == s2.time


@pytest.mark.parametrize("current", [float("nan"), float("inf"), "1", None, [1.0], True])
def test_bad_current_is_a_value_error(model, current):
    s = model.initial_state(soc=0.5)
    with pytest.raises(ValueError, match="current"):
        model.step(s, current=current, dt=1.0)


@pytest.mark.parametrize("dt", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_dt_is_a_value_error(model, dt):
    with pytest.raises(ValueError, match="dt"):
        model.step(model.initial_state(soc=0.5), current=1.0, dt=dt)


def test_bad_state_is_a_value_error(model):
    with pytest.raises(ValueError, match="state"):
        model.step("state", current=1.0, dt=1.0)


def test_domain_error_names_variable_location_value():
    m = DFN("paper")
    s = m.initial_state(ocv=3.765)
    with pytest.raises(ModelDomainError) as info:
        for k in range(300):  # the paper's 7C pulses deplete the electrolyte at x = L
            s, _ = m.step(s, 469.0 if k % 20 < 10 else 0.0, 1.0)
    err = info.value
    # measured: as c_e(L) -> 0 (15.7 mol/m^3) the surface next to the separator saturates
    assert err.variable == "theta_surf_p"
    assert m.params.L_n + m.params.L_s < err.location < m.params.L  # in the positive electrode
    assert err.window == m.params.theta_p_window and err.value > err.window[1]
    assert "theta_surf_p" in str(err) and "0.99999999" in str(err)
    assert 105.0 < err.time < 115.0


def test_solid_saturation_is_a_domain_error():
    m = DFN("marquis2019", thermal=False)
    s = m.initial_state(soc=0.99)
    with pytest.raises(ModelDomainError) as info:
        for _ in range(3000):
            s, _ = m.step(s, -24.0, 1.0)
    assert info.value.variable.startswith("theta_surf")


def test_solver_error_when_newton_cannot_converge():
    m = DFN("marquis2019", max_newton=1, max_substeps=1)
    with pytest.raises(SolverError):
        m.step(m.initial_state(soc=0.5), current=48.0, dt=1.0)


def test_substeps_rescue_a_hard_step(monkeypatch):
    # one 60 s closed-loop step from rest to 2C does not converge in 4 Newton iterations;
    # sub-steps do (steps over 60 s are error-controlled long steps: tests/test_long_steps.py)
    m = DFN("marquis2019", max_newton=4)
    calls = []
    bdf = m._bdf_step
    monkeypatch.setattr(m, "_bdf_step", lambda *a: calls.append(a[2]) or bdf(*a))
    s, out = m.step(m.initial_state(soc=0.9), current=48.0, dt=60.0)
    assert len(calls) > 2 and min(calls) < 60.0
    assert out.time == pytest.approx(60.0) and np.isfinite(out.voltage)
    assert out.soc == pytest.approx(0.9 - 48.0 * 60 / 3600 / 30.778, abs=2e-4)


def test_states_are_immutable_dataclasses(model):
    s = model.initial_state(soc=0.5)
    assert isinstance(s, State) and s.copy() is s
    with pytest.raises(AttributeError):
        s.time = 3.0
    with pytest.raises(ValueError):
        s.x[0] = 1.0


def test_model_pickles():
    m = pickle.loads(pickle.dumps(DFN("marquis2019")))
    _, out = m.step(m.initial_state(soc=0.5), 24.0, 1.0)
    assert np.isfinite(out.voltage)
