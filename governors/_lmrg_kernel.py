"""Compiled core of the LMRG prediction: eliminate z, then the exponential's action.

The LMRG needs ``x(t_j) = [I 0 0] e^{M t_j} v`` for two vectors ``v`` and a handful of
times ``t_j`` (the checked control steps), where ``M = [[A, B, c], [0, 0, 0], [0, 0, 0]]``
is the augmented matrix of the eliminated linear model. Forming ``e^{M dt}`` densely
(``scipy.linalg.expm``: eight 88 x 88 products, a solve and four squarings) costs about
1.4 ms; only its action on two vectors is needed, and ``M`` has a real, dissipative
spectrum in ``[-rho, 0]`` (electrolyte and solid diffusion, ``rho ~ 45 /s`` for the paper
cell). On such a spectrum the Chebyshev expansion of the exponential converges
super-exponentially: with ``M = mid I + alpha Mh``, ``mid = (a + b) / 2``,
``alpha = (b - a) / 2``,

    e^{M t} v = e^{b t} sum_k' 2 ive_k(alpha t) T_k(Mh) v      (the k = 0 term halved)

with ``ive_k(x) = I_k(x) e^{-x}`` the scaled modified Bessel functions. The vectors
``T_k(Mh) v`` come from the three-term recurrence (one 88 x 2 product each) and serve every
``t_j`` at once; about ``sqrt(2 alpha t ln(1 / tol))`` terms are needed (~90 for 5 s).

Error control is a posteriori: the recurrence stops when the next coefficient times the
largest ``|T_k(Mh) v|`` seen so far (the growth of the series terms, which stays O(1) while
the spectrum lies in ``[a, b]`` and grows geometrically otherwise) falls below ``tol``. If
that does not happen within ``k_max`` terms, or anything is not finite, the kernel reports
failure and the caller falls back to the dense exponential. ``rho`` is a rigorous bound: the
1-norm of the diagonally balanced ``A`` (any induced norm bounds the spectral radius).
"""

from __future__ import annotations

import math
import sys

import llvmlite.binding as _llvm
import numpy as np
from numba import njit, prange
from numba import types as _nbtypes
from numba.extending import get_cython_function_address
from scipy.linalg import lapack as _lapack

from battery_env.model import kernel as _mk
from battery_env.model.kernel_batch import _cell_kd, _cell_od, _renamed

__all__ = [
    "eliminate",
    "balance",
    "scaled_norm",
    "bessel_ive_series",
    "chebyshev_action",
    "announce_compilation",
    "lapack_matches",
    "batch_predict",
    "batch_predict_serial",
    "batch_action",
    "batch_action_serial",
    "OL_STATIC",
    "OL_FACE",
    "OL_CE_X0",
    "OL_CE_XL",
    "OL_ETA_SR",
    "BP_OK",
    "BP_MODEL_ERROR",
    "BP_NO_CONVERGENCE",
]


def eliminate(A11, A12, A21, A22, B1, B2, f0, g0, Cx, Cz, D, y0, drift: bool, dt: float):
    """The eliminated model ``x' = A x + B I + c``, augmented and scaled by ``dt``.

    Returns ``M`` (``(nx + 2)^2``: ``[[A, B, c], 0, 0] * dt``) and the output map
    ``y = e + Ceff dx + Deff dI`` with ``Ceff = Cx - Cz A22^-1 A21``, ``Deff = D -
    Cz A22^-1 B2``, ``e = y0 - Cz A22^-1 g0`` (``g0``, ``c`` only with ``drift``).

    Only the rows of ``X = A22^-1 [A21, B2, g0]`` that ``A12`` and ``Cz`` touch are formed
    (28 of 65 for the paper cell: the fluxes, the heat row's potentials, the output
    potentials), as ``X[sel] = W^T [A21, B2, g0]`` with ``A22^T W = E_sel``: a third of the
    flops of the full solve. LAPACK does the solve (numba's ``np.linalg.solve`` would cost
    ~10 s of compilation on a fresh machine), a compiled loop the sparse products. Raises
    ``LinAlgError`` for a singular ``A22``; non-finite input gives non-finite output.
    """
    nx = A11.shape[0]
    nz = A22.shape[0]
    sel = np.flatnonzero((A12 != 0.0).any(axis=0) | (Cz != 0.0).any(axis=0))
    lu, piv, info = _lapack.dgetrf(A22)
    if info != 0:
        raise np.linalg.LinAlgError(f"A22 is singular (dgetrf info {info})")
    E = np.zeros((nz, sel.size))
    E[sel, np.arange(sel.size)] = 1.0
    W, info = _lapack.dgetrs(lu, piv, E, trans=1)
    rhs = np.empty((nz, nx + 2))
    rhs[:, :nx] = A21
    rhs[:, nx] = B2
    rhs[:, nx + 1] = g0 if drift else 0.0
    Xs = np.ascontiguousarray(W.T @ rhs)  # (n_sel, nx + 2)
    return _assemble_eliminated(A11, A12, Xs, sel, B1, f0, Cx, Cz, D, y0, bool(drift), dt)


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _row_times(A, i, sel, Xs, acc):  # pragma: no cover - compiled
    """``acc = A[i, sel] @ Xs``, skipping the structural zeros of ``A``."""
    acc[:] = 0.0
    for q in range(sel.size):
        a = A[i, sel[q]]
        if a != 0.0:
            for j in range(acc.size):
                acc[j] += a * Xs[q, j]


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _assemble_eliminated(A11, A12, Xs, sel, B1, f0, Cx, Cz, D, y0, drift, dt):  # pragma: no cover
    """``M``, ``Ceff``, ``Deff``, ``e`` of :func:`eliminate` from ``Xs = X[sel]``."""
    nx = A11.shape[0]
    nr = Cx.shape[0]
    w = nx + 2
    M = np.zeros((w, w))
    acc = np.empty(w)
    for i in range(nx):
        _row_times(A12, i, sel, Xs, acc)  # row i of A12 X
        for j in range(nx):
            M[i, j] = (A11[i, j] - acc[j]) * dt
        M[i, nx] = (B1[i] - acc[nx]) * dt
        if drift:
            M[i, nx + 1] = (f0[i] - acc[nx + 1]) * dt
    Ceff = np.empty((nr, nx))
    Deff = np.empty(nr)
    e = np.empty(nr)
    for r in range(nr):
        _row_times(Cz, r, sel, Xs, acc)  # row r of Cz X
        for j in range(nx):
            Ceff[r, j] = Cx[r, j] - acc[j]
        Deff[r] = D[r] - acc[nx]
        e[r] = y0[r] - acc[nx + 1]
    return M, Ceff, Deff, e


@njit(cache=True, error_model="numpy")
def balance(A, n):  # pragma: no cover - compiled
    """Parlett-Reinsch diagonal balancing of the leading ``n x n`` block of ``A``.

    Returns ``d`` (powers of two) such that ``D^-1 A D`` has comparable row and column norms.
    """
    d = np.ones(n)
    for _sweep in range(30):
        done = True
        for i in range(n):
            c = 0.0
            r = 0.0
            for j in range(n):
                if j != i:
                    c += abs(A[j, i]) * d[i] / d[j]  # column i of D^-1 A D
                    r += abs(A[i, j]) * d[j] / d[i]  # row i
            if c == 0.0 or r == 0.0:
                continue
            f = 1.0
            s = c + r
            while c < r / 2.0:
                c *= 2.0
                r /= 2.0
                f *= 2.0
            while c >= r * 2.0:
                c /= 2.0
                r *= 2.0
                f /= 2.0
            if c + r < 0.95 * s:
                done = False
                d[i] *= f
        if done:
            break
    return d


@njit(cache=True, error_model="numpy")
def scaled_norm(A, n, d):  # pragma: no cover - compiled
    """``||D^-1 A D||_1`` of the leading ``n x n`` block: a bound on its spectral radius
    for any positive ``d`` (an induced norm of a similar matrix)."""
    best = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            col += abs(A[i, j]) / d[i]
        col *= d[j]
        if not col <= best:  # also propagates NaN
            best = col
    return best


@njit(cache=True, error_model="numpy")
def bessel_ive_series(x, kmax, out):  # pragma: no cover - compiled
    """``out[k] = I_k(x) e^-x`` for ``k = 0..kmax`` (``x >= 0``), by Miller's recurrence.

    Backward recurrence ``I_{k-1} = I_{k+1} + (2k / x) I_k`` from well above ``kmax`` (stable
    for the decaying solution), normalised with ``e^x = I_0 + 2 sum_k I_k``.
    """
    if x == 0.0:
        out[:] = 0.0
        out[0] = 1.0
        return
    start = kmax + 20 + int(math.sqrt(40.0 * (x + 1.0)))
    vals = np.zeros(start + 2)
    vals[start] = 1e-300
    total = 0.0
    for k in range(start, 0, -1):
        vals[k - 1] = vals[k + 1] + (2.0 * k / x) * vals[k]
        if vals[k - 1] > 1e250:  # rescale; only ratios matter
            for q in range(k - 1, start + 1):
                vals[q] *= 1e-250
    total = vals[0]
    for k in range(1, start + 1):
        total += 2.0 * vals[k]
    for k in range(kmax + 1):
        out[k] = vals[k] / total


@njit(cache=True, error_model="numpy")
def chebyshev_action(M, V, Ceff, times, a, b, tol, kmax):  # pragma: no cover - compiled
    """Outputs of ``e^{M t} V`` at every ``t`` in ``times``: ``Y[j] = Cx e^{M t_j} V``.

    Parameters
    ----------
    M : (n, n) array
        The augmented matrix (its leading ``nx`` rows and columns are the state).
    V : (n, p) array
        Starting vectors.
    Ceff : (r, nx) array
        Output map applied to the state part.
    times : (nt,) array
        Non-negative times (in the units of ``M``), largest last.
    a, b : float
        Interval ``[a, b]`` expected to contain the spectrum of ``M``.
    tol : float
        Relative tolerance of the truncated series.
    kmax : int
        Most terms before giving up.

    Returns
    -------
    Y : (nt, r, p) array
    n_terms : int
        Terms used; ``-1`` on failure (no convergence within ``kmax``, or not finite).
    """
    n, p = V.shape
    nr = Ceff.shape[0]
    nt = times.size
    mid = 0.5 * (a + b)
    alpha = 0.5 * (b - a)
    Mh = M.copy()
    for i in range(n):
        Mh[i, i] -= mid
    Mh /= alpha
    coef = np.empty((kmax + 1, nt))  # coef[k]: the k-th term's weight at every time
    buf = np.empty(kmax + 1)
    for j in range(nt):
        bessel_ive_series(alpha * times[j], kmax, buf)
        scale = math.exp(b * times[j])
        coef[0, j] = buf[0] * scale
        for k in range(1, kmax + 1):
            coef[k, j] = 2.0 * buf[k] * scale
    Y = np.zeros((nt, nr, p))
    T0 = np.ascontiguousarray(V.T)  # one row per vector
    T1 = np.empty((p, n))
    T2 = np.empty((p, n))
    vnorm = np.empty(p)  # row scales for the growth monitor
    for c in range(p):
        s = 0.0
        for i in range(n):
            s = max(s, abs(T0[c, i]))
        vnorm[c] = s if s > 0.0 else 1.0
    _matvecs(Mh, T0, T1)
    CT = np.empty((nr, p))
    _accumulate(Ceff, T0, coef[0], Y, CT)
    growth = 1.0
    k = 1
    while True:
        _accumulate(Ceff, T1, coef[k], Y, CT)
        for c in range(p):
            s = 0.0
            for i in range(n):
                s = max(s, abs(T1[c, i]))
            g = s / vnorm[c]
            if not g <= 1e300:
                return Y, -1
            growth = max(growth, g)
        if k >= 2 and (coef[k, nt - 1] + coef[k - 1, nt - 1]) * growth < tol:
            return Y, k + 1
        if k >= kmax:
            return Y, -1
        _matvecs(Mh, T1, T2)
        for c in range(p):
            for i in range(n):
                T2[c, i] = 2.0 * T2[c, i] - T0[c, i]
        T0, T1, T2 = T1, T2, T0
        k += 1


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _matvecs(M, T, out):  # pragma: no cover - compiled
    """``out[c] = M @ T[c]`` for both rows at once (vectorised sums; no BLAS call overhead)."""
    n = M.shape[0]
    p = T.shape[0]
    if p == 2:
        for i in range(n):
            a0 = 0.0
            a1 = 0.0
            for j in range(n):
                m = M[i, j]
                a0 += m * T[0, j]
                a1 += m * T[1, j]
            out[0, i] = a0
            out[1, i] = a1
    else:
        for c in range(p):
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += M[i, j] * T[c, j]
                out[c, i] = acc


@njit(cache=True, error_model="numpy")
def _accumulate(Ceff, T, w, Y, CT):  # pragma: no cover - compiled
    """``Y[j] += w[j] * Ceff @ T[:, :nx].T`` for every time ``j`` (``w``: one term's weights;
    an array, not an index into them, so that one compiled signature serves every call)."""
    nr, nx = Ceff.shape
    p = T.shape[0]
    for r in range(nr):
        for c in range(p):
            acc = 0.0
            for i in range(nx):
                acc += Ceff[r, i] * T[c, i]
            CT[r, c] = acc
    for j in range(Y.shape[0]):
        wj = w[j]
        for r in range(nr):
            for c in range(p):
                Y[j, r, c] += wj * CT[r, c]


# ----------------------------------------------------------------------------- batched
# Kinds of output row of :func:`batch_predict`'s compiled output linearisation (the
# state-dependent parts of :meth:`battery_env.DFN.output_linearization`; every other name has
# only its static row there).
OL_STATIC, OL_FACE, OL_CE_X0, OL_CE_XL, OL_ETA_SR = 0, 1, 2, 3, 4
# Status per cell written by :func:`batch_predict`
BP_OK = 0  # predicted
BP_MODEL_ERROR = 1  # no linear model: voltage <= 0, singular A22, non-finite bound
BP_NO_CONVERGENCE = 2  # the Chebyshev series did not converge: the caller's dense path
BP_SKIPPED = -1  # not asked for


# LAPACK from compiled code: scipy's dgetrf/dgetrs (the very routines scipy.linalg.lapack
# wraps, so the factors are the single LMRG's bit for bit), registered as named symbols so
# that the kernels calling them stay cacheable (a ctypes pointer would be a dynamic global).
for _name in ("dgetrf", "dgetrs"):
    _llvm.add_symbol(
        "governors_lmrg_" + _name,
        get_cython_function_address("scipy.linalg.cython_lapack", _name),
    )
_vp = _nbtypes.voidptr
_dgetrf = _nbtypes.ExternalFunction("governors_lmrg_dgetrf", _nbtypes.void(*[_vp] * 6))
_dgetrs = _nbtypes.ExternalFunction("governors_lmrg_dgetrs", _nbtypes.void(*[_vp] * 9))


@njit(cache=True, error_model="numpy")
def _a22_rows(A22, sel, B):  # pragma: no cover - compiled
    """Rows ``sel`` of ``A22^-1`` as :func:`eliminate` forms them: LAPACK ``dgetrf`` of
    ``A22``, then ``dgetrs`` (transposed) on the unit columns ``E_sel``. ``B`` (``(ns, nz)``)
    receives ``W^T``; returns ``dgetrf``'s ``info`` (> 0: singular)."""
    n = A22.shape[0]
    F = np.empty((n, n))  # A22 in column-major order, as f2py hands it to LAPACK
    for i in range(n):
        for j in range(n):
            F[j, i] = A22[i, j]
    ipiv = np.empty(n, dtype=np.int32)
    ints = np.array([n, n, n, 0, sel.size, n], dtype=np.int32)  # m, n, lda, info, nrhs, ldb
    _dgetrf(ints[0:].ctypes, ints[1:].ctypes, F.ctypes, ints[2:].ctypes, ipiv.ctypes,
            ints[3:].ctypes)  # fmt: skip
    info = ints[3]
    if info != 0:
        return info
    B[:, :] = 0.0
    for q in range(sel.size):
        B[q, sel[q]] = 1.0
    trans = np.array([ord("T")], dtype=np.uint8)
    _dgetrs(trans.ctypes, ints[1:].ctypes, ints[4:].ctypes, F.ctypes, ints[2:].ctypes,
            ipiv.ctypes, B.ctypes, ints[5:].ctypes, ints[3:].ctypes)  # fmt: skip
    return ints[3]


_lapack_checked: bool | None = None


def lapack_matches() -> bool:
    """Whether :func:`_a22_rows` (LAPACK through the registered symbols, 32-bit integers)
    gives what ``scipy.linalg.lapack`` gives, on a small test matrix (checked once per
    process; a SciPy whose Cython LAPACK takes other integers fails it, and the batched
    LMRG then runs its loop of single LMRGs)."""
    global _lapack_checked
    if _lapack_checked is None:
        A = np.array([[0.5, 2.0, 0.0], [1.0, -1.0, 3.0], [4.0, 0.25, 1.0]])
        sel = np.array([0, 2])
        B = np.empty((2, 3))
        lu, piv, _ = _lapack.dgetrf(A)
        E = np.zeros((3, 2))
        E[sel, np.arange(2)] = 1.0
        W, _ = _lapack.dgetrs(lu, piv, E, trans=1)
        try:
            _lapack_checked = bool(_a22_rows(A, sel, B) == 0 and np.array_equal(B, W.T))
        except Exception:  # noqa: BLE001 - any failure: do not use the compiled LAPACK
            _lapack_checked = False
    return _lapack_checked


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _rows_times_rhs(B, A21, b2, g0, drift):  # pragma: no cover - compiled
    """``Xs = W^T [A21, b2, g0]`` (``B = W^T``), each entry one fused multiply-add chain in
    ascending ``k`` as BLAS's ``dgemm`` sums it (so equal to :func:`eliminate`'s product),
    over the nonzeros of the right side only (``fma(w, 0, acc) = acc``; ``W`` finite)."""
    ns, nz = B.shape
    nx = A21.shape[1]
    w = nx + 2
    rhs = np.zeros((nz, w))
    for k in range(nz):
        for j in range(nx):
            rhs[k, j] = A21[k, j]
        rhs[k, nx] = b2[k]
        if drift:
            rhs[k, nx + 1] = g0[k]
    ptr = np.zeros(w + 1, dtype=np.int64)  # the nonzeros by column, rows ascending
    for j in range(w):
        c = 0
        for k in range(nz):
            if rhs[k, j] != 0.0:
                c += 1
        ptr[j + 1] = ptr[j] + c
    row = np.empty(ptr[w], dtype=np.int64)
    val = np.empty(ptr[w])
    for j in range(w):
        t = ptr[j]
        for k in range(nz):
            if rhs[k, j] != 0.0:
                row[t] = k
                val[t] = rhs[k, j]
                t += 1
    Xs = np.empty((ns, w))
    for q in range(ns):
        for j in range(w):
            acc = 0.0
            for t in range(ptr[j], ptr[j + 1]):
                acc += B[q, row[t]] * val[t]
            Xs[q, j] = acc
    return Xs


@njit(cache=True, error_model="numpy")
def _predict_cell(
    x, z, I0, t0, xs, thermal, drift, dt, tol, times, kd, od, map_rows, map_cols,
    map_flat, idx, kinds, ypos, fe0, fe1, fw, Cx0, Cz0, D0, given, CXg, CZg, Dg, Y0g,
    bal, brho, has_bal, iv, MM, CE, VV, RK, KM,
):  # fmt: skip  # pragma: no cover - compiled
    """One cell of :func:`batch_predict`; returns ``(status, e, Deff, Ceff[iv])``, fills the
    action's inputs ``MM`` (``M``), ``CE`` (``Ceff``), ``VV`` (``V``), ``RK[0]`` (``rho``)
    and ``KM[0]`` (``k_max``), and updates the balancing memory ``bal``, ``brho``,
    ``has_bal``."""
    nx = x.size
    nz = z.size
    n = nx + nz
    nr_out = kinds.size
    dims = od.dims
    N, Ne, nn, nrr = dims[0], dims[1], dims[2], dims[3]
    sc = od.sc
    e_out = np.zeros(nr_out)
    D_out = np.zeros(nr_out)
    Ceff_iv = np.zeros(nx)
    # ---- output linearisation at (x, z, I0) (DFN.output_linearization)
    if given:
        Cx = CXg.copy()
        Cz = CZg.copy()
        D = Dg.copy()
        y0 = Y0g.copy()
    else:
        vals = np.empty(len(_mk.KERNEL_OUTPUTS))
        _mk.scalar_outputs(x, z, I0, t0, od, vals)
        if not vals[ypos[iv]] > 0.0:  # DFN._check_faces: the voltage must be positive
            return BP_MODEL_ERROR, e_out, D_out, Ceff_iv
        Cx = Cx0.copy()
        Cz = Cz0.copy()
        D = D0.copy()
        y0 = np.empty(nr_out)
        g = np.empty(5)
        for r in range(nr_out):
            y0[r] = vals[ypos[r]]
            kind = kinds[r]
            if kind == OL_FACE:
                e0 = fe0[r]
                e1 = fe1[r]
                g0 = fw[r, 0]  # the face's weights (d face / d cell values)
                g1 = fw[r, 1]
                for side in range(2):
                    e = e0 if side == 0 else e1
                    wt = g0 if side == 0 else g1
                    cm = od.cmax_e[e]
                    for i in range(nrr):
                        Cx[r, N + e * nrr + i] += wt * od.C0_e[e, i] / cm
            elif kind == OL_CE_X0 or kind == OL_CE_XL:
                a = 0 if kind == OL_CE_X0 else N - 1
                b = 1 if kind == OL_CE_X0 else N - 2
                g0 = fw[r, 0]
                g1 = fw[r, 1]
                for j in range(nx):
                    Cx[r, j] = 0.0
                Cx[r, a] = g0
                Cx[r, b] = g1
            elif kind == OL_ETA_SR:
                k = nn - 1
                _mk.phi_e_face_grad(x, z, x[nx - 1], k, od, g)
                Cx[r, k] -= g[0]
                Cx[r, k + 1] -= g[1]
                Cz[r, k] -= g[2]
                Cz[r, k + 1] -= g[3]
                Cx[r, nx - 1] -= g[4]
    # ---- Jacobian blocks and df/dI (DFN.linearize, sparse=False)
    J = np.empty((n, n))
    R = np.empty(n)
    _mk.dense_system(x, z, I0, kd, map_rows, map_cols, map_flat, J, R)
    iT = nx - 1
    if not thermal:
        for j in range(n):
            J[iT, j] = 0.0
        R[iT] = 0.0
    A11 = np.ascontiguousarray(J[:nx, :nx])
    A12 = np.ascontiguousarray(J[:nx, nx:])
    A21 = J[nx:, :nx]
    B = np.zeros(n)
    i_ps0 = idx[0]
    i_ps1 = idx[1]
    if thermal:
        V = z[N + Ne - 1] - z[N] + I0 * sc[_mk.S_DVDI]
        B[iT] = -(V + I0 * sc[_mk.S_DVDI]) / sc[_mk.S_CTH]
    B[i_ps0] = -1.0
    B[i_ps1] = 1.0
    B1 = B[:nx].copy()
    f0 = R[:nx].copy()
    # ---- eliminate z: the rows sel of X = A22^-1 [A21, B2, g0] (governors.eliminate)
    use = np.zeros(nz, dtype=np.bool_)
    for i in range(nx):
        for j in range(nz):
            if A12[i, j] != 0.0:
                use[j] = True
    for r in range(nr_out):
        for j in range(nz):
            if Cz[r, j] != 0.0:
                use[j] = True
    sel = np.flatnonzero(use)
    ns = sel.size
    Bw = np.empty((ns, nz))
    if _a22_rows(np.ascontiguousarray(J[nx:, nx:]), sel, Bw) != 0:
        return BP_MODEL_ERROR, e_out, D_out, Ceff_iv
    for q in range(ns):
        for k in range(nz):
            if not math.isfinite(Bw[q, k]):  # non-finite rows: the single path's NaN ends
                return BP_MODEL_ERROR, e_out, D_out, Ceff_iv  # in a model error too
    b2 = B[nx:].copy()
    g0 = R[nx:].copy()
    Xs = _rows_times_rhs(Bw, np.ascontiguousarray(A21), b2, g0, drift)
    M, Ceff, Deff, e = _assemble_eliminated(A11, A12, Xs, sel, B1, f0, Cx, Cz, D, y0, drift, dt)
    # ---- the spectral bound (LMRG._spectral_bound), the Chebyshev action
    Ceff_iv = Ceff[iv].copy()
    if has_bal[0]:
        rho = scaled_norm(M, nx, bal)
        fresh = not rho <= 1.25 * brho[0]
    else:
        fresh = True
    if fresh:
        d = balance(M, nx)
        rho = scaled_norm(M, nx, d)
        bal[:] = d
        brho[0] = rho
        has_bal[0] = True
    if not math.isfinite(rho):
        return BP_MODEL_ERROR, e, Deff, Ceff_iv
    MM[:, :] = M
    CE[:, :] = Ceff
    VV[:, :] = 0.0
    for j in range(nx):
        VV[j, 0] = xs[j] - x[j]
    VV[nx, 0] = -I0  # with the drift column: the part of the response not scaled by I
    VV[nx + 1, 0] = 1.0
    VV[nx, 1] = 1.0  # the response per unit current
    x_max = 0.5 * rho * times[times.size - 1]
    kmax = int(1.5 * math.sqrt(2.0 * x_max * math.log(1.0 / tol))) + 40
    RK[0] = rho
    KM[0] = kmax
    return BP_OK, e, Deff, Ceff_iv


def _batch_predict(
    XL, ZL, IL, TL, XS, todo, thermal, drift, dt, tol, times, map_rows, map_cols,
    map_flat, idx, kinds, ypos, fe0, fe1, FW, Cx0, Cz0, D0, given, CXg, CZg, Dg, Y0g,
    BAL, BRHO, HASBAL, iv, pidx, MM, CE, VV, RK, KM, E, DEFF, CIV, status, *data,
):  # fmt: skip  # pragma: no cover - compiled
    """The LMRG's linear models of every cell ``todo`` at once (threads over cells).

    The output rows are those of ``kinds`` (``OL_*``) with static parts ``Cx0[p]``,
    ``Cz0[p]``, ``D0[p]`` (one per model row ``p``: they hold parameters), values at
    positions ``ypos`` of the scalar outputs, and, for face rows, cells ``fe0``, ``fe1``
    and per-cell weights ``FW[i]`` (``(r, 2)``, from NumPy as the model's
    own linearisation computes them, tanh included).

    Cell ``i`` is linearised at ``(XL[i], ZL[i], IL[i])`` (time ``TL[i]``), its present state
    is ``XS[i]``; writes the inputs of :func:`batch_action` (``MM[i]``, ``CE[i]``, ``VV[i]``,
    ``RK[i]``, ``KM[i]``), ``E[i]``, ``DEFF[i]``, ``CIV[i]`` (``e``, ``Deff`` and ``Ceff``'s
    voltage row of :func:`eliminate`) and
    ``status[i]`` (``BP_*``), updating the balancing memory ``BAL[i]``, ``BRHO[i]``,
    ``HASBAL[i]``. ``given``: the output linearisations come in ``CXg``, ``CZg``, ``Dg``,
    ``Y0g`` (one row per cell) instead of the compiled ``kinds``. ``data``: the stacked
    kernel and output data of :mod:`battery_env.model.kernel_batch`, model row ``pidx[i]``.
    Returns the number of cells that are not ``BP_OK``.
    """
    N = XL.shape[0]
    bad = 0
    stride = 1 if given else 0  # row of the given output linearisations
    for i in prange(N):
        if not todo[i]:
            status[i] = BP_SKIPPED
            continue
        p = pidx[i]
        kd = _cell_kd(data, p)
        od = _cell_od(data, p)
        gi = i * stride
        st, e, De, civ = _predict_cell(
            XL[i], ZL[i], IL[i], TL[i], XS[i], thermal, drift, dt, tol, times, kd, od,
            map_rows, map_cols, map_flat, idx, kinds, ypos, fe0, fe1, FW[i], Cx0[p], Cz0[p],
            D0[p], given, CXg[gi], CZg[gi], Dg[gi], Y0g[gi], BAL[i], BRHO[i : i + 1],
            HASBAL[i : i + 1], iv, MM[i], CE[i], VV[i], RK[i : i + 1], KM[i : i + 1],
        )  # fmt: skip
        status[i] = st
        E[i] = e
        DEFF[i] = De
        CIV[i] = civ
        if st != BP_OK:
            bad += 1
    return bad


def _batch_action(MM, VV, CE, times, RK, KM, tol, status, Y):  # pragma: no cover - compiled
    """:func:`chebyshev_action` of every cell whose ``status`` is ``BP_OK`` (threads over
    cells): ``Y[i]`` the outputs; ``status[i] = BP_NO_CONVERGENCE`` where it fails.

    A thin loop of its own, apart from :func:`batch_predict`: each cell's series is the
    compiled :func:`chebyshev_action` with the argument types of the single LMRG's call.
    """
    N = MM.shape[0]
    for i in prange(N):
        if status[i] == BP_OK:
            Yc, n_terms = chebyshev_action(MM[i], VV[i], CE[i], times, -RK[i], 0.0, tol, KM[i])
            if n_terms < 0:
                status[i] = BP_NO_CONVERGENCE
            else:
                Y[i] = Yc


batch_predict = njit(parallel=True, cache=True, error_model="numpy")(_batch_predict)
#: the same kernel without threads (one thread, or one cell)
batch_predict_serial = njit(cache=True, error_model="numpy")(
    _renamed(_batch_predict, "batch_predict_serial")
)
batch_action = njit(parallel=True, cache=True, error_model="numpy")(_batch_action)
batch_action_serial = njit(cache=True, error_model="numpy")(
    _renamed(_batch_action, "batch_action_serial")
)


_KERNELS = (
    _row_times,
    _assemble_eliminated,
    balance,
    scaled_norm,
    bessel_ive_series,
    chebyshev_action,
    _matvecs,
    _accumulate,
)
#: What :class:`~governors.batch_lmrg.BatchLMRG` compiles besides, serial and threaded.
_BATCH_KERNELS = {
    False: (_a22_rows, _rows_times_rhs, _predict_cell, batch_predict_serial, batch_action_serial),
    True: (_a22_rows, _rows_times_rhs, _predict_cell, batch_predict, batch_action),
}
_announced = False
_announced_batch = {False: False, True: False}


def _will_compile(kernel) -> bool:
    """True when ``kernel`` has no compiled code in this process and no fresh on-disk cache
    (numba's cache index is missing, from another numba version, or stale)."""
    if kernel.signatures:
        return False
    try:
        return not kernel._cache._cache_file._load_index()  # numba internals: {} when no cache
    except Exception:  # noqa: BLE001 - an unknown numba layout: say nothing rather than fail
        return False


def announce_compilation(batch: bool | None = None) -> None:
    """Say once per process, on stderr, that the LMRG kernel is about to be compiled.

    Called before the first prediction; prints only when numba will compile (not when it
    loads its on-disk cache, which takes well under a second). ``batch``: ``None`` for a
    single LMRG, ``False`` / ``True`` for a serial / threaded
    :class:`~governors.batch_lmrg.BatchLMRG` (its kernels are checked too, once each).
    """
    global _announced
    if batch is None:
        if _announced:
            return
        _announced = True
        kernels = _KERNELS
    else:
        if _announced_batch[batch]:
            return
        _announced_batch[batch] = True
        kernels = _KERNELS + _BATCH_KERNELS[batch]
    if any(_will_compile(k) for k in kernels):
        print(
            "governors: compiling the LMRG kernel on first use (numba, 5-20 s with the "
            "model's linearisation, once; cached afterwards)",
            file=sys.stderr,
            flush=True,
        )
