"""Newton with a kept factorisation: the Newton matrix's LU reused across implicit steps.

:func:`newton_step_keep` is :func:`~battery_env.model.kernel.newton_step` (the same
assembly, banded LU, line search, flux projection, stopping test, domain checks and
current sensitivity, through the same compiled parts) with one change of policy: the
factorised Newton matrix survives the call, in the caller's ``keep`` arrays, and the next
call starts from it when its ``gam`` (the BDF coefficient the matrix was made with) is within
``gam_tol`` of the new one, as CVODE and IDA do. Within a call the matrix is refactorised
only when the contraction rate of the simplified iteration exceeds ``max_rate`` or a step
does not decrease the residual (not, as in ``newton_step``, while the update is large), and
a call that fails from a kept matrix is retried from the same guess with a fresh one. The
converged point satisfies the same stopping test, so the solution differs from
``newton_step``'s by no more than the Newton tolerance; the error-controlled long steps of
:mod:`~battery_env.model.longstep` use it (their results are held to 1 s stepping by
tests/test_long_steps.py). Closed-loop steps never do: they stay bit-identical.

:func:`newton_cond` is the same Newton with the linear algebra of a
:class:`~battery_env.model.condensed.Condensation`: the particle unknowns condensed out of
the matrix (:mod:`~battery_env.model.condensed`; :func:`newton_step_keep` is it with the full
banded matrix). With ``meta[KEEP_EARLY]`` set it also stops on a correction whose estimated
error (``rate / (1 - rate) |d|``, the first correction with the last measured rate, at
least :data:`RATE_FLOOR`, from a kept matrix or a fresh one, which contracts no slower) is
below tolerance, without the residual at
the new point (one assembly per solve less; the long steps set it). That early stop's test
takes the pore-wall fluxes (the last ``Ne`` unknowns) to ``meta[KEEP_JTOL]`` times the
tolerance (the long steps' checked steps: 10, :data:`~battery_env.model.longstep.FLUX_TOL_FACTOR`;
0 or 1: every unknown to the tolerance): they dominate the scaled corrections (on chen2020's
1C discharge the largest scaled correction is a flux in 95 % of the iterations) but are
algebraic unknowns that neither the long steps' error test nor the terminal voltage reads.
:func:`checked_step` (predictor, step, error norm) and :func:`bdf_step_call` (a step of
``DFN._bdf_step``) are the long steps' entry points.

``meta`` holds, at the ``KEEP_*`` positions: whether ``keep`` holds a factorisation, its
``gam`` and bordered-system denominator, running counts of factorisations, iterations and
residual assemblies (for profiles), the last contraction rate, the early-stop switch and the
early stop's flux tolerance factor.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import condensed as _cd
from .condensed import Condensation
from .kernel import (
    FULL_NEWTON_ABOVE,
    KernelData,
    _assemble_band,
    _project_fluxes_pu,
    _residual_norm,
    bdf_guess,
    converged_domain,
    current_rhs,
)

#: positions in ``meta``
KEEP_VALID, KEEP_GAM, KEEP_DEN, KEEP_NFAC, KEEP_NITER, KEEP_NRES, KEEP_NCALL = range(7)
#: the last contraction rate measured with the kept matrix, and the early-stop switch
KEEP_RATE, KEEP_EARLY = 7, 8
#: with early stops: the stopping test's tolerance on the pore-wall fluxes is this multiple
#: of the other unknowns' (0 or 1: the same; ``inf``: fluxes not tested; see
#: :func:`newton_cond`)
KEEP_JTOL = 9
#: the first correction (from a kept matrix, or a fresh one: before, only a kept one's) is
#: taken as converged when its error estimated with the last contraction rate measured, at
#: least this, is below tolerance (a rate measured near convergence of a full Newton is far
#: below the simplified iteration's; a fresh matrix's first correction is a full Newton
#: step, measured contracting by 0.001-0.02 on chen2020's 1C discharge)
RATE_FLOOR = 0.1
KEEP_META = 10
#: defaults: reuse a matrix while ``|gam / gam_f - 1| <= GAM_TOL``; refactorise when the
#: simplified iteration contracts slower than ``MAX_RATE`` per iteration
GAM_TOL = 0.3
MAX_RATE = 0.3
#: refactorise while the scaled update exceeds this (``newton_step`` uses 1e-3)
FAR = np.inf


def keep_arrays(
    kd: KernelData, cond: Condensation | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty ``(keep, ikeep, meta)`` for a model's :class:`KernelData` (no matrix kept yet):
    for the full banded matrix, or its condensed form with ``cond``
    (:func:`~battery_env.model.condensed.build`)."""
    nf, ni = _cd.storage(kd, _cd.band_only() if cond is None else cond)
    return np.empty(nf), np.zeros(ni, dtype=np.int64), np.zeros(KEEP_META)


@njit(cache=True, error_model="numpy")
def _no_condensation():  # pragma: no cover - compiled
    """:func:`~battery_env.model.condensed.band_only`, compiled."""
    e = np.zeros(0, dtype=np.int64)
    return Condensation(np.zeros(5, dtype=np.int64), e, e, e, e, e, e)


@njit(cache=True, error_model="numpy")
def _refactor_after_keep(lam, unorm, prev, tol, max_rate, far):  # pragma: no cover - compiled
    """Whether :func:`_attempt` refactorises after accepting a step (its decisions, in order)."""
    if lam < 1.0:
        return True
    if unorm < tol:
        return False
    if prev > 0.0:
        rate = unorm / prev
        if rate < 1.0 and rate / (1.0 - rate) * unorm < tol:
            return False
        if rate > max_rate:
            return True
    return unorm > far


@njit(cache=True, error_model="numpy")
def _attempt(
    y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, reuse,
    max_rate, far, cond,
):  # fmt: skip  # pragma: no cover - compiled
    """One Newton solve (see the module docstring); ``reuse``: start from the kept matrix;
    ``cond``: the linear algebra (:mod:`~battery_env.model.condensed`)."""
    dims, res_scale, inv_scale = kd.dims, kd.res_scale, kd.inv_scale
    N, Ne, nr = dims[0], dims[1], dims[3]
    nx = N + Ne * nr + 1
    n = y.size
    nb = n - 1
    L = 2 * kd.kl + kd.ku + 1
    size = L * nb + 2 * nb + 1  # the assembled (full banded) matrix
    condensed = cond.sizes[0] > 0
    # the particle matrices' bandwidth, checked by condensed.build (the same bits, faster)
    kb = cond.sizes[_cd.C_KB] if condensed else -1
    fsize = keep.size  # the factorisation
    R = np.empty(n)
    W = np.empty(size)
    Rt = np.empty(n)
    Wt = np.empty(size)
    Wf = np.empty(size if not condensed else fsize)
    ipiv = np.empty(ikeep.size, dtype=np.int64)
    rb = np.empty(nb)
    tp = np.empty(Ne * nr)
    d = np.empty(n)
    yt = np.empty(n)
    mw = np.zeros((14, max(N, Ne)))
    tmp3 = np.empty(3)
    pu = np.full((2, Ne if project else 0), np.nan)
    meta[KEEP_NCALL] += 1.0
    early = meta[KEEP_EARLY] > 0.0 and not project
    # the early stop's convergence norm: the flux unknowns (the last Ne) weighted by jw
    jw = 1.0 / meta[KEEP_JTOL] if meta[KEEP_JTOL] > 1.0 else 1.0
    j0 = n - Ne
    rate_now = -1.0

    def assemble_at(yy, RR, WW, jac):
        meta[KEEP_NRES] += 1.0
        _assemble_band(yy[:nx], yy[nx:], I, hist, gam, thermal, kd, mw, RR, WW, jac, pu, kb)
        return _residual_norm(RR, res_scale)

    rnorm = assemble_at(y, R, W, not reuse)
    wvalid = not reuse
    if not np.isfinite(rnorm):
        return 2, 0, -1, 0.0
    den = 1.0
    refactor = True
    if reuse:
        for k in range(fsize):
            Wf[k] = keep[k]
        for k in range(ipiv.size):
            ipiv[k] = ikeep[k]
        den = meta[KEEP_DEN]
        refactor = False
    refreshed = False
    prev = -1.0
    prev_c = -1.0
    status = 4
    its = max_iter
    for it in range(max_iter):
        fresh = refactor
        if refactor:
            if not wvalid:
                assemble_at(y, Rt, W, True)
            if not condensed:  # the banded LU works in place
                W, Wf = Wf, W
                wvalid = False
            meta[KEEP_NFAC] += 1.0
            fst, den = _cd.factor(W, Wf, ipiv, kd, cond, thermal)
            if fst != 0:
                return 1, it, -1, 0.0
            refactor = False
            refreshed = True
            prev = -1.0
            prev_c = -1.0
        _cd.solve(Wf, ipiv, den, kd, cond, thermal, R, d, rb, tp)
        unorm = 0.0
        cnorm = 0.0
        for k in range(n):
            if not np.isfinite(d[k]):
                return 2, it, -1, 0.0
            a = abs(d[k]) * inv_scale[k]
            if a > unorm:
                unorm = a
            if k >= j0:
                a *= jw
            if a > cnorm:
                cnorm = a
        if early:  # stop on the correction, without the residual at the new point
            r = cnorm / prev_c if prev_c > 0.0 else -1.0
            if it == 0 and meta[KEEP_RATE] > 0.0:  # the last rate measured (a kept matrix's
                r = max(meta[KEEP_RATE], RATE_FLOOR)  # or a fresh one, no worse than it)
            if cnorm < tol or (r > 0.0 and r < 1.0 and r / (1.0 - r) * cnorm < tol):
                for k in range(n):
                    y[k] -= d[k]
                rate_now = r
                status = 0
                its = it + 1
                break
        lam = 1.0
        accepted = False
        need = True
        rt = rnorm
        for _ls in range(12):
            for k in range(n):
                yt[k] = y[k] - lam * d[k]
            if project:
                _project_fluxes_pu(yt, kd, tmp3, pu)
                unorm = 0.0
                for k in range(n):
                    a = abs(yt[k] - y[k]) * inv_scale[k]
                    if a > unorm:
                        unorm = a
            need = _refactor_after_keep(lam, unorm, prev, tol, max_rate, far) and it + 1 < max_iter
            rt = assemble_at(yt, Rt, Wt, need)
            if rt <= rnorm or rt < 1e-9:
                accepted = True
                break
            if not fresh:
                break
            lam *= 0.5
        if not accepted:
            if fresh:
                return 3, it + 1, -1, 0.0
            refactor = True  # a kept or stale matrix: refactorise at the same point
            continue
        for k in range(n):
            y[k] = yt[k]
        R, Rt = Rt, R
        if need:
            W, Wt = Wt, W
        wvalid = need
        rnorm = rt
        if lam < 1.0:
            refactor = True
            continue
        if unorm < tol:
            status = 0
            its = it + 1
            break
        if prev > 0.0:
            rate = unorm / prev
            if rate < 1.0 and rate / (1.0 - rate) * unorm < tol:
                rate_now = rate
                status = 0
                its = it + 1
                break
            if rate > max_rate:
                refactor = True
        if unorm > far:
            refactor = True
        prev = unorm
        prev_c = cnorm
    meta[KEEP_NITER] += its
    if status != 0:
        return status, its, -1, 0.0
    if rate_now > 0.0:
        meta[KEEP_RATE] = rate_now
    dst, idx, val = converged_domain(y, kd)
    if dst != 0:
        return dst, its, idx, val
    # sensitivity dy/dI = -J^-1 dR/dI, as newton_step computes it (an empty sens: not wanted)
    if sens.size == n:
        current_rhs(y, I, gam, thermal, kd, d)
        _cd.solve(Wf, ipiv, den, kd, cond, thermal, d, sens, rb, tp)
    if refreshed:  # keep the newest factorisation for the next call
        for k in range(fsize):
            keep[k] = Wf[k]
        for k in range(ipiv.size):
            ikeep[k] = ipiv[k]
        meta[KEEP_GAM] = gam
        meta[KEEP_DEN] = den
        meta[KEEP_VALID] = 1.0
    return 0, its, -1, 0.0


@njit(cache=True, error_model="numpy")
def newton_cond(
    y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, gam_tol,
    max_rate, far, cond,
):  # fmt: skip  # pragma: no cover - compiled
    """:func:`newton_step_keep` with the linear algebra of ``cond``
    (:mod:`~battery_env.model.condensed`; the keep arrays from :func:`keep_arrays` with the
    same ``cond``). An empty ``sens`` skips the current sensitivity (one solve less)."""
    n = y.size
    if not _cd.fits(kd, cond, keep, ikeep):
        return 7, 0, -1, 0.0
    if meta.size < KEEP_META or (sens.size != n and sens.size != 0) or kd.bpos.size != n:
        return 7, 0, -1, 0.0
    reuse = meta[KEEP_VALID] > 0.0 and abs(gam / meta[KEEP_GAM] - 1.0) <= gam_tol
    y0 = y.copy()
    r = _attempt(
        y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, reuse,
        max_rate, far, cond,
    )  # fmt: skip
    if r[0] == 0 or not reuse:
        return r
    meta[KEEP_VALID] = 0.0  # the kept matrix failed: once more with a fresh one
    for k in range(n):
        y[k] = y0[k]
    return _attempt(
        y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, False,
        max_rate, far, cond,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def newton_step_keep(
    y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, gam_tol,
    max_rate, far,
):  # fmt: skip  # pragma: no cover - compiled
    """:func:`~battery_env.model.kernel.newton_step` with the factorisation kept in
    ``keep``/``ikeep``/``meta`` across calls (module docstring); same return values.

    The full banded matrix (keep arrays from :func:`keep_arrays` without ``cond``); sizes are
    checked.
    """
    return newton_cond(
        y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, gam_tol,
        max_rate, far, _no_condensation(),
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def newton_keep_call(
    y, hist, gam, I, thermal, tol, max_iter, project, sens, keep, ikeep, meta, gam_tol,
    max_rate, far, *kd,
):  # fmt: skip
    """:func:`newton_step_keep` with the :class:`KernelData` fields as trailing arguments."""
    return newton_step_keep(
        y, hist, gam, I, thermal, KernelData(*kd), tol, max_iter, project, sens, keep, ikeep,
        meta, gam_tol, max_rate, far,
    )  # fmt: skip


#: the closed-loop condensed Newton refactorises when the simplified iteration contracts
#: slower than this (as :func:`~battery_env.model.kernel.newton_step`)
CLOSED_LOOP_MAX_RATE = 0.1


@njit(cache=True, error_model="numpy")
def newton_step_cond(
    y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, cond
):  # pragma: no cover - compiled
    """A closed-loop step's Newton on the condensed matrix: :func:`newton_cond` from a fresh
    factorisation with :func:`~battery_env.model.kernel.newton_step`'s policy (refactorise
    while the scaled update exceeds ``FULL_NEWTON_ABOVE`` or the contraction rate exceeds
    :data:`CLOSED_LOOP_MAX_RATE`) and the early stop on the correction, every unknown to the
    tolerance. ``keep``/``ikeep``/``meta`` are scratch (:func:`keep_arrays` with ``cond``):
    ``meta`` is cleared first, so nothing of an earlier call is read and the result depends
    on the arguments alone. Same return values as ``newton_step``; the solution differs from
    its by no more than the Newton tolerance (``DFN.step`` uses it on models without the flux
    projection, see :class:`~battery_env.model.compiled.CompiledEngine`).
    """
    for k in range(meta.size):
        meta[k] = 0.0
    if meta.size < KEEP_META:
        return 7, 0, -1, 0.0
    meta[KEEP_EARLY] = 1.0
    meta[KEEP_JTOL] = 1.0
    return newton_cond(
        y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta, 0.0,
        CLOSED_LOOP_MAX_RATE, FULL_NEWTON_ABOVE, cond,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def newton_cond_call(
    y, hist, gam, I, thermal, tol, max_iter, project, sens, keep, ikeep, meta, c_sizes,
    c_rfull, c_ry, c_p0, c_py, c_jb, c_jr, *kd,
):  # fmt: skip
    """:func:`newton_step_cond` with the :class:`~battery_env.model.condensed.Condensation`
    and :class:`KernelData` fields as separate arguments (typed far faster than tuples)."""
    cond = Condensation(c_sizes, c_rfull, c_ry, c_p0, c_py, c_jb, c_jr)
    return newton_step_cond(
        y, hist, gam, I, thermal, KernelData(*kd), tol, max_iter, project, sens, keep, ikeep,
        meta, cond,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def step_sensitivity(x, z, I, h, thermal, kd, cond, sens):  # pragma: no cover - compiled
    """``sens = dy/dI = -J^-1 dR/dI`` of a backward-Euler step of length ``h`` from the
    state ``[x; z]`` at its own current ``I`` (the Jacobian at the state itself, with the
    linear algebra of ``cond``): the predictor a state without history or sensitivity
    lacks, for a first step after a current change (a state at rest is that step's solution
    at ``I``). Returns 0, or a nonzero status when the matrix is singular or the result is
    not finite."""
    nx, nz = x.size, z.size
    n = nx + nz
    dims = kd.dims
    N, Ne, nr = dims[0], dims[1], dims[3]
    if n != kd.bpos.size or sens.size != n or nx != N + Ne * nr + 1:
        return 7
    nb = n - 1
    L = 2 * kd.kl + kd.ku + 1
    size = L * nb + 2 * nb + 1
    condensed = cond.sizes[0] > 0
    kb = cond.sizes[_cd.C_KB] if condensed else -1
    nf, ni = _cd._storage(kd.kl, kd.ku, n, cond.sizes, cond.p0.size)
    y = np.empty(n)
    for k in range(nx):
        y[k] = x[k]
    for k in range(nz):
        y[nx + k] = z[k]
    W = np.empty(size)
    R = np.empty(n)
    mw = np.zeros((14, max(N, Ne)))
    _assemble_band(x, z, I, x, h, thermal, kd, mw, R, W, True, np.empty((2, 0)), kb)
    F = np.empty(nf) if condensed else W  # the banded LU works in place
    ipiv = np.empty(ni, dtype=np.int64)
    st, den = _cd.factor(W, F, ipiv, kd, cond, thermal)
    if st != 0:
        return 1
    d = np.empty(n)
    current_rhs(y, I, h, thermal, kd, d)
    _cd.solve(F, ipiv, den, kd, cond, thermal, d, sens, np.empty(nb), np.empty(Ne * nr))
    for k in range(n):
        if not np.isfinite(sens[k]):
            return 2
    return 0


@njit(cache=True, error_model="numpy", nogil=True)
def step_sensitivity_call(
    x, z, I, h, thermal, sens, c_sizes, c_rfull, c_ry, c_p0, c_py, c_jb, c_jr, *kd
):  # pragma: no cover - compiled
    """:func:`step_sensitivity` with the condensation and kernel data as separate arguments."""
    cond = Condensation(c_sizes, c_rfull, c_ry, c_p0, c_py, c_jb, c_jr)
    return step_sensitivity(x, z, I, h, thermal, KernelData(*kd), cond, sens)


@njit(cache=True, error_model="numpy")
def _lagrange(t, ts, k, p0, p1, p2, out):  # pragma: no cover - compiled
    """Extrapolation of the last ``k`` (1 to 3) points ``(ts[i], p_i)`` to ``t`` into ``out``
    (the formula of :func:`~battery_env.model.longstep._predict`; ``k = 1``: ``p0``)."""
    if k >= 3:
        t0, t1, t2 = ts[0], ts[1], ts[2]
        l0 = (t - t1) * (t - t2) / ((t0 - t1) * (t0 - t2))
        l1 = (t - t0) * (t - t2) / ((t1 - t0) * (t1 - t2))
        l2 = (t - t0) * (t - t1) / ((t2 - t0) * (t2 - t1))
        for i in range(out.size):
            out[i] = l0 * p0[i] + l1 * p1[i] + l2 * p2[i]
    elif k == 2:
        t0, t1 = ts[0], ts[1]
        w = (t - t0) / (t1 - t0)
        for i in range(out.size):
            out[i] = (1.0 - w) * p0[i] + w * p1[i]
    else:
        for i in range(out.size):
            out[i] = p0[i]


@njit(cache=True, error_model="numpy")
def bdf_coefficients(h, dt_prev):  # pragma: no cover - compiled
    """``(a1, a2, omega, gam)`` of a step of length ``h`` after one of ``dt_prev`` (``<= 0``:
    no history): variable-step BDF2 while ``omega = h / dt_prev <= 2.4``, else backward Euler
    (``1, 0, 0, h``), as :meth:`DFN._bdf_step <battery_env.model.dfn.DFN._bdf_step>`."""
    if dt_prev > 0.0:
        omega = h / dt_prev
        if omega <= 2.4:
            a1 = (1 + omega) ** 2 / (1 + 2 * omega)
            a2 = omega**2 / (1 + 2 * omega)
            return a1, a2, omega, h * (1 + omega) / (1 + 2 * omega)
    return 1.0, 0.0, 0.0, h


@njit(cache=True, error_model="numpy", nogil=True)
def bdf_step_call(
    xn, xp, z, zp, sens_in, dt_prev, same_current, dI, h, I, thermal, tol, max_iter,
    project, keep, ikeep, meta, gam_tol, max_rate, far, y, sens, cond, *kd,
):  # fmt: skip
    """A BDF step of :meth:`DFN._bdf_step <battery_env.model.dfn.DFN._bdf_step>` (its
    coefficients, history and guess, :func:`~battery_env.model.kernel.bdf_guess`) solved by
    :func:`newton_cond`; ``y``, ``sens`` get the solution and its current sensitivity.
    ``xp``/``zp``: the state's history (its ``x``/``z`` without one), ``dt_prev`` 0 then;
    ``same_current``: z is extrapolated too; ``dI``: the current change the guess adds
    ``sens_in dI`` for (0: none). Returns :func:`newton_cond`'s values."""
    a1, a2, omega, gam = bdf_coefficients(h, dt_prev)
    hist = np.empty(xn.size)
    if not bdf_guess(xn, xp, z, zp, sens_in, a1, a2, omega, same_current and omega > 0.0,
                     dI, y, hist):  # fmt: skip
        return 7, 0, -1, 0.0
    return newton_cond(
        y, hist, gam, I, thermal, KernelData(*kd), tol, max_iter, project, sens, keep, ikeep,
        meta, gam_tol, max_rate, far, cond,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def checked_step(
    tx, kx, X0, X1, X2, tz, kz, Z0, Z1, Z2, t_new, xn, xp, dt_prev, h, I, thermal, kd, tol,
    max_iter, project, keep, ikeep, meta, gam_tol, max_rate, far, m_ptr, m_idx, m_val, y,
    sens, xpred, cond, iv0, iv1, v_scale,
):  # fmt: skip  # pragma: no cover - compiled
    """One error-checked internal step of a long step (:mod:`~battery_env.model.longstep`)
    in one call: the predictor, the BDF2 step from it (Newton with the kept factorisation,
    without the flux projection first, then with it when ``project``) and the error norm.

    ``tx``/``X0..X2`` (``kx`` points) and ``tz``/``Z0..Z2`` (``kz``) are the accepted points
    the predictor extrapolates, oldest first; ``xn``, ``xp``, ``dt_prev`` the BDF history.
    On return ``y`` holds ``[x; z]``, ``sens`` its current sensitivity and ``xpred`` the
    predicted ``x``. Returns ``(status, index, value, norm)``: the Newton status (0: solved;
    a domain status 5/6 is not retried with the projection) and ``max |M (x - xpred)|``,
    ``M`` the error-norm rows in CSR form (``m_ptr``, ``m_idx``, ``m_val``), and, when ``z``
    is predicted from at least two points (``kz >= 2``), the terminal voltage's row
    ``v_scale |(z - z_pred)[iv1] - (z - z_pred)[iv0]|`` (the voltage is ``z[iv1] - z[iv0]``
    plus a term of the current; ``v_scale = 0``: no voltage row).
    """
    nx = xn.size
    nz = y.size - nx
    a1, a2, _omega, gam = bdf_coefficients(h, dt_prev)
    hist = np.empty(nx)
    for i in range(nx):
        hist[i] = a1 * xn[i] - a2 * xp[i]
    _lagrange(t_new, tx, kx, X0, X1, X2, xpred)
    zg = np.empty(nz)
    _lagrange(t_new, tz, kz, Z0, Z1, Z2, zg)
    passes = 2 if project else 1
    st, idx, val = 4, -1, 0.0
    for p in range(passes):
        for i in range(nx):
            y[i] = xpred[i]
        for i in range(nz):
            y[nx + i] = zg[i]
        st, _its, idx, val = newton_cond(
            y, hist, gam, I, thermal, kd, tol, max_iter, p == 1, sens, keep, ikeep, meta,
            gam_tol, max_rate, far, cond,
        )  # fmt: skip
        if st == 0 or st == 5 or st == 6 or st == 7:
            break
    if st != 0:
        return st, idx, val, np.inf
    norm = 0.0
    for r in range(m_ptr.size - 1):
        acc = 0.0
        for q in range(m_ptr[r], m_ptr[r + 1]):
            c = m_idx[q]
            acc += m_val[q] * (y[c] - xpred[c])
        if abs(acc) > norm:
            norm = abs(acc)
    if kz >= 2 and v_scale > 0.0:
        dv = v_scale * abs((y[nx + iv1] - zg[iv1]) - (y[nx + iv0] - zg[iv0]))
        if dv > norm:
            norm = dv
    return 0, -1, 0.0, norm


@njit(cache=True, error_model="numpy", nogil=True)
def checked_step_call(
    tx, kx, X0, X1, X2, tz, kz, Z0, Z1, Z2, t_new, xn, xp, dt_prev, h, I, thermal, tol,
    max_iter, project, keep, ikeep, meta, gam_tol, max_rate, far, m_ptr, m_idx, m_val, y,
    sens, xpred, cond, iv0, iv1, v_scale, *kd,
):  # fmt: skip
    """:func:`checked_step` with the :class:`KernelData` fields as trailing arguments."""
    return checked_step(
        tx, kx, X0, X1, X2, tz, kz, Z0, Z1, Z2, t_new, xn, xp, dt_prev, h, I, thermal,
        KernelData(*kd), tol, max_iter, project, keep, ikeep, meta, gam_tol, max_rate, far,
        m_ptr, m_idx, m_val, y, sens, xpred, cond, iv0, iv1, v_scale,
    )  # fmt: skip
