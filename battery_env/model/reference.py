"""The readable NumPy engine: residual, exact Jacobian, Newton solve and scalar outputs.

The equations (:mod:`battery_env.model.dfn` lists them) written with whole-array NumPy
operations, and a Newton iteration on the sparse Jacobian solved as a bordered banded system
(LAPACK ``gbsv``). :class:`~battery_env.model.compiled.CompiledEngine` is its fast twin; the
tests hold the two to agreement to round-off.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dgbsv

from .errors import NewtonFailure
from .layout import C_FLOOR, THETA_EPS, Layout, bounded_face


class ReferenceEngine:
    """NumPy engine of one model (``DFN(backend="numpy")``, and the sparse Jacobian always).

    Parameters
    ----------
    layout : Layout
    thermal : bool
        Lumped thermal model (else the temperature row is ``dT/dt = 0``).
    """

    #: the Newton solve calls LAPACK: the caller pins BLAS to one thread
    needs_blas = True

    def __init__(self, layout: Layout, thermal: bool):
        self.lay = layout
        self.thermal = thermal

    def evaluate(self, x: np.ndarray, z: np.ndarray, I: float, jac: bool):
        """Residual [f; g] and (optionally) the Jacobian values in the fixed pattern order."""
        lay = self.lay
        p = lay.params
        N, Ne, nr, nn = lay.N, lay.Ne, lay.nr, lay.nn
        F, Rg = p.F, p.R_gas
        c = x[:N]
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        T = x[-1]
        pe = z[:N]
        ps = z[N : N + Ne]
        j = z[N + Ne :]
        A_De, A_k, Ds = lay.temps(T)
        E_over_RT2 = 1.0 / (Rg * T * T)
        Ds_e = np.where(lay.is_n, Ds[0], Ds[1])
        dDs_e = Ds_e * np.where(lay.is_n, lay.E_Ds[0], lay.E_Ds[1]) * E_over_RT2

        # ---- electrolyte diffusion
        cc = np.maximum(c, C_FLOOR)
        De = p.D_e.value(cc)
        dx, dxl, dxr, Bl, Br = lay.dx, lay.dxl, lay.dxr, lay.Bl, lay.Br
        rl = dxl / (2.0 * De[:-1] * Bl)
        rr_ = dxr / (2.0 * De[1:] * Br)
        rho = rl + rr_
        dc = c[1:] - c[:-1]
        q = A_De * dc / rho  # flux to the left (mol/m^2/s) = -N_f
        inv_vol = 1.0 / (dx * lay.eps)
        fc = np.zeros(N)
        fc[:-1] += q * inv_vol[:-1]
        fc[1:] -= q * inv_vol[1:]
        fc[lay.elec] += lay.src_e * j

        # ---- particles
        AP = (
            np.einsum("eij,ej->ei", lay.A0_e, P)
            if not lay.pm_n.diagonal
            else (P * np.diagonal(lay.A0_e, axis1=1, axis2=2))
        )
        fP = Ds_e[:, None] * AP + lay.B0_e * j[:, None]

        # ---- kinetics
        cs = np.einsum("ei,ei->e", lay.C0_e, P) + lay.d0_e / Ds_e * j
        cmax = lay.cmax_e
        th = cs / cmax
        csc = np.clip(cs, THETA_EPS * cmax, (1 - THETA_EPS) * cmax)
        ce_e = cc[lay.elec]
        kT = lay.k_e * np.exp(lay.Ek_e / Rg * (1.0 / p.T_ref - 1.0 / T))
        i0 = kT * np.sqrt(ce_e * csc * (cmax - csc))
        u = F * j / (2.0 * i0)
        RT_aF = Rg * T / (p.alpha * F)
        ash = np.arcsinh(u)
        U = np.empty(Ne)
        dU = np.empty(Ne)
        thn, thp = th[:nn], th[nn:]
        U[:nn] = p.ocp_n.value(thn)
        U[nn:] = p.ocp_p.value(thp)
        gj = ps - pe[lay.elec] - U - F * lay.Rf_e * j - RT_aF * ash

        # ---- solid charge balance
        gs = lay.aFdx * j
        isn = -lay.sig_n * (ps[1:nn] - ps[: nn - 1]) / dx[0]  # interior faces, negative
        isp = -lay.sig_p * (ps[nn + 1 :] - ps[nn:-1]) / dx[-1]
        gs[: nn - 1] += isn
        gs[1:nn] -= isn
        gs[0] -= I
        gs[nn:-1] += isp
        gs[nn + 1 :] -= isp
        gs[-1] += I

        # ---- electrolyte charge balance
        kap = p.kappa.value(cc)
        sl = dxl / (2.0 * kap[:-1] * Bl)
        sr = dxr / (2.0 * kap[1:] * Br)
        sig = sl + sr
        nu = 2.0 * Rg * T * (1.0 - p.t_plus) / F
        lc = np.log(cc)
        Delta = pe[1:] - pe[:-1] - nu * (lc[1:] - lc[:-1])
        ie = -A_k * Delta / sig
        ge = np.zeros(N)
        ge[:-1] += ie
        ge[1:] -= ie
        ge[lay.elec] -= lay.aFdx * j
        ge[0] = pe[0]

        # ---- temperature (reaction heat at the bulk or the surface OCP, see heat_source)
        thb = (np.einsum("ei,ei->e", lay.Hw_e, P) + lay.Hd0_e / Ds_e * j) / cmax
        Ub = np.empty(Ne)
        dUdT = np.empty(Ne)
        Ub[:nn] = p.ocp_n.value(thb[:nn])
        Ub[nn:] = p.ocp_p.value(thb[nn:])
        dUdT[:nn] = p.dUdT_n.value(thb[:nn])
        dUdT[nn:] = p.dUdT_p.value(thb[nn:])
        V = ps[-1] - ps[0] + I * lay.dV_dI
        heat_w = Ub - T * dUdT
        C = p.heat_capacity
        if self.thermal:
            fT = (p.h * (p.T_amb - T) - I * V - np.dot(lay.aFdx * j, heat_w)) / C
        else:
            fT = 0.0

        res = np.concatenate([fc, fP.ravel(), [fT], ge, gs, gj])
        if not jac:
            return res, None

        # ================= Jacobian values, same order as _build_pattern
        vals = []
        # f_c
        dDe = p.D_e.deriv(cc) * (c > C_FLOOR)
        drho_l = -dxl * dDe[:-1] / (2.0 * De[:-1] ** 2 * Bl)
        drho_r = -dxr * dDe[1:] / (2.0 * De[1:] ** 2 * Br)
        dq_l = A_De * (-1.0 / rho - dc / rho**2 * drho_l)
        dq_r = A_De * (1.0 / rho - dc / rho**2 * drho_r)
        dq_T = q * p.E_De * E_over_RT2
        for w in (inv_vol[:-1], -inv_vol[1:]):
            vals += [w * dq_l, w * dq_r, w * dq_T]
        vals.append(lay.src_e.copy())
        # f_P
        vals.append(np.broadcast_to(Ds_e[:, None, None] * lay.A0_e, (Ne, nr, nr)).ravel())
        vals.append(lay.B0_e.ravel())
        vals.append((dDs_e[:, None] * AP).ravel())
        # f_T
        if self.thermal:
            dU_b = np.empty(Ne)
            ddUdT = np.empty(Ne)
            dU_b[:nn] = p.ocp_n.deriv(thb[:nn])
            dU_b[nn:] = p.ocp_p.deriv(thb[nn:])
            ddUdT[:nn] = p.dUdT_n.deriv(thb[:nn])
            ddUdT[nn:] = p.dUdT_p.deriv(thb[nn:])
            aFj = lay.aFdx * j
            dq_dth = -aFj * (dU_b - T * ddUdT) / cmax / C  # d(-aFj heat_w / C)/d theta_h
            vals += [
                np.array([I / C]),
                np.array([-I / C]),
                -lay.aFdx * heat_w / C + dq_dth * lay.Hd0_e / Ds_e,
            ]
            vals.append((dq_dth[:, None] * lay.Hw_e).ravel())
            vals.append(
                np.array(
                    [
                        (-p.h + np.dot(aFj, dUdT)) / C
                        + np.dot(dq_dth, -lay.Hd0_e * j * dDs_e / Ds_e**2)
                    ]
                )
            )
        else:
            vals += [np.zeros(1), np.zeros(1), np.zeros(Ne), np.zeros(Ne * nr), np.zeros(1)]
        # g_e
        dsl = -dxl * p.kappa.deriv(cc[:-1]) / (2.0 * kap[:-1] ** 2 * Bl)
        dsr = -dxr * p.kappa.deriv(cc[1:]) / (2.0 * kap[1:] ** 2 * Br)
        live = (c > C_FLOOR).astype(float)
        di_pl = A_k / sig
        di_pr = -A_k / sig
        di_cl = -A_k * ((nu * live[:-1] / cc[:-1]) / sig - Delta / sig**2 * dsl * live[:-1])
        di_cr = -A_k * ((-nu * live[1:] / cc[1:]) / sig - Delta / sig**2 * dsr * live[1:])
        di_T = ie * p.E_kappa * E_over_RT2 + A_k * (nu / T) * (lc[1:] - lc[:-1]) / sig
        for w, keep in ((1.0, np.arange(N - 1) != 0), (-1.0, np.ones(N - 1, bool))):
            m = w * keep
            vals += [m * di_pl, m * di_pr, m * di_cl, m * di_cr, m * di_T]
        # the gauge row (row 0) keeps only d/dphi_e0 = 1: it is the "plus" row of face 0,
        # zeroed above; its phi_e0 entry is restored below through the source slot.
        src = -lay.aFdx.copy()
        src[0] = 0.0 if lay.elec[0] == 0 else src[0]
        vals.append(src)
        # g_s
        dgs = np.zeros(Ne)
        dgs[: nn - 1] += lay.sig_n / dx[0]
        dgs[1:nn] += lay.sig_n / dx[0]
        dgs[nn:-1] += lay.sig_p / dx[-1]
        dgs[nn + 1 :] += lay.sig_p / dx[-1]
        vals.append(dgs)
        sg_in = np.concatenate(
            [np.full(nn - 1, -lay.sig_n / dx[0]), np.full(lay.npc - 1, -lay.sig_p / dx[-1])]
        )
        vals += [sg_in, sg_in, lay.aFdx.copy()]
        # g_j
        sq = 1.0 / np.sqrt(1.0 + u * u)
        live_cs = ((cs > THETA_EPS * cmax) & (cs < (1 - THETA_EPS) * cmax)).astype(float)
        dlni0_dcs = live_cs * (0.5 / csc - 0.5 / (cmax - csc))
        dU[:nn] = p.ocp_n.deriv(thn)
        dU[nn:] = p.ocp_p.deriv(thp)
        dg_dcs = -dU / cmax + RT_aF * sq * u * dlni0_dcs
        vals.append(np.ones(Ne))
        vals.append(-np.ones(Ne))
        vals.append(RT_aF * sq * u * 0.5 / ce_e * live[lay.elec])
        vals.append((dg_dcs[:, None] * lay.C0_e).ravel())
        dg_dj = -F * lay.Rf_e - RT_aF * sq * F / (2.0 * i0) + dg_dcs * lay.d0_e / Ds_e
        vals.append(dg_dj)
        dg_dT = (
            -Rg / (p.alpha * F) * ash
            + RT_aF * sq * u * lay.Ek_e * E_over_RT2
            - dg_dcs * lay.d0_e * j * dDs_e / Ds_e**2
        )
        vals.append(dg_dT)
        return res, vals

    def residual(self, x, z, current: float):
        """``(f, g)`` of the DAE at ``(x, z, I)``."""
        lay = self.lay
        res, _ = self.evaluate(np.asarray(x, float), np.asarray(z, float), float(current), False)
        return res[: lay.nx], res[lay.nx :]

    def jacobian(self, x, z, current: float) -> sp.csr_matrix:
        """Exact Jacobian of ``[f; g]`` with respect to ``[x; z]`` (scipy CSR)."""
        lay = self.lay
        x = np.asarray(x, float)
        z = np.asarray(z, float)
        _, vals = self.evaluate(x, z, float(current), True)
        v = lay.fix_gauge(np.concatenate(vals))
        return sp.coo_matrix((v, (lay.rows, lay.cols)), shape=(lay.n, lay.n)).tocsr()

    def newton(self, y, hist, gam, I, t, tol: float, max_iter: int):
        """Solve one implicit step from the guess ``y``; returns ``(y, None)`` (no dy/dI).

        The step residual is ``x - hist - gam f(x, z, I)`` on the x rows and ``g(x, z, I)`` on
        the z rows. Plain Newton on the exact Jacobian, stopped on the estimated error of the
        scaled update; raises :class:`NewtonFailure` when it does not converge.
        """
        lay = self.lay
        nx = lay.nx
        prev_norm = None
        for _ in range(max_iter):
            x, z = y[:nx], y[nx:]
            res, vals = self.evaluate(x, z, I, True)
            R = res.copy()
            R[:nx] = x - hist - gam * res[:nx]
            vj = lay.fix_gauge(np.concatenate(vals))
            vj[lay.rows < nx] *= -gam
            delta = self.solve(np.concatenate([vj, np.ones(nx)]), R)
            if not np.all(np.isfinite(delta)):
                raise NewtonFailure("non-finite Newton update")
            y = y - delta
            norm = np.max(np.abs(delta) * lay.inv_scale)
            if norm < tol:
                return lay.checked(y, t), None
            if prev_norm is not None:
                rate = norm / prev_norm
                if rate >= 1.0:
                    raise NewtonFailure(f"Newton diverging (rate {rate:.2g})")
                if rate / (1.0 - rate) * norm < tol:
                    return lay.checked(y, t), None
            prev_norm = norm
        raise NewtonFailure(f"no convergence in {max_iter} iterations")

    def dense_jacobian(self, x, z, current: float):
        """Dense ``d[f; g]/d[x; z]`` and ``[f; g]`` at ``(x, z, I)``."""
        J = self.jacobian(x, z, current).toarray()
        f, g = self.residual(x, z, current)
        return J, np.concatenate([f, g])

    def ocp_slopes(self, th_n: float, th_p: float) -> tuple[float, float]:
        """``dU_n/dtheta`` at ``th_n`` and ``dU_p/dtheta`` at ``th_p``."""
        p = self.lay.params
        return float(p.ocp_n.deriv(th_n)), float(p.ocp_p.deriv(th_p))

    def solve(self, v: np.ndarray, R: np.ndarray) -> np.ndarray:
        lay = self.lay
        nb = lay.nb
        bo = lay.border
        ab = np.bincount(
            lay.flat_b[lay.m_b], weights=v[lay.m_b], minlength=lay.ab_shape[0] * nb
        ).reshape(lay.ab_shape)
        rb = R[bo]
        iT = lay.i_T
        if self.thermal:
            u = np.bincount(lay.u_idx, weights=v[lay.m_u], minlength=nb)
            vv = np.bincount(lay.v_idx, weights=v[lay.m_v], minlength=nb)
            w = v[lay.m_w].sum()
            rhs = np.column_stack([rb, u])
            _, _, sol, info = dgbsv(lay.kl, lay.ku, ab, rhs, overwrite_ab=1, overwrite_b=1)
            if info != 0:
                return np.full(lay.n, np.nan)
            y1, y2 = sol[:, 0], sol[:, 1]
            dT = (R[iT] - vv @ y1) / (w - vv @ y2)
            db = y1 - y2 * dT
        else:
            _, _, db, info = dgbsv(lay.kl, lay.ku, ab, rb, overwrite_ab=1, overwrite_b=1)
            if info != 0:
                return np.full(lay.n, np.nan)
            dT = R[iT]  # identity row: T - T_n = 0 with f_T = 0
        out = np.empty(lay.n)
        out[bo] = db
        out[iT] = dT
        return out

    def scalars(self, x: np.ndarray, z: np.ndarray, I: float, time: float) -> dict[str, float]:
        """The scalar outputs in NumPy (reference for the compiled ``scalar_outputs``)."""
        lay = self.lay
        p = lay.params
        N, Ne, nn, nr = lay.N, lay.Ne, lay.nn, lay.nr
        c = x[:N]
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        T = float(x[-1])
        pe = z[:N]
        ps = z[N : N + Ne]
        th_s = lay.theta_surf(x, z)
        th_b = np.einsum("ei,ei->e", lay.w_e, P) / lay.cmax_e
        V = float(ps[-1] - ps[0] + I * lay.dV_dI)
        thbn, thbp = float(np.mean(th_b[:nn])), float(np.mean(th_b[nn:]))
        soc = (thbn - p.soc_theta_n_0) / (p.soc_theta_n_100 - p.soc_theta_n_0)
        # values at the collectors (zero-flux quadratic extrapolation, bounded below by 0;
        # see bounded_face) and at x = L_n
        ce_x0 = bounded_face(c[0], c[1], 0.125, 0.0, np.inf)[0]
        ce_xL = bounded_face(c[-1], c[-2], 0.125, 0.0, np.inf)[0]
        ps_Ln = (9.0 * ps[nn - 1] - ps[nn - 2]) / 8.0
        pe_Ln = self.phi_e_face(c, pe, T, nn - 1)
        return {
            "time": float(time),
            "current": float(I),
            "voltage": V,
            "temperature": T,
            "soc": float(soc),
            "ocv": float(p.ocp_p.value(thbp) - p.ocp_n.value(thbn)),
            "power": V * float(I),
            "eta_sr": float(ps_Ln - pe_Ln),
            "ce_x0": float(ce_x0),
            "ce_xL": float(ce_xL),
            **{
                name: bounded_face(th_s[e0], th_s[e1], 0.5, *lay.face_window[name])[0]
                for name, (e0, e1) in lay.theta_faces.items()
            },
            "ce_min": float(min(c.min(), ce_x0, ce_xL)),
            "ce_max": float(max(c.max(), ce_x0, ce_xL)),
        }

    def phi_e_face(self, c, pe, T, k: int) -> float:
        """phi_e on the face between cells k and k+1, consistent with the face current."""
        lay = self.lay
        p = lay.params
        cl, cr = max(c[k], C_FLOOR), max(c[k + 1], C_FLOOR)
        nu = 2.0 * p.R_gas * T * (1.0 - p.t_plus) / p.F
        rl = lay.dx[k] / (2.0 * float(p.kappa.value(cl)) * lay.Bru[k])
        rr = lay.dx[k + 1] / (2.0 * float(p.kappa.value(cr)) * lay.Bru[k + 1])
        psi_l, psi_r = pe[k] - nu * np.log(cl), pe[k + 1] - nu * np.log(cr)
        psi_f = (psi_l / rl + psi_r / rr) / (1.0 / rl + 1.0 / rr)
        dl = lay.dx[k] / (2.0 * float(p.D_e.value(cl)) * lay.Bru[k])
        dr = lay.dx[k + 1] / (2.0 * float(p.D_e.value(cr)) * lay.Bru[k + 1])
        c_f = (cl / dl + cr / dr) / (1.0 / dl + 1.0 / dr)
        return float(psi_f + nu * np.log(c_f))

    def phi_e_face_grad(self, x, z, T: float, k: int):
        """Gradient of :meth:`_phi_e_face` with respect to (c_k, c_k+1), (phi_e_k, phi_e_k+1), T."""
        lay = self.lay
        c, pe = x[: lay.N], z[: lay.N]
        p = lay.params
        cl, cr = max(c[k], C_FLOOR), max(c[k + 1], C_FLOOR)
        live = np.array([c[k] > C_FLOOR, c[k + 1] > C_FLOOR], dtype=float)
        cv = np.array([cl, cr])
        kap, dkap = p.kappa.value_and_deriv(cv)
        De, dDe = p.D_e.value_and_deriv(cv)
        B = lay.Bru[k : k + 2]
        dxs = lay.dx[k : k + 2]
        nu = 2.0 * p.R_gas * T * (1.0 - p.t_plus) / p.F
        g = 2.0 * kap * B / dxs  # face conductances of the two half cells
        dg = 2.0 * dkap * B / dxs
        hh = 2.0 * De * B / dxs
        dh = 2.0 * dDe * B / dxs
        psi = pe[k : k + 2] - nu * np.log(cv)
        wts = g / g.sum()
        psi_f = float(wts @ psi)
        c_f = float(hh @ cv / hh.sum())
        dcf = hh / hh.sum() + (cv - c_f) / hh.sum() * dh
        d_c = live * (wts * (-nu / cv) + (psi - psi_f) / g.sum() * dg + nu / c_f * dcf)
        d_pe = wts
        d_T = float(wts @ (-(nu / T) * np.log(cv)) + (nu / T) * np.log(c_f))
        return d_c, d_pe, d_T
