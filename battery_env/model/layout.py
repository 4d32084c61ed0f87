"""Layout of the discretised DFN: geometry, index maps, banded order and sparsity pattern.

Unknowns follow the paper's semi-explicit index-1 DAE ``x' = f(x, z, I)``, ``0 = g(x, z, I)``:

* differential ``x = [c_e (N cells), particle states (electrode cells x n_r), T]``;
* algebraic ``z = [phi_e (N), phi_s (electrode cells), j (electrode cells)]``.

Arrays with the suffix ``_e`` run over electrode cells, negative ones first. The Newton
matrix is banded in a cell-major order of every unknown but T, bordered by the temperature
row and column; :class:`Layout` holds that order, the bandwidths and the fixed COO pattern of
the Jacobian, shared by both engines (:mod:`~battery_env.model.reference`,
:mod:`~battery_env.model.compiled`).
"""

from __future__ import annotations

import numpy as np

from ..params import ParameterSet
from .errors import ModelDomainError, NewtonFailure
from .mesh import Mesh

THETA_EDGE = 5e-3  # surface stoichiometry this close to its window edge at a failure: exit
DEPLETED = 1e-2  # fraction of c_e0 below which a Newton failure counts as depletion
C_FLOOR = 1e-3  # mol/m^3 floor inside sqrt/log so iterates never produce NaN
THETA_EPS = 1e-9  # clip of the surface stoichiometry inside the exchange current


class Layout:
    """Everything about a model that depends on its parameters, mesh and particle model only.

    Parameters
    ----------
    params : ParameterSet
    mesh : Mesh
    particle : PadeParticle or FiniteVolumeParticle
    """

    def __init__(self, params: ParameterSet, mesh: Mesh, particle):
        self.params = params
        self.mesh = mesh
        self.particle = particle
        self._build_geometry(params, mesh)
        self._build_pattern()
        p = params
        self.th_lo_e = np.where(self.is_n, p.theta_n_window[0], p.theta_p_window[0])
        self.th_hi_e = np.where(self.is_n, p.theta_n_window[1], p.theta_p_window[1])
        nn, Ne = self.nn, self.Ne
        #: face outputs: the electrode cells they extrapolate (next to the face, behind it)
        self.theta_faces = {
            "theta_n_x0": (0, 1),
            "theta_n_xLn": (nn - 1, nn - 2),
            "theta_p_xLnLs": (nn, nn + 1),
            "theta_p_xL": (Ne - 1, Ne - 2),
        }
        wn, wp = p.theta_n_window, p.theta_p_window
        self.face_window = {n: (wn if n.startswith("theta_n") else wp) for n in self.theta_faces}

    def _build_geometry(self, p: ParameterSet, m: Mesh) -> None:
        """Cells, porosities, electrode data, particle matrices, index maps and scales."""
        N, nn, ns, npc = m.n_cells, m.n_n, m.n_s, m.n_p
        self.N, self.nn, self.ns, self.npc = N, nn, ns, npc
        self.Ne = Ne = nn + npc
        dx = m.widths(p.L_n, p.L_s, p.L_p)
        self.dx = dx
        self.x_faces = np.concatenate([[0.0], np.cumsum(dx)])
        self.x_cells = 0.5 * (self.x_faces[:-1] + self.x_faces[1:])
        eps = np.concatenate(
            [np.full(nn, p.eps_e_n), np.full(ns, p.eps_e_s), np.full(npc, p.eps_e_p)]
        )
        self.eps = eps
        self.Bru = eps**p.brug
        self.elec = np.concatenate([np.arange(nn), np.arange(nn + ns, N)])  # electrode cells
        self.is_n = np.arange(Ne) < nn
        a_e = np.where(self.is_n, p.a_n, p.a_p)
        self.dx_e = dx[self.elec]
        self.a_e = a_e
        self.aFdx = a_e * p.F * self.dx_e
        self.cmax_e = np.where(self.is_n, p.c_max_n, p.c_max_p)
        self.k_e = np.where(self.is_n, p.k_n, p.k_p)
        self.Ek_e = np.where(self.is_n, p.E_k_n, p.E_k_p)
        self.Rf_e = np.where(self.is_n, p.R_f_n, p.R_f_p)
        self.sig_n, self.sig_p = p.sigma_eff_n, p.sigma_eff_p
        # source (1 - t+) a / eps on electrode cells
        self.src_e = (1.0 - p.t_plus) * a_e / eps[self.elec]
        self.dxl, self.dxr = dx[:-1], dx[1:]
        self.Bl, self.Br = self.Bru[:-1], self.Bru[1:]
        # particles
        self.pm_n = self.particle.matrices(p.R_n)
        self.pm_p = self.particle.matrices(p.R_p)
        self.nr = nr = self.pm_n.n_states
        self.nx = N + Ne * nr + 1
        self.nz = N + 2 * Ne
        self.n = self.nx + self.nz
        # index maps into y = [x; z]
        self.i_c = np.arange(N)
        self.i_P = (N + np.arange(Ne * nr)).reshape(Ne, nr)
        self.i_T = N + Ne * nr
        oz = self.nx
        self.i_pe = oz + np.arange(N)
        self.i_ps = oz + N + np.arange(Ne)
        self.i_j = oz + N + Ne + np.arange(Ne)
        # per-cell particle matrices stacked (neg cells then pos cells)
        self.A0_e = np.where(self.is_n[:, None, None], self.pm_n.A0, self.pm_p.A0)
        self.B0_e = np.where(self.is_n[:, None], self.pm_n.B0, self.pm_p.B0)
        self.C0_e = np.where(self.is_n[:, None], self.pm_n.C0, self.pm_p.C0)
        self.w_e = np.where(self.is_n[:, None], self.pm_n.w, self.pm_p.w)
        self.d0_e = np.where(self.is_n, self.pm_n.d0, self.pm_p.d0)
        if p.heat_source not in ("bulk", "surface"):
            raise ValueError(f"heat_source must be 'bulk' or 'surface', got {p.heat_source!r}")
        surface = p.heat_source == "surface"
        self.Hw_e = self.C0_e if surface else self.w_e  # heat OCP: surface or bulk row
        self.Hd0_e = self.d0_e if surface else np.zeros(Ne)
        self.Ds_ref = np.array([p.D_s_n, p.D_s_p])
        self.E_Ds = np.array([p.E_Ds_n, p.E_Ds_p])
        self.dV_dI = -(dx[0] / (2 * self.sig_n) + dx[-1] / (2 * self.sig_p) + p.R_c)
        # Newton scales of the unknowns
        j_ref = p.one_c / (p.a_n * p.F * p.L_n)
        scale = np.empty(self.n)
        scale[self.i_c] = p.c_e0
        scale[self.i_P] = self.cmax_e[:, None]
        scale[self.i_T] = 1.0
        scale[self.i_pe] = 1.0
        scale[self.i_ps] = 1.0
        scale[self.i_j] = j_ref
        self.inv_scale = 1.0 / scale
        self.j_ref = j_ref
        # residual scales: x rows like their unknowns, charge balances by 1C, kinetics by RT/F
        rs = np.empty(self.n)
        rs[: self.nx] = self.inv_scale[: self.nx]
        rs[self.i_pe] = 1.0 / p.one_c
        rs[self.i_ps] = 1.0 / p.one_c
        rs[self.i_j] = p.F / (p.R_gas * p.T_ref)
        self.res_scale = rs

    def _build_pattern(self) -> None:
        """Fixed COO sparsity pattern of the Jacobian of [f; g] with respect to [x; z]."""
        N, Ne, nr = self.N, self.Ne, self.nr
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(np.asarray(r), np.asarray(c))
            rows.append(r.ravel())
            cols.append(c.ravel())

        ic, iP, iT, ipe, ips, ij = self.i_c, self.i_P, self.i_T, self.i_pe, self.i_ps, self.i_j
        f = np.arange(N - 1)
        # f_c: flux q_f enters rows f (+) and f+1 (-); depends on c_l, c_r, T
        for sign_row in (f, f + 1):
            add(ic[sign_row], ic[f])
            add(ic[sign_row], ic[f + 1])
            add(ic[sign_row], iT)
        add(ic[self.elec], ij)  # source
        # f_P: particle block, diagonal per cell (dense nr x nr for FV), j and T
        rr = np.repeat(iP[:, :, None], nr, axis=2)
        cc = np.repeat(iP[:, None, :], nr, axis=1)
        add(rr, cc)
        add(iP, ij[:, None])
        add(iP, iT)
        # f_T: depends on phi_s ends, j, P (bulk), T
        add(iT, ips[0])
        add(iT, ips[-1])
        add(iT, ij)
        add(iT, iP)
        add(iT, iT)
        # g_e rows 1..N-1: face currents i_f enter rows f+1 (+) and f (-), cell 0 is the gauge
        ge = ipe  # rows of g_e coincide with the phi_e unknowns
        for sign_row in (f, f + 1):
            for col in (ipe[f], ipe[f + 1], ic[f], ic[f + 1]):
                add(ge[sign_row], col)
            add(ge[sign_row], iT)
        add(ge[self.elec], ij)
        # g_s: solid balance, tridiagonal in phi_s within each electrode, plus j
        gs = ips
        add(gs, ips)
        e = np.arange(Ne)
        inner = np.concatenate([np.arange(self.nn - 1), self.nn + np.arange(self.npc - 1)])
        add(gs[inner], ips[inner + 1])
        add(gs[inner + 1], ips[inner])
        add(gs, ij)
        # g_j: phi_s, phi_e, c_e, P, j, T
        gj = ij
        add(gj, ips)
        add(gj, ipe[self.elec])
        add(gj, ic[self.elec])
        add(gj[:, None], iP)
        add(gj, ij)
        add(gj, iT)
        del e
        self.rows = np.concatenate(rows)
        self.cols = np.concatenate(cols)
        self._setup_banded()

    def _setup_banded(self) -> None:
        """Cell-major ordering of all unknowns but T, so the Newton matrix is banded."""
        order = []
        e_of_cell = -np.ones(self.N, dtype=int)
        e_of_cell[self.elec] = np.arange(self.Ne)
        for k in range(self.N):
            order += [self.i_c[k], self.i_pe[k]]
            e = e_of_cell[k]
            if e >= 0:
                order += [self.i_ps[e], self.i_j[e], *self.i_P[e]]
        order = np.array(order)
        nb = self.n - 1
        assert order.size == nb
        pos = -np.ones(self.n, dtype=int)
        pos[order] = np.arange(nb)
        self.border = order  # banded index -> y index
        self.bpos = pos  # y index -> banded index (-1 for T)
        r, c = self.rows, self.cols
        # identity part of the step matrix for x rows (never T row handled separately)
        diag_x = np.arange(self.nx)
        self.rows_step = np.concatenate([r, diag_x])
        self.cols_step = np.concatenate([c, diag_x])
        rs, cs = self.rows_step, self.cols_step
        br, bc = pos[rs], pos[cs]
        inb = (br >= 0) & (bc >= 0)
        kl = int(np.max(br[inb] - bc[inb]))
        ku = int(np.max(bc[inb] - br[inb]))
        self.kl, self.ku, self.nb = kl, ku, nb
        ldab = 2 * kl + ku + 1
        self.ab_shape = (ldab, nb)
        self.flat_b = np.where(inb, (kl + ku + br - bc) * nb + bc, 0)
        self.m_b = inb
        self.m_u = (br >= 0) & (cs == self.i_T)  # column T
        self.m_v = (rs == self.i_T) & (bc >= 0)  # row T
        self.m_w = (rs == self.i_T) & (cs == self.i_T)
        self.u_idx = br[self.m_u]
        self.v_idx = bc[self.m_v]
        L, nb = self.ab_shape
        c, r = np.meshgrid(np.arange(nb), np.arange(L), indexing="ij")
        b = c + r - (self.kl + self.ku)
        ok = (b >= 0) & (b < nb)
        #: (rows, cols, flat index) from banded storage to the dense matrix, and the offset of
        #: the temperature border in the kernel's work array
        self.dense_map = (
            self.border[b[ok]].astype(np.int64),
            self.border[c[ok]].astype(np.int64),
            (c * L + r)[ok].astype(np.int64),
            L * nb,
        )
        hit = np.flatnonzero((self.rows == self.i_pe[0]) & (self.cols == self.i_pe[0]))
        others = np.flatnonzero(self.rows == self.i_pe[0])
        self.gauge_slot, self.gauge_zero = hit, np.setdiff1d(others, hit)

    def temps(self, T: float):
        """Arrhenius factors of D_e and kappa, and the solid diffusivities, at T."""
        p = self.params
        R, Tr = p.R_gas, p.T_ref
        A_De = arrhenius(p.E_De, R, Tr, T)
        A_k = arrhenius(p.E_kappa, R, Tr, T)
        Ds = self.Ds_ref * np.exp(self.E_Ds / R * (1.0 / Tr - 1.0 / T))
        return A_De, A_k, Ds

    def theta_surf(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Surface stoichiometry of every electrode cell."""
        P = x[self.N : self.N + self.Ne * self.nr].reshape(self.Ne, self.nr)
        j = z[self.N + self.Ne :]
        cs = np.einsum("ei,ei->e", self.C0_e, P)
        if not self.pm_n.diagonal:
            _, _, Ds = self.temps(x[-1])
            cs = cs + self.d0_e / np.where(self.is_n, Ds[0], Ds[1]) * j
        return cs / self.cmax_e

    def fix_gauge(self, v: np.ndarray) -> np.ndarray:
        """The gauge row g_e[0] = phi_e[0]: put its 1 on (ge0, pe0) in the pattern."""
        v[self.gauge_zero] = 0.0
        v[self.gauge_slot] = 0.0
        v[self.gauge_slot[0]] = 1.0
        return v

    def theta_error(self, e: int, value: float, t: float | None) -> ModelDomainError:
        """The domain error of surface stoichiometry ``value`` in electrode cell ``e``."""
        name = "theta_surf_n" if self.is_n[e] else "theta_surf_p"
        window = (float(self.th_lo_e[e]), float(self.th_hi_e[e]))
        return ModelDomainError(name, self.x_cells[self.elec[e]], value, t, window=window)

    def near_domain_edge(self, y: np.ndarray, t: float) -> ModelDomainError | None:
        """A failed Newton whose last iterate has c_e nearly zero is a domain exit."""
        c = y[: self.N]
        k = int(np.argmin(c))
        if c[k] < DEPLETED * self.params.c_e0:
            return ModelDomainError("c_e", self.x_cells[k], c[k], t)
        th = self.theta_surf(y[: self.nx], y[self.nx :])
        margin = np.minimum(th - self.th_lo_e, self.th_hi_e - th)
        e = int(np.argmin(margin))
        if margin[e] < THETA_EDGE:
            return self.theta_error(e, th[e], t)
        return None

    def checked(self, y: np.ndarray, t: float) -> np.ndarray:
        """``y`` if its c_e and surface stoichiometries are in the domain, else NewtonFailure."""
        c = y[: self.N]
        if c.min() <= 0.0:
            k = int(np.argmin(c))
            raise NewtonFailure("domain", ModelDomainError("c_e", self.x_cells[k], c[k], t))
        th = self.theta_surf(y[: self.nx], y[self.nx :])
        bad = (th < self.th_lo_e) | (th > self.th_hi_e)
        if bad.any():
            e = int(np.flatnonzero(bad)[0])
            raise NewtonFailure("domain", self.theta_error(e, th[e], t))
        return y


def arrhenius(E: float, R: float, T_ref: float, T: float) -> float:
    """``exp(E / R (1 / T_ref - 1 / T))``."""
    return np.exp(E / R * (1.0 / T_ref - 1.0 / T))


def bounded_face(v0: float, v1: float, w: float, lo: float, hi: float):
    """``(face, d face/d v0, d face/d v1)`` of the kernel's ``bounded_face`` (NumPy twin).

    ``face = v0 + m tanh(d / m)``, ``d = w (v0 - v1)``, ``m`` the distance from ``v0`` to the
    bound that ``d`` points at; linear extrapolation (``v0 + d``) when that bound is infinite.
    """
    v0, v1 = float(v0), float(v1)
    d = w * (v0 - v1)
    m, dm = (hi - v0, -1.0) if d >= 0.0 else (v0 - lo, 1.0)
    if m == np.inf:
        return v0 + d, 1.0 + w, -w
    if m <= 0.0:
        return v0, 1.0, 0.0
    r = d / m
    th = np.tanh(r)
    sech2 = 1.0 - th * th
    dF_dm = th - r * sech2
    return v0 + m * th, 1.0 + w * sech2 + dF_dm * dm, -w * sech2
