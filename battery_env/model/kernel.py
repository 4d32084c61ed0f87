"""Compiled Newton kernel: the step residual and its Jacobian written straight into banded storage.

This is the fast twin of :mod:`battery_env.model.reference` (the readable NumPy engine); the
test suite holds the two to agreement to round-off. The model's static data travel as one
:class:`KernelData` named tuple; unknown layout as in :mod:`battery_env.model.layout`.
Material functions are evaluated here from their :class:`~battery_env.params.MaterialKind`
and coefficients.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..params.base import MAX_MATERIAL_COEFFS, MaterialKind

# layout of the packed scalar parameters `sc`
S_F, S_RG, S_TREF, S_ALPHA, S_TPLUS, S_EDE, S_EKAP, S_H, S_TAMB, S_CTH = range(10)
S_SIGN, S_SIGP, S_DVDI, S_CFLOOR, S_THEPS = range(10, 15)
S_WN_LO, S_WN_HI, S_WP_LO, S_WP_HI = range(15, 19)  # OCP-fit stoichiometry windows
N_SC = 19

# material functions in KernelData.mk / .mp, in this order
M_OCP_N, M_OCP_P, M_DUDT_N, M_DUDT_P, M_DE, M_KAPPA = range(6)
MATERIALS = ("ocp_n", "ocp_p", "dUdT_n", "dUdT_p", "D_e", "kappa")

#: The scalar outputs the kernel computes; ``KernelData.out_pos[K_*]`` is each one's position
#: in :data:`~battery_env.model.outputs.SCALAR_OUTPUTS` (so that order lives in one place).
KERNEL_OUTPUTS = (
    "time",
    "current",
    "voltage",
    "temperature",
    "soc",
    "ocv",
    "power",
    "eta_sr",
    "ce_x0",
    "ce_xL",
    "theta_n_x0",
    "theta_n_xLn",
    "theta_p_xLnLs",
    "theta_p_xL",
    "ce_min",
    "ce_max",
)
(
    K_TIME,
    K_CURRENT,
    K_VOLTAGE,
    K_TEMPERATURE,
    K_SOC,
    K_OCV,
    K_POWER,
    K_ETA_SR,
    K_CE_X0,
    K_CE_XL,
    K_THETA_N_X0,
    K_THETA_N_XLN,
    K_THETA_P_XLNLS,
    K_THETA_P_XL,
    K_CE_MIN,
    K_CE_MAX,
) = range(len(KERNEL_OUTPUTS))


class KernelData(NamedTuple):
    """Everything static the kernel needs about one model, by name.

    Arrays over electrode cells (suffix ``_e``) list the negative electrode's cells, then the
    positive one's. Built by :class:`battery_env.model.compiled.CompiledEngine`.
    """

    dims: np.ndarray  # int64 [N, Ne, nn, nr]
    dx: np.ndarray  # (N,) cell widths [m]
    eps: np.ndarray  # (N,) porosities
    Bru: np.ndarray  # (N,) eps^brug
    elec: np.ndarray  # int64 (Ne,) cell index of each electrode cell
    is_n: np.ndarray  # int64 (Ne,) 1 in the negative electrode
    aFdx: np.ndarray  # (Ne,) a F dx
    cmax_e: np.ndarray  # (Ne,)
    k_e: np.ndarray  # (Ne,) kinetic prefactors at T_ref
    Ek_e: np.ndarray  # (Ne,) their activation energies
    Rf_e: np.ndarray  # (Ne,) film resistances
    src_e: np.ndarray  # (Ne,) (1 - t+) a / eps
    A0_e: np.ndarray  # (Ne, nr, nr) particle matrices (times D_s)
    B0_e: np.ndarray  # (Ne, nr)
    C0_e: np.ndarray  # (Ne, nr) surface rows
    Hw_e: np.ndarray  # (Ne, nr) heat-OCP rows (bulk or surface, see heat_source)
    d0_e: np.ndarray  # (Ne,) surface flux term (finite-volume particles)
    Ds_ref: np.ndarray  # (2,) solid diffusivities at T_ref
    E_Ds: np.ndarray  # (2,) their activation energies
    pade: bool  # particle matrices diagonal (Pade) or dense (finite volumes)
    Hd0_e: np.ndarray  # (Ne,) flux term of the heat OCP
    sc: np.ndarray  # (N_SC,) scalars at the S_* positions
    mk: np.ndarray  # int64 (6,) MaterialKind of each of MATERIALS
    mp: np.ndarray  # (6, >= MAX_MATERIAL_COEFFS) their coefficients (rows zero-padded)
    bpos: np.ndarray  # int64 (n,) banded position of each unknown (-1: T)
    border: np.ndarray  # int64 (n - 1,) unknown at each banded position
    kl: int  # lower bandwidth
    ku: int  # upper bandwidth
    inv_scale: np.ndarray  # (n,) 1 / Newton scale of each unknown
    res_scale: np.ndarray  # (n,) residual scales


class OutputData(NamedTuple):
    """What :func:`scalar_outputs` and :func:`phi_e_face_grad` need (fields as in
    :class:`KernelData`): a small tuple, because every call unboxes each field."""

    dims: np.ndarray
    dx: np.ndarray
    Bru: np.ndarray
    is_n: np.ndarray
    cmax_e: np.ndarray
    C0_e: np.ndarray
    w_e: np.ndarray
    d0_e: np.ndarray
    Ds_ref: np.ndarray
    E_Ds: np.ndarray
    sc: np.ndarray
    mk: np.ndarray
    mp: np.ndarray
    soc0: float
    soc100: float
    out_pos: np.ndarray  # int64 (len(KERNEL_OUTPUTS),) positions in SCALAR_OUTPUTS


@njit(cache=True, error_model="numpy")
def _slot(br, bc, L, kl, ku, nb):
    """Index into the flat work array of entry (row, col) given their banded positions.

    Layout: the band in transposed LAPACK storage (``nb`` blocks of ``L`` = 2 kl + ku + 1),
    then the temperature column ``u`` (nb), the temperature row ``v`` (nb) and the corner.
    A position of -1 means the temperature unknown, which borders the band.
    """
    if br < 0:
        if bc < 0:
            return L * nb + 2 * nb
        return L * nb + nb + bc
    if bc < 0:
        return L * nb + br
    return bc * L + kl + ku + br - bc


@njit(cache=True, error_model="numpy")
def step_system(
    x, z, I, hist, gam, thermal, kd, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT, R, W
):  # pragma: no cover - compiled
    """Fill ``R`` (step residual) and the bordered banded Newton matrix in ``W`` (see _slot).

    Step residual: rows of x are ``x - hist - gam * f(x, z, I)``, rows of z are ``g(x, z, I)``.
    Material values (``De`` ... ``ddUdT``) come from :func:`_materials`.
    """
    _step_system(
        x, z, I, hist, gam, thermal, kd, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT, R, W,
        True,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _step_system(
    x, z, I, hist, gam, thermal, kd, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT, R, W, jac
):  # pragma: no cover - compiled
    """:func:`step_system`; with ``jac`` False only ``R`` (``W`` untouched).

    The residual takes the same operations in the same order either way (bit-identical);
    every Jacobian-only value is computed inside the ``jac`` branches.
    """
    _step_band(
        x, z, I, hist, gam, thermal, kd, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT, R, W,
        jac, -1,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _step_band(
    x, z, I, hist, gam, thermal, kd, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT, R, W, jac,
    kb,
):  # fmt: skip  # pragma: no cover - compiled
    """:func:`_step_system` knowing the particle matrices' half-bandwidth ``kb``: every entry
    of ``kd.A0_e`` more than ``kb`` off the diagonal is zero (the caller guarantees it, as
    :func:`battery_env.model.condensed.build` checks); ``kb < 0``: not known.

    Finite-volume particle matrices are tridiagonal: their products and Jacobian entries
    take only the nonzero entries (within the band when ``kb >= 0``; tested for zero in any
    case), in their order. An exact zero adds nothing to a finite sum, so the residual and
    the matrix have the same bits as the dense loops had.
    """
    dims, dx, eps, Bru, elec, is_n = kd.dims, kd.dx, kd.eps, kd.Bru, kd.elec, kd.is_n
    aFdx, cmax_e, k_e, Ek_e, Rf_e, src_e = kd.aFdx, kd.cmax_e, kd.k_e, kd.Ek_e, kd.Rf_e, kd.src_e
    A0_e, B0_e, C0_e, w_e, d0_e = kd.A0_e, kd.B0_e, kd.C0_e, kd.Hw_e, kd.d0_e
    Ds_ref, E_Ds, pade, Hd0_e, sc = kd.Ds_ref, kd.E_Ds, kd.pade, kd.Hd0_e, kd.sc
    bpos, kl, ku = kd.bpos, kd.kl, kd.ku
    N, Ne, nn, nr = dims[0], dims[1], dims[2], dims[3]
    nx = N + Ne * nr + 1
    iT = N + Ne * nr
    nb = 2 * N + Ne * (nr + 2)  # all unknowns but T
    L = 2 * kl + ku + 1
    F, Rg, Tref, alpha, tp = sc[S_F], sc[S_RG], sc[S_TREF], sc[S_ALPHA], sc[S_TPLUS]
    cfl, theps = sc[S_CFLOOR], sc[S_THEPS]
    for i in range(R.size):
        R[i] = 0.0
    if jac:
        for i in range(W.size):
            W[i] = 0.0
    T = x[iT]
    ERT2 = 1.0 / (Rg * T * T)
    A_De = np.exp(sc[S_EDE] / Rg * (1.0 / Tref - 1.0 / T))
    A_k = np.exp(sc[S_EKAP] / Rg * (1.0 / Tref - 1.0 / T))
    Dsn = Ds_ref[0] * np.exp(E_Ds[0] / Rg * (1.0 / Tref - 1.0 / T))
    Dsp = Ds_ref[1] * np.exp(E_Ds[1] / Rg * (1.0 / Tref - 1.0 / T))
    nu = 2.0 * Rg * T * (1.0 - tp) / F
    mg = -gam  # factor on df entries in x rows

    # identity part of x rows and the residual skeleton x - hist
    for i in range(nx):
        R[i] = x[i] - hist[i]
    if jac:
        for i in range(nx):
            W[_slot(bpos[i], bpos[i], L, kl, ku, nb)] += 1.0
    fT = 0.0

    # ---------------- electrolyte diffusion and charge, face by face
    lcr = np.log(max(x[0], cfl))  # log of the clipped c of the face's right cell, carried on
    for f in range(N - 1):
        cl = x[f]
        cr = x[f + 1]
        ccl = max(cl, cfl)
        ccr = max(cr, cfl)
        # diffusion flux q (to the left)
        rl = dx[f] / (2.0 * De[f] * Bru[f])
        rr = dx[f + 1] / (2.0 * De[f + 1] * Bru[f + 1])
        rho = rl + rr
        dcf = cr - cl
        q = A_De * dcf / rho
        wl = 1.0 / (dx[f] * eps[f])
        wr = -1.0 / (dx[f + 1] * eps[f + 1])
        R[f] += mg * wl * q
        R[f + 1] += mg * wr * q
        livel = 1.0 if cl > cfl else 0.0
        liver = 1.0 if cr > cfl else 0.0
        if jac:
            drl = -dx[f] * dDe[f] * livel / (2.0 * De[f] * De[f] * Bru[f])
            drr = -dx[f + 1] * dDe[f + 1] * liver / (2.0 * De[f + 1] * De[f + 1] * Bru[f + 1])
            dq_l = A_De * (-1.0 / rho - dcf / (rho * rho) * drl)
            dq_r = A_De * (1.0 / rho - dcf / (rho * rho) * drr)
            W[_slot(bpos[f], bpos[f], L, kl, ku, nb)] += mg * wl * dq_l
            W[_slot(bpos[f], bpos[f + 1], L, kl, ku, nb)] += mg * wl * dq_r
            W[_slot(bpos[f + 1], bpos[f], L, kl, ku, nb)] += mg * wr * dq_l
            W[_slot(bpos[f + 1], bpos[f + 1], L, kl, ku, nb)] += mg * wr * dq_r
            if thermal:
                dq_T = q * sc[S_EDE] * ERT2
                W[_slot(bpos[f], bpos[iT], L, kl, ku, nb)] += mg * wl * dq_T
                W[_slot(bpos[f + 1], bpos[iT], L, kl, ku, nb)] += mg * wr * dq_T
        # electrolyte current ie on the face
        sl = dx[f] / (2.0 * kap[f] * Bru[f])
        sr = dx[f + 1] / (2.0 * kap[f + 1] * Bru[f + 1])
        sig = sl + sr
        lcl = lcr  # the previous face's right cell: the same argument, the same bits
        lcr = np.log(ccr)
        pel = z[f]
        per = z[f + 1]
        Delta = per - pel - nu * (lcr - lcl)
        ie = -A_k * Delta / sig
        if f != 0:
            R[nx + f] += ie  # side 0 (row f; not the gauge row 0)
        R[nx + f + 1] -= ie  # side 1 (as += -1.0 * ie)
        if jac:
            dsl = -dx[f] * dkap[f] * livel / (2.0 * kap[f] * kap[f] * Bru[f])
            dsr = -dx[f + 1] * dkap[f + 1] * liver / (2.0 * kap[f + 1] * kap[f + 1] * Bru[f + 1])
            di_pl = A_k / sig
            di_pr = -A_k / sig
            di_cl = -A_k * ((nu * livel / ccl) / sig - Delta / (sig * sig) * dsl)
            di_cr = -A_k * ((-nu * liver / ccr) / sig - Delta / (sig * sig) * dsr)
            di_T = ie * sc[S_EKAP] * ERT2 + A_k * (nu / T) * (lcr - lcl) / sig
            for side in range(2):
                row = f if side == 0 else f + 1
                if row == 0:
                    continue  # gauge row
                s = 1.0 if side == 0 else -1.0
                rz = nx + row
                W[_slot(bpos[rz], bpos[nx + f], L, kl, ku, nb)] += s * di_pl
                W[_slot(bpos[rz], bpos[nx + f + 1], L, kl, ku, nb)] += s * di_pr
                W[_slot(bpos[rz], bpos[f], L, kl, ku, nb)] += s * di_cl
                W[_slot(bpos[rz], bpos[f + 1], L, kl, ku, nb)] += s * di_cr
                if thermal:
                    W[_slot(bpos[rz], bpos[iT], L, kl, ku, nb)] += s * di_T
    # gauge: phi_e[0] = 0
    R[nx] = z[0]
    if jac:
        W[_slot(bpos[nx], bpos[nx], L, kl, ku, nb)] += 1.0

    # ---------------- solid charge balance (rows nx + N + e)
    o_ps = nx + N
    o_j = nx + N + Ne
    R[o_ps] -= I
    R[o_ps + Ne - 1] += I
    for e in range(Ne - 1):
        if e == nn - 1:
            continue  # no face between the electrodes
        sg = sc[S_SIGN] / dx[0] if e < nn else sc[S_SIGP] / dx[N - 1]
        isf = -sg * (z[N + e + 1] - z[N + e])
        R[o_ps + e] += isf
        R[o_ps + e + 1] -= isf
        if jac:
            W[_slot(bpos[o_ps + e], bpos[o_ps + e], L, kl, ku, nb)] += sg
            W[_slot(bpos[o_ps + e], bpos[o_ps + e + 1], L, kl, ku, nb)] += -sg
            W[_slot(bpos[o_ps + e + 1], bpos[o_ps + e + 1], L, kl, ku, nb)] += sg
            W[_slot(bpos[o_ps + e + 1], bpos[o_ps + e], L, kl, ku, nb)] += -sg

    # ---------------- per electrode cell: particle, kinetics, sources, heat
    dTsum = 0.0
    dTsum_h = 0.0
    ek_at = np.nan
    ek_f = 0.0
    for e in range(Ne):
        k = elec[e]
        neg = is_n[e] == 1
        Ds = Dsn if neg else Dsp
        j = z[N + Ne + e]
        ps = z[N + e]
        pe = z[k]
        cmax = cmax_e[e]
        base = N + e * nr
        dDs = Ds * (E_Ds[0] if neg else E_Ds[1]) * ERT2
        # particle states
        cs = d0_e[e] / Ds * j
        for a in range(nr):
            cs += C0_e[e, a] * x[base + a]
        for a in range(nr):
            acc = 0.0
            if pade:
                acc = A0_e[e, a, a] * x[base + a]
                if jac:
                    W[_slot(bpos[base + a], bpos[base + a], L, kl, ku, nb)] += (
                        mg * Ds * A0_e[e, a, a]
                    )
            else:
                # finite volumes: tridiagonal, so only the nonzero entries (in their order:
                # an exact zero adds nothing, the sum keeps its bits)
                b0, b1 = (max(0, a - kb), min(nr, a + kb + 1)) if kb >= 0 else (0, nr)
                for b in range(b0, b1):
                    a0 = A0_e[e, a, b]
                    if a0 != 0.0:
                        acc += a0 * x[base + b]
                        if jac:
                            W[_slot(bpos[base + a], bpos[base + b], L, kl, ku, nb)] += mg * Ds * a0
            R[base + a] += mg * (Ds * acc + B0_e[e, a] * j)
            if jac:
                W[_slot(bpos[base + a], bpos[o_j + e], L, kl, ku, nb)] += mg * B0_e[e, a]
                if thermal:
                    W[_slot(bpos[base + a], bpos[iT], L, kl, ku, nb)] += mg * dDs * acc
        # electrolyte source
        R[k] += mg * src_e[e] * j
        if jac:
            W[_slot(bpos[k], bpos[o_j + e], L, kl, ku, nb)] += mg * src_e[e]
        # electrolyte charge source (not in the gauge row)
        if k != 0:
            R[nx + k] -= aFdx[e] * j
            if jac:
                W[_slot(bpos[nx + k], bpos[o_j + e], L, kl, ku, nb)] += -aFdx[e]
        # solid charge source
        R[o_ps + e] += aFdx[e] * j
        if jac:
            W[_slot(bpos[o_ps + e], bpos[o_j + e], L, kl, ku, nb)] += aFdx[e]
        # kinetics
        lo = theps * cmax
        hi = (1.0 - theps) * cmax
        csc = min(max(cs, lo), hi)
        ce = max(x[k], cfl)
        if Ek_e[e] != ek_at:  # Arrhenius factor: once per distinct activation energy
            ek_at = Ek_e[e]
            ek_f = np.exp(Ek_e[e] / Rg * (1.0 / Tref - 1.0 / T))
        kT = k_e[e] * ek_f
        i0 = kT * np.sqrt(ce * csc * (cmax - csc))
        uu = F * j / (2.0 * i0)
        RTaF = Rg * T / (alpha * F)
        ash = np.arcsinh(uu)
        rj = o_j + e
        R[rj] = ps - pe - U[e] - F * Rf_e[e] * j - RTaF * ash
        sq = 0.0
        dg_dcs = 0.0
        if jac:
            livecs = 1.0 if (cs > lo and cs < hi) else 0.0
            livece = 1.0 if x[k] > cfl else 0.0
            sq = 1.0 / np.sqrt(1.0 + uu * uu)
            dlni0 = livecs * (0.5 / csc - 0.5 / (cmax - csc))
            dg_dcs = -dU[e] / cmax + RTaF * sq * uu * dlni0
            W[_slot(bpos[rj], bpos[o_ps + e], L, kl, ku, nb)] += 1.0
            W[_slot(bpos[rj], bpos[nx + k], L, kl, ku, nb)] += -1.0
            W[_slot(bpos[rj], bpos[k], L, kl, ku, nb)] += RTaF * sq * uu * 0.5 / ce * livece
            for a in range(nr):
                if C0_e[e, a] != 0.0:
                    W[_slot(bpos[rj], bpos[base + a], L, kl, ku, nb)] += dg_dcs * C0_e[e, a]
            dg_dj = -F * Rf_e[e] - RTaF * sq * F / (2.0 * i0) + dg_dcs * d0_e[e] / Ds
            W[_slot(bpos[rj], bpos[rj], L, kl, ku, nb)] += dg_dj
        if thermal:
            # heat: reaction term (and its derivatives)
            hw = Ub[e] - T * dUdT[e]
            fT -= aFdx[e] * j * hw
            if jac:
                dg_dT = (
                    -Rg / (alpha * F) * ash
                    + RTaF * sq * uu * Ek_e[e] * ERT2
                    - dg_dcs * d0_e[e] * j * dDs / (Ds * Ds)
                )
                W[_slot(bpos[rj], bpos[iT], L, kl, ku, nb)] += dg_dT
                dTsum += aFdx[e] * j * dUdT[e]
                Cth = sc[S_CTH]
                dPb = -aFdx[e] * j * (dUb[e] - T * ddUdT[e]) / cmax / Cth
                W[_slot(bpos[iT], bpos[rj], L, kl, ku, nb)] += mg * (
                    -aFdx[e] * hw / Cth + dPb * Hd0_e[e] / Ds
                )
                dTsum_h += dPb * (-Hd0_e[e] * j * dDs / (Ds * Ds))
                for a in range(nr):
                    if w_e[e, a] != 0.0:
                        W[_slot(bpos[iT], bpos[base + a], L, kl, ku, nb)] += mg * dPb * w_e[e, a]

    if thermal:
        Cth = sc[S_CTH]
        V = z[N + Ne - 1] - z[N] + I * sc[S_DVDI]
        fT += sc[S_H] * (sc[S_TAMB] - T) - I * V
        R[iT] += mg * fT / Cth
        if jac:
            W[_slot(bpos[iT], bpos[o_ps], L, kl, ku, nb)] += mg * I / Cth
            W[_slot(bpos[iT], bpos[o_ps + Ne - 1], L, kl, ku, nb)] += mg * (-I / Cth)
            W[_slot(bpos[iT], bpos[iT], L, kl, ku, nb)] += mg * ((-sc[S_H] + dTsum) / Cth + dTsum_h)


# ---------------------------------------------------------------- compiled material functions
# numba freezes these globals at compile time: MaterialKind values are never renumbered
MAT_CONST = int(MaterialKind.CONSTANT)
MAT_FIT = int(MaterialKind.FIT)
MAT_EXP = int(MaterialKind.EXP)
MAT_POLY = int(MaterialKind.POLY)
MAT_EXP_TANH = int(MaterialKind.EXP_TANH)
MAT_POWER_SUM = int(MaterialKind.POWER_SUM)
MAT_SPLINE = int(MaterialKind.SPLINE)
MAX_MAT_PARAMS = MAX_MATERIAL_COEFFS


@njit(cache=True, error_model="numpy", inline="always")
def fast_tanh(u):  # pragma: no cover - compiled
    """``tanh(u)`` as ``1 - 2 / (exp(2 u) + 1)``: one ``exp`` and one division, about 2.5x
    cheaper than libm's ``tanh``, within 3.4e-16 absolutely (the OCP fits add the terms, so
    absolute error is what counts); exactly +-1 in the tails, NaN stays NaN. The Python twins
    (:mod:`battery_env.params._fits_jit`, :mod:`battery_env.params.pybamm_materials`) use the
    same formula."""
    return 1.0 - 2.0 / (np.exp(2.0 * u) + 1.0)


@njit(cache=True, error_model="numpy", inline="always")
def power(y, p):  # pragma: no cover - compiled
    """``y ** p`` by multiplications for integer ``0 <= p <= 8`` and times ``sqrt(y)`` for the
    half-integers up to 8.5 (about 10x cheaper than libm's ``pow``, within a few ulp); any
    other ``p`` by ``pow``. :func:`battery_env.params.pybamm_materials.power` is the twin
    (the same operations in the same order, so the same bits)."""
    if not (p >= 0.0 and p <= 8.5):  # (NaN included)
        return y**p
    k = int(p)
    if p == k:
        if k == 0:
            return 1.0
        r = y
        for _ in range(k - 1):
            r *= y
        return r
    if p - k == 0.5:
        r = np.sqrt(y)
        for _ in range(k):
            r *= y
        return r
    return y**p


@njit(cache=True, error_model="numpy", inline="always")
def sinh_cosh(w):  # pragma: no cover - compiled
    """``(sinh(w), cosh(w))`` from one ``exp`` and one division (about 4x cheaper than both
    libm calls; ``sinh`` within 4.5e-16 absolutely for ``|w| < 1``, else 2 ulp relative)."""
    e = np.exp(w)
    ie = 1.0 / e
    return 0.5 * (e - ie), 0.5 * (e + ie)


@njit(cache=True, error_model="numpy")
def eval_material(kind, prm, xs, out_v, out_d):  # pragma: no cover - compiled
    """Value and derivative of a compiled material function at ``xs``.

    ``kind`` is a :class:`~battery_env.params.MaterialKind`, whose docstring gives the meaning
    of the coefficients ``prm``.
    """
    n = xs.size
    if kind == MAT_CONST:
        for i in range(n):
            out_v[i] = prm[0]
            out_d[i] = 0.0
    elif kind == MAT_EXP:
        for i in range(n):
            ev = prm[0] * np.exp(prm[1] * xs[i])
            out_v[i] = ev
            out_d[i] = prm[1] * ev
    elif kind == MAT_POLY:
        npoly = int(prm[0])
        for i in range(n):
            vv = 0.0
            dd = 0.0
            for q in range(npoly - 1, -1, -1):
                dd = dd * xs[i] + vv
                vv = vv * xs[i] + prm[1 + q]
            out_v[i] = vv
            out_d[i] = dd
    elif kind == MAT_EXP_TANH:
        ne = int(prm[2])
        nt = int(prm[3 + 3 * ne])
        o = 4 + 3 * ne
        for i in range(n):
            x = xs[i]
            vv = prm[0] + prm[1] * x
            dd = prm[1]
            for q in range(ne):
                ex = prm[3 + q] * np.exp(prm[3 + ne + q] * (x - prm[3 + 2 * ne + q]))
                vv += ex
                dd += prm[3 + ne + q] * ex
            for q in range(nt):
                a = prm[o + q]
                m = prm[o + nt + q]
                th = fast_tanh(m * (x - prm[o + 2 * nt + q]))
                vv += a * th
                dd += a * m * (1.0 - th * th)
            out_v[i] = vv
            out_d[i] = dd
    elif kind == MAT_POWER_SUM:
        sx = prm[0]
        npw = int(prm[1])
        for i in range(n):
            y = sx * xs[i]
            vv = 0.0
            dd = 0.0
            for q in range(npw):
                a = prm[2 + q]
                pw = prm[2 + npw + q]
                vv += a * power(y, pw)
                if pw != 0.0:
                    dd += a * pw * sx * power(y, pw - 1.0)
            out_v[i] = vv
            out_d[i] = dd
    elif kind == MAT_SPLINE:
        _eval_spline(prm, xs, out_v, out_d)
    else:
        k0, s, order = prm[0], prm[1], int(prm[2])
        c0, c1, c2 = prm[3], prm[4], prm[5]
        nt = int(prm[6])
        for i in range(n):
            t = s * xs[i]
            # exp(0 t) = 1 exactly at a finite t: skipped (NaN or inf t still go through exp)
            ex = c1 if c2 == 0.0 and abs(t) < np.inf else c1 * np.exp(c2 * t)
            g0 = c0 + ex
            g1 = c2 * ex
            g2 = c2 * c2 * ex
            g3 = c2 * c2 * c2 * ex
            for q in range(nt):
                a = prm[7 + q]
                b = prm[7 + nt + q]
                m = prm[7 + 2 * nt + q]
                th = fast_tanh(b + m * t)
                se = 1.0 - th * th
                g0 += a * th
                g1 += a * m * se
                if order != 0:  # g2, g3 only where used (the others' bits unchanged)
                    g2 += -2.0 * a * m * m * th * se
                    g3 += a * m * m * m * (-2.0 * se * se + 4.0 * th * th * se)
            if order == 0:
                out_v[i] = k0 * g0
                out_d[i] = k0 * s * g1
            elif order == 1:
                out_v[i] = k0 * g1
                out_d[i] = k0 * s * g2
            else:
                out_v[i] = k0 * g2
                out_d[i] = k0 * s * g3


@njit(cache=True, error_model="numpy")
def _eval_spline(prm, xs, out_v, out_d):  # pragma: no cover - compiled
    """``MaterialKind.SPLINE``: uniform-knot cubic Hermite spline, linear beyond the ends."""
    x0, h, nint = prm[0], prm[1], int(prm[2])
    ih = 1.0 / h
    oy = 3
    om = 3 + nint + 1
    for i in range(xs.size):
        u = (xs[i] - x0) * ih
        if u <= 0.0:
            out_d[i] = prm[om]
            out_v[i] = prm[oy] + prm[om] * (xs[i] - x0)
        elif u >= nint:
            out_d[i] = prm[om + nint]
            out_v[i] = prm[oy + nint] + prm[om + nint] * (xs[i] - x0 - nint * h)
        else:
            q = min(int(u), nint - 1)
            t = u - q
            y0, y1 = prm[oy + q], prm[oy + q + 1]
            m0, m1 = prm[om + q] * h, prm[om + q + 1] * h
            # Hermite basis: y0 h00 + m0 h10 + y1 h01 + m1 h11, t in [0, 1]
            t2 = t * t
            a = 2.0 * (y0 - y1) + m0 + m1
            b = 3.0 * (y1 - y0) - 2.0 * m0 - m1
            out_v[i] = y0 + t * (m0 + t * (b + t * a))
            out_d[i] = (m0 + 2.0 * b * t + 3.0 * a * t2) * ih


# ---------------------------------------------------------------- banded LU (partial pivoting)
@njit(cache=True, error_model="numpy")
def band_lu(abT, kl, ku, ipiv):  # pragma: no cover - compiled
    """LU of a band matrix in transposed LAPACK ``gbtrf`` storage (abT[col, row]), in place.

    Returns 0 on success, else the 1-based index of a zero pivot.
    """
    n = abT.shape[0]
    kv = kl + ku
    ju = 0
    for j in range(n):
        km = min(kl, n - 1 - j)
        jp = 0
        big = abs(abT[j, kv])
        for q in range(1, km + 1):
            a = abs(abT[j, kv + q])
            if a > big:
                big = a
                jp = q
        ipiv[j] = j + jp
        if big == 0.0:
            return j + 1
        ju = max(ju, min(j + ku + jp, n - 1))
        if jp != 0:
            tmp = abT[j, kv]
            abT[j, kv] = abT[j, kv + jp]
            abT[j, kv + jp] = tmp
        piv = abT[j, kv]
        # contiguous slices: the inner loops index from 0 (no negative-index wraparound),
        # which LLVM vectorises; each entry sees the same operations in the same order
        lj = abT[j, kv + 1 : kv + 1 + km]
        for q in range(km):
            lj[q] /= piv
        # the row swap and the update in one pass over the columns (each column's entries
        # are contiguous, the rows' are not: one strided sweep instead of two)
        for c in range(j + 1, ju + 1):
            o = kv + j - c
            tc = abT[c, o : o + 1 + km]
            if jp != 0:
                tmp = tc[0]
                tc[0] = tc[jp]
                tc[jp] = tmp
            ajc = tc[0]
            if ajc != 0.0:
                for q in range(km):
                    tc[q + 1] -= lj[q] * ajc
    return 0


@njit(cache=True, error_model="numpy")
def band_solve(abT, kl, ku, ipiv, b):  # pragma: no cover - compiled
    """Solve with the factors of :func:`band_lu`, overwriting ``b``."""
    n = abT.shape[0]
    kv = kl + ku
    for j in range(n):
        km = min(kl, n - 1 - j)
        p = ipiv[j]
        if p != j:
            tmp = b[j]
            b[j] = b[p]
            b[p] = tmp
        bj = b[j]
        if bj != 0.0:
            bs = b[j + 1 : j + 1 + km]  # slices: vectorised loops (see band_lu)
            cs = abT[j, kv + 1 : kv + 1 + km]
            for q in range(km):
                bs[q] -= cs[q] * bj
    for j in range(n - 1, -1, -1):
        b[j] /= abT[j, kv]
        bj = b[j]
        i0 = max(0, j - kv)
        bs = b[i0:j]
        cs = abT[j, kv + i0 - j : kv]
        for q in range(j - i0):
            bs[q] -= cs[q] * bj


@njit(cache=True, error_model="numpy")
def band_solve_2(abT, kl, ku, ipiv, b, c):  # pragma: no cover - compiled
    """:func:`band_solve` of two right-hand sides in one pass, overwriting ``b`` and ``c``:
    each sees the same operations in the same order as alone (the same bits), and the
    factors are read once."""
    n = abT.shape[0]
    kv = kl + ku
    for j in range(n):
        km = min(kl, n - 1 - j)
        p = ipiv[j]
        if p != j:
            tmp = b[j]
            b[j] = b[p]
            b[p] = tmp
            tmp = c[j]
            c[j] = c[p]
            c[p] = tmp
        bj = b[j]
        cj = c[j]
        ls = abT[j, kv + 1 : kv + 1 + km]
        if bj != 0.0:
            bs = b[j + 1 : j + 1 + km]
            for q in range(km):
                bs[q] -= ls[q] * bj
        if cj != 0.0:
            cs = c[j + 1 : j + 1 + km]
            for q in range(km):
                cs[q] -= ls[q] * cj
    for j in range(n - 1, -1, -1):
        dg = abT[j, kv]
        b[j] /= dg
        c[j] /= dg
        bj = b[j]
        cj = c[j]
        i0 = max(0, j - kv)
        us = abT[j, kv + i0 - j : kv]
        bs = b[i0:j]
        cs = c[i0:j]
        for q in range(j - i0):
            bs[q] -= us[q] * bj
            cs[q] -= us[q] * cj


# ---------------------------------------------------------------- one whole implicit step
@njit(cache=True, error_model="numpy")
def _materials(
    x, z, thermal, kd, Ds_n, Ds_p, cc, cs, th, thb, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT
):  # pragma: no cover - compiled
    """Material values at an iterate; ``Hw_e``/``Hd0_e`` give the heat-OCP stoichiometry."""
    _materials_pu(
        x, z, thermal, kd, Ds_n, Ds_p, cc, cs, th, thb, De, dDe, kap, dkap, U, dU, Ub, dUb,
        dUdT, ddUdT, np.empty((2, 0)), True,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _ocp_at(kd, e, th, U, dU):  # pragma: no cover - compiled
    """OCP and slope of electrode cell ``e`` at ``th[e]`` (one element of the array call:
    the same arithmetic, so the same bits)."""
    mat = M_OCP_N if e < kd.dims[2] else M_OCP_P
    eval_material(kd.mk[mat], kd.mp[mat], th[e : e + 1], U[e : e + 1], dU[e : e + 1])


@njit(cache=True, error_model="numpy")
def _materials_pu(
    x, z, thermal, kd, Ds_n, Ds_p, cc, cs, th, thb, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT,
    ddUdT, pu, jac,
):  # fmt: skip  # pragma: no cover - compiled
    """:func:`_materials`, reusing OCP values already at hand (never recomputing one twice).

    ``pu[0, e]`` is a stoichiometry where :func:`_project_fluxes` evaluated the OCP of cell
    ``e``, ``pu[1, e]`` its value: with ``jac`` False (the slope not needed), an equal
    ``th[e]`` takes that value; with a third row ``pu[2, e]`` (the slope there), so does an
    assembly with ``jac`` True, value and slope. The heat OCP at ``thb[e]`` equal to
    ``th[e]`` (heat OCP at the surface) takes the surface OCP and slope. A function's value
    at the same argument is the same bits, so the results are those of evaluating everything.
    """
    dims, is_n, cmax_e, C0_e, w_e = kd.dims, kd.is_n, kd.cmax_e, kd.C0_e, kd.Hw_e
    d0_e, Hd0_e, mk, mp, cfl = kd.d0_e, kd.Hd0_e, kd.mk, kd.mp, kd.sc[S_CFLOOR]
    N, Ne, nn, nr = dims[0], dims[1], dims[2], dims[3]
    for k in range(N):
        cc[k] = max(x[k], cfl)
    eval_material(mk[M_DE], mp[M_DE], cc, De, dDe)
    eval_material(mk[M_KAPPA], mp[M_KAPPA], cc, kap, dkap)
    for e in range(Ne):
        base = N + e * nr
        Ds = Ds_n if is_n[e] == 1 else Ds_p
        acc = d0_e[e] / Ds * z[N + Ne + e]
        accb = Hd0_e[e] / Ds * z[N + Ne + e]
        for a in range(nr):
            acc += C0_e[e, a] * x[base + a]
            accb += w_e[e, a] * x[base + a]
        cs[e] = acc
        th[e] = acc / cmax_e[e]
        thb[e] = accb / cmax_e[e]
    # (+0 and -0 compare equal but may differ as arguments: never reused)
    hits = 0
    if pu.shape[1] == Ne and (not jac or pu.shape[0] > 2):
        for e in range(Ne):
            if th[e] == pu[0, e] and th[e] != 0.0:
                hits += 1
    if hits == 0:
        eval_material(mk[M_OCP_N], mp[M_OCP_N], th[:nn], U[:nn], dU[:nn])
        eval_material(mk[M_OCP_P], mp[M_OCP_P], th[nn:], U[nn:], dU[nn:])
    else:
        for e in range(Ne):
            if th[e] == pu[0, e] and th[e] != 0.0:
                U[e] = pu[1, e]
                if jac:
                    dU[e] = pu[2, e]  # (a slope stored with the value: three rows)
            else:
                _ocp_at(kd, e, th, U, dU)
    if thermal:
        hits = 0
        for e in range(Ne):
            if thb[e] == th[e] and th[e] != 0.0:
                hits += 1
        if hits == 0:
            eval_material(mk[M_OCP_N], mp[M_OCP_N], thb[:nn], Ub[:nn], dUb[:nn])
            eval_material(mk[M_OCP_P], mp[M_OCP_P], thb[nn:], Ub[nn:], dUb[nn:])
        else:
            for e in range(Ne):
                if thb[e] == th[e] and th[e] != 0.0:
                    Ub[e] = U[e]
                    dUb[e] = dU[e]  # (not needed, so possibly stale, without jac)
                else:
                    _ocp_at(kd, e, thb, Ub, dUb)
        eval_material(mk[M_DUDT_N], mp[M_DUDT_N], thb[:nn], dUdT[:nn], ddUdT[:nn])
        eval_material(mk[M_DUDT_P], mp[M_DUDT_P], thb[nn:], dUdT[nn:], ddUdT[nn:])


@njit(cache=True, error_model="numpy")
def _project_fluxes(y, kd, tmp):  # pragma: no cover - compiled
    """Put every pore-wall flux j on its Butler-Volmer curve, other unknowns fixed.

    Per electrode cell, ``phi_s - phi_e - U - F R_f j = (RT / alpha F) w`` with
    ``j = (2 i0 / F) sinh(w)`` is one increasing scalar equation in ``w``, solved by Newton
    from the film-free root (monotone from there). This globalises the outer Newton: the
    asinh kinetics otherwise make it overshoot after large current changes.
    """
    _project_fluxes_pu(y, kd, tmp, np.empty((2, 0)))


@njit(cache=True, error_model="numpy")
def _project_fluxes_pu(y, kd, tmp, pu):  # pragma: no cover - compiled
    """:func:`_project_fluxes`; with ``pu`` of shape (2, Ne), the stoichiometry and OCP
    value of its last OCP evaluation per cell go to ``pu[0]`` and ``pu[1]`` (see
    :func:`_materials_pu`); with shape (3, Ne), its slope to ``pu[2]`` too."""
    sc, dims, elec, is_n, cmax_e = kd.sc, kd.dims, kd.elec, kd.is_n, kd.cmax_e
    k_e, Ek_e, Rf_e, C0_e, d0_e = kd.k_e, kd.Ek_e, kd.Rf_e, kd.C0_e, kd.d0_e
    Ds_ref, E_Ds, mk, mp = kd.Ds_ref, kd.E_Ds, kd.mk, kd.mp
    N, Ne, nn, nr = dims[0], dims[1], dims[2], dims[3]
    nx = N + Ne * nr + 1
    F, Rg, Tref, alpha = sc[S_F], sc[S_RG], sc[S_TREF], sc[S_ALPHA]
    cfl, theps = sc[S_CFLOOR], sc[S_THEPS]
    T = y[nx - 1]
    Ds_n = Ds_ref[0] * np.exp(E_Ds[0] / Rg * (1.0 / Tref - 1.0 / T))
    Ds_p = Ds_ref[1] * np.exp(E_Ds[1] / Rg * (1.0 / Tref - 1.0 / T))
    RTaF = Rg * T / (alpha * F)
    ek_at = np.nan
    ek_f = 0.0
    for e in range(Ne):
        k = elec[e]
        Ds = Ds_n if is_n[e] == 1 else Ds_p
        cmax = cmax_e[e]
        ij = nx + N + Ne + e
        for _rep in range(2 if d0_e[e] != 0.0 else 1):
            cs = d0_e[e] / Ds * y[ij]
            for a in range(nr):
                cs += C0_e[e, a] * y[N + e * nr + a]
            tmp[0] = cs / cmax
            mat = M_OCP_N if e < nn else M_OCP_P
            eval_material(mk[mat], mp[mat], tmp[:1], tmp[1:2], tmp[2:3])
            if pu.shape[1] == Ne:
                pu[0, e] = tmp[0]
                pu[1, e] = tmp[1]
                if pu.shape[0] > 2:
                    pu[2, e] = tmp[2]
            csc = min(max(cs, theps * cmax), (1.0 - theps) * cmax)
            ce = max(y[k], cfl)
            if Ek_e[e] != ek_at:  # once per distinct activation energy
                ek_at = Ek_e[e]
                ek_f = np.exp(Ek_e[e] / Rg * (1.0 / Tref - 1.0 / T))
            i0 = k_e[e] * ek_f * np.sqrt(ce * csc * (cmax - csc))
            A = y[nx + N + e] - y[nx + k] - tmp[1]
            K = F * Rf_e[e] * 2.0 * i0 / F  # film drop per unit sinh(w)
            w = A / RTaF
            if K == 0.0:
                pass  # no film: w = A / RTaF is the root (the loop below would stop there)
            else:
                for _it in range(30):
                    sh, ch = sinh_cosh(w)
                    h = RTaF * w + K * sh - A
                    dh = RTaF + K * ch
                    step = h / dh
                    w -= step
                    if abs(step) < 1e-12 * (1.0 + abs(w)):
                        break
            y[ij] = 2.0 * i0 / F * sinh_cosh(w)[0]


#: :func:`shift_levels` stops its scalar Newton when the shift moves less than this [V] (a
#: guess this close is far inside Newton's first update, ~1e-3 V after a jump)
SHIFT_TOL = 1e-6
#: and gives up (the guess unchanged) on a shift larger than this [V]
SHIFT_MAX = 0.5


@njit(cache=True, error_model="numpy")
def shift_work_size(kd):  # pragma: no cover - compiled
    """Length of the float work array :func:`shift_levels` takes."""
    return 3 * kd.dims[1] + 3


@njit(cache=True, error_model="numpy")
def shift_levels(y, kd, wk):  # pragma: no cover - compiled
    """Second-order part of the Newton guess after a current change, in place on ``y``.

    The current-sensitivity predictor is linear in the change, and the Butler-Volmer
    kinetics are not: after a jump of 1-2C its potentials are off by up to 0.2 V (the
    overpotential grows like ``asinh``, not linearly). This shifts the solid potential of
    each electrode by one constant ``delta`` so that its fluxes, each put on its own
    Butler-Volmer curve at the shifted potentials (as :func:`_project_fluxes` does), carry
    the electrode's current exactly (the sum of the predictor's fluxes, which the linear
    predictor already gets right): one monotone scalar equation per electrode, solved by
    Newton from ``delta = 0``. The fluxes are left on their curves. On the paper cell with
    a jump in [-1, 1] C every step this saves about half a Newton iteration per step (3.53
    to 3.0, measured with the 1e-3 refactorisation rule) and, with the smaller first
    update, most second factorisations.

    Only for Pade particles (surface concentrations independent of the flux, the models
    with the flux projection); otherwise ``y`` is left unchanged, and so is an electrode
    whose shift is not finite, exceeds :data:`SHIFT_MAX` or does not converge in 12
    iterations. Returns whether it shifted either. ``wk``: float work array of at least
    :func:`shift_work_size` entries (contents on entry do not matter).
    """
    sc, dims, elec, cmax_e = kd.sc, kd.dims, kd.elec, kd.cmax_e
    k_e, Ek_e, Rf_e, C0_e, aFdx, mk, mp = kd.k_e, kd.Ek_e, kd.Rf_e, kd.C0_e, kd.aFdx, kd.mk, kd.mp
    N, Ne, nn, nr = dims[0], dims[1], dims[2], dims[3]
    nx = N + Ne * nr + 1
    if not kd.pade or y.size != nx + N + 2 * Ne or wk.size < 3 * Ne + 3 or elec.size != Ne:
        return False
    F, Rg, Tref, alpha = sc[S_F], sc[S_RG], sc[S_TREF], sc[S_ALPHA]
    cfl, theps = sc[S_CFLOOR], sc[S_THEPS]
    T = y[nx - 1]
    RTaF = Rg * T / (alpha * F)
    U = wk[:Ne]
    i0 = wk[Ne : 2 * Ne]
    jn = wk[2 * Ne : 3 * Ne]
    tmp = wk[3 * Ne : 3 * Ne + 3]
    ek_at = np.nan
    ek_f = 0.0
    for e in range(Ne):
        cs = 0.0
        for a in range(nr):
            cs += C0_e[e, a] * y[N + e * nr + a]
        cmax = cmax_e[e]
        tmp[0] = cs / cmax
        mat = M_OCP_N if e < nn else M_OCP_P
        eval_material(mk[mat], mp[mat], tmp[:1], tmp[1:2], tmp[2:3])
        U[e] = tmp[1]
        csc = min(max(cs, theps * cmax), (1.0 - theps) * cmax)
        ce = max(y[elec[e]], cfl)
        if Ek_e[e] != ek_at:
            ek_at = Ek_e[e]
            ek_f = np.exp(Ek_e[e] / Rg * (1.0 / Tref - 1.0 / T))
        i0[e] = k_e[e] * ek_f * np.sqrt(ce * csc * (cmax - csc))
    o_ps = nx + N
    o_j = nx + N + Ne
    shifted = False
    for side in range(2):
        e0, e1 = (0, nn) if side == 0 else (nn, Ne)
        target = 0.0
        for e in range(e0, e1):
            target += aFdx[e] * y[o_j + e]
        delta = 0.0
        done = False
        for _outer in range(12):
            S = 0.0
            dS = 0.0
            for e in range(e0, e1):
                A = y[o_ps + e] + delta - y[nx + elec[e]] - U[e]
                K = 2.0 * Rf_e[e] * i0[e]
                w = A / RTaF
                if K != 0.0:
                    for _it in range(30):
                        sh, ch = sinh_cosh(w)
                        step = (RTaF * w + K * sh - A) / (RTaF + K * ch)
                        w -= step
                        if abs(step) < 1e-12 * (1.0 + abs(w)):
                            break
                sh, ch = sinh_cosh(w)
                g = 2.0 * i0[e] / F
                jn[e] = g * sh
                S += aFdx[e] * jn[e]
                dS += aFdx[e] * g * ch / (RTaF + K * ch)  # dj/d(delta) on the curve
            step = (S - target) / dS
            if not np.isfinite(step) or abs(delta - step) > SHIFT_MAX:
                break  # this electrode left as it was
            if abs(step) < SHIFT_TOL:
                done = True  # the fluxes in jn are those at delta (within SHIFT_TOL)
                break
            delta -= step
        if done:
            shifted = True
            for e in range(e0, e1):
                y[o_ps + e] += delta
                y[o_j + e] = jn[e]
    return shifted


@njit(cache=True, error_model="numpy")
def _residual_norm(R, res_scale):
    m = 0.0
    for i in range(R.size):
        a = abs(R[i]) * res_scale[i]
        if not a <= 1e300:  # NaN or inf
            return np.inf
        if a > m:
            m = a
    return m


#: :func:`newton_step` refactorises while the scaled update exceeds this (full Newton). 1e-2
#: since session 7 (1e-3 before): 0.45 fewer factorisations per 1 s step for 0.05 more
#: iterations; the stopping test, and so the tolerance's meaning, is unchanged.
FULL_NEWTON_ABOVE = 1e-2


@njit(cache=True, error_model="numpy")
def _converged_after(unorm, prev, tol):  # pragma: no cover - compiled
    """Whether :func:`newton_step` stops after a full step with scaled update ``unorm``
    (previous one ``prev``, -1 after a refactorisation): its stopping test."""
    if unorm < tol:
        return True
    if prev > 0.0:
        rate = unorm / prev
        return rate < 1.0 and rate / (1.0 - rate) * unorm < tol
    return False


@njit(cache=True, error_model="numpy")
def _refactor_after(lam, unorm, prev, tol):  # pragma: no cover - compiled
    """Whether :func:`newton_step` refactorises after accepting a step ``lam`` with scaled
    update ``unorm`` (previous one ``prev``, -1 after a refactorisation): its decisions in
    the same order."""
    if lam < 1.0:
        return True
    if unorm < tol:
        return False
    if prev > 0.0:
        rate = unorm / prev
        if rate < 1.0 and rate / (1.0 - rate) * unorm < tol:
            return False
        if rate > 0.1:
            return True
    return unorm > FULL_NEWTON_ABOVE


@njit(cache=True, error_model="numpy")
def border_back(R, rb, uf, vf, den, border, iT, thermal, d):  # pragma: no cover - compiled
    """Finish a bordered solve: ``rb`` holds the banded block's solution for ``R``'s banded
    rows, ``uf`` its solution for the temperature column, ``vf`` the temperature row and
    ``den`` its Schur complement; writes the whole correction into ``d`` (``y`` order)."""
    nb = rb.size
    num = R[iT]
    if thermal:
        for k in range(nb):
            num -= vf[k] * rb[k]
    dT = num / den
    d[iT] = dT
    for k in range(nb):
        d[border[k]] = rb[k] - uf[k] * dT if thermal else rb[k]


@njit(cache=True, error_model="numpy")
def bordered_solve(
    abT, kl, ku, ipiv, uf, vf, den, border, iT, thermal, R, rb, d
):  # pragma: no cover - compiled
    """Solve the bordered Newton system (banded block factorised by :func:`band_lu`, the
    temperature border as in :func:`border_back`) for ``R`` into ``d``; ``rb`` is scratch
    of the banded size."""
    for k in range(rb.size):
        rb[k] = R[border[k]]
    band_solve(abT, kl, ku, ipiv, rb)
    border_back(R, rb, uf, vf, den, border, iT, thermal, d)


@njit(cache=True, error_model="numpy")
def converged_domain(y, kd):  # pragma: no cover - compiled
    """Domain of a converged point ``y = [x; z]``: ``(status, index, value)``, status 0,
    5 (c_e <= 0 in cell ``index``) or 6 (a surface stoichiometry outside its OCP-fit window
    in electrode cell ``index``), as :func:`newton_step` reports them."""
    dims, is_n, cmax_e = kd.dims, kd.is_n, kd.cmax_e
    C0_e, d0_e, Ds_ref, E_Ds, sc = kd.C0_e, kd.d0_e, kd.Ds_ref, kd.E_Ds, kd.sc
    N, Ne, nr = dims[0], dims[1], dims[3]
    nx = N + Ne * nr + 1
    for k in range(N):
        if y[k] <= 0.0:
            return 5, k, y[k]
    Rg, Tref = sc[S_RG], sc[S_TREF]
    T = y[nx - 1]
    Ds_n = Ds_ref[0] * np.exp(E_Ds[0] / Rg * (1.0 / Tref - 1.0 / T))
    Ds_p = Ds_ref[1] * np.exp(E_Ds[1] / Rg * (1.0 / Tref - 1.0 / T))
    for e in range(Ne):
        Ds = Ds_n if is_n[e] == 1 else Ds_p
        acc = d0_e[e] / Ds * y[nx + N + Ne + e]
        for a in range(nr):
            acc += C0_e[e, a] * y[N + e * nr + a]
        t = acc / cmax_e[e]
        neg = is_n[e] == 1
        if t < (sc[S_WN_LO] if neg else sc[S_WP_LO]) or t > (sc[S_WN_HI] if neg else sc[S_WP_HI]):
            return 6, e, t
    return 0, -1, 0.0


@njit(cache=True, error_model="numpy")
def current_rhs(y, I, gam, thermal, kd, d):  # pragma: no cover - compiled
    """``-dR/dI`` of the step system at the converged ``y`` into ``d`` (``y`` order): the
    right-hand side whose solve with the Newton matrix is the current sensitivity
    ``dy/dI``. ``R`` depends on ``I`` through the two collector-current rows and, when
    ``thermal``, the Joule heat in the temperature row (step factor ``gam``)."""
    dims, sc = kd.dims, kd.sc
    N, Ne, nr = dims[0], dims[1], dims[3]
    nx = N + Ne * nr + 1
    o_ps = nx + N
    for k in range(d.size):
        d[k] = 0.0
    d[o_ps] = 1.0
    d[o_ps + Ne - 1] = -1.0
    if thermal:
        V = y[nx + N + Ne - 1] - y[nx + N] + I * sc[S_DVDI]
        d[nx - 1] = gam * (-(V + I * sc[S_DVDI])) / sc[S_CTH]


@njit(cache=True, error_model="numpy")
def newton_work_size(kd):  # pragma: no cover - compiled
    """Lengths ``(float, int)`` of the work arrays :func:`newton_step_ws` takes."""
    dims, kl, ku = kd.dims, kd.kl, kd.ku
    N, Ne, nr = dims[0], dims[1], dims[3]
    n = 2 * N + Ne * (nr + 2) + 1
    nb = n - 1
    size = (2 * kl + ku + 1) * nb + 2 * nb + 1
    return 3 * size + 4 * n + nb + 14 * max(N, Ne) + 3 + 3 * Ne, nb


@njit(cache=True, error_model="numpy")
def newton_step(
    y, hist, gam, I, thermal, kd, tol, max_iter, project, sens
):  # pragma: no cover - compiled
    """Damped Newton iterations for one implicit step, in place on ``y = [x; z]``.

    The Jacobian is factorised on the first iteration, after any damped step, while the
    scaled update exceeds :data:`FULL_NEWTON_ABOVE` (1e-2) and whenever the contraction rate
    exceeds 0.1 (otherwise it is reused: simplified Newton). A step is
    accepted when the scaled residual max-norm decreases; a fresh-Jacobian step that does
    not is halved (backtracking), a stale one triggers a refactorisation. Stopping uses the
    estimated error ``rate / (1 - rate) * |delta|`` of the scaled update. Returns
    ``(status, iterations, index, value)``: 0 converged, 1 singular matrix, 2 non-finite
    update, 3 no descent, 4 iteration limit, 5 converged but c_e <= 0 in cell ``index``,
    6 converged but a surface stoichiometry outside its OCP-fit window in electrode cell
    ``index``.
    On success ``sens`` holds ``dy/dI`` of the step (from the last factorisation), the
    caller's predictor for the next step after a current change.

    A full step that meets the stopping test is taken without assembling its residual
    (the acceptance test alone reads it, and passes there: the residual is below 1e-9 or
    smaller than the last one on every step of ``scripts/fingerprint_steps.py``, whose bits
    are those of the kernel that assembled it). With the flux projection, the converged
    point is that last Newton iterate itself, not its projection: the projection keeps the
    iterates on the kinetics, and the Newton iterate satisfies the linear rows (the charge
    balances ``sum a F j dx = +-I``, so lithium conservation) to round-off, where the
    projection after a simplified (stale-matrix) step would move them by up to the
    tolerance. Both lie within the tolerance of the solution. Work arrays:
    :func:`newton_step_ws`.
    """
    nf, ni = newton_work_size(kd)
    return newton_step_ws(
        y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, np.empty(nf),
        np.empty(ni, dtype=np.int64),
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def newton_step_ws(
    y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, fw, iw
):  # pragma: no cover - compiled
    """:func:`newton_step` in caller-owned work arrays (no allocation): ``fw`` float64 and
    ``iw`` int64, at least the lengths :func:`newton_work_size` gives; their contents on
    entry do not matter (the same bits as with fresh arrays).
    """
    dims, dx, elec = kd.dims, kd.dx, kd.elec
    bpos, border, kl, ku = kd.bpos, kd.border, kd.kl, kd.ku
    inv_scale, res_scale = kd.inv_scale, kd.res_scale
    N, Ne = dims[0], dims[1]
    nr = dims[3]
    nx = N + Ne * nr + 1
    n = y.size
    if (
        n != nx + N + 2 * Ne
        or hist.size != nx
        or sens.size != n
        or bpos.size != n
        or border.size != n - 1
        or inv_scale.size != n
        or res_scale.size != n
        or dx.size != N
        or elec.size != Ne
    ):
        return 7, 0, -1, 0.0  # never index out of bounds on mismatched arrays
    iT = nx - 1
    nb = n - 1
    L = 2 * kl + ku + 1
    size = L * nb + 2 * nb + 1
    m = max(N, Ne)
    if fw.size < 3 * size + 4 * n + nb + 14 * m + 3 + 3 * Ne or iw.size < nb:
        return 7, 0, -1, 0.0
    # work arrays, views of fw: no zeroing needed (assembly zeroes what it fills, the LU
    # works on a copy)
    o = 0
    R = fw[o : o + n]  # residual at the current iterate y
    o += n
    W = fw[o : o + size]  # Jacobian at y, when wvalid
    o += size
    Rt = fw[o : o + n]  # residual at a trial point
    o += n
    Wt = fw[o : o + size]  # Jacobian at a trial point
    o += size
    Wf = fw[o : o + size]  # the factorised matrix
    o += size
    abT = Wf[: L * nb].reshape((nb, L))
    uf = Wf[L * nb : L * nb + nb]
    vf = Wf[L * nb + nb : L * nb + 2 * nb]
    ipiv = iw[:nb]
    rb = fw[o : o + nb]
    o += nb
    d = fw[o : o + n]
    o += n
    yt = fw[o : o + n]
    o += n
    mw = fw[o : o + 14 * m].reshape((14, m))  # material values at an iterate (see assemble)
    o += 14 * m
    mw[:, :] = 0.0
    tmp3 = fw[o : o + 3]
    o += 3
    # OCP values and slopes of the last flux projection (see _materials_pu); none yet
    npu = Ne if project else 0
    pu = fw[o : o + 3 * npu].reshape((3, npu))
    pu[:, :] = np.nan

    def assemble_at(yy, RR, WW, jac):
        _assemble(yy[:nx], yy[nx:], I, hist, gam, thermal, kd, mw, RR, WW, jac, pu)
        return _residual_norm(RR, res_scale)

    rnorm = assemble_at(y, R, W, True)
    wvalid = True
    if not np.isfinite(rnorm):
        return 2, 0, -1, 0.0
    prev = -1.0
    refactor = True
    den = 1.0
    status = 4
    its = max_iter
    for it in range(max_iter):
        fresh = refactor
        solved = False  # rb holds this iteration's solve
        if refactor:
            # the Jacobian at y: assembled now if the step to y skipped it (the same
            # arithmetic as at the trial, so the same matrix), then factorised in place
            if not wvalid:
                assemble_at(y, Rt, W, True)
            W, Wf = Wf, W
            wvalid = False
            abT = Wf[: L * nb].reshape((nb, L))
            uf = Wf[L * nb : L * nb + nb]
            vf = Wf[L * nb + nb : L * nb + 2 * nb]
            if band_lu(abT, kl, ku, ipiv) != 0:
                return 1, it, -1, 0.0
            den = Wf[size - 1]
            if thermal:
                # the temperature border and this iteration's update in one solve
                for k in range(nb):
                    rb[k] = R[border[k]]
                band_solve_2(abT, kl, ku, ipiv, uf, rb)
                solved = True
                for k in range(nb):
                    den -= vf[k] * uf[k]
            refactor = False
            prev = -1.0
        if not solved:
            for k in range(nb):
                rb[k] = R[border[k]]
            band_solve(abT, kl, ku, ipiv, rb)
        border_back(R, rb, uf, vf, den, border, iT, thermal, d)
        unorm = 0.0
        for k in range(n):
            if not np.isfinite(d[k]):
                return 2, it, -1, 0.0
            a = abs(d[k]) * inv_scale[k]
            if a > unorm:
                unorm = a
        # line search on the scaled residual, fluxes projected on their kinetics
        lam = 1.0
        accepted = False
        converged = False
        need = True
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
            if lam == 1.0 and _converged_after(unorm, prev, tol):
                # the full step ends the iteration (the decisions below): its residual is
                # read by the acceptance test only, which it passes (see the docstring)
                converged = True
                break
            # will the next iteration factorise the Jacobian at yt, if accepted? (the
            # decisions below, which depend on lam, unorm and prev only) If not, the trial
            # needs its residual only.
            need = _refactor_after(lam, unorm, prev, tol) and it + 1 < max_iter
            rt = assemble_at(yt, Rt, Wt, need)
            if rt <= rnorm or rt < 1e-9:
                accepted = True
                break
            if not fresh:
                break
            lam *= 0.5
        if converged:
            # the Newton iterate, not its flux projection (see the docstring)
            for k in range(n):
                y[k] = y[k] - d[k] if project else yt[k]
            status = 0
            its = it + 1
            break
        if not accepted:
            if fresh:
                return 3, it + 1, -1, 0.0
            refactor = True  # stale Jacobian: refactorise at the same point
            continue
        # (a full step meeting the stopping test below ends on the Newton iterate too; the
        # compiled kernel stops in the line search instead, with the same decision)
        ends = lam == 1.0 and project and unorm < tol
        if lam == 1.0 and project and prev > 0.0:
            rate = unorm / prev
            ends = ends or (rate < 1.0 and rate / (1.0 - rate) * unorm < tol)
        for k in range(n):
            y[k] = y[k] - d[k] if ends else yt[k]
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
                status = 0
                its = it + 1
                break
            if rate > 0.1:
                refactor = True
        if unorm > FULL_NEWTON_ABOVE:
            refactor = True  # far from the solution: keep full Newton
        prev = unorm
    if status != 0:
        return status, its, -1, 0.0
    dst, idx, val = converged_domain(y, kd)
    if dst != 0:
        return dst, its, idx, val
    # sensitivity dy/dI = -J^-1 dR/dI
    current_rhs(y, I, gam, thermal, kd, d)
    bordered_solve(abT, kl, ku, ipiv, uf, vf, den, border, iT, thermal, d, rb, sens)
    return 0, its, -1, 0.0


@njit(cache=True, error_model="numpy")
def bounded_face(v0, v1, w, lo, hi):  # pragma: no cover - compiled
    """Face value ``v0 + d`` with ``d = w (v0 - v1)``, bounded reconstruction in (lo, hi).

    The increment passes a soft limiter, ``v0 + m tanh(d / m)`` with ``m`` the distance
    from ``v0`` to the bound ``d`` points at: the linear extrapolation to third order in
    ``d / m`` (C2 at d = 0), and never past a bound when ``v0`` is inside.
    """
    d = w * (v0 - v1)
    m = hi - v0 if d >= 0.0 else v0 - lo
    if m == np.inf:
        return v0 + d
    if m <= 0.0:
        return v0
    return v0 + m * np.tanh(d / m)


@njit(cache=True, error_model="numpy")
def scalar_outputs(x, z, I, t, od, out):  # pragma: no cover - compiled
    """The scalar outputs of a state into ``out``, each at its ``kd.out_pos`` position (the
    compiled twin of ``ReferenceEngine.scalars``)."""
    sc, dims, dx, Bru, is_n, cmax_e = od.sc, od.dims, od.dx, od.Bru, od.is_n, od.cmax_e
    C0_e, w_e, d0_e, Ds_ref, E_Ds = od.C0_e, od.w_e, od.d0_e, od.Ds_ref, od.E_Ds
    mk, mp, pos = od.mk, od.mp, od.out_pos
    N, Ne, nn, nr = dims[0], dims[1], dims[2], dims[3]
    npc = Ne - nn
    ok = x.size == N + Ne * nr + 1 and z.size == N + 2 * Ne and dx.size == N
    if not ok or pos.size != len(KERNEL_OUTPUTS) or out.size < pos.size:
        for q in range(out.size):
            out[q] = np.nan  # never index out of bounds on mismatched arrays
        return
    Rg, Tref, F = sc[S_RG], sc[S_TREF], sc[S_F]
    cfl = sc[S_CFLOOR]
    T = x[N + Ne * nr]
    Ds_n = Ds_ref[0] * np.exp(E_Ds[0] / Rg * (1.0 / Tref - 1.0 / T))
    Ds_p = Ds_ref[1] * np.exp(E_Ds[1] / Rg * (1.0 / Tref - 1.0 / T))
    ts = np.empty(Ne)
    mb_n = 0.0
    mb_p = 0.0
    for e in range(Ne):
        Ds = Ds_n if is_n[e] == 1 else Ds_p
        acc = d0_e[e] / Ds * z[N + Ne + e]
        accb = 0.0
        for a in range(nr):
            acc += C0_e[e, a] * x[N + e * nr + a]
            accb += w_e[e, a] * x[N + e * nr + a]
        ts[e] = acc / cmax_e[e]
        if e < nn:
            mb_n += accb / cmax_e[e]
        else:
            mb_p += accb / cmax_e[e]
    mb_n /= nn
    mb_p /= npc
    V = z[N + Ne - 1] - z[N] + I * sc[S_DVDI]
    tmp = np.empty(2)
    dtmp = np.empty(2)
    tmp[0] = mb_n
    eval_material(mk[M_OCP_N], mp[M_OCP_N], tmp[:1], tmp[1:], dtmp[:1])
    Un = tmp[1]
    tmp[0] = mb_p
    eval_material(mk[M_OCP_P], mp[M_OCP_P], tmp[:1], tmp[1:], dtmp[:1])
    Up = tmp[1]
    # electrolyte potential on the face x = L_n, consistent with the face current
    k = nn - 1
    cl = max(x[k], cfl)
    cr = max(x[k + 1], cfl)
    cv = np.empty(2)
    cv[0] = cl
    cv[1] = cr
    kv = np.empty(2)
    dv = np.empty(2)
    scratch = np.empty(2)
    eval_material(mk[M_KAPPA], mp[M_KAPPA], cv, kv, scratch)
    eval_material(mk[M_DE], mp[M_DE], cv, dv, scratch)
    nu = 2.0 * Rg * T * (1.0 - sc[S_TPLUS]) / F
    rl = dx[k] / (2.0 * kv[0] * Bru[k])
    rr = dx[k + 1] / (2.0 * kv[1] * Bru[k + 1])
    psi_l = z[k] - nu * np.log(cl)
    psi_r = z[k + 1] - nu * np.log(cr)
    psi_f = (psi_l / rl + psi_r / rr) / (1.0 / rl + 1.0 / rr)
    sl = dx[k] / (2.0 * dv[0] * Bru[k])
    sr = dx[k + 1] / (2.0 * dv[1] * Bru[k + 1])
    c_f = (cl / sl + cr / sr) / (1.0 / sl + 1.0 / sr)
    pe_f = psi_f + nu * np.log(c_f)
    ps_f = (9.0 * z[N + nn - 1] - z[N + nn - 2]) / 8.0
    ce0 = bounded_face(x[0], x[1], 0.125, 0.0, np.inf)
    ceL = bounded_face(x[N - 1], x[N - 2], 0.125, 0.0, np.inf)
    cmin = min(ce0, ceL)
    cmax = max(ce0, ceL)
    for q in range(N):
        cmin = min(cmin, x[q])
        cmax = max(cmax, x[q])
    out[pos[K_TIME]] = t
    out[pos[K_CURRENT]] = I
    out[pos[K_VOLTAGE]] = V
    out[pos[K_TEMPERATURE]] = T
    out[pos[K_SOC]] = (mb_n - od.soc0) / (od.soc100 - od.soc0)
    out[pos[K_OCV]] = Up - Un
    out[pos[K_POWER]] = V * I
    out[pos[K_ETA_SR]] = ps_f - pe_f
    out[pos[K_CE_X0]] = ce0
    out[pos[K_CE_XL]] = ceL
    wnl, wnh, wpl, wph = sc[S_WN_LO], sc[S_WN_HI], sc[S_WP_LO], sc[S_WP_HI]
    out[pos[K_THETA_N_X0]] = bounded_face(ts[0], ts[1], 0.5, wnl, wnh)
    out[pos[K_THETA_N_XLN]] = bounded_face(ts[nn - 1], ts[nn - 2], 0.5, wnl, wnh)
    out[pos[K_THETA_P_XLNLS]] = bounded_face(ts[nn], ts[nn + 1], 0.5, wpl, wph)
    out[pos[K_THETA_P_XL]] = bounded_face(ts[Ne - 1], ts[Ne - 2], 0.5, wpl, wph)
    out[pos[K_CE_MIN]] = cmin
    out[pos[K_CE_MAX]] = cmax


@njit(cache=True, error_model="numpy")
def assemble(x, z, I, hist, gam, thermal, kd, mw, R, W):  # pragma: no cover - compiled
    """Materials at ``(x, z)`` and then :func:`step_system` into ``R`` and ``W``.

    ``mw`` is a zeroed (14, max(N, Ne)) scratch for the material values.
    """
    _assemble(x, z, I, hist, gam, thermal, kd, mw, R, W, True, np.empty((2, 0)))


@njit(cache=True, error_model="numpy")
def _assemble(x, z, I, hist, gam, thermal, kd, mw, R, W, jac, pu):  # pragma: no cover - compiled
    """:func:`assemble`; with ``jac`` False the residual only (``W`` untouched). ``pu``: OCP
    values at hand, see :func:`_materials_pu`."""
    _assemble_band(x, z, I, hist, gam, thermal, kd, mw, R, W, jac, pu, -1)


@njit(cache=True, error_model="numpy")
def _assemble_band(x, z, I, hist, gam, thermal, kd, mw, R, W, jac, pu, kb):  # pragma: no cover
    """:func:`_assemble` with the particle matrices' half-bandwidth ``kb`` (see
    :func:`_step_band`; ``kb < 0``: not known). The same bits for every ``kb``."""
    dims, Ds_ref, E_Ds, sc = kd.dims, kd.Ds_ref, kd.E_Ds, kd.sc
    N, Ne = dims[0], dims[1]
    Rg, Tref = sc[S_RG], sc[S_TREF]
    T = x[N + Ne * dims[3]]
    Ds_n = Ds_ref[0] * np.exp(E_Ds[0] / Rg * (1.0 / Tref - 1.0 / T))
    Ds_p = Ds_ref[1] * np.exp(E_Ds[1] / Rg * (1.0 / Tref - 1.0 / T))
    cc, De, dDe, kap, dkap = mw[0, :N], mw[1, :N], mw[2, :N], mw[3, :N], mw[4, :N]
    cs, th, thb, U, dU = mw[5, :Ne], mw[6, :Ne], mw[7, :Ne], mw[8, :Ne], mw[9, :Ne]
    Ub, dUb, dUdT, ddUdT = mw[10, :Ne], mw[11, :Ne], mw[12, :Ne], mw[13, :Ne]
    _materials_pu(
        x, z, thermal, kd, Ds_n, Ds_p, cc, cs, th, thb, De, dDe, kap, dkap, U, dU, Ub, dUb,
        dUdT, ddUdT, pu, jac,
    )  # fmt: skip
    _step_band(
        x, z, I, hist, gam, thermal, kd, De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT, R, W,
        jac, kb,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def dense_system(x, z, I, kd, map_rows, map_cols, map_flat, J, R):  # pragma: no cover - compiled
    """Dense ``J = d[f; g]/d[x; z]`` and ``R = [f; g]`` at ``(x, z, I)`` (temperature
    couplings always assembled): the step system with ``gam = -1``, ``hist = x`` is
    ``[f; g]`` with matrix ``[[I + f_x, f_z], [g_x, g_z]]``, scattered from banded storage."""
    dims, border, kl, ku = kd.dims, kd.border, kd.kl, kd.ku
    N, Ne, nr = dims[0], dims[1], dims[3]
    nx = N + Ne * nr + 1
    iT = nx - 1
    n = x.size + z.size
    if x.size != nx or z.size != N + 2 * Ne or J.shape[0] != n or J.shape[1] != n or R.size != n:
        J[:, :] = np.nan  # never index out of bounds on mismatched arrays
        return
    nb = n - 1
    L = 2 * kl + ku + 1
    W = np.zeros(L * nb + 2 * nb + 1)
    mw = np.zeros((14, max(N, Ne)))
    assemble(x, z, I, x.copy(), -1.0, True, kd, mw, R, W)
    for i in range(n):
        for j in range(n):
            J[i, j] = 0.0
    for q in range(map_rows.size):
        J[map_rows[q], map_cols[q]] = W[map_flat[q]]
    off = L * nb
    for k in range(nb):
        J[border[k], iT] = W[off + k]
        J[iT, border[k]] = W[off + nb + k]
    J[iT, iT] = W[off + 2 * nb]
    for i in range(nx):
        J[i, i] -= 1.0


@njit(cache=True, error_model="numpy")
def phi_e_face_grad(x, z, T, k, od, out):  # pragma: no cover - compiled
    """Gradient of the electrolyte potential on the face between cells ``k`` and ``k + 1``.

    ``out = [d/dc_k, d/dc_k+1, d/dphi_e_k, d/dphi_e_k+1, d/dT]`` (the compiled twin of
    ``ReferenceEngine.phi_e_face_grad``).
    """
    sc, dx, Bru, mk, mp = od.sc, od.dx, od.Bru, od.mk, od.mp
    if k < 0 or k + 1 >= dx.size or k + 1 >= x.size or k + 1 >= z.size:
        out[:] = np.nan  # never index out of bounds
        return
    cfl = sc[S_CFLOOR]
    Rg, F = sc[S_RG], sc[S_F]
    cv = np.empty(2)
    live = np.empty(2)
    for q in range(2):
        c = x[k + q]
        cv[q] = max(c, cfl)
        live[q] = 1.0 if c > cfl else 0.0
    kap = np.empty(2)
    dkap = np.empty(2)
    De = np.empty(2)
    dDe = np.empty(2)
    eval_material(mk[M_KAPPA], mp[M_KAPPA], cv, kap, dkap)
    eval_material(mk[M_DE], mp[M_DE], cv, De, dDe)
    nu = 2.0 * Rg * T * (1.0 - sc[S_TPLUS]) / F
    g = np.empty(2)
    dg = np.empty(2)
    hh = np.empty(2)
    dh = np.empty(2)
    psi = np.empty(2)
    for q in range(2):
        f = 2.0 * Bru[k + q] / dx[k + q]
        g[q] = f * kap[q]
        dg[q] = f * dkap[q]
        hh[q] = f * De[q]
        dh[q] = f * dDe[q]
        psi[q] = z[k + q] - nu * np.log(cv[q])
    gs = g[0] + g[1]
    hs = hh[0] + hh[1]
    psi_f = (g[0] * psi[0] + g[1] * psi[1]) / gs
    c_f = (hh[0] * cv[0] + hh[1] * cv[1]) / hs
    dT = (nu / T) * np.log(c_f)
    for q in range(2):
        w = g[q] / gs
        dcf = hh[q] / hs + (cv[q] - c_f) / hs * dh[q]
        out[q] = live[q] * (w * (-nu / cv[q]) + (psi[q] - psi_f) / gs * dg[q] + nu / c_f * dcf)
        out[2 + q] = w
        dT += w * (-(nu / T) * np.log(cv[q]))
    out[4] = dT


# ---------------------------------------------------------------- entry points from Python
# The Python side calls these with ``*kd`` (the named tuple's fields as separate arguments):
# numba's dispatcher types separate arrays far faster than one tuple of them, and the kernel
# rebuilds the named tuple at no cost.


@njit(cache=True, error_model="numpy")
def newton_call(y, hist, gam, I, thermal, tol, max_iter, project, sens, *kd):
    """:func:`newton_step` with the :class:`KernelData` fields as the trailing arguments."""
    return newton_step(y, hist, gam, I, thermal, KernelData(*kd), tol, max_iter, project, sens)


@njit(cache=True, error_model="numpy")
def scalar_outputs_call(x, z, I, t, out, *od):
    """:func:`scalar_outputs` with the :class:`OutputData` fields as the trailing arguments."""
    scalar_outputs(x, z, I, t, OutputData(*od), out)


@njit(cache=True, error_model="numpy")
def dense_system_call(x, z, I, map_rows, map_cols, map_flat, J, R, *kd):
    """:func:`dense_system` with the :class:`KernelData` fields as the trailing arguments."""
    dense_system(x, z, I, KernelData(*kd), map_rows, map_cols, map_flat, J, R)


@njit(cache=True, error_model="numpy")
def phi_e_face_grad_call(x, z, T, k, out, *od):
    """:func:`phi_e_face_grad` with the :class:`OutputData` fields as the trailing arguments."""
    phi_e_face_grad(x, z, T, k, OutputData(*od), out)


@njit(cache=True, error_model="numpy")
def bdf_guess(xn, xp, z, zp, sens, a1, a2, omega, extrapolate_z, dI, y, hist):
    """History and Newton guess of a BDF step, in one pass (the stepper's small-array algebra).

    ``hist = a1 xn - a2 xp``; ``y = [xn + omega (xn - xp); z + omega (z - zp)]`` (the z part
    extrapolated only when ``extrapolate_z``), plus ``sens * dI`` (the response to a current
    change, when ``dI != 0``). Backward Euler is ``a1 = 1, a2 = omega = 0``.
    """
    nx = xn.size
    nz = z.size
    if xp.size != nx or zp.size != nz or hist.size != nx or y.size != nx + nz:
        return False  # never index out of bounds on mismatched arrays
    if dI != 0.0 and sens.size != nx + nz:
        return False
    for i in range(nx):
        hist[i] = a1 * xn[i] - a2 * xp[i]
        y[i] = xn[i] + omega * (xn[i] - xp[i])
    for i in range(nz):
        y[nx + i] = z[i] + omega * (z[i] - zp[i]) if extrapolate_z else z[i]
    if dI != 0.0:
        for i in range(nx + nz):
            y[i] += sens[i] * dI
    return True
