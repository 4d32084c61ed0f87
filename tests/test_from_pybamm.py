"""PyBaMM parameter import (``battery_env.params.from_pybamm``), its spline material kind and
the saved sets.

The saved sets (battery_env/params/data/pybamm_*.json) are tested without PyBaMM; the tests
that import a set from PyBaMM itself skip when it is not installed (CI has no PyBaMM).
Measured: the imported Marquis2019, Chen2020 and Prada2013 step within 0.0002 mV of the
hand-written sets (1C discharge to v_min + 50 mV, a +-2C pulse profile; limit 0.1 mV).
Against PyBaMM 26.10's DFN (50-point mesh, tests/data/pybamm_import, made by
scripts/make_pybamm_import_reference.py), voltage RMSE at each imported set's default model:
Chen2020 1C discharge 1.83 mV, dynamic (+-3C pulses) 2.94 mV; Mohtat2020 0.14 / 2.76 mV;
OKane2022 (imported with its plating, loss-of-active-material and cracking parameters dropped
by name) 1.86 / 2.97 mV; Prada2013 2.01 / 1.16 mV (limit 5 mV).

Which PyBaMM 26.10 sets import and which are refused (tested below when PyBaMM is
installed): Marquis2019, Chen2020, Mohtat2020, Prada2013 import as they are; OKane2022
imports with ``ignore=`` its degradation parameters (PyBaMM's default DFN does not use
them). Refused: Ramadass2004 (electrolyte Bruggeman exponent 4 in the electrodes, 1.98 in
the separator), Ecker2015 (plating; without it still region-wise Bruggeman exponents and
stoichiometry-dependent D_s), Ai2020 (LAM, cracking; without them still region-wise
Bruggeman exponents and a thermodynamic factor), NCA_Kim2011 (electrolyte functions not
f(c_e) x Arrhenius), ORegan2022 (stoichiometry-dependent D_s, non-separable j0, varying
t+, thermodynamic factor), Chen2020_composite (two particle phases), Xu2019 (lithium-metal
half cell, no negative particles).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from battery_env import DFN, params
from battery_env.params import MaterialKind, PybammImportError, load
from battery_env.params.spline import spline_from_coefficients, tabulate

DATA = Path(__file__).parent / "data" / "pybamm_import"
SAVED = sorted(p.stem for p in params.DATA_DIR.glob("pybamm_*.json"))

try:  # pragma: no cover - depends on the environment
    import pybamm  # noqa: F401

    HAVE_PYBAMM = True
except ImportError:
    HAVE_PYBAMM = False
needs_pybamm = pytest.mark.skipif(not HAVE_PYBAMM, reason="PyBaMM not installed")


def _discharge(model, soc=1.0, c_rate=1.0, n=3000, v_stop=None):
    st = model.initial_state(soc=soc)
    v = []
    i = c_rate * model.one_c
    for _ in range(n):
        st, out = model.step(st, current=i, dt=1.0)
        v.append(out.voltage)
        if v_stop is not None and out.voltage < v_stop:
            break
    return np.array(v)


def _dynamic(model, seed=3, n=300):
    rng = np.random.default_rng(seed)
    levels = rng.choice([-2.0, -1.0, 0.0, 0.5, 1.0, 2.0], size=n // 20)
    st = model.initial_state(soc=0.6)
    v = []
    for c in np.repeat(levels, 20):
        st, out = model.step(st, current=float(c) * model.one_c, dt=1.0)
        v.append(out.voltage)
    return np.array(v)


# ---------------------------------------------------------------- the spline kind
def test_spline_matches_function_and_exact_derivative():
    f = np.sin
    mf, err = tabulate("sin", f, 0.0, 3.0, 300)
    assert mf.compiled[0] == MaterialKind.SPLINE
    assert err < 1e-9
    x = np.linspace(-0.5, 3.5, 4001)  # also beyond the ends (linear continuation)
    v, d = mf.value_and_deriv(x)
    h = 1e-6
    fd = (mf(x + h) - mf(x - h)) / (2 * h)
    # derivative of exactly what is evaluated (away from the knots, where it is C2)
    assert np.max(np.abs(d - fd)) < 1e-7
    inside = (x > 0) & (x < 3)
    assert np.max(np.abs(v[inside] - np.sin(x[inside]))) < 1e-9


def test_spline_compiled_equals_numpy():
    from battery_env.model.kernel import eval_material

    mf, _ = tabulate("exp", lambda x: np.exp(-3 * x) + x**2, 0.0, 1.0, 200)
    kind, coef = mf.compiled
    x = np.linspace(-0.2, 1.2, 777)
    v, d = np.empty_like(x), np.empty_like(x)
    eval_material(int(kind), np.array(coef), x, v, d)
    vn, dn = mf.value_and_deriv(x)
    assert np.max(np.abs(v - vn)) < 1e-14 and np.max(np.abs(d - dn)) < 1e-12


def test_spline_rejects_bad_coefficients():
    with pytest.raises(ValueError, match="coef"):
        spline_from_coefficients("bad", (0.0, 0.1, 3, 1.0, 2.0))
    with pytest.raises(ValueError, match="coef"):
        spline_from_coefficients("bad", (0.0, -0.1, 1, 1.0, 2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="not finite"):
        tabulate("log", np.log, 0.0, 1.0, 10)


# ---------------------------------------------------------------- saved sets, no PyBaMM
def test_saved_sets_exist():
    assert {"pybamm_marquis2019", "pybamm_chen2020"} <= set(SAVED)
    assert set(SAVED) == set(params.imported())
    assert not set(SAVED) & set(params.available())


@pytest.mark.parametrize("name", SAVED)
def test_saved_round_trip_exact(name, tmp_path):
    p = params.get(name)
    path = p.save(tmp_path / "copy.json")
    q = load(path)
    assert Path(path).read_text() == q.save(tmp_path / "again.json").read_text()
    assert Path(path).read_text() == params.DATA_DIR.joinpath(f"{name}.json").read_text()
    for f in ("ocp_n", "ocp_p", "dUdT_n", "dUdT_p", "D_e", "kappa"):
        assert getattr(p, f).compiled == getattr(q, f).compiled
    m1, m2 = DFN(p), DFN(q)
    s1, s2 = m1.initial_state(soc=0.5), m2.initial_state(soc=0.5)
    for _ in range(5):
        s1, o1 = m1.step(s1, current=p.one_c, dt=1.0)
        s2, o2 = m2.step(s2, current=p.one_c, dt=1.0)
    assert o1.voltage == o2.voltage


@pytest.mark.parametrize("name", ["paper", "marquis2019", "chen2020", "prada2013"])
def test_hand_written_sets_save_and_load(name, tmp_path):
    """Any set with compiled material functions is data: analytic kinds round-trip too."""
    p = params.get(name)
    q = load(p.save(tmp_path / f"{name}.json"))
    x = np.linspace(0.05, 0.95, 101)
    for f in ("ocp_n", "ocp_p", "dUdT_n", "dUdT_p"):
        assert np.max(np.abs(getattr(p, f)(x) - getattr(q, f)(x))) < 1e-12, f
    m1, m2 = DFN(p, thermal=False), DFN(q, thermal=False)
    s1, s2 = m1.initial_state(soc=0.5), m2.initial_state(soc=0.5)
    for c in (1.0, -2.0, 0.5):
        s1, o1 = m1.step(s1, current=c * p.one_c, dt=1.0)
        s2, o2 = m2.step(s2, current=c * p.one_c, dt=1.0)
        # the loaded set's initial state already differs by ~1e-17 (its OCP functions are
        # compiled, the hand-written set's are Python): round-off, not a different model
        assert abs(o1.voltage - o2.voltage) < 1e-12


def test_load_rejects_other_json(tmp_path):
    path = tmp_path / "x.json"
    path.write_text('{"a": 1}')
    with pytest.raises(ValueError, match="path"):
        load(path)


@pytest.mark.parametrize(
    "hand, imported",
    [
        ("marquis2019", "pybamm_marquis2019"),
        ("chen2020", "pybamm_chen2020"),
        ("prada2013", "pybamm_prada2013"),
    ],
)
def test_imported_set_steps_like_hand_written(hand, imported):
    """A 1C discharge and a dynamic profile agree within 0.1 mV with the hand-written set
    (measured: <= 0.0002 mV; the splines differ from the analytic functions by <= 2e-7 V)."""
    a = params.get(hand)
    kw = {"mesh": a.default_mesh, "particle": a.default_particle or "pade3"}
    ref, ours = DFN(a, thermal=False, **kw), DFN(params.get(imported), thermal=False, **kw)
    v1 = _discharge(ours, n=4000, v_stop=a.v_min + 0.05)
    v2 = _discharge(ref, n=4000, v_stop=a.v_min + 0.05)
    n = min(len(v1), len(v2))
    assert n > 2500 and abs(len(v1) - len(v2)) <= 1
    assert np.max(np.abs(v1[:n] - v2[:n])) < 1e-4
    d1, d2 = _dynamic(ours), _dynamic(ref)
    assert np.max(np.abs(d1 - d2)) < 1e-4
    if a.has_thermal:  # lumped thermal 2C, 600 s: voltage and temperature
        t1, t2 = DFN(a, thermal=True, **kw), DFN(params.get(imported), thermal=True, **kw)
        s1, s2 = t1.initial_state(soc=0.9), t2.initial_state(soc=0.9)
        for _ in range(600):
            s1, o1 = t1.step(s1, current=2 * a.one_c, dt=1.0)
            s2, o2 = t2.step(s2, current=2 * a.one_c, dt=1.0)
        assert abs(o1.voltage - o2.voltage) < 1e-4
        # PyBaMM's lumped heat capacity uses the cell volume: Marquis2019's 7.8e-6 m^3 is
        # 0.016 % more than plate area x thickness, which the hand-written set uses
        rise = o1.temperature - a.T_amb
        assert abs(o2.temperature - o1.temperature) < 1e-3 * rise


@pytest.mark.parametrize("name", SAVED)
def test_spline_set_jacobian_matches_finite_differences(name):
    """The Newton Jacobian of a spline-material set is exact (central differences)."""
    p = params.get(name)
    model = DFN(p, thermal=p.has_thermal)
    st = model.initial_state(soc=0.5)
    for _ in range(3):
        st, _out = model.step(st, current=p.one_c, dt=1.0)
    eng = model._engine
    x, z = st.x.copy(), st.z.copy()
    J, R = eng.dense_jacobian(x, z, p.one_c)
    y = np.concatenate([x, z])
    nx = len(x)
    rng = np.random.default_rng(0)
    cols = rng.choice(len(y), size=min(40, len(y)), replace=False)
    for c in cols:
        h = 1e-7 * max(1.0, abs(y[c]))
        yp, ym = y.copy(), y.copy()
        yp[c] += h
        ym[c] -= h
        Rp = eng.dense_jacobian(yp[:nx], yp[nx:], p.one_c)[1]
        Rm = eng.dense_jacobian(ym[:nx], ym[nx:], p.one_c)[1]
        fd = (Rp - Rm) / (2 * h)
        scale = np.maximum(np.abs(J[:, c]), 1e-6 * np.max(np.abs(J)))
        assert np.max(np.abs(fd - J[:, c]) / scale) < 1e-4, c


def test_spline_set_numpy_engine_equals_compiled():
    p = params.get("pybamm_mohtat2020")
    fast, ref = DFN(p, backend="compiled"), DFN(p, backend="numpy")
    s1, s2 = fast.initial_state(soc=0.7), ref.initial_state(soc=0.7)
    for c in (1.0, 2.0, -1.5, 0.0, 3.0):
        s1, o1 = fast.step(s1, current=c * p.one_c, dt=1.0)
        s2, o2 = ref.step(s2, current=c * p.one_c, dt=1.0)
        assert abs(o1.voltage - o2.voltage) < 1e-9
        assert abs(o1.temperature - o2.temperature) < 1e-9


# ---------------------------------------------------------------- against PyBaMM (stored data)
#: (set, case) -> voltage RMSE limit [mV], each set at its default model: 10/5/10 Pade-3 for
#: Mohtat2020; Chen2020 and Prada2013 store the hand-written sets' defaults (15/5/15 with 12
#: finite-volume shells graded 1.3, and 5/3/5 with 20 shells graded 1.05): Chen2020's
#: particles (positive R^2/D = 6800 s) are too slow for the Pade form under +-3C pulses
#: (17.9 mV RMSE at 10/5/10 Pade-3), Prada2013's dynamic case is 4.9 mV with it. OKane2022
#: (the same LG M50 cell) stores Chen2020's defaults: 17.8 mV dynamic at 10/5/10 Pade-3.
_CASES = {
    ("chen2020", "cc_discharge_1C"): 5.0,
    ("chen2020", "dynamic"): 5.0,
    ("mohtat2020", "cc_discharge_1C"): 5.0,
    ("mohtat2020", "dynamic"): 5.0,
    ("okane2022", "cc_discharge_1C"): 5.0,
    ("okane2022", "dynamic"): 5.0,
    ("prada2013", "cc_discharge_1C"): 5.0,
    ("prada2013", "dynamic"): 5.0,
}


def _replay(set_dir, case, **kw):
    meta = json.loads((DATA / set_dir / "meta.json").read_text())
    ref = np.loadtxt(DATA / set_dir / f"{case}.csv", delimiter=",", skiprows=1)
    model = DFN(params.get(meta["params"]), thermal=False, **kw)
    st = model.initial_state(theta_n=meta["cases"][case]["theta_n0"])
    v = []
    for i in ref[:, 1]:
        st, out = model.step(st, current=float(i), dt=1.0)
        v.append(out.voltage)
    return np.array(v), ref


@pytest.mark.parametrize("set_dir, case", sorted(_CASES))
def test_imported_set_matches_pybamm(set_dir, case):
    if not (DATA / set_dir / f"{case}.csv").exists():
        pytest.skip(f"no PyBaMM reference for {set_dir}/{case}")
    limit = _CASES[(set_dir, case)]
    v, ref = _replay(set_dir, case)
    rmse = 1e3 * np.sqrt(np.mean((v - ref[:, 2]) ** 2))
    assert len(v) > 300
    assert rmse <= limit, rmse


def test_every_reference_set_is_tested():
    on_disk = {p.name for p in DATA.iterdir() if p.is_dir()}
    assert on_disk <= {s for s, _ in _CASES}
    assert {"chen2020", "mohtat2020", "okane2022"} <= on_disk
    # every further PyBaMM set has its shipped import, and vice versa
    assert {f"pybamm_{d}" for d in on_disk} <= set(SAVED)


def test_okane2022_import_is_the_lg_m50_cell_without_degradation():
    """The shipped OKane2022 import records what was dropped; it is Chen2020's cell (same
    geometry and capacity) with PyBaMM's Arrhenius transport and a solid-conductivity
    Bruggeman exponent of 1.5 (Chen2020: 0)."""
    ok, chen = params.get("pybamm_okane2022"), params.get("pybamm_chen2020")
    assert "dropped on request" in ok.notes and "Lithium plating kinetic rate constant" in ok.notes
    for f in ("L_n", "L_p", "R_n", "R_p", "c_max_n", "c_max_p", "one_c", "k_n", "D_s_p"):
        assert getattr(ok, f) == pytest.approx(getattr(chen, f), rel=1e-12), f
    assert chen.solid_frac_n == 1.0
    assert ok.solid_frac_n == pytest.approx((1 - ok.eps_e_n) ** (1.5 / ok.brug), rel=1e-12)
    assert ok.E_Ds_n > 0 and chen.E_Ds_n == 0.0 and ok.E_De > 0 and chen.E_De == 0.0
    assert ok.default_mesh == chen.default_mesh == (15, 5, 15)


# ---------------------------------------------------------------- with PyBaMM
@needs_pybamm
def test_import_marquis_equals_saved_file():
    p = params.from_pybamm("Marquis2019")
    _assert_same_set(p, params.get("pybamm_marquis2019"))
    hand = params.get("marquis2019")
    for f in ("L_n", "R_p", "k_n", "k_p", "D_s_n", "E_De", "c_max_p", "one_c", "h"):
        assert getattr(p, f) == pytest.approx(getattr(hand, f), rel=1e-12), f
    assert p.soc_theta_n_0 == pytest.approx(hand.soc_theta_n_0, abs=1e-8)
    assert p.heat_capacity == pytest.approx(hand.heat_capacity, rel=2e-4)  # V_cell != A L


@needs_pybamm
@pytest.mark.parametrize(
    "set_name, expected",
    [
        ("OKane2022", ["Lithium plating kinetic rate constant [m.s-1]"]),
        ("Ecker2015", ["Exchange-current density for plating [A.m-2]"]),
        ("Ai2020", ["Positive electrode LAM constant proportional term [s-1]"]),
        ("Ramadass2004", ["Bruggeman coefficient (electrolyte)"]),
        ("NCA_Kim2011", ["Electrolyte diffusivity [m2.s-1]"]),
        ("ORegan2022", ["Negative particle diffusivity [m2.s-1]", "Thermodynamic factor"]),
        ("Xu2019", ["Negative particle radius [m] (missing)"]),  # a lithium-metal half cell
    ],
)
def test_refused_sets_name_offending_parameters(set_name, expected):
    with pytest.raises(PybammImportError) as info:
        params.from_pybamm(set_name)
    text = "\n".join(info.value.offending)
    for e in expected:
        assert e in text
    assert "name_or_values" in str(info.value)


@needs_pybamm
@pytest.mark.parametrize(
    "set_name, expected",
    [
        (
            "Ecker2015",
            ["Bruggeman coefficient (electrolyte) differ", "Negative particle diffusivity"],
        ),
        ("Ai2020", ["Bruggeman coefficient (electrolyte) differ", "Thermodynamic factor"]),
    ],
)
def test_refused_even_without_degradation(set_name, expected):
    """Dropping the degradation parameters is not enough for these: their transport is not of
    a form this DFN has."""
    with pytest.raises(PybammImportError) as info:
        params.from_pybamm(set_name)
    drop = [o.split(" (")[0] for o in info.value.offending if "degradation" in o]
    assert drop
    with pytest.raises(PybammImportError) as info:
        params.from_pybamm(set_name, ignore=drop)
    text = "\n".join(info.value.offending)
    for e in expected:
        assert e in text


@needs_pybamm
@pytest.mark.parametrize(
    "set_name", ["Marquis2019", "Chen2020", "Mohtat2020", "OKane2022", "Prada2013"]
)
def test_saved_files_are_what_from_pybamm_makes(set_name, monkeypatch):
    """The shipped JSON files are reproduced by the import (with the script's stored keyword
    arguments): every scalar exactly, the spline coefficients to round-off (the tridiagonal
    solve of a spline differs in its last digits between machines: measured <= 5e-9 of the
    largest coefficient)."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "scripts"))
    from make_pybamm_import_reference import DEFAULTS

    p = params.from_pybamm(set_name, **DEFAULTS.get(set_name, {}))
    _assert_same_set(p, params.get(p.name))


def _assert_same_set(p, q) -> None:
    """``p`` equals ``q`` up to round-off in the material functions' spline coefficients."""
    import dataclasses
    import re

    for f in dataclasses.fields(p):
        a, b = getattr(p, f.name), getattr(q, f.name)
        if f.name == "notes":  # the spline errors in the notes are round-off too
            num = re.compile(r"spline error [0-9.e+-]+")
            assert num.sub("", a) == num.sub("", b)
        elif hasattr(a, "compiled"):
            (ka, ca), (kb, cb) = a.compiled, b.compiled
            ca, cb = np.asarray(ca), np.asarray(cb)
            assert ka == kb and ca.shape == cb.shape, f.name
            assert np.max(np.abs(ca - cb)) <= 1e-8 * np.max(np.abs(cb)), f.name
        else:
            assert a == b or a != a and b != b, f.name  # NaN: an isothermal set


@needs_pybamm
def test_parameter_values_object_with_updates():
    import pybamm

    pv = pybamm.ParameterValues("Marquis2019")
    pv.update({"Initial concentration in electrolyte [mol.m-3]": 1200.0})
    p = params.from_pybamm(pv, name="marquis_ce1200")
    assert p.name == "marquis_ce1200" and p.c_e0 == 1200.0
    assert p.k_n == pytest.approx(params.get("marquis2019").k_n, rel=1e-12)


@needs_pybamm
def test_ignore_drops_named_parameters_knowingly():
    """OKane2022 (Chen2020 + plating, LAM, cracking) imports when those are dropped by name."""
    with pytest.raises(PybammImportError) as info:
        params.from_pybamm("OKane2022")
    drop = [o.split(" (")[0] for o in info.value.offending]
    p = params.from_pybamm("OKane2022", ignore=drop)
    assert "dropped on request" in p.notes and drop[0] in p.notes
    model = DFN(p, thermal=False)
    st, out = model.step(model.initial_state(soc=0.5), current=p.one_c, dt=1.0)
    assert 3.0 < out.voltage < 4.2


@needs_pybamm
def test_refuses_particle_size_distribution_and_options():
    import pybamm

    pv = pybamm.ParameterValues("Marquis2019")
    pv = pybamm.get_size_distribution_parameters(pv)
    with pytest.raises(PybammImportError, match="particle-size"):
        params.from_pybamm(pv)
    with pytest.raises(PybammImportError, match="option 'SEI'"):
        params.from_pybamm("Marquis2019", options={"SEI": "reaction limited"})
    with pytest.raises(TypeError, match="name_or_values"):
        params.from_pybamm(3.0)
