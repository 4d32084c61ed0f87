"""Claims about the model, each with a number: conservation, rest, Jacobians, convergence."""

import numpy as np
import pytest

from battery_env import DFN, ModelDomainError, State


def random_profile(n, one_c, seed=0, c_max=3.0):
    rng = np.random.default_rng(seed)
    levels = rng.uniform(-c_max, c_max, n // 10 + 1) * one_c
    return np.repeat(levels, 10)[:n]


def perturbed_state(model, seed=0, steps=25):
    s = model.initial_state(soc=0.6)
    for current in random_profile(steps, model.one_c, seed, c_max=2.0):
        s, _ = model.step(s, float(current), 1.0)
    return s


@pytest.mark.parametrize("particle", ["pade3", ("fv", 8)])
@pytest.mark.parametrize("name", ["marquis2019", "paper"])
def test_lithium_conserved_to_1e9(name, particle):
    m = DFN(name, thermal=True, particle=particle)
    s = m.initial_state(soc=0.5)
    total0 = m.lithium_inventory(s)["total"]
    drift = 0.0
    for current in random_profile(1500, m.one_c / (3.0 if name == "paper" else 1.0), seed=3):
        s, _ = m.step(s, float(current), 1.0)
        drift = max(drift, abs(m.lithium_inventory(s)["total"] / total0 - 1.0))
    assert drift < 1e-9
    # each phase on its own: solid exchanges exactly +-I/F per electrode, electrolyte fixed
    inv = m.lithium_inventory(s)
    assert inv["electrolyte"] == pytest.approx(
        m.params.c_e0 * float(np.sum(m.eps * m.dx)), rel=1e-9
    )


def test_reaction_sums_to_the_applied_current():
    # the discrete charge balance makes sum(a F j dx) = +-I exactly: no quadrature bias
    m = DFN("paper")
    s = perturbed_state(m)
    s, out = m.step(s, 50.0, 1.0)
    j = s.z[m.N + m.Ne :]
    q = m.aFdx * j
    assert q[: m.nn].sum() == pytest.approx(50.0, rel=1e-10)
    assert q[m.nn :].sum() == pytest.approx(-50.0, rel=1e-10)


@pytest.mark.parametrize("name", ["marquis2019", "paper", "fastdfn"])
def test_rest_voltage_is_ocv(name):
    m = DFN(name, thermal=False)
    s = m.initial_state(soc=0.5)
    out = m.outputs(s)
    assert out.voltage == pytest.approx(out.ocv, abs=1e-12)
    s, out = m.step(s, 0.0, 10.0)
    assert out.voltage == pytest.approx(out.ocv, abs=1e-10)
    # after a 1C discharge pulse and two hours of rest the voltage relaxes to the OCV
    s, out = m.step(s, m.one_c, 1.0)
    for _ in range(60):
        s, out = m.step(s, m.one_c, 1.0)
    assert out.ocv - out.voltage > 0.01
    for _ in range(120):
        s, out = m.step(s, 0.0, 60.0)
    assert out.voltage == pytest.approx(out.ocv, abs=2e-4)


@pytest.mark.parametrize("particle", ["pade3", ("fv", 6)])
@pytest.mark.parametrize(
    "name,thermal", [("marquis2019", True), ("paper", True), ("fastdfn", False)]
)
def test_jacobian_matches_finite_differences(name, thermal, particle):
    m = DFN(name, thermal=thermal, particle=particle)
    s = perturbed_state(m, seed=1)
    x, z, current = np.array(s.x), np.array(s.z), 30.0
    J = m.jacobian(x, z, current).toarray()
    y = np.concatenate([x, z])

    def F(yy):
        f, g = m.residual(yy[: m.nx], yy[m.nx :], current)
        return np.concatenate([f, g])

    Jfd = np.empty_like(J)
    for k in range(m.n):
        h = 1e-6 * (abs(y[k]) + (1e-3 if k >= m.nx else 1.0))
        if k in set(m.i_j):
            h = 1e-6 * m.layout.j_ref
        yp, ym = y.copy(), y.copy()
        yp[k] += h
        ym[k] -= h
        Jfd[:, k] = (F(yp) - F(ym)) / (2 * h)
    row_scale = np.maximum(np.abs(Jfd).max(axis=1, keepdims=True), 1e-300)
    assert np.max(np.abs(J - Jfd) / row_scale) < 1e-6
    # d/dI blocks (the paper's B1, B2)
    f1, g1 = m.residual(x, z, current + 1e-3)
    f0, g0 = m.residual(x, z, current - 1e-3)
    B1, B2 = m.d_dcurrent(x, z, current)
    np.testing.assert_allclose(B1, (f1 - f0) / 2e-3, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(B2, (g1 - g0) / 2e-3, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", ["paper", "chen2020", "prada2013"])
def test_linearize_blocks_are_the_jacobian(name):
    """The blocks of ``linearize`` are the Jacobian's, at a consistent state: the algebraic
    correction that would zero its residual, ``A22^-1 g0``, is below the Newton tolerance
    relative to ``max |z|`` (measured <= 3.1e-12 over four sets and three seeds; the raw
    residual is up to 4.8e-8 in its own units on chen2020)."""
    m = DFN(name, thermal=name != "prada2013")
    s = perturbed_state(m, seed=1)
    lin = m.linearize(s)
    J = m.jacobian(s.x, s.z, s.current).toarray()
    nx = m.nx
    np.testing.assert_array_equal(lin.A11.toarray(), J[:nx, :nx])
    np.testing.assert_array_equal(lin.A22.toarray(), J[nx:, nx:])
    assert lin.A12.shape == (nx, m.nz) and lin.A21.shape == (m.nz, nx)
    dz = np.linalg.solve(lin.A22.toarray(), lin.g0)
    assert np.max(np.abs(dz)) < m.newton_tol * np.max(np.abs(s.z))  # consistent: g ~ 0
    # index 1: A22 is invertible
    assert np.linalg.cond(lin.A22.toarray()) < 1e14


@pytest.mark.parametrize(
    "params, thermal, particle",
    [
        ("paper", True, "pade3"),
        ("paper", False, "pade3"),
        ("marquis2019", True, ("fv", 6)),
    ],
)
def test_dense_linearize_is_the_sparse_one(params, thermal, particle):
    """``linearize(sparse=False)`` (one compiled call, the governors' path) = the sparse blocks."""
    m = DFN(params, thermal=thermal, particle=particle)
    s = perturbed_state(m)
    sp, de = m.linearize(s), m.linearize(s, sparse=False)
    for name in ("A11", "A12", "A21", "A22"):
        a, b = getattr(sp, name).toarray(), getattr(de, name)
        assert isinstance(b, np.ndarray)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(a).max())
    for name in ("B1", "B2", "f0", "g0"):
        a, b = getattr(sp, name), getattr(de, name)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * max(np.abs(a).max(), 1.0))


def test_output_linearization_of_selected_names():
    m = DFN("marquis2019", particle=("fv", 6))
    s = perturbed_state(m, seed=4)
    full = m.output_linearization(s)
    names = ("eta_sr", "ocv", "theta_p_xL", "power", "ce_min", "voltage")
    part = m.output_linearization(s, names=names)
    rows = full.rows(names)
    assert part.names == names
    for a, b in ((part.y0, full.y0), (part.Cx, full.Cx), (part.Cz, full.Cz), (part.D, full.D)):
        np.testing.assert_array_equal(a, b[rows])
    with pytest.raises(ValueError, match="names"):
        m.output_linearization(s, names=("voltage", "bogus"))


@pytest.mark.parametrize("particle", ["pade3", ("fv", 6)])
def test_output_linearization_matches_finite_differences(particle):
    m = DFN("marquis2019", particle=particle)
    s = perturbed_state(m, seed=2)
    ol = m.output_linearization(s)

    def y(x, z, current):
        d = m.outputs(State(s.time, current, x, z, signature=s.signature)).as_dict()
        return np.array([d[n] for n in ol.names])

    x, z = np.array(s.x), np.array(s.z)
    rng = np.random.default_rng(0)
    for _ in range(3):  # directional derivatives along random directions
        dx = rng.normal(size=m.nx) * np.abs(x) * 1e-7
        dz = (
            rng.normal(size=m.nz)
            * 1e-7
            * np.where(np.arange(m.nz) >= m.N + m.Ne, m.layout.j_ref, 1.0)
        )
        fd = (y(x + dx, z + dz, s.current) - y(x - dx, z - dz, s.current)) / 2
        lin = ol.Cx @ dx + ol.Cz @ dz
        keep = [i for i, n in enumerate(ol.names) if n not in ("ce_min", "ce_max")]
        np.testing.assert_allclose(lin[keep], fd[keep], rtol=1e-4, atol=1e-12)


def test_compiled_kernel_matches_numpy_reference():
    prof = random_profile(60, 24.0, seed=5)
    results = {}
    for backend in ("compiled", "numpy"):
        m = DFN("marquis2019", thermal=True, backend=backend)
        s = m.initial_state(soc=0.7)
        v = []
        for current in prof:
            s, out = m.step(s, float(current), 1.0)
            v.append(list(out.as_dict().values()))
        results[backend] = np.array(v)
    np.testing.assert_allclose(results["compiled"], results["numpy"], rtol=1e-9, atol=1e-9)


def _cc_voltages(mesh, dt, duration):
    m = DFN("marquis2019", thermal=False, mesh=mesh)
    s = m.initial_state(soc=1.0)
    every = int(round(1.0 / dt))
    v = []
    for k in range(int(round(duration / dt))):
        s, out = m.step(s, 24.0, dt)
        if (k + 1) % every == 0:
            v.append(out.voltage)
    return np.array(v)


@pytest.mark.parametrize("duration", [300.0, pytest.param(3000.0, marks=pytest.mark.slow)])
def test_mesh_and_dt_convergence_cc_1c(duration):
    # default mesh and dt against a 4x finer mesh and a 10x smaller dt (measured: 0.11 mV)
    ref = _cc_voltages((40, 20, 40), 0.1, duration)
    v = _cc_voltages((10, 5, 10), 1.0, duration)
    assert np.max(np.abs(v - ref)) < 1e-3


def test_thermal_model_warms_in_discharge_and_relaxes():
    m = DFN("marquis2019", thermal=True)
    s = m.initial_state(soc=1.0)
    for _ in range(600):
        s, out = m.step(s, 48.0, 1.0)
    assert 0.2 < out.temperature - m.params.T_amb < 3.0
    for _ in range(60):
        s, out = m.step(s, 0.0, 10.0)
    assert out.temperature - m.params.T_amb < 0.01  # time constant 25 s


def test_paper_plating_hazard_without_governor():
    # 10 s / 10 s 3C charge pulses from OCV 3.88 V drive eta_sr(L_n) below zero
    m = DFN("paper")
    s = m.initial_state(ocv=3.88)
    eta = []
    for k in range(120):
        s, out = m.step(s, -201.0 if k % 20 < 10 else 0.0, 1.0)
        eta.append(out.eta_sr)
    eta = np.array(eta)
    assert eta.min() < -0.05
    first = int(np.argmax(eta < 0))
    # measured: in the third pulse, t = 48 s (with n_Li derived from the paper's 96 %
    # equilibrium 3.88 V is SOC 76 %; with dfn_rg.m's 2.5975 it was 80 % and t = 27 s)
    assert 40 <= first < 50


def test_paper_depletion_hazard_without_governor():
    # 10 s / 10 s 7C discharge pulses from OCV 3.765 V deplete the electrolyte at x = L
    m = DFN("paper")
    s = m.initial_state(ocv=3.765)
    t_150 = None
    with pytest.raises(ModelDomainError) as info:
        for k in range(300):
            s, out = m.step(s, 469.0 if k % 20 < 10 else 0.0, 1.0)
            if t_150 is None and out.ce_xL < 150.0:
                t_150 = out.time
    assert t_150 is not None and 25.0 < t_150 <= 35.0  # below the 150 limit in pulse 2 (30 s)
    # the paper: model invalid after 66 s; here c_e(L) falls to 16 mol/m^3 and the positive
    # surface at the separator saturates (theta > 1 - 1e-8) at 109.7 s
    assert 60.0 < info.value.time < 130.0
    assert info.value.variable == "theta_surf_p"
