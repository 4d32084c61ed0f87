"""The model's contract under bad input (issue 10, section 1): states, windows, faces, args."""

import copy
import dataclasses
import pickle
import subprocess
import sys

import numpy as np
import pytest

import battery_env.model.dfn as dfn_module
from battery_env import DFN, ModelDomainError, SolverError
from battery_env.model.layout import bounded_face
from battery_env.model.state import State


@pytest.fixture(scope="module")
def marquis():
    return DFN("marquis2019")


@pytest.mark.parametrize(
    "other, what",
    [
        (dict(params="marquis2019", mesh=(5, 3, 5)), "mesh"),
        (dict(params="marquis2019", particle="fv"), "particle model"),
        (dict(params="paper"), "parameter set 'paper'"),
        (dict(params="marquis2019", thermal=False), "thermal=False"),
    ],
)
def test_foreign_states_are_refused_everywhere(marquis, other, what):
    s = DFN(**other).initial_state(soc=0.5)
    calls = (
        lambda: marquis.step(s, 24.0),
        lambda: marquis.outputs(s),
        lambda: marquis.linearize(s),
        lambda: marquis.linearize(s, sparse=False),
        lambda: marquis.output_linearization(s),
        lambda: marquis.lithium_inventory(s),
        lambda: marquis.check_state(s),
    )
    for call in calls:
        with pytest.raises(ValueError, match=rf"^state was made by another model: .*{what}"):
            call()


def test_a_set_changed_by_replace_is_another_model(marquis):
    p = marquis.params.replace(c_e0=1200.0)
    s = DFN(p).initial_state(soc=0.5)
    with pytest.raises(ValueError, match=r"other values of \['c_e0'\]"):
        marquis.step(s, 24.0)
    # an equal configuration is the same model: its states are accepted (one signature object)
    twin = DFN("marquis2019")
    assert twin.signature is marquis.signature
    assert np.isfinite(twin.step(marquis.initial_state(soc=0.5), 24.0)[1].voltage)


def test_the_issue_heap_corruption_is_a_value_error_in_a_subprocess():
    # issue 10 item 1.1: this killed the interpreter (double free / SIGSEGV)
    code = (
        "from battery_env import DFN\n"
        "s = DFN('marquis2019', mesh=(5, 3, 5)).initial_state(soc=0.5)\n"
        "m = DFN('marquis2019')\n"
        "for f in (lambda: m.step(s, 24.0), lambda: m.outputs(s)):\n"
        "    try:\n"
        "        f()\n"
        "    except ValueError as e:\n"
        "        print('ValueError', e)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.count("ValueError state was made by another model: mesh") == 2


def _with(state, **changes):
    return dataclasses.replace(state, **changes)


def test_malformed_and_non_finite_states_are_value_errors(marquis):
    s, _ = marquis.step(marquis.initial_state(soc=0.5), 24.0)
    nan_x = np.array(s.x)
    nan_x[7] = np.nan
    inf_z = np.array(s.z)
    inf_z[-1] = np.inf
    bad = {
        "non-finite": [_with(s, x=nan_x), _with(s, z=inf_z), _with(s, time=np.nan)],
        "shape": [_with(s, x=s.x[:-1]), _with(s, z=np.zeros((2, marquis.nz)))],
        "float64 array": [_with(s, x=s.x.astype(np.float32)), _with(s, z=list(s.z))],
        "contiguous": [_with(s, x=np.repeat(s.x, 2)[::2])],
        "c_e": [_with(s, x=np.where(np.arange(marquis.nx) == 3, -1.0, s.x))],
        "no model signature": [State(s.time, s.current, s.x, s.z)],
        "must be a State": ["state", None, (s.x, s.z)],
    }
    for what, states in bad.items():
        for st in states:
            for call in (lambda st=st: marquis.step(st, 24.0), lambda st=st: marquis.outputs(st)):
                with pytest.raises(ValueError, match="state") as info:
                    call()
                assert what in str(info.value)
    # the state given is untouched and still valid
    assert np.isfinite(marquis.step(s, 24.0)[1].voltage)


def test_check_state_names_the_argument(marquis):
    with pytest.raises(ValueError, match="^start must be a State"):
        marquis.check_state(3, name="start")
    s = marquis.initial_state(soc=0.5)
    assert marquis.check_state(s) is s


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_deserialised_states_are_read_only_and_accepted(marquis, how):
    s, _ = marquis.step(marquis.initial_state(soc=0.5), 24.0)
    t = pickle.loads(pickle.dumps(s)) if how == "pickle" else copy.deepcopy(s)
    assert t is not s and t.signature is s.signature
    for name in ("x", "z", "x_prev", "z_prev", "sens"):
        arr = getattr(t, name)
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 1.0
    a, b = marquis.step(s, 30.0)[1], marquis.step(t, 30.0)[1]
    assert a.as_dict() == b.as_dict()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(newton_tol=-1.0), "newton_tol"),
        (dict(newton_tol=float("nan")), "newton_tol"),
        (dict(max_newton=0), "max_newton"),
        (dict(max_newton=2.5), "max_newton"),
        (dict(max_substeps=0), "max_substeps"),
        (dict(thermal="no"), "thermal"),
        (dict(thermal=1), "thermal"),
        (dict(mesh=(5, "a", 5)), "mesh"),
        (dict(mesh=(1, 5, 10)), "mesh"),
        (dict(particle="spectral"), "particle"),
        (dict(particle=("fv", 1)), "n_shells"),
        (dict(backend="gpu"), "backend"),
        (dict(params="lfp"), "params"),
    ],
)
def test_bad_constructor_arguments_name_the_argument(kwargs, match):
    with pytest.raises((TypeError, ValueError), match=match):
        DFN(**kwargs)


def test_soc_windows_follow_the_ocp_fit_windows():
    paper = DFN("paper")
    lo, hi = paper.soc_window
    # theta_p <= 1 - 1e-8 needs theta_n >= 0.15137 (0.19277 with dfn_rg.m's n_Li = 2.5975; n_Li
    # is now derived from the paper's 96 % at 4.2 V); SOC 1 is theta_n = 1, clamped onto the
    # window end 1 - 1e-8
    assert lo == pytest.approx(0.151370, abs=1e-6) and hi == 1.0
    for soc in (lo, hi):
        out = paper.outputs(paper.initial_state(soc=soc))
        assert out.soc == pytest.approx(soc, abs=1e-7)
    for soc in (0.0, 0.1, 1.0 + 1e-9):
        with pytest.raises(ValueError, match=r"^soc must be in \[0\.1513695441, 1\]"):
            paper.initial_state(soc=soc)
    # marquis2019 and fastdfn: their whole SOC scale, both ends included
    for name in ("marquis2019", "fastdfn"):
        m = DFN(name)
        assert m.soc_window == (0.0, 1.0)
        for soc in (0.0, 1.0):
            assert m.outputs(m.initial_state(soc=soc)).soc == pytest.approx(soc, abs=1e-9)


def test_initial_state_messages_name_the_argument_passed():
    m = DFN("paper")
    with pytest.raises(ValueError, match="theta_p needs theta_n"):
        m.initial_state(theta_p=0.5)
    with pytest.raises(ValueError, match=r"^theta_n = 0\.1 gives theta_p = 1\.03"):
        m.initial_state(theta_n=0.1)
    with pytest.raises(ValueError, match=r"^theta_p must be in \[0\.35, 0\.99999999\]"):
        m.initial_state(theta_n=0.5, theta_p=0.2)
    with pytest.raises(ValueError, match=r"^ocv must be in this set's rest range"):
        m.initial_state(ocv=4.5)


def test_parameter_sets_declare_their_windows_with_a_source():
    for name in ("paper", "marquis2019", "fastdfn"):
        p = DFN(name).params
        assert 0.0 < p.theta_n_window[0] < p.theta_n_window[1] < 1.0
        assert "DUALFOIL" in p.window_source
    # marquis2019's U_p(1.062 theta): the fit's window s <= 1.03 is theta_p <= 0.96987
    assert DFN("marquis2019").params.theta_p_window[1] == pytest.approx(1.03 / 1.062)
    with pytest.raises(ValueError, match="theta_p_window"):
        DFN("paper").params.replace(theta_p_window=(0.5, 1.2))


def test_over_discharge_is_a_domain_error_not_a_negative_voltage():
    # issue 10 item 1.3: marquis2019 went to -0.87 V at SOC -0.04
    m = DFN("marquis2019")
    s = m.initial_state(soc=0.1)
    v_min = np.inf
    with pytest.raises(ModelDomainError) as info:
        for _ in range(2000):
            s, out = m.step(s, 24.0, 5.0)
            v_min = min(v_min, out.voltage)
    err = info.value
    assert err.variable == "theta_surf_p" and err.window == m.params.theta_p_window
    assert err.value > err.window[1] and err.location > m.params.L_n + m.params.L_s
    assert v_min > 2.0  # measured: 2.34 V at SOC -0.005, the last state inside the window


def test_face_values_stay_inside_their_bounds():
    # issue 10 item 1.2: theta_p_xLnLs reached 1.0027 with the cell maximum at 0.9985
    m = DFN("paper")
    s = m.initial_state(soc=0.27)
    lo, hi = m.params.theta_p_window
    n_ok = 0
    try:
        for _ in range(9):
            s, out = m.step(s, 12.5 * m.one_c, 0.1)
            cells = m.layout.theta_surf(s.x, s.z)[m.nn :]
            assert lo <= out.theta_p_xLnLs <= hi and lo <= out.theta_p_xL <= hi
            # the face extrapolates the profile beyond the cell next to it, within the bound
            assert out.theta_p_xLnLs >= cells[0]
            n_ok += 1
    except ModelDomainError as err:  # or the cells themselves leave the window
        assert err.variable == "theta_surf_p" and err.value > hi
    assert n_ok >= 6
    # far from a bound the bounded reconstruction is the linear extrapolation
    f, d0, d1 = bounded_face(0.5, 0.49, 0.5, 0.01, 0.99)
    assert f == pytest.approx(0.505, abs=1e-6) and d0 == pytest.approx(1.5, abs=1e-3)
    assert d1 == pytest.approx(-0.5, abs=1e-3)
    f, _, _ = bounded_face(0.98, 0.90, 0.5, 0.01, 0.99)
    assert 0.98 < f < 0.99  # linear would give 1.02


def test_electrolyte_faces_stay_positive():
    f, d0, d1 = bounded_face(10.0, 200.0, 0.125, 0.0, np.inf)
    assert 0.0 < f < 10.0  # linear would give -13.75
    g, _, _ = bounded_face(10.0 + 1e-6, 200.0, 0.125, 0.0, np.inf)
    assert (g - f) / 1e-6 == pytest.approx(d0, rel=1e-4)


def test_the_mid_point_current_rescue_lives_in_step(monkeypatch):
    # The rescue CellEnv._model_step used to do: when Newton cannot take a current jump
    # directly (+130 -> -5 A/m^2 on the paper set), a microsecond step at the mid-point
    # current first. The present Newton (flux projection, line search) takes the jumps we
    # tried (39k random ones), so the direct failure is injected here.
    m = DFN("paper")
    s = m.initial_state(soc=0.6)
    for _ in range(5):
        s, _ = m.step(s, 130.0, 1.0)
    direct = m._advance_substepped
    calls = []

    def failing_jump(state, current, dt):
        calls.append((state.current, current, dt))
        if abs(current - state.current) > 100.0:
            raise SolverError("injected: Newton cannot take this jump")
        return direct(state, current, dt)

    monkeypatch.setattr(m, "_advance_substepped", failing_jump)
    s2, out = m.step(s, -5.0, 1.0)
    assert [c[1] for c in calls] == [-5.0, 62.5, -5.0]
    assert calls[1][2] == pytest.approx(1e-6) and calls[2][2] == pytest.approx(1.0 - 1e-6)
    assert out.time == pytest.approx(s.time + 1.0) and out.current == -5.0
    # the rescued step conserves lithium like any other (its second part is a backward-Euler
    # step: BDF2 history is not used across the microsecond step)
    total = m.lithium_inventory(s)["total"]
    assert m.lithium_inventory(s2)["total"] == pytest.approx(total, rel=1e-9)
    assert np.isfinite(out.voltage) and 3.0 < out.voltage < 4.3
    # without a current change there is nothing to rescue: the error comes through
    monkeypatch.setattr(
        m, "_advance_substepped", lambda *a: (_ for _ in ()).throw(SolverError("x"))
    )
    with pytest.raises(SolverError):
        m.step(s, 130.0, 1.0)


def test_compile_notice_once_when_the_cache_is_empty(monkeypatch, capsys):
    monkeypatch.setattr(dfn_module, "_COMPILE_ANNOUNCED", False)
    monkeypatch.setattr(
        dfn_module._k.newton_call._cache._cache_file, "_load_index", lambda: {}, raising=False
    )
    DFN("marquis2019")
    DFN("paper")
    err = capsys.readouterr().err
    assert err.count("compiling the DFN kernel") == 1


def test_residual_and_jacobian_check_their_arrays(marquis):
    s = marquis.initial_state(soc=0.5)
    for bad_x, bad_z, match in (
        (s.x[:-1], s.z, "x must have shape"),
        (s.x, np.zeros(3), "z must have shape"),
        (np.where(np.arange(marquis.nx) == 0, np.nan, s.x), s.z, "x has a non-finite"),
        ("x", s.z, "x must be a float vector"),
    ):
        for call in (marquis.residual, marquis.jacobian, marquis.d_dcurrent):
            with pytest.raises(ValueError, match=match):
                call(bad_x, bad_z, 1.0)
    with pytest.raises(ValueError, match="current"):
        marquis.residual(s.x, s.z, float("nan"))


def test_a_set_without_compiled_materials_runs_on_the_numpy_engine():
    from battery_env.params import MaterialFunction

    p = DFN("marquis2019").params
    kappa = MaterialFunction("kappa, python only", p.kappa.value, p.kappa.deriv)
    q = p.replace(kappa=kappa)
    with pytest.raises(ValueError, match=r"backend: 'compiled' needs .*\['kappa'\]"):
        DFN(q)
    m, ref = DFN(q, backend="numpy"), DFN("marquis2019")
    s, out = m.step(m.initial_state(soc=0.5), 24.0, 1.0)
    _, ref_out = ref.step(ref.initial_state(soc=0.5), 24.0, 1.0)
    assert out.voltage == pytest.approx(ref_out.voltage, abs=1e-9)


def test_finite_volume_particles_converge_under_hard_steps():
    # Newton's flux projection diverged with finite-volume shells: ~9 % of random steps at
    # +-20C, 0.1-30 s failed with SolverError (fuzzing); without it, none of these do
    rng = np.random.default_rng(4)
    m = DFN("marquis2019", particle=("fv", 6))
    lo, hi = m.soc_window
    n_steps = 0
    for _ in range(25):
        s = m.initial_state(soc=float(rng.uniform(lo, hi)))
        current = 0.0
        for _ in range(int(rng.integers(5, 40))):
            if rng.random() < 0.6:
                current = float(rng.uniform(-20.0, 20.0)) * m.one_c
            dt = float(np.exp(rng.uniform(np.log(0.1), np.log(30.0))))
            try:
                s, _ = m.step(s, current, dt)
            except ModelDomainError:
                break
            n_steps += 1
    assert n_steps > 200
