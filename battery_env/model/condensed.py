"""Static condensation of the particle unknowns in the Newton matrix of a step.

Each electrode cell's particle equations ``P - hist - gam (D_s A0 P + B0 j) = 0`` involve only
that cell's particle states ``P``, its pore-wall flux ``j`` and the temperature ``T``; only
the cell's kinetics row (through the surface concentration) and the temperature row (through
the heat source) look at ``P``. So the Newton matrix, in the banded cell-major order of
:mod:`~battery_env.model.layout` bordered by ``T``, is

    [[A_rr, e_j c^T, a_rT], [b e_j^T, M, u_P], [v_r^T, v_P^T, w]]

per cell (``r`` the cell's other unknowns and those of all other cells), and the particle
block ``M = I - gam D_s A0`` is banded with the particle matrix's own bandwidth (tridiagonal
for finite-volume shells, diagonal for Pade). Eliminating ``P`` cell by cell,
``d_P = M^-1 (R_P - b d_j - u_P d_T)``, leaves the Schur complement on the other unknowns,
which differs from ``A_rr`` only in the ``(j, j)``, ``(j, T)``, ``(T, j)`` and ``(T, T)``
entries: the same banded-plus-border form with a much narrower band (chen2020: 490 banded
unknowns of bandwidth 17 + 16 become 130 of bandwidth 5 + 4, and 30 tridiagonal 12 x 12
blocks). Factorisation and solves then cost a small fraction of the full banded LU's; the
solution is the same linear solve, to round-off.

:class:`Condensation` holds the index maps (:func:`build` makes them from a
:class:`~battery_env.model.layout.Layout`, checking the structure); :func:`band_only` is the
empty map, for which :func:`factor` and :func:`solve` are the plain banded LU and solve of
the full matrix. Used by the long steps' Newton (:mod:`~battery_env.model.kernel_reuse`);
closed-loop steps never use it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .kernel import _slot, band_lu, band_solve, bordered_solve

# positions in Condensation.sizes
C_NBR, C_KLR, C_KUR, C_KB, C_NR = range(5)


class Condensation(NamedTuple):
    """Index maps of the condensed Newton matrix (all int64; empty for :func:`band_only`).

    ``sizes`` holds, at the ``C_*`` positions, the reduced banded size ``nbr`` (0: no
    condensation), its lower and upper bandwidths, the particle blocks' bandwidth and the
    particle states per cell.
    """

    sizes: np.ndarray  # (5,)
    rfull: np.ndarray  # (nbr,) full banded position of each reduced position
    ry: np.ndarray  # (nbr,) unknown (index into y) at each reduced position
    p0: np.ndarray  # (Ne,) full banded position of each cell's first particle state
    py: np.ndarray  # (Ne,) index into y of each cell's first particle state
    jb: np.ndarray  # (Ne,) full banded position of each cell's flux j
    jr: np.ndarray  # (Ne,) reduced position of each cell's flux j


def band_only() -> Condensation:
    """The empty map: :func:`factor` and :func:`solve` work on the full banded matrix."""
    e = np.zeros(0, dtype=np.int64)
    return Condensation(np.zeros(5, dtype=np.int64), e, e, e, e, e, e)


def build(lay) -> Condensation:
    """The condensation maps of a :class:`~battery_env.model.layout.Layout`.

    Raises
    ------
    ValueError
        The layout's Jacobian pattern couples a particle state to anything but its own
        cell's particle states, flux and temperature (rows) or its own cell's particle rows,
        kinetics row and the temperature row (columns), or a cell's particle states are not
        contiguous in the banded order: condensation would be wrong.
    """
    Ne, nr, n = lay.Ne, lay.nr, lay.n
    iP = np.asarray(lay.i_P)  # (Ne, nr)
    cell_of = -np.ones(n, dtype=np.int64)  # electrode cell of each particle unknown
    cell_of[iP.ravel()] = np.repeat(np.arange(Ne), nr)
    rows, cols = np.asarray(lay.rows_step), np.asarray(lay.cols_step)
    allowed = np.zeros(n, dtype=bool)
    for e in range(Ne):  # rows of cell e's particle states: own P, own j, T
        allowed[:] = False
        allowed[iP[e]] = True
        allowed[lay.i_j[e]] = True
        allowed[lay.i_T] = True
        if not allowed[cols[np.isin(rows, iP[e])]].all():
            raise ValueError(f"condensation: particle rows of cell {e} couple to other unknowns")
        allowed[:] = False
        allowed[iP[e]] = True
        allowed[lay.i_j[e]] = True
        allowed[lay.i_T] = True
        if not allowed[rows[np.isin(cols, iP[e])]].all():
            raise ValueError(f"condensation: other rows look at cell {e}'s particle states")
    bpos = np.asarray(lay.bpos)
    p0 = bpos[iP[:, 0]]
    if not np.array_equal(bpos[iP], p0[:, None] + np.arange(nr)[None, :]):
        raise ValueError("condensation: particle states not contiguous in the banded order")
    border = np.asarray(lay.border)
    keep = cell_of[border] < 0  # banded positions that stay
    rfull = np.flatnonzero(keep).astype(np.int64)
    ry = border[rfull].astype(np.int64)
    nbr = rfull.size
    rpos = -np.ones(n, dtype=np.int64)
    rpos[ry] = np.arange(nbr)
    # reduced bandwidths from the pattern among the kept unknowns (condensation adds only
    # the (j, j) diagonal entries, and T, which borders the band)
    br, bc = rpos[rows], rpos[cols]
    inb = (br >= 0) & (bc >= 0)
    klr = int(np.max(br[inb] - bc[inb]))
    kur = int(np.max(bc[inb] - br[inb]))
    # particle blocks: identity plus gam D_s A0, so A0's bandwidth
    nz = np.nonzero(np.any(lay.A0_e != 0.0, axis=0))
    kb = int(np.max(np.abs(nz[0] - nz[1]))) if nz[0].size else 0
    if kb > min(lay.kl, lay.ku):
        raise ValueError("condensation: particle block wider than the Newton matrix band")
    # I - gam D_s A0 strictly diagonally dominant for every gam D_s >= 0 (so its LU needs no
    # pivots): A0's diagonal <= 0 and at least the off-diagonal sum in size, row by row
    A0 = np.asarray(lay.A0_e)
    diag = np.diagonal(A0, axis1=1, axis2=2)
    off = np.abs(A0).sum(axis=2) - np.abs(diag)
    if np.any(diag > 0.0) or np.any(off > -diag * (1.0 + 1e-12)):
        raise ValueError("condensation: a particle matrix is not diagonally dominant")
    sizes = np.array([nbr, klr, kur, kb, nr], dtype=np.int64)
    i64 = np.int64
    return Condensation(
        sizes,
        rfull,
        ry,
        p0.astype(i64),
        iP[:, 0].astype(i64),
        bpos[lay.i_j].astype(i64),
        rpos[lay.i_j].astype(i64),
    )


def storage(kd, cond: Condensation) -> tuple[int, int]:
    """``(floats, ints)``: sizes of a factorisation's arrays for :func:`factor`."""
    nf, ni = _storage(kd.kl, kd.ku, kd.bpos.size, cond.sizes, cond.p0.size)
    return int(nf), int(ni)


@njit(cache=True, error_model="numpy")
def _storage(kl, ku, n, sizes, ne):  # pragma: no cover - compiled
    """:func:`storage` from the bandwidths, the number of unknowns and ``cond.sizes``."""
    nb = n - 1
    nbr = sizes[C_NBR]
    if nbr == 0:
        return (2 * kl + ku + 1) * nb + 2 * nb + 1, nb
    klr, kur, kb, nr = sizes[C_KLR], sizes[C_KUR], sizes[C_KB], sizes[C_NR]
    red = (2 * klr + kur + 1) * nbr + 2 * nbr + 1
    return red + ne * nr * (2 * kb + 1) + 4 * ne * nr, nbr


@njit(cache=True, error_model="numpy")
def fits(kd, cond, F, ipiv):  # pragma: no cover - compiled
    """Whether ``F``/``ipiv`` have the sizes of :func:`storage` and ``cond`` matches ``kd``."""
    nf, ni = _storage(kd.kl, kd.ku, kd.bpos.size, cond.sizes, cond.p0.size)
    if F.size != nf or ipiv.size != ni:
        return False
    if cond.sizes[C_NBR] == 0:
        return True
    ne = cond.p0.size
    return ne == kd.dims[1] and cond.sizes[C_NR] == kd.dims[3] and cond.ry.size == ni


@njit(cache=True, error_model="numpy")
def factor(W, F, ipiv, kd, cond, thermal):  # pragma: no cover - compiled
    """Factorise the assembled Newton matrix ``W`` (full banded work array, see
    :func:`~battery_env.model.kernel._slot`) into ``F``/``ipiv``. Returns ``(status, den)``:
    status 0, or the 1-based index of a zero pivot; ``den`` the bordered system's
    denominator.

    Without condensation (``cond`` from :func:`band_only`) ``W`` and ``F`` must be the same
    array: the LU is done in place. ``W`` is left untouched otherwise.
    """
    kl, ku = kd.kl, kd.ku
    n = kd.bpos.size
    nb = n - 1
    L = 2 * kl + ku + 1
    nbr = cond.sizes[C_NBR]
    if nbr == 0:
        size = L * nb + 2 * nb + 1
        abT = F[: L * nb].reshape((nb, L))
        uf = F[L * nb : L * nb + nb]
        vf = F[L * nb + nb : L * nb + 2 * nb]
        if band_lu(abT, kl, ku, ipiv) != 0:
            return 1, 1.0
        den = F[size - 1]
        if thermal:
            band_solve(abT, kl, ku, ipiv, uf)
            for k in range(nb):
                den -= vf[k] * uf[k]
        return 0, den
    klr, kur, kb, nr = cond.sizes[C_KLR], cond.sizes[C_KUR], cond.sizes[C_KB], cond.sizes[C_NR]
    Lr = 2 * klr + kur + 1
    ne = cond.p0.size
    o_u, o_v = L * nb, L * nb + nb  # full: T column and row
    Lb = 2 * kb + 1
    o_blk = Lr * nbr + 2 * nbr + 1
    o_mb = o_blk + ne * nr * Lb  # M^-1 b per cell
    o_mu = o_mb + ne * nr  # M^-1 u_P
    o_c = o_mu + ne * nr  # kinetics row's P entries c
    o_vp = o_c + ne * nr  # T row's P entries v_P
    rfull = cond.rfull
    # the kept unknowns' entries: reduced band (zero outside the full band), T border
    for cr in range(nbr):
        bc = rfull[cr]
        for q in range(Lr):
            F[cr * Lr + q] = 0.0
        for rr in range(max(0, cr - kur), min(nbr, cr + klr + 1)):
            br = rfull[rr]
            if br - bc <= kl and bc - br <= ku:
                F[cr * Lr + klr + kur + rr - cr] = W[bc * L + kl + ku + br - bc]
        F[Lr * nbr + cr] = W[o_u + bc]
        F[Lr * nbr + nbr + cr] = W[o_v + bc]
    corner = W[L * nb + 2 * nb]
    # the particle blocks, all cells at once (cell index fastest: see _blocks_lu)
    for e in range(ne):
        p0 = cond.p0[e]
        for a in range(nr):
            for q in range(Lb):
                F[o_blk + (a * Lb + q) * ne + e] = 0.0
            for b in range(max(0, a - kb), min(nr, a + kb + 1)):
                F[o_blk + (a * Lb + kb + b - a) * ne + e] = W[(p0 + b) * L + kl + ku + a - b]
        jb = cond.jb[e]
        for a in range(nr):
            p = p0 + a
            # b: column j in the particle rows; c: the kinetics row's particle entries
            i = a * ne + e
            F[o_mb + i] = W[_slot(p, jb, L, kl, ku, nb)] if p - jb <= kl and jb - p <= ku else 0.0
            F[o_c + i] = W[_slot(jb, p, L, kl, ku, nb)] if jb - p <= kl and p - jb <= ku else 0.0
            F[o_mu + i] = W[o_u + p] if thermal else 0.0
            F[o_vp + i] = W[o_v + p] if thermal else 0.0
    if _blocks_lu(F, o_blk, ne, nr, kb) != 0:
        return 1, 1.0
    _blocks_solve(F, o_blk, ne, nr, kb, F, o_mb)
    if thermal:
        _blocks_solve(F, o_blk, ne, nr, kb, F, o_mu)
    for e in range(ne):
        jr = cond.jr[e]
        s_jj = 0.0
        for a in range(nr):
            s_jj += F[o_c + a * ne + e] * F[o_mb + a * ne + e]
        F[jr * Lr + klr + kur] -= s_jj
        if thermal:
            s_jt = 0.0
            s_tj = 0.0
            s_tt = 0.0
            for a in range(nr):
                i = a * ne + e
                s_jt += F[o_c + i] * F[o_mu + i]
                s_tj += F[o_vp + i] * F[o_mb + i]
                s_tt += F[o_vp + i] * F[o_mu + i]
            F[Lr * nbr + jr] -= s_jt
            F[Lr * nbr + nbr + jr] -= s_tj
            corner -= s_tt
    if _flat_lu(F, nbr, klr, kur, ipiv) != 0:
        return 1, 1.0
    den = corner
    F[Lr * nbr + 2 * nbr] = corner
    if thermal:
        _flat_solve(F, nbr, klr, kur, ipiv, F, Lr * nbr)
        for k in range(nbr):
            den -= F[Lr * nbr + nbr + k] * F[Lr * nbr + k]
    return 0, den


@njit(cache=True, error_model="numpy")
def solve(F, ipiv, den, kd, cond, thermal, R, d, rb, tp):  # pragma: no cover - compiled
    """Solve the Newton system for the right-hand side ``R`` (in ``y`` order) into ``d``
    with the factors of :func:`factor`. ``rb``: scratch of the banded size (``n - 1``),
    ``tp``: scratch of the particle states' size."""
    kl, ku, border = kd.kl, kd.ku, kd.border
    n = kd.bpos.size
    nb = n - 1
    iT = kd.dims[0] + kd.dims[1] * kd.dims[3]
    nbr = cond.sizes[C_NBR]
    if nbr == 0:
        L = 2 * kl + ku + 1
        abT = F[: L * nb].reshape((nb, L))
        uf = F[L * nb : L * nb + nb]
        vf = F[L * nb + nb : L * nb + 2 * nb]
        bordered_solve(abT, kl, ku, ipiv, uf, vf, den, border, iT, thermal, R, rb, d)
        return
    klr, kur, kb, nr = cond.sizes[C_KLR], cond.sizes[C_KUR], cond.sizes[C_KB], cond.sizes[C_NR]
    Lr = 2 * klr + kur + 1
    ne = cond.p0.size
    Lb = 2 * kb + 1
    o_blk = Lr * nbr + 2 * nbr + 1
    o_mb = o_blk + ne * nr * Lb
    o_mu = o_mb + ne * nr
    o_c = o_mu + ne * nr
    o_vp = o_c + ne * nr
    ry = cond.ry
    for k in range(nbr):
        rb[k] = R[ry[k]]
    num = R[iT]
    # t = M^-1 R_P per cell (all cells at once, tp[a ne + e]); its contributions to the
    # kinetics and temperature rows
    for e in range(ne):
        py = cond.py[e]
        for a in range(nr):
            tp[a * ne + e] = R[py + a]
    _blocks_solve(F, o_blk, ne, nr, kb, tp, 0)
    for e in range(ne):
        sj = 0.0
        for a in range(nr):
            sj += F[o_c + a * ne + e] * tp[a * ne + e]
        rb[cond.jr[e]] -= sj
        if thermal:
            for a in range(nr):
                num -= F[o_vp + a * ne + e] * tp[a * ne + e]
    _flat_solve(F, nbr, klr, kur, ipiv, rb, 0)
    dT = 0.0
    if thermal:
        for k in range(nbr):
            num -= F[Lr * nbr + nbr + k] * rb[k]
        dT = num / den
        for k in range(nbr):
            d[ry[k]] = rb[k] - F[Lr * nbr + k] * dT
    else:
        dT = num / den
        for k in range(nbr):
            d[ry[k]] = rb[k]
    d[iT] = dT
    # back-substitution: d_P = t - M^-1 b d_j - M^-1 u_P d_T
    for e in range(ne):
        py = cond.py[e]
        dj = d[ry[cond.jr[e]]]
        for a in range(nr):
            i = a * ne + e
            v = tp[i] - F[o_mb + i] * dj
            if thermal:
                v -= F[o_mu + i] * dT
            d[py + a] = v


@njit(cache=True, error_model="numpy")
def _blocks_lu(F, ob, ne, nr, kb):  # pragma: no cover - compiled
    """LU without pivoting, in place, of ``ne`` band matrices of size ``nr x nr`` and
    half-bandwidth ``kb`` stored together at ``F[ob:]``, the matrix index fastest: entry
    (a, b) of matrix e at ``ob + (a (2 kb + 1) + kb + b - a) ne + e``. All matrices go
    through each elimination step together (independent operations side by side, which the
    compiler vectorises; each matrix sees the operations of its own LU in their order). The
    particle blocks are strictly diagonally dominant (:func:`build` checks it), so no pivots
    are needed. Returns 0, or 1 on a zero pivot."""
    Lb = 2 * kb + 1
    for k in range(nr):
        pk = ob + (k * Lb + kb) * ne
        for e in range(ne):
            if F[pk + e] == 0.0:
                return 1
        for i in range(k + 1, min(nr, k + kb + 1)):
            li = ob + (i * Lb + kb - i) * ne  # entry (i, b) of matrix e at li + b ne + e
            lk = ob + (k * Lb + kb - k) * ne
            fi = li + k * ne
            for e in range(ne):
                F[fi + e] = F[fi + e] / F[pk + e]
            for b in range(k + 1, min(nr, k + kb + 1)):
                ib, kk = li + b * ne, lk + b * ne
                for e in range(ne):
                    F[ib + e] -= F[fi + e] * F[kk + e]
    return 0


@njit(cache=True, error_model="numpy")
def _blocks_solve(F, ob, ne, nr, kb, x, ox):  # pragma: no cover - compiled
    """Solve with the factors of :func:`_blocks_lu` for all ``ne`` right-hand sides in
    ``x[ox:ox + nr ne]`` (entry a of system e at ``ox + a ne + e``), in place."""
    Lb = 2 * kb + 1
    for i in range(nr):
        li = ob + (i * Lb + kb - i) * ne
        xi = ox + i * ne
        for b in range(max(0, i - kb), i):
            fb, xb = li + b * ne, ox + b * ne
            for e in range(ne):
                x[xi + e] -= F[fb + e] * x[xb + e]
    for i in range(nr - 1, -1, -1):
        li = ob + (i * Lb + kb - i) * ne
        xi = ox + i * ne
        for b in range(i + 1, min(nr, i + kb + 1)):
            fb, xb = li + b * ne, ox + b * ne
            for e in range(ne):
                x[xi + e] -= F[fb + e] * x[xb + e]
        fi = li + i * ne
        for e in range(ne):
            x[xi + e] = x[xi + e] / F[fi + e]


@njit(cache=True, error_model="numpy")
def _flat_lu(F, n, kl, ku, ipiv):  # pragma: no cover - compiled
    """:func:`~battery_env.model.kernel.band_lu` (the same partial pivoting, in the same
    transposed storage: entry (r, c) at ``F[c (2 kl + ku + 1) + kl + ku + r - c]``) by flat
    indices: no array views per column, which dominate the cost of a band this narrow.
    Returns 0, or the 1-based index of a zero pivot."""
    L = 2 * kl + ku + 1
    kv = kl + ku
    ju = 0
    for j in range(n):
        km = min(kl, n - 1 - j)
        cj = j * L + kv  # the diagonal of column j; its sub-diagonal entries follow
        jp = 0
        big = abs(F[cj])
        for q in range(1, km + 1):
            a = abs(F[cj + q])
            if a > big:
                big = a
                jp = q
        ipiv[j] = j + jp
        if big == 0.0:
            return j + 1
        ju = max(ju, min(j + ku + jp, n - 1))
        if jp != 0:
            for c in range(j, ju + 1):
                i1 = c * L + kv + j - c
                i2 = i1 + jp
                tmp = F[i1]
                F[i1] = F[i2]
                F[i2] = tmp
        piv = F[cj]
        for q in range(1, km + 1):
            F[cj + q] /= piv
        for c in range(j + 1, ju + 1):
            o = c * L + kv + j - c
            ajc = F[o]
            if ajc != 0.0:
                for q in range(1, km + 1):
                    F[o + q] -= F[cj + q] * ajc
    return 0


@njit(cache=True, error_model="numpy")
def _flat_solve(F, n, kl, ku, ipiv, b, ob):  # pragma: no cover - compiled
    """:func:`~battery_env.model.kernel.band_solve` with the factors of :func:`_flat_lu`, for
    ``b[ob:ob + n]`` in place."""
    L = 2 * kl + ku + 1
    kv = kl + ku
    for j in range(n):
        km = min(kl, n - 1 - j)
        p = ipiv[j]
        if p != j:
            tmp = b[ob + j]
            b[ob + j] = b[ob + p]
            b[ob + p] = tmp
        bj = b[ob + j]
        if bj != 0.0:
            cj = j * L + kv
            for q in range(1, km + 1):
                b[ob + j + q] -= F[cj + q] * bj
    for j in range(n - 1, -1, -1):
        cj = j * L + kv
        b[ob + j] /= F[cj]
        bj = b[ob + j]
        i0 = max(0, j - kv)
        for i in range(i0, j):
            b[ob + i] -= F[cj + i - j] * bj
