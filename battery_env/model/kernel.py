"""Compiled Newton kernel: the step residual and its Jacobian written straight into banded storage.

This is the fast twin of :meth:`DFN._eval` (the readable NumPy reference); the test suite holds
the two to agreement to round-off. Material-function values are evaluated by the caller and
passed in, so any parameter set works here. Unknown layout as in :mod:`battery_env.model.dfn`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# layout of the packed scalar parameters `sc`
S_F, S_RG, S_TREF, S_ALPHA, S_TPLUS, S_EDE, S_EKAP, S_H, S_TAMB, S_CTH = range(10)
S_SIGN, S_SIGP, S_DVDI, S_CFLOOR, S_THEPS = range(10, 15)
N_SC = 15


@njit(cache=True, inline="always")
def _put(ab, u, v, wv, bpos, kl, ku, nb, iT, r, c, val):
    if r == iT:
        if c == iT:
            wv[0] += val
        else:
            v[bpos[c]] += val
    elif c == iT:
        u[bpos[r]] += val
    else:
        br = bpos[r]
        bc = bpos[c]
        ab[kl + ku + br - bc, bc] += val


@njit(cache=True)
def step_system(
    x, z, I, hist, gam, thermal, sc,
    dims, dx, eps, Bru, elec, is_n, aFdx, cmax_e, k_e, Ek_e, Rf_e, src_e,
    A0_e, B0_e, C0_e, w_e, d0_e, Ds_ref, E_Ds, pade,
    De, dDe, kap, dkap, U, dU, Ub, dUb, dUdT, ddUdT,
    bpos, kl, ku,
    R, ab, u, v, wv,
):  # pragma: no cover - compiled
    """Fill ``R`` (step residual) and the bordered banded Newton matrix ``(ab, u, v, wv)``.

    Step residual: rows of x are ``x - hist - gam * f(x, z, I)``, rows of z are ``g(x, z, I)``.
    Returns the surface stoichiometries' minimum margin to (0, 1) for domain checks.
    """
    N, Ne, nn, nr = dims[0], dims[1], dims[2], dims[3]
    nx = N + Ne * nr + 1
    iT = N + Ne * nr
    nb = ab.shape[1]
    F, Rg, Tref, alpha, tp = sc[S_F], sc[S_RG], sc[S_TREF], sc[S_ALPHA], sc[S_TPLUS]
    cfl, theps = sc[S_CFLOOR], sc[S_THEPS]
    R[:] = 0.0
    ab[:, :] = 0.0
    u[:] = 0.0
    v[:] = 0.0
    wv[0] = 0.0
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
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, i, i, 1.0)
    fT = 0.0

    # ---------------- electrolyte diffusion and charge, face by face
    for f in range(N - 1):
        cl = x[f]
        cr = x[f + 1]
        ccl = max(cl, cfl)
        ccr = max(cr, cfl)
        livel = 1.0 if cl > cfl else 0.0
        liver = 1.0 if cr > cfl else 0.0
        # diffusion flux q (to the left)
        rl = dx[f] / (2.0 * De[f] * Bru[f])
        rr = dx[f + 1] / (2.0 * De[f + 1] * Bru[f + 1])
        rho = rl + rr
        dcf = cr - cl
        q = A_De * dcf / rho
        drl = -dx[f] * dDe[f] * livel / (2.0 * De[f] * De[f] * Bru[f])
        drr = -dx[f + 1] * dDe[f + 1] * liver / (2.0 * De[f + 1] * De[f + 1] * Bru[f + 1])
        dq_l = A_De * (-1.0 / rho - dcf / (rho * rho) * drl)
        dq_r = A_De * (1.0 / rho - dcf / (rho * rho) * drr)
        dq_T = q * sc[S_EDE] * ERT2
        wl = 1.0 / (dx[f] * eps[f])
        wr = -1.0 / (dx[f + 1] * eps[f + 1])
        R[f] += mg * wl * q
        R[f + 1] += mg * wr * q
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, f, f, mg * wl * dq_l)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, f, f + 1, mg * wl * dq_r)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, f + 1, f, mg * wr * dq_l)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, f + 1, f + 1, mg * wr * dq_r)
        if thermal:
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, f, iT, mg * wl * dq_T)
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, f + 1, iT, mg * wr * dq_T)
        # electrolyte current ie on the face
        sl = dx[f] / (2.0 * kap[f] * Bru[f])
        sr = dx[f + 1] / (2.0 * kap[f + 1] * Bru[f + 1])
        sig = sl + sr
        lcl = np.log(ccl)
        lcr = np.log(ccr)
        pel = z[f]
        per = z[f + 1]
        Delta = per - pel - nu * (lcr - lcl)
        ie = -A_k * Delta / sig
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
            R[rz] += s * ie
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rz, nx + f, s * di_pl)
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rz, nx + f + 1, s * di_pr)
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rz, f, s * di_cl)
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rz, f + 1, s * di_cr)
            if thermal:
                _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rz, iT, s * di_T)
    # gauge: phi_e[0] = 0
    R[nx] = z[0]
    _put(ab, u, v, wv, bpos, kl, ku, nb, iT, nx, nx, 1.0)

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
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, o_ps + e, o_ps + e, sg)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, o_ps + e, o_ps + e + 1, -sg)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, o_ps + e + 1, o_ps + e + 1, sg)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, o_ps + e + 1, o_ps + e, -sg)

    # ---------------- per electrode cell: particle, kinetics, sources, heat
    min_margin = 1.0
    dTsum = 0.0
    for e in range(Ne):
        k = elec[e]
        neg = is_n[e] == 1
        Ds = Dsn if neg else Dsp
        dDs = Ds * (E_Ds[0] if neg else E_Ds[1]) * ERT2
        j = z[N + Ne + e]
        ps = z[N + e]
        pe = z[k]
        cmax = cmax_e[e]
        base = N + e * nr
        # particle states
        cs = d0_e[e] / Ds * j
        for a in range(nr):
            cs += C0_e[e, a] * x[base + a]
        for a in range(nr):
            acc = 0.0
            if pade:
                acc = A0_e[e, a, a] * x[base + a]
                _put(ab, u, v, wv, bpos, kl, ku, nb, iT, base + a, base + a,
                     mg * Ds * A0_e[e, a, a])
            else:
                for b in range(nr):
                    acc += A0_e[e, a, b] * x[base + b]
                    if A0_e[e, a, b] != 0.0:
                        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, base + a, base + b,
                             mg * Ds * A0_e[e, a, b])
            R[base + a] += mg * (Ds * acc + B0_e[e, a] * j)
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, base + a, o_j + e, mg * B0_e[e, a])
            if thermal:
                _put(ab, u, v, wv, bpos, kl, ku, nb, iT, base + a, iT, mg * dDs * acc)
        # electrolyte source
        R[k] += mg * src_e[e] * j
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, k, o_j + e, mg * src_e[e])
        # electrolyte charge source (not in the gauge row)
        if k != 0:
            R[nx + k] -= aFdx[e] * j
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, nx + k, o_j + e, -aFdx[e])
        # solid charge source
        R[o_ps + e] += aFdx[e] * j
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, o_ps + e, o_j + e, aFdx[e])
        # kinetics
        th = cs / cmax
        mm = min(th, 1.0 - th)
        if mm < min_margin:
            min_margin = mm
        lo = theps * cmax
        hi = (1.0 - theps) * cmax
        csc = min(max(cs, lo), hi)
        livecs = 1.0 if (cs > lo and cs < hi) else 0.0
        ce = max(x[k], cfl)
        livece = 1.0 if x[k] > cfl else 0.0
        kT = k_e[e] * np.exp(Ek_e[e] / Rg * (1.0 / Tref - 1.0 / T))
        i0 = kT * np.sqrt(ce * csc * (cmax - csc))
        uu = F * j / (2.0 * i0)
        RTaF = Rg * T / (alpha * F)
        ash = np.arcsinh(uu)
        sq = 1.0 / np.sqrt(1.0 + uu * uu)
        rj = o_j + e
        R[rj] = ps - pe - U[e] - F * Rf_e[e] * j - RTaF * ash
        dlni0 = livecs * (0.5 / csc - 0.5 / (cmax - csc))
        dg_dcs = -dU[e] / cmax + RTaF * sq * uu * dlni0
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rj, o_ps + e, 1.0)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rj, nx + k, -1.0)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rj, k, RTaF * sq * uu * 0.5 / ce * livece)
        for a in range(nr):
            if C0_e[e, a] != 0.0:
                _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rj, base + a, dg_dcs * C0_e[e, a])
        dg_dj = -F * Rf_e[e] - RTaF * sq * F / (2.0 * i0) + dg_dcs * d0_e[e] / Ds
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rj, rj, dg_dj)
        if thermal:
            dg_dT = (-Rg / (alpha * F) * ash + RTaF * sq * uu * Ek_e[e] * ERT2
                     - dg_dcs * d0_e[e] * j * dDs / (Ds * Ds))
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, rj, iT, dg_dT)
            # heat: reaction term and its derivatives
            hw = Ub[e] - T * dUdT[e]
            fT -= aFdx[e] * j * hw
            dTsum += aFdx[e] * j * dUdT[e]
            Cth = sc[S_CTH]
            _put(ab, u, v, wv, bpos, kl, ku, nb, iT, iT, rj, mg * (-aFdx[e] * hw / Cth))
            dPb = -aFdx[e] * j * (dUb[e] - T * ddUdT[e]) / cmax / Cth
            for a in range(nr):
                if w_e[e, a] != 0.0:
                    _put(ab, u, v, wv, bpos, kl, ku, nb, iT, iT, base + a, mg * dPb * w_e[e, a])

    if thermal:
        Cth = sc[S_CTH]
        V = z[N + Ne - 1] - z[N] + I * sc[S_DVDI]
        fT += sc[S_H] * (sc[S_TAMB] - T) - I * V
        R[iT] += mg * fT / Cth
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, iT, o_ps, mg * I / Cth)
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, iT, o_ps + Ne - 1, mg * (-I / Cth))
        _put(ab, u, v, wv, bpos, kl, ku, nb, iT, iT, iT, mg * (-sc[S_H] + dTsum) / Cth)
    return min_margin
