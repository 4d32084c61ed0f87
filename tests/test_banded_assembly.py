"""The step assembly over the particle matrices' nonzero band (kernel._assemble_band): the
finite-volume particle matrices are tridiagonal, and taking only their nonzero entries (in
their order) gives the residual and the Newton matrix of the dense loops bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from battery_env import DFN
from battery_env.model import condensed as _cd
from battery_env.model import kernel as _k


def _assembled(m: DFN, kb: int, jac: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Residual and banded work array of a 60 s BDF step from a 3-step history, at ``kb``."""
    kd = m._engine.kd
    s = m.initial_state(soc=0.6)
    for _ in range(3):
        s, _ = m.step(s, m.one_c, 1.0)
    y = np.concatenate([2 * s.x - s.x_prev, s.z])
    hist, gam = 1.5 * s.x - 0.5 * s.x_prev, 40.0
    nb = m.n - 1
    W = np.full((2 * kd.kl + kd.ku + 1) * nb + 2 * nb + 1, np.nan)
    R = np.empty(m.n)
    mw = np.zeros((14, max(m.layout.N, m.layout.Ne)))
    pu = np.empty((2, 0))
    _k._assemble_band(
        y[: m.nx], y[m.nx :], m.one_c, hist, gam, m.thermal, kd, mw, R, W, jac, pu, kb
    )
    return R, W


@pytest.mark.parametrize("thermal", [False, True])
def test_banded_assembly_has_the_bits_of_the_dense_one(thermal):
    """chen2020 (12 finite-volume shells): A0 is tridiagonal (condensed.build finds
    half-bandwidth 1); the assembly with kb = 1 and with the band unknown (kb = -1, exact
    zeros skipped) gives the same residual and matrix bit for bit, and its particle rows
    equal ``x - hist - gam (D_s A0 x + B0 j)`` from NumPy's dense product to 1e-12."""
    m = DFN("chen2020", thermal=thermal)
    lay = m.layout
    A0 = np.asarray(lay.A0_e)
    assert np.all(np.triu(A0, 2) == 0.0) and np.all(np.tril(A0, -2) == 0.0)
    assert np.count_nonzero(A0) == lay.Ne * (3 * lay.nr - 2)
    kb = int(_cd.build(lay).sizes[_cd.C_KB])
    assert kb == 1
    R1, W1 = _assembled(m, kb)
    R0, W0 = _assembled(m, -1)
    assert np.array_equal(R1.view(np.int64), R0.view(np.int64))
    assert np.array_equal(W1.view(np.int64), W0.view(np.int64))
    Rr, Wr = _assembled(m, kb, jac=False)  # residual only: the same bits, W untouched
    assert np.array_equal(Rr.view(np.int64), R0.view(np.int64)) and np.all(np.isnan(Wr))
    # the particle rows against the dense product (isothermal: T = T_ref, D_s = D_s,ref)
    if not thermal:
        kd = m._engine.kd
        s = m.initial_state(soc=0.6)
        for _ in range(3):
            s, _ = m.step(s, m.one_c, 1.0)
        x = 2 * s.x - s.x_prev
        z = s.z
        hist, gam = 1.5 * s.x - 0.5 * s.x_prev, 40.0
        iP, ij = np.asarray(lay.i_P), np.asarray(lay.i_j) - m.nx
        Ds = np.where(np.asarray(lay.is_n) == 1, kd.Ds_ref[0], kd.Ds_ref[1])
        P = x[iP]  # (Ne, nr)
        f = Ds[:, None] * np.einsum("eab,eb->ea", A0, P) + np.asarray(lay.B0_e) * z[ij][:, None]
        ref = P - hist[iP] - gam * f
        scale = np.max(np.abs(P))
        assert np.max(np.abs(R1[iP] - ref)) < 1e-12 * scale
