"""The Chen2020 (LG M50, NMC811/graphite) and Prada2013 (A123 LFP/graphite) parameter sets.

Their material functions against their analytic derivatives, the compiled kernel and
PyBaMM's own tables (tests/data/pybamm/<set>/materials.json, made by
scripts/make_pybamm_reference.py); their scalars against PyBaMM's; SOC, 1C, thermal data and
the model contract (OCV at the ESOH ends, exact Jacobian, two engines equal, lithium
conserved).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from battery_env import DFN
from battery_env.model import kernel
from battery_env.params import MaterialKind, available, get
from battery_env.params.pybamm_materials import exp_tanh_function, power_sum_function

SETS = ("chen2020", "prada2013")
DATA = Path(__file__).parent / "data" / "pybamm"
MATERIALS = ("ocp_n", "ocp_p", "dUdT_n", "dUdT_p", "D_e", "kappa")
#: where each material function is evaluated (stoichiometry or c_e in mol/m^3)
DOMAIN = {
    "ocp_n": (1e-6, 1 - 1e-6),
    "ocp_p": (1e-6, 1 - 1e-6),
    "dUdT_n": (1e-6, 1 - 1e-6),
    "dUdT_p": (1e-6, 1 - 1e-6),
    "D_e": (1.0, 4000.0),
    "kappa": (1.0, 4000.0),
}


def _grid(name, n=2001):
    lo, hi = DOMAIN[name]
    return np.linspace(lo, hi, n)


def test_registered():
    assert {"chen2020", "prada2013"} <= set(available())


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("material", MATERIALS)
def test_material_derivative_is_exact(name, material):
    f = getattr(get(name), material)
    x = _grid(material)
    v, d = f.value_and_deriv(x)
    np.testing.assert_array_equal(v, f(x))
    np.testing.assert_array_equal(d, f.deriv(x))
    # 5-point central differences (truncation ~h^4 f^(5), round-off ~eps f / h)
    # step 1e-4 of the stoichiometry range; relative 1e-3 in c_e (kappa has a y^1.5 term)
    h = 1e-4 if material.startswith(("ocp", "dUdT")) else 1e-3 * x
    fd = (-f(x + 2 * h) + 8 * f(x + h) - 8 * f(x - h) + f(x - 2 * h)) / (12 * h)
    scale = max(np.abs(d).max(), np.abs(v).max() / (x[-1] - x[0]), 1e-300)
    assert np.max(np.abs(fd - d)) / scale < 1e-8


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("material", MATERIALS)
def test_compiled_material_equals_numpy(name, material):
    f = getattr(get(name), material)
    kind, coef = f.compiled
    prm = np.zeros(kernel.MAX_MAT_PARAMS)
    prm[: len(coef)] = coef
    x = _grid(material)
    v, d = np.empty_like(x), np.empty_like(x)
    kernel.eval_material(int(kind), prm, x, v, d)
    v0, d0 = f.value_and_deriv(x)
    # round-off only (the Prada2013 conductivity polynomial cancels to 1/40 of its terms)
    np.testing.assert_allclose(v, v0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(d, d0, rtol=1e-12, atol=1e-12 * np.abs(d0).max())


def test_new_kinds_forms():
    # the two compiled forms on hand-checked values
    f = exp_tanh_function("t", 1.0, 2.0, exps=((3.0, -2.0, 0.5),), tanhs=((0.5, 4.0, 0.25),))
    x = np.array([0.0, 0.3, 1.0])
    expect = 1 + 2 * x + 3 * np.exp(-2 * (x - 0.5)) + 0.5 * np.tanh(4 * (x - 0.25))
    np.testing.assert_allclose(f(x), expect, rtol=1e-15)
    assert f.compiled[0] is MaterialKind.EXP_TANH
    g = power_sum_function("p", 1e-3, ((2.0, 1.5), (1.0, 0.0)))
    np.testing.assert_allclose(g(np.array([0.0, 4000.0])), [1.0, 1 + 2 * 8.0], rtol=1e-15)
    np.testing.assert_allclose(g.deriv(np.array([0.0, 4000.0])), [0.0, 3e-3 * 2.0], rtol=1e-15)
    assert g.compiled[0] is MaterialKind.POWER_SUM
    with pytest.raises(ValueError, match="powers"):
        power_sum_function("bad", 1.0, ((1.0, 0.5),))


# ---------------------------------------------------------------- against PyBaMM's tables
def _materials(name):
    path = DATA / name / "materials.json"
    if not path.exists():
        pytest.skip(f"{path} not generated")
    return json.loads(path.read_text())


#: our scalar field -> PyBaMM parameter name (identical values)
SCALARS = {
    "L_n": "Negative electrode thickness [m]",
    "L_s": "Separator thickness [m]",
    "L_p": "Positive electrode thickness [m]",
    "R_n": "Negative particle radius [m]",
    "R_p": "Positive particle radius [m]",
    "eps_s_n": "Negative electrode active material volume fraction",
    "eps_s_p": "Positive electrode active material volume fraction",
    "eps_e_n": "Negative electrode porosity",
    "eps_e_s": "Separator porosity",
    "eps_e_p": "Positive electrode porosity",
    "sigma_n": "Negative electrode conductivity [S.m-1]",
    "sigma_p": "Positive electrode conductivity [S.m-1]",
    "t_plus": "Cation transference number",
    "alpha": "Negative electrode charge transfer coefficient",
    "c_max_n": "Maximum concentration in negative electrode [mol.m-3]",
    "c_max_p": "Maximum concentration in positive electrode [mol.m-3]",
    "D_s_n": "Negative particle diffusivity [m2.s-1]",
    "D_s_p": "Positive particle diffusivity [m2.s-1]",
    "c_e0": "Initial concentration in electrolyte [mol.m-3]",
    "T_amb": "Ambient temperature [K]",
    "v_min": "Lower voltage cut-off [V]",
    "v_max": "Upper voltage cut-off [V]",
}


@pytest.mark.parametrize("name", SETS)
def test_scalars_are_pybamms(name):
    tab = _materials(name)
    sc, p = tab["scalars"], get(name)
    for ours, theirs in SCALARS.items():
        assert getattr(p, ours) == pytest.approx(sc[theirs], rel=1e-15), ours
    assert p.F == pytest.approx(tab["constants"]["F"], rel=1e-15)
    assert p.R_gas == pytest.approx(tab["constants"]["R"], rel=1e-15)
    assert sc["Positive electrode charge transfer coefficient"] == p.alpha
    assert sc["Initial temperature [K]"] == p.T_amb
    for region, b in (("Negative electrode", 1), ("Separator", 1), ("Positive electrode", 1)):
        assert sc[f"{region} Bruggeman coefficient (electrolyte)"] == p.brug * b
    area = sc["Electrode height [m]"] * sc["Electrode width [m]"]
    assert p.one_c == pytest.approx(sc["Nominal cell capacity [A.h]"] / area, rel=1e-15)
    n_li = (
        p.eps_s_n * p.L_n * sc["Initial concentration in negative electrode [mol.m-3]"]
        + p.eps_s_p * p.L_p * sc["Initial concentration in positive electrode [mol.m-3]"]
    )
    assert p.n_li == pytest.approx(n_li, rel=1e-14)
    # the effective solid conductivity: sigma (1 - porosity)^b_s
    for d, frac in (("Negative", p.solid_frac_n), ("Positive", p.solid_frac_p)):
        b_s = sc[f"{d} electrode Bruggeman coefficient (electrode)"]
        eps = sc[f"{d} electrode porosity"]
        assert frac**p.brug == pytest.approx((1 - eps) ** b_s, rel=1e-14)
    assert sc.get("Contact resistance [Ohm]", 0.0) == 0.0 == p.R_c
    if p.has_thermal:
        rho_cp_L = sum(
            sc[f"{part} density [kg.m-3]"]
            * sc[f"{part} specific heat capacity [J.kg-1.K-1]"]
            * sc[f"{part} thickness [m]"]
            for part in (
                "Negative current collector",
                "Negative electrode",
                "Separator",
                "Positive electrode",
                "Positive current collector",
            )
            if f"{part} thickness [m]" in sc
        )
        L = sum(
            sc[f"{part} thickness [m]"]
            for part in (
                "Negative current collector",
                "Negative electrode",
                "Separator",
                "Positive electrode",
                "Positive current collector",
            )
        )
        assert p.heat_capacity == pytest.approx(
            rho_cp_L / L * sc["Cell volume [m3]"] / area, rel=1e-14
        )
        assert p.h == pytest.approx(
            sc["Total heat transfer coefficient [W.m-2.K-1]"]
            * sc["Cell cooling surface area [m2]"]
            / area,
            rel=1e-14,
        )
    else:
        assert "Total heat transfer coefficient [W.m-2.K-1]" not in sc


def _table(tab, key):
    f = tab["functions"][key]
    grids = [np.asarray(f["grids"][g], dtype=float) for g in f["grid_order"]]
    mesh = dict(zip(f["grid_order"], np.meshgrid(*grids, indexing="ij"), strict=True))
    return mesh, np.asarray(f["values"], dtype=float).reshape([g.size for g in grids])


def _function_or_constant(tab, key):
    if key in tab["functions"]:
        return _table(tab, key)
    return None, float(tab["scalars"][key])


@pytest.mark.parametrize("name", SETS)
def test_material_functions_equal_pybamms_tables(name):
    tab = _materials(name)
    p = get(name)
    for key, ours in (
        ("Negative electrode OCP [V]", p.ocp_n),
        ("Positive electrode OCP [V]", p.ocp_p),
    ):
        mesh, ref = _table(tab, key)
        np.testing.assert_allclose(ours(mesh["sto"]), ref, rtol=1e-12, atol=0)
    for key, ours in (
        ("Negative electrode OCP entropic change [V.K-1]", p.dUdT_n),
        ("Positive electrode OCP entropic change [V.K-1]", p.dUdT_p),
    ):
        mesh, ref = _function_or_constant(tab, key)
        x = np.linspace(0.01, 0.99, 5) if mesh is None else mesh["sto"]
        np.testing.assert_allclose(ours(x), ref, rtol=1e-12, atol=0)
    # electrolyte: no temperature dependence in PyBaMM's functions, none in ours (E = 0)
    for key, ours, E in (
        ("Electrolyte diffusivity [m2.s-1]", p.D_e, p.E_De),
        ("Electrolyte conductivity [S.m-1]", p.kappa, p.E_kappa),
    ):
        mesh, ref = _function_or_constant(tab, key)
        if mesh is None:
            assert ours(np.array([500.0, 1000.0])) == pytest.approx(ref, rel=1e-15)
            continue
        T = mesh["T"]
        arr = np.exp(E / p.R_gas * (1 / p.T_ref - 1 / T))
        np.testing.assert_allclose(ours(mesh["c_e"]) * arr, ref, rtol=1e-11, atol=0)
    # exchange currents: k exp(E_k/R (1/T_ref - 1/T)) sqrt(c_e c_s (c_max - c_s))
    for d, k, E, cmax in (
        ("Negative", p.k_n, p.E_k_n, p.c_max_n),
        ("Positive", p.k_p, p.E_k_p, p.c_max_p),
    ):
        mesh, ref = _table(tab, f"{d} electrode exchange-current density [A.m-2]")
        assert np.all(mesh["c_s_max"] == cmax)
        ce, cs, T = mesh["c_e"], mesh["c_s_surf"], mesh["T"]
        ours = k * np.exp(E / p.R_gas * (1 / p.T_ref - 1 / T)) * np.sqrt(ce * cs * (cmax - cs))
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=0)
    # particle diffusivities: PyBaMM's constants (no Arrhenius term, E_Ds = 0)
    for d, D, E in (("Negative", p.D_s_n, p.E_Ds_n), ("Positive", p.D_s_p, p.E_Ds_p)):
        assert f"{d} particle diffusivity [m2.s-1]" not in tab["functions"]
        assert E == 0.0 and D == tab["scalars"][f"{d} particle diffusivity [m2.s-1]"]


# ---------------------------------------------------------------- the sets in the model
ESOH = {
    "chen2020": (
        (0.02634579027064577, 0.853974674630047),
        (0.9106180466524094, 0.2638452245913298),
    ),
    "prada2013": (
        (0.017617931791027226, 0.7035020209291313),
        (0.8100434952651947, 0.0037615921079256352),
    ),
}


@pytest.mark.parametrize("name", SETS)
def test_soc_is_pybamms_esoh_and_ocv_spans_the_cutoffs(name):
    p = get(name)
    (x0, y0), (x100, y100) = ESOH[name]
    assert (p.soc_theta_n_0, p.soc_theta_n_100) == (x0, x100)
    assert float(p.theta_p_from_theta_n(x0)) == pytest.approx(y0, abs=1e-12)
    assert float(p.theta_p_from_theta_n(x100)) == pytest.approx(y100, abs=1e-12)
    assert float(p.ocv(x0, y0)) == pytest.approx(p.v_min, abs=1e-9)
    assert float(p.ocv(x100, y100)) == pytest.approx(p.v_max, abs=1e-9)
    m = DFN(name)
    assert m.soc_window == (0.0, 1.0)
    assert m.outputs(m.initial_state(soc=0.0)).voltage == pytest.approx(p.v_min, abs=1e-9)
    assert m.outputs(m.initial_state(soc=1.0)).voltage == pytest.approx(p.v_max, abs=1e-9)
    out = m.outputs(m.initial_state(soc=0.5))
    assert out.temperature == p.T_amb and out.soc == pytest.approx(0.5, abs=1e-12)


def test_thermal_data_per_set():
    assert get("chen2020").has_thermal and DFN("chen2020").thermal
    p = get("prada2013")
    assert not p.has_thermal and math.isnan(p.heat_capacity)
    assert DFN("prada2013").thermal is False  # isothermal by default
    with pytest.raises(ValueError, match=r"^thermal: parameter set 'prada2013' has no thermal"):
        DFN("prada2013", thermal=True)
    assert get("prada2013").T_amb == 298.0 and get("prada2013").T_ref == 298.15
    assert get("prada2013").c_e0 == 1200.0


def test_chen2020_heats_fast_in_a_2c_discharge():
    # small cooling area: 0.517 W/(m^2 K) against a 416.5 J/(m^2 K) heat capacity, so the
    # first third of a 2C discharge is nearly adiabatic (measured +24.0 K after 600 s; the
    # whole discharge against PyBaMM: tests/test_validation_chemistries.py)
    m = DFN("chen2020", thermal=True)
    s = m.initial_state(soc=1.0)
    for _ in range(600):
        s, out = m.step(s, 2 * m.one_c, 1.0)
    assert 18.0 < out.temperature - 298.15 < 30.0


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("particle", ["pade3", ("fv", 6), ("fv", 6, 1.5)])
def test_jacobian_matches_finite_differences(name, particle):
    m = DFN(name, particle=particle, mesh=(6, 3, 6))
    s = m.initial_state(soc=0.6)
    for current in (1.0, -2.0, 0.5):
        s, _ = m.step(s, current * m.one_c, 5.0)
    x, z, current = np.array(s.x), np.array(s.z), 1.5 * m.one_c
    J = m.jacobian(x, z, current).toarray()
    y = np.concatenate([x, z])

    def F(yy):
        f, g = m.residual(yy[: m.nx], yy[m.nx :], current)
        return np.concatenate([f, g])

    Jfd = np.empty_like(J)
    j_rows = set(m.i_j)
    for k in range(m.n):
        h = 1e-6 * (abs(y[k]) + (1e-3 if k >= m.nx else 1.0))
        if k in j_rows:
            h = 1e-6 * m.layout.j_ref
        yp, ym = y.copy(), y.copy()
        yp[k] += h
        ym[k] -= h
        Jfd[:, k] = (F(yp) - F(ym)) / (2 * h)
    row_scale = np.maximum(np.abs(Jfd).max(axis=1, keepdims=True), 1e-300)
    assert np.max(np.abs(J - Jfd) / row_scale) < 1e-6


@pytest.mark.parametrize("name", SETS)
def test_compiled_engine_equals_numpy_engine(name):
    rng = np.random.default_rng(11)
    results = {}
    for backend in ("compiled", "numpy"):
        m = DFN(name, backend=backend)
        s = m.initial_state(soc=0.6)
        rows = []
        for c in np.repeat(rng.uniform(-2.0, 2.0, 6), 10):
            s, out = m.step(s, float(c) * m.one_c, 1.0)
            rows.append(list(out.as_dict().values()))
        results[backend] = np.array(rows)
        rng = np.random.default_rng(11)
    np.testing.assert_allclose(results["compiled"], results["numpy"], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", SETS)
def test_lithium_conserved(name):
    m = DFN(name)
    s = m.initial_state(soc=0.5)
    total0 = m.lithium_inventory(s)["total"]
    rng = np.random.default_rng(2)
    drift = 0.0
    for c in np.repeat(rng.uniform(-2.0, 2.0, 30), 10):
        s, _ = m.step(s, float(c) * m.one_c, 1.0)
        drift = max(drift, abs(m.lithium_inventory(s)["total"] / total0 - 1.0))
    assert drift < 1e-9


@pytest.mark.parametrize("name", SETS)
def test_rest_voltage_is_the_ocv(name):
    m = DFN(name)
    s = m.initial_state(soc=0.4)
    for _ in range(60):
        s, out = m.step(s, m.one_c, 1.0)
    assert out.ocv - out.voltage > 0.005
    for _ in range(200):
        s, out = m.step(s, 0.0, 60.0)
    assert out.voltage == pytest.approx(out.ocv, abs=1e-4)


# ---------------------------------------------------------------- graded finite-volume shells
def test_graded_shells_conserve_and_refine_the_surface():
    from battery_env.model.particle import FiniteVolumeParticle, make_particle

    R = 5e-6
    part = make_particle(("fv", 12, 1.3))
    r = part.faces(R)
    dr = np.diff(r)
    assert r[0] == 0.0 and r[-1] == R and np.allclose(dr[:-1] / dr[1:], 1.3)
    mats = part.matrices(R)
    # no flux out of the particle but through the surface: the volume average is conserved
    np.testing.assert_allclose(mats.w @ mats.A0, 0.0, atol=1e-12 * np.abs(mats.A0).max())
    assert mats.w @ mats.B0 == pytest.approx(-3.0 / R, rel=1e-12)
    assert mats.d0 == -dr[-1] / 2
    # grading 1 is the equal-width model exactly
    a, b = FiniteVolumeParticle(8).matrices(R), FiniteVolumeParticle(8, 1.0).matrices(R)
    np.testing.assert_array_equal(a.A0, b.A0)
    # the quasi-steady surface gradient c_ss - c_bar = -j R / (5 D) of a constant flux
    # (measured: 1.4 % too steep with these 12 shells)
    D, j = 1e-14, 1e-5
    p = np.linalg.lstsq(D * mats.A0, -mats.B0 * j - (3.0 / R) * j, rcond=None)[0]
    p -= mats.w @ p
    c_ss = mats.C0 @ p + mats.d0 / D * j
    assert c_ss == pytest.approx(-j * R / (5 * D), rel=2e-2)
    for bad in (0.9, 3.5, "1.2", True):
        with pytest.raises(ValueError, match="grading"):
            FiniteVolumeParticle(8, bad)


def test_grading_is_part_of_the_model_signature():
    a = DFN("marquis2019", particle=("fv", 6, 1.2))
    b = DFN("marquis2019", particle=("fv", 6))
    s = b.initial_state(soc=0.5)
    with pytest.raises(ValueError, match=r"^state was made by another model: .*particle model"):
        a.step(s, 24.0)


def test_states_of_the_new_sets_are_checked():
    chen, prada = DFN("chen2020"), DFN("prada2013")
    s_chen, s_prada = chen.initial_state(soc=0.5), prada.initial_state(soc=0.5)
    assert chen.check_state(s_chen) is s_chen and prada.check_state(s_prada) is s_prada
    for model, foreign in ((chen, s_prada), (prada, s_chen)):
        with pytest.raises(ValueError, match=r"^state was made by another model"):
            model.check_state(foreign)
        with pytest.raises(ValueError, match=r"^state was made by another model"):
            model.step(foreign, model.one_c)
    # the defaults are part of the model: an explicit equal configuration is the same model
    same = DFN("chen2020", mesh=(15, 5, 15), particle=("fv", 12, 1.3), thermal=True)
    assert same.signature is chen.signature
    assert DFN("chen2020", particle="pade3").signature is not chen.signature
