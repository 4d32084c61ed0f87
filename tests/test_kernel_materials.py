"""The kernel's cheap elementary functions (tanh from one exp, powers by multiplication) and
their Python twins: accurate to round-off against libm, and the twins equal to the compiled
material functions (bit for bit where the operations are IEEE-exact)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from battery_env.model import kernel
from battery_env.params import MaterialKind
from battery_env.params import materials as dualfoil
from battery_env.params.pybamm_materials import (
    exp_tanh_function,
    fast_tanh,
    power,
    power_sum_function,
)


@njit
def _tanh_array(u, out):  # pragma: no cover - compiled
    for i in range(u.size):
        out[i] = kernel.fast_tanh(u[i])


@njit
def _power_array(y, p, out):  # pragma: no cover - compiled
    for i in range(y.size):
        out[i] = kernel.power(y[i], p)


def _compiled(f, x):
    kind, coef = f.compiled
    prm = np.zeros(kernel.MAX_MAT_PARAMS)
    prm[: len(coef)] = coef
    v, d = np.empty_like(x), np.empty_like(x)
    kernel.eval_material(int(kind), prm, x, v, d)
    return v, d


def test_fast_tanh_is_tanh_to_round_off():
    u = np.concatenate([np.linspace(-30.0, 30.0, 200001), [-800.0, -1e300, 800.0, 1e300]])
    out = np.empty_like(u)
    _tanh_array(u, out)
    assert np.abs(out - np.tanh(u)).max() <= 4e-16  # absolute: the OCP fits sum the terms
    assert out[-4] == -1.0 and out[-3] == -1.0 and out[-2] == 1.0 and out[-1] == 1.0
    # the Python twin: the same formula
    np.testing.assert_allclose(fast_tanh(u), out, rtol=0, atol=1e-16)
    nan = np.empty(1)
    _tanh_array(np.array([np.nan]), nan)
    assert np.isnan(nan[0]) and np.isnan(fast_tanh(np.nan))


@pytest.mark.parametrize("p", [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 8.0, 8.5, 9.0, 1.7])
def test_power_matches_pow_and_its_twin(p):
    y = np.concatenate([[0.0], np.geomspace(1e-6, 1e3, 5001)])
    out = np.empty_like(y)
    _power_array(y, p, out)
    np.testing.assert_allclose(out, y**p, rtol=8 * np.finfo(float).eps, atol=0)
    # the twin takes the same IEEE-exact operations in the same order: the same bits
    assert np.array_equal(power(y, p).view(np.int64), out.view(np.int64))


def test_power_sum_twin_equals_the_kernel_bit_for_bit():
    # Nyman2008's conductivity (powers 3, 1.5, 1) and a diffusivity-like (2, 1, 0)
    x = np.linspace(1.0, 4000.0, 4001)
    for terms in (
        ((0.1297, 3.0), (-2.51, 1.5), (3.329, 1.0)),
        ((8.8e-11, 2.0), (-4e-10, 1.0), (4.9e-10, 0.0)),
    ):
        f = power_sum_function("p", 1e-3, terms)
        assert f.compiled[0] is MaterialKind.POWER_SUM
        v, d = _compiled(f, x)
        assert np.array_equal(f(x), v) and np.array_equal(f.deriv(x), d)
        # and within round-off of the plain formula with pow
        y = 1e-3 * x
        ref = sum(a * y**p for a, p in terms)
        np.testing.assert_allclose(v, ref, rtol=1e-14, atol=1e-14 * np.abs(ref).max())


def test_exp_tanh_twin_agrees_with_the_kernel():
    f = exp_tanh_function(
        "ocp", 0.2482, 0.0, exps=((1.9793, -39.3631, 0.0),),
        tanhs=((-0.0909, 29.8538, 0.1234), (-0.04478, 14.9159, 0.2769), (-0.0205, 30.4444, 0.6103)),
    )  # fmt: skip
    x = np.linspace(1e-6, 1.0 - 1e-6, 4001)
    v, d = _compiled(f, x)
    np.testing.assert_allclose(f(x), v, rtol=0, atol=2e-15)
    np.testing.assert_allclose(f.deriv(x), d, rtol=0, atol=2e-13)
    # and the fit itself within 1e-15 V of the libm-tanh formula
    ref = 0.2482 + 1.9793 * np.exp(-39.3631 * x)
    for a, m, b in (
        (-0.0909, 29.8538, 0.1234),
        (-0.04478, 14.9159, 0.2769),
        (-0.0205, 30.4444, 0.6103),
    ):
        ref = ref + a * np.tanh(m * (x - b))
    np.testing.assert_allclose(v, ref, rtol=0, atol=1e-15)


def test_dualfoil_fits_within_round_off_of_libm_tanh():
    # the DUALFOIL graphite fit (tanh sums through params._fits_jit) against np.tanh
    t = np.linspace(0.01, 0.9, 2001)
    ref = 0.194 + 1.5 * np.exp(-120.0 * t)
    for a, b, w in zip(dualfoil._UN_A, dualfoil._UN_B, dualfoil._UN_W, strict=True):
        ref = ref + a * np.tanh((t - b) / w)
    np.testing.assert_allclose(dualfoil.ocp_graphite(t), ref, rtol=0, atol=2e-15)


@pytest.mark.parametrize("p", [np.inf, np.nan, -1.0, 12.0])
def test_power_outside_the_fast_range_is_pow(p):
    y = np.array([0.5, 1.0, 2.0])
    out = np.empty_like(y)
    _power_array(y, p, out)
    with np.errstate(over="ignore"):
        np.testing.assert_array_equal(out, y**p)
        np.testing.assert_array_equal(power(y, p), y**p)
