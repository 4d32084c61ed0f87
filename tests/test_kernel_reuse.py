"""The kept factorisation of long steps (battery_env.model.kernel_reuse): Newton from the
factorised matrix of an earlier step converges to the same solution as a fresh Newton (to its
tolerance), it is reused when the BDF coefficient is close and refreshed when it is not, the
one-call checked step equals its Python parts, and long steps with it stay with those
without it."""

from __future__ import annotations

import numpy as np
import pytest

from battery_env import DFN
from battery_env.model import kernel as _k
from battery_env.model import kernel_reuse as _kr
from battery_env.model import longstep


@pytest.fixture(scope="module")
def paper():
    return DFN("paper")


def _history(model, n=5, current=None):
    s = model.initial_state(soc=0.6)
    c = model.one_c if current is None else current
    for _ in range(n):
        s, _ = model.step(s, c, 1.0)
    return s


def _bdf(s, h):
    omega = h / s.dt_prev
    a1 = (1 + omega) ** 2 / (1 + 2 * omega)
    a2 = omega**2 / (1 + 2 * omega)
    gam = h * (1 + omega) / (1 + 2 * omega)
    return a1 * s.x - a2 * s.x_prev, gam


@pytest.mark.parametrize("name", ["paper", "chen2020"])
def test_kept_matrix_gives_the_fresh_solution(name):
    """A step solved from the matrix factorised one step earlier (not refactorised) equals
    the fresh Newton solution to 1e-7 of each unknown's scale; a BDF coefficient 2x away
    refactorises."""
    m = DFN(name)
    eng = m._engine
    kd = eng.kd
    s = _history(m)
    keep = eng.new_keep()
    y = np.concatenate([s.x, s.z])
    hist, gam = _bdf(s, 1.0)
    sens = np.empty(m.n)
    st = _kr.newton_step_keep(
        y, hist, gam, m.one_c, m.thermal, kd, 1e-9, 12, eng.project, sens, keep.matrix,
        keep.pivots, keep.meta, 0.3, 0.3, np.inf,
    )  # fmt: skip
    assert st[0] == 0 and keep.counts["factorisations"] >= 1
    s1 = m._bdf_step(s, m.one_c, 1.0)  # the next step's history, fresh Newton
    n_fac = keep.counts["factorisations"]
    hist1, gam1 = _bdf(s1, 1.0)
    guess = np.concatenate([2 * s1.x - s.x, s1.z])
    y_keep = guess.copy()
    st = _kr.newton_step_keep(
        y_keep, hist1, gam1, m.one_c, m.thermal, kd, 1e-9, 12, eng.project, sens, keep.matrix,
        keep.pivots, keep.meta, 0.3, 0.3, np.inf,
    )  # fmt: skip
    assert st[0] == 0
    assert keep.counts["factorisations"] == n_fac  # the kept matrix did it alone
    y_ref = guess.copy()
    st = _k.newton_step(y_ref, hist1, gam1, m.one_c, m.thermal, kd, 1e-9, 12, eng.project, sens)
    assert st[0] == 0
    assert np.max(np.abs(y_keep - y_ref) * kd.inv_scale) < 1e-7
    # a coefficient 2x away: refactorised
    y2 = guess.copy()
    st = _kr.newton_step_keep(
        y2, hist1, 2 * gam1, m.one_c, m.thermal, kd, 1e-9, 12, eng.project, sens, keep.matrix,
        keep.pivots, keep.meta, 0.3, 0.3, np.inf,
    )  # fmt: skip
    assert st[0] == 0 and keep.counts["factorisations"] > n_fac


def test_checked_step_equals_its_python_parts(paper):
    """The one-call checked step: the predictor of longstep._predict, the BDF2 step of
    DFN._bdf_step (the full banded matrix there, the condensed one here: the same solution
    to 1e-8 of each unknown's scale at a tight Newton tolerance) and the error norm of
    longstep._ErrorNorm."""
    m = paper
    s0 = _history(m, 3)
    s1 = m._bdf_step(s0, m.one_c, 20.0)
    s2 = m._bdf_step(s1, m.one_c, 30.0)
    ts, xs = [s0.time, s1.time, s2.time], [s0.x, s1.x, s2.x]
    tz, zs = ts[1:], [s1.z, s2.z]
    h = 40.0
    t_new = s2.time + h
    norm = longstep._ErrorNorm(m)
    guess = np.concatenate([longstep._predict(ts, xs, t_new), longstep._predict(tz, zs, t_new)])
    tol = 1e-9
    keep_a, keep_b = m._engine.new_keep(), longstep._new_keep(m)
    m._engine.project = False  # as longstep._checked_step's first pass
    try:
        ref = m._bdf_step(s2, m.one_c, h, guess, tol, keep_a)
    finally:
        m._engine.project = True
    fast = longstep._FastStep(m, norm, keep_b, tol, 0.0)  # no voltage row
    new, enorm = fast.step(s2, m.one_c, h, t_new, ts, xs, tz, zs)
    assert np.max(np.abs(fast.xpred - guess[: m.nx]) / np.abs(guess[: m.nx])) < 1e-14
    y_new, y_ref = np.concatenate([new.x, new.z]), np.concatenate([ref.x, ref.z])
    assert np.max(np.abs(y_new - y_ref) * m._engine.kd.inv_scale) < 1e-8
    enorm_x = norm(ref.x - guess[: m.nx])
    assert enorm == pytest.approx(enorm_x, rel=1e-6)
    assert new.dt_prev == h and new.time == t_new and np.array_equal(new.x_prev, s2.x)
    # the voltage row: the predictor-corrector difference of V = z[iv1] - z[iv0] + I dV/dI
    v_new = m.outputs(ref).voltage
    pred = longstep.State(t_new, m.one_c, guess[: m.nx], guess[m.nx :], s2.x, h, s2.z,
                          m.one_c, None, m.signature)  # fmt: skip
    dv = abs(v_new - m.outputs(pred).voltage)
    assert dv == pytest.approx(abs(norm.voltage(ref.z - guess[m.nx :])), rel=1e-9, abs=1e-13)
    scale = 10.0 * enorm_x / dv  # the voltage row decides
    fast_v = longstep._FastStep(m, norm, longstep._new_keep(m), tol, scale)
    _, enorm_v = fast_v.step(s2, m.one_c, h, t_new, ts, xs, tz, zs)
    assert enorm_v == pytest.approx(scale * dv, rel=1e-5)


@pytest.mark.parametrize(
    ("name", "thermal"), [("chen2020", False), ("chen2020", True), ("marquis2019", True)]
)
def test_condensed_solve_equals_the_dense_solve(name, thermal):
    """The particle unknowns condensed out (battery_env.model.condensed): the factorised
    Schur complement solves the assembled Newton matrix of a 60 s step as closely as the
    full banded LU does (both 1e-9 to 2e-9 of the solution in Newton scales from a dense LU
    of the same matrix: the conditioning); chen2020's 490 banded unknowns of bandwidth
    17/16 become 130 of 5/4."""
    from battery_env.model import condensed as _cd

    m = DFN(name, thermal=thermal)
    eng, lay = m._engine, m.layout
    kd = eng.kd
    s = _history(m, 3)
    hist, gam = _bdf(s, 60.0)
    y = np.concatenate([2 * s.x - s.x_prev, s.z])
    nb = m.n - 1
    L = 2 * kd.kl + kd.ku + 1
    W = np.empty(L * nb + 2 * nb + 1)
    R = np.empty(m.n)
    _k.assemble(y[: m.nx], y[m.nx :], m.one_c, hist, gam, thermal, kd, np.zeros((14, 40)), R, W)
    # the dense matrix of W (band, T column, T row, corner)
    rows, cols, flat, off = lay.dense_map
    A = np.zeros((m.n, m.n))
    A[rows, cols] = W[flat]
    iT, border = lay.i_T, lay.border
    A[border, iT] = W[off : off + nb]
    A[iT, border] = W[off + nb : off + 2 * nb]
    A[iT, iT] = W[off + 2 * nb]
    ref = np.linalg.solve(A, R)
    cond = _cd.build(lay)
    if name == "chen2020":
        assert list(cond.sizes[:4]) == [130, 5, 4, 1]
    err = []
    for c in (cond, _cd.band_only()):
        F, ipiv, _ = _kr.keep_arrays(kd, c)
        if c.sizes[0] == 0:
            F[:] = W  # the banded LU works in place
        st, den = _cd.factor(W.copy(), F, ipiv, kd, c, thermal)
        assert st == 0
        d = np.empty(m.n)
        _cd.solve(F, ipiv, den, kd, c, thermal, R, d, np.empty(nb), np.empty(lay.Ne * lay.nr))
        sc = kd.inv_scale  # in each unknown's Newton scale
        err.append(np.max(np.abs(d - ref) * sc) / np.max(np.abs(ref) * sc))
    assert err[0] < 1e-8 and err[1] < 1e-8, err  # both 1e-9 to 2e-9 (the conditioning)


def test_condensation_refuses_a_particle_matrix_it_cannot_factor_without_pivots():
    """build() checks the particle matrices' diagonal dominance (no pivots in the blocks)."""
    from battery_env.model import condensed as _cd

    m = DFN("chen2020", thermal=False)

    class Lay:
        def __getattr__(self, k):
            return getattr(m.layout, k)

    lay = Lay()
    lay.A0_e = -m.layout.A0_e  # diagonal > 0
    with pytest.raises(ValueError, match="diagonally dominant"):
        _cd.build(lay)


@pytest.mark.parametrize("name", ["marquis2019", "chen2020"])
def test_long_steps_with_and_without_the_kept_matrix(name, monkeypatch):
    """A full 1C discharge to the cut-off: the same event within 0.05 s, the same end voltage
    within 0.01 mV and about as many internal steps (within 10 %) as with a fresh
    factorisation in every solve, the former Newton tolerance and the Python loop, with
    fewer factorisations than solves."""
    m = DFN(name, thermal=False)
    s0 = m.initial_state(soc=1.0)
    made = []
    new_keep = longstep._new_keep
    monkeypatch.setattr(longstep, "_new_keep", lambda mm: made.append(new_keep(mm)) or made[-1])
    seg = m.simulate_until(s0, m.one_c, 20000.0, stop="voltage")
    counts = made[-1].counts
    assert counts["factorisations"] < counts["calls"]
    monkeypatch.setattr(longstep, "REUSE_FACTORISATION", False)
    monkeypatch.setattr(longstep, "NEWTON_TOL_FACTOR", 1e-4)
    old = m.simulate_until(s0, m.one_c, 20000.0, stop="voltage")
    assert seg.event == old.event == "voltage_min"
    assert abs(seg.time - old.time) < 0.05
    assert abs(seg.outputs.voltage - old.outputs.voltage) < 1e-5
    assert abs(seg.n_steps - old.n_steps) <= max(3, 0.1 * old.n_steps)
