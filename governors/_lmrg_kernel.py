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

import numpy as np
from numba import njit

__all__ = ["eliminate", "balance", "scaled_norm", "bessel_ive_series", "chebyshev_action"]


@njit(cache=True, error_model="numpy")
def eliminate(A11, A12, A21, A22, B1, B2, f0, g0, Cx, Cz, D, y0, drift, dt):  # pragma: no cover
    """The eliminated model ``x' = A x + B I + c``, augmented and scaled by ``dt``.

    Returns ``M`` (``(nx + 2)^2``: ``[[A, B, c], 0, 0] * dt``) and the output map
    ``y = e + Ceff dx + Deff dI`` with ``Ceff = Cx - Cz A22^-1 A21``, ``Deff = D -
    Cz A22^-1 B2``, ``e = y0 - Cz A22^-1 g0`` (``g0``, ``c`` only with ``drift``).
    """
    nx = A11.shape[0]
    nz = A22.shape[0]
    rhs = np.empty((nz, nx + 2))
    rhs[:, :nx] = A21
    rhs[:, nx] = B2
    if drift:
        rhs[:, nx + 1] = g0
    else:
        rhs[:, nx + 1] = 0.0
    # only the rows of X = A22^-1 rhs that A12 and Cz touch (~28 of 65): X[sel] = W^T rhs
    # with A22^T W = E_sel, a third of the flops of the full solve and products
    used = np.zeros(nz, dtype=np.bool_)
    for j in range(nz):
        for i in range(nx):
            if A12[i, j] != 0.0:
                used[j] = True
                break
        if not used[j]:
            for r in range(Cz.shape[0]):
                if Cz[r, j] != 0.0:
                    used[j] = True
                    break
    sel = np.flatnonzero(used)
    ns = sel.size
    E = np.zeros((nz, ns))
    for q in range(ns):
        E[sel[q], q] = 1.0
    W = np.linalg.solve(np.ascontiguousarray(A22.T), E)
    Xs = np.ascontiguousarray(W.T) @ rhs  # (ns, nx + 2)
    A12s = np.empty((nx, ns))
    for i in range(nx):
        for q in range(ns):
            A12s[i, q] = A12[i, sel[q]]
    A12X = A12s @ Xs
    Czs = np.empty((Cz.shape[0], ns))
    for r in range(Cz.shape[0]):
        for q in range(ns):
            Czs[r, q] = Cz[r, sel[q]]
    M = np.zeros((nx + 2, nx + 2))
    for i in range(nx):
        for j in range(nx):
            M[i, j] = (A11[i, j] - A12X[i, j]) * dt
        M[i, nx] = (B1[i] - A12X[i, nx]) * dt
        if drift:
            M[i, nx + 1] = (f0[i] - A12X[i, nx + 1]) * dt
    CzX = Czs @ Xs
    nr = Cx.shape[0]
    Ceff = np.empty((nr, nx))
    Deff = np.empty(nr)
    e = np.empty(nr)
    for r in range(nr):
        for j in range(nx):
            Ceff[r, j] = Cx[r, j] - CzX[r, j]
        Deff[r] = D[r] - CzX[r, nx]
        e[r] = y0[r] - CzX[r, nx + 1]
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
    coef = np.empty((nt, kmax + 1))
    buf = np.empty(kmax + 1)
    for j in range(nt):
        bessel_ive_series(alpha * times[j], kmax, buf)
        scale = math.exp(b * times[j])
        coef[j, 0] = buf[0] * scale
        for k in range(1, kmax + 1):
            coef[j, k] = 2.0 * buf[k] * scale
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
    _accumulate(Ceff, T0, coef, 0, Y, CT)
    growth = 1.0
    k = 1
    while True:
        _accumulate(Ceff, T1, coef, k, Y, CT)
        for c in range(p):
            s = 0.0
            for i in range(n):
                s = max(s, abs(T1[c, i]))
            g = s / vnorm[c]
            if not g <= 1e300:
                return Y, -1
            growth = max(growth, g)
        if k >= 2 and (coef[nt - 1, k] + coef[nt - 1, k - 1]) * growth < tol:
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
def _accumulate(Ceff, T, coef, k, Y, CT):  # pragma: no cover - compiled
    """``Y[j] += coef[j, k] * Ceff @ T[:, :nx].T`` for every time ``j``."""
    nr, nx = Ceff.shape
    p = T.shape[0]
    for r in range(nr):
        for c in range(p):
            acc = 0.0
            for i in range(nx):
                acc += Ceff[r, i] * T[c, i]
            CT[r, c] = acc
    for j in range(Y.shape[0]):
        w = coef[j, k]
        for r in range(nr):
            for c in range(p):
                Y[j, r, c] += w * CT[r, c]
