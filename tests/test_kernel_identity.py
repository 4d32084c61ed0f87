"""The Newton kernel's shortcuts are exact: a residual-only assembly, and one that reuses the
flux projection's OCP values, give the same bits as the full assembly (the step results,
and the paper reproduction's numbers, depend on it)."""

import numpy as np
import pytest

from battery_env import DFN
from battery_env.model import kernel as _k


def _states(model, n=6):
    s = model.initial_state(soc=0.5)
    out = []
    for k in range(n):
        s, _ = model.step(s, (1.5 if k % 2 else -0.7) * model.one_c, 2.0)
        out.append(s)
    return out


@pytest.mark.parametrize("name,thermal", [("paper", True), ("marquis2019", False)])
def test_residual_only_and_ocp_reuse_are_bit_identical(name, thermal):
    model = DFN(name, thermal=thermal)
    kd = model._engine.kd
    N, Ne = int(kd.dims[0]), int(kd.dims[1])
    nb = model.n - 1
    size = (2 * kd.kl + kd.ku + 1) * nb + 2 * nb + 1
    checked = 0
    for s in _states(model):
        y = np.concatenate([s.x, s.z])
        y[model.nx :] *= 1.0 + 1e-3  # off the solution: a nonzero residual
        hist = s.x_prev.copy()
        # full assembly
        R0, W0 = np.empty(model.n), np.zeros(size)
        _k.assemble(y[: model.nx], y[model.nx :], model.one_c, hist, 0.5, thermal, kd,
                    np.zeros((14, max(N, Ne))), R0, W0)  # fmt: skip
        # residual only, OCP values from the flux projection at the same point
        pu = np.full((2, Ne), np.nan)
        yp = y.copy()
        _k._project_fluxes_pu(yp, kd, np.empty(3), pu)
        assert np.isfinite(pu).all()
        Rf, Wf = np.empty(model.n), np.zeros(size)
        _k.assemble(yp[: model.nx], yp[model.nx :], model.one_c, hist, 0.5, thermal, kd,
                    np.zeros((14, max(N, Ne))), Rf, Wf)  # fmt: skip
        R1, W1 = np.empty(model.n), np.full(size, 7.0)
        _k._assemble(yp[: model.nx], yp[model.nx :], model.one_c, hist, 0.5, thermal, kd,
                     np.zeros((14, max(N, Ne))), R1, W1, False, pu)  # fmt: skip
        assert np.array_equal(Rf.view(np.int64), R1.view(np.int64))  # bit for bit
        assert (W1 == 7.0).all()  # the matrix untouched
        # and the reuse path was taken: shifted stored OCP values move the kinetic rows
        pu2 = pu.copy()
        pu2[1] += 1e-3
        R2 = np.empty(model.n)
        _k._assemble(yp[: model.nx], yp[model.nx :], model.one_c, hist, 0.5, thermal, kd,
                     np.zeros((14, max(N, Ne))), R2, W1, False, pu2)  # fmt: skip
        o_j = model.nx + N + Ne
        assert np.allclose(R2[o_j : o_j + Ne] - R1[o_j : o_j + Ne], -1e-3, rtol=0, atol=1e-9)
        assert np.abs(R0).max() > 0.0
        checked += 1
    assert checked == 6


@pytest.mark.parametrize("name,thermal", [("paper", True), ("chen2020", False)])
def test_skipping_the_final_residual_is_bit_identical(name, thermal, monkeypatch):
    """A converging full Newton step skips its residual (only the acceptance test reads it):
    the compiled step equals, bit for bit, the Python-run kernel that assembles it."""
    model = DFN(name, thermal=thermal)
    kd, eng = model._engine.kd, model._engine
    tol, max_iter, project = model.newton_tol, model.max_newton, bool(eng.project)
    nf, ni = _k.newton_work_size(kd)
    taken = []
    real_test = _k._converged_after

    def never(unorm, prev, tol):
        taken.append(real_test(unorm, prev, tol))
        return False  # always assemble the final residual and test it (the old kernel)

    s = model.initial_state(soc=0.5)
    checked = 0
    for k, h in enumerate((1.0, 1.0, 5.0, 1.0, 30.0, 60.0, 1.0, 2.0)):
        cur = (1.0 if k % 2 else -2.0) * model.one_c
        y0 = np.concatenate([s.x, s.z])
        res = []
        for compiled in (True, False):
            y, sens = y0.copy(), np.zeros(model.n)
            if compiled:
                r = _k.newton_step(y, s.x.copy(), h, cur, thermal, kd, tol, max_iter, project, sens)
            else:
                monkeypatch.setattr(_k, "_converged_after", never)
                fw, iw = np.empty(nf), np.empty(ni, dtype=np.int64)
                r = _k.newton_step_ws.py_func(
                    y, s.x.copy(), h, cur, thermal, kd, tol, max_iter, project, sens, fw, iw
                )
                monkeypatch.setattr(_k, "_converged_after", real_test)
            res.append((r, y, sens))
        (r1, y1, s1), (r2, y2, s2) = res
        assert r1 == r2 and r1[0] == 0
        assert np.array_equal(y1.view(np.int64), y2.view(np.int64))
        assert np.array_equal(s1.view(np.int64), s2.view(np.int64))
        s, _ = model.step(s, cur, h)
        checked += 1
    assert checked == 8
    assert sum(taken) >= 8  # the shortcut's test passed in every step (once each, at least)
