"""Compiled tanh sums behind the DUALFOIL fits (value and two derivatives in one pass)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def tanh_sum3(t, a, b, m, out_v, out_d1, out_d2):  # pragma: no cover - compiled
    """sum_i a_i tanh(b_i + m_i t) and its first two derivatives, written into the outputs."""
    for k in range(t.size):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(a.size):
            # tanh as the compiled engine takes it (battery_env.model.kernel.fast_tanh)
            th = 1.0 - 2.0 / (np.exp(2.0 * (b[i] + m[i] * t[k])) + 1.0)
            se = 1.0 - th * th
            s0 += a[i] * th
            s1 += a[i] * m[i] * se
            s2 += -2.0 * a[i] * m[i] * m[i] * th * se
        out_v[k] = s0
        out_d1[k] = s1
        out_d2[k] = s2
