"""The cheaper compiled Newton step keeps its accuracy: the projection's one-``exp``
``sinh``/``cosh`` agree with libm to round-off, the refactorisation rule factorises less, the
jump predictor's level shift improves the guess, and a converged step still lies within the
Newton tolerance (in its scaled units) of a tightly converged one.
"""

import numpy as np
import pytest

from battery_env import DFN
from battery_env.model import kernel as _k


def test_sinh_cosh_equal_libm_to_round_off():
    from numba import njit

    @njit(error_model="numpy")
    def both(u, sh, ch):
        for i in range(u.size):
            sh[i], ch[i] = _k.sinh_cosh(u[i])

    u = np.concatenate(
        [
            np.linspace(-30.0, 30.0, 200001),
            np.geomspace(1e-300, 1.0, 2001),
            -np.geomspace(1e-300, 1.0, 2001),
            [0.0, -0.0, 700.0, -700.0],
        ]
    )
    sh, ch = np.empty_like(u), np.empty_like(u)
    both(u, sh, ch)
    small = np.abs(u) < 1.0
    assert np.abs(sh - np.sinh(u))[small].max() <= 4.5e-16
    assert np.all(sh[u == 0.0] == 0.0)  # rest: no flux
    big = ~small
    assert (np.abs(sh / np.sinh(u) - 1.0)[big]).max() <= 4.5e-16
    assert (np.abs(ch / np.cosh(u) - 1.0)).max() <= 4.5e-16
    # the ends: overflow and NaN as libm's
    special = np.array([np.inf, -np.inf, np.nan, 800.0, -800.0])
    sh2, ch2 = np.empty(5), np.empty(5)
    both(special, sh2, ch2)
    with np.errstate(over="ignore"):
        assert np.array_equal(sh2[[0, 1, 3, 4]], np.sinh(special[[0, 1, 3, 4]]))
        assert np.array_equal(ch2[[3, 4]], np.cosh(special[[3, 4]]))
    assert np.isnan(sh2[2]) and np.isnan(ch2[2])


def _count(model: DFN, every: int, steps: int, c_range=(-1.0, 1.0), seed: int = 0):
    """Iterations and factorisations per 1 s step (the Python-run kernel, compiled parts)."""
    import battery_env.model.compiled as _c

    counts = {"its": 0, "lu": 0}
    lu, call = _k.band_lu, _k.newton_call

    def counted_lu(*a):
        counts["lu"] += 1
        return lu(*a)

    def py_newton(y, hist, gam, I, thermal, tol, max_iter, project, sens, *kd):
        kdt = _k.KernelData(*kd)
        nf, ni = _k.newton_work_size(kdt)
        r = _k.newton_step_ws.py_func(
            y, hist, gam, I, thermal, kdt, tol, max_iter, project, sens, np.empty(nf),
            np.empty(ni, dtype=np.int64),
        )  # fmt: skip
        counts["its"] += r[1]
        return r

    rng = np.random.default_rng(seed)
    s = model.initial_state(soc=0.5)
    try:
        _k.band_lu, _k.newton_call, _c._k.newton_call = counted_lu, py_newton, py_newton
        cur = 0.0
        for k in range(steps):
            if k % every == 0:
                cur = float(rng.uniform(*c_range)) * model.one_c
            s, _ = model.step(s, cur, 1.0)
    finally:
        _k.band_lu, _k.newton_call, _c._k.newton_call = lu, call, call
    return counts["its"] / steps, counts["lu"] / steps


def test_refactorisation_rule_and_jump_predictor_counts():
    """Measured on the paper cell, 60 steps: 2.57 iterations and 1.13 factorisations per
    step with currents held 10 steps (2.75 and 1.65 with the old 1e-3 rule and linear
    predictor), 2.95 and 1.23 with a jump every step (3.57 and 2.53 before)."""
    assert _k.FULL_NEWTON_ABOVE == 1e-2
    model = DFN("paper")
    its, lu = _count(model, 10, 60)
    assert its <= 2.65 and lu <= 1.2
    its, lu = _count(model, 1, 60)
    assert its <= 3.05 and lu <= 1.3


def test_shift_levels_makes_the_jump_guess_better():
    """After a current jump the level shift brings the guess closer to the step's solution
    (in Newton's scales) than the linear current-sensitivity predictor alone: measured
    1.2-27x closer (median 12x) on these jumps of up to 1.6C, least on the smallest jumps,
    whose error is the extrapolation's; it keeps each electrode's current (the linear predictor's
    charge balance) to within its stopping tolerance, and leaves finite-volume models
    alone."""
    model = DFN("paper")
    kd, eng = model._engine.kd, model._engine
    rng = np.random.default_rng(0)
    s = model.initial_state(soc=0.5)
    wk = np.empty(_k.shift_work_size(kd))
    gains = []
    for k in range(10):
        cur = float(rng.uniform(-1.0, 1.0)) * model.one_c
        if k >= 2:
            hist = 4.0 / 3.0 * s.x - 1.0 / 3.0 * s.x_prev
            lin = np.concatenate([2.0 * s.x - s.x_prev, s.z]) + s.sens * (cur - s.current)
            shifted = lin.copy()
            assert _k.shift_levels(shifted, kd, wk)
            sol, sens = lin.copy(), np.empty(model.n)
            r = _k.newton_step(sol, hist, 2.0 / 3.0, cur, True, kd, 1e-14, 40, eng.project, sens)
            assert r[0] == 0
            e_lin = np.max(np.abs(lin - sol) * kd.inv_scale)
            e_shift = np.max(np.abs(shifted - sol) * kd.inv_scale)
            gains.append(e_lin / e_shift)
            o_j = model.nx + model.N + model.Ne
            for sl in (slice(0, model.nn), slice(model.nn, model.Ne)):
                q_lin = (model.aFdx * lin[o_j : o_j + model.Ne])[sl].sum()
                q_shift = (model.aFdx * shifted[o_j : o_j + model.Ne])[sl].sum()
                # the electrode's current, to the shift's stopping tolerance (1e-6 V)
                assert abs(q_shift - q_lin) < 5e-5 * model.one_c
        s, _ = model.step(s, cur, 1.0)
    assert min(gains) > 1.0 and np.median(gains) > 5.0
    fv = DFN("chen2020", thermal=False)
    y = np.concatenate([fv.initial_state(soc=0.5).x, fv.initial_state(soc=0.5).z])
    y0 = y.copy()
    wk = np.empty(_k.shift_work_size(fv._engine.kd))
    assert not _k.shift_levels(y, fv._engine.kd, wk)
    assert np.array_equal(y, y0)


@pytest.mark.parametrize("name,thermal", [("paper", True), ("chen2020", False)])
def test_converged_step_within_tolerance_of_a_tight_solve(name, thermal):
    """The tolerance keeps its meaning: after current jumps, the step's solution is within
    the Newton tolerance (1e-9 in Newton's scales) of the same step solved to 1e-14."""
    model = DFN(name, thermal=thermal)
    eng, kd = model._engine, model._engine.kd
    rng = np.random.default_rng(3)
    s = model.initial_state(soc=0.5)
    worst = 0.0
    for k in range(12):
        cur = float(rng.uniform(-2.0, 2.0)) * model.one_c
        s_new, _ = model.step(s, cur, 1.0)
        if k >= 2:
            hist = 4.0 / 3.0 * s.x - 1.0 / 3.0 * s.x_prev
            y = np.concatenate([2.0 * s.x - s.x_prev, s.z]) + s.sens * (cur - s.current)
            sens = np.empty(model.n)
            r = _k.newton_step(y, hist, 2.0 / 3.0, cur, thermal, kd, 1e-14, 40, eng.project, sens)
            assert r[0] == 0
            got = np.concatenate([s_new.x, s_new.z])
            worst = max(worst, float(np.max(np.abs(got - y) * kd.inv_scale)))
        s = s_new
    assert worst < model.newton_tol
