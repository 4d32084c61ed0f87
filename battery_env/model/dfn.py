"""The Doyle-Fuller-Newman cell model: finite volumes in x, exact Jacobian, implicit stepping.

Unknowns follow the paper's semi-explicit index-1 DAE ``x' = f(x, z, I)``, ``0 = g(x, z, I)``:

* differential ``x = [c_e (N cells), particle states (electrode cells x n_r), T]``;
* algebraic ``z = [phi_e (N), phi_s (electrode cells), j (electrode cells)]``.

Discretisation (x runs from the negative collector, x = 0, to the positive one, x = L):

* Electrolyte: finite volumes, ``eps dc/dt = -d/dx(-D_eff dc/dx) + (1 - t+) a j``, face
  fluxes with harmonic (series-resistance) averaging, zero flux at both collectors. The sum
  of eps c dx changes only by (1 - t+) * sum(a j dx), which the charge balance makes zero, so
  lithium is conserved to round-off.
* Charge: ``i_e = -kappa_eff (dphi_e/dx - nu d ln c/dx)`` on faces with ``di_e/dx = a F j``;
  solid ``i_s = -sigma_eff dphi_s/dx`` with ``di_s/dx = -a F j``, i_s = I at the collectors.
  One electrolyte balance is redundant (both sum to zero); it is replaced by phi_e = 0 in
  the first cell, the potential reference.
* Kinetics: Butler-Volmer written for Newton as
  ``phi_s - phi_e - U(theta_ss) - F R_f j - (R T / alpha F) asinh(F j / 2 i0) = 0``.
* Particles: :mod:`battery_env.model.particle` (Pade-3 by default).
* Lumped temperature: ``C dT/dt = h (T_amb - T) - I V - sum(a F j dx (U(theta_bar) - T dU/dT))``,
  whose reaction sum is exact because the discrete charge balance gives sum(a F j dx) = +-I.

Time stepping: variable-step BDF2 (backward Euler on the first step), Newton on the exact
analytic Jacobian, solved as a banded matrix bordered by the temperature row and column.
BDF does not use the algebraic variables of the previous step, so every step starts from a
consistent point by construction, also after a current jump; the algebraic unknowns are
solved at the end of every step.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dgbsv

from .._checks import boolean, choice, integer, real, single_threaded_blas
from ..params import MaterialFunction, ParameterSet
from ..params import get as get_params
from . import kernel as _k
from .errors import ModelDomainError, ModelError, SolverError
from .mesh import Mesh, make_mesh
from .outputs import SCALAR_OUTPUTS, Outputs
from .particle import make_particle
from .state import ModelSignature, State, intern_signature

_SCALAR_NAMES = tuple(SCALAR_OUTPUTS)
_THETA_EDGE = 5e-3  # surface stoichiometry this close to its window edge at a failure: exit
_DEPLETED = 1e-2  # fraction of c_e0 below which a Newton failure counts as depletion
_C_FLOOR = 1e-3  # mol/m^3 floor inside sqrt/log so iterates never produce NaN
_THETA_EPS = 1e-9


@dataclass(frozen=True)
class Linearization:
    """Jacobian blocks of the DAE at an operating point (python-control vocabulary).

    ``A11 = df/dx, A12 = df/dz, A21 = dg/dx, A22 = dg/dz, B1 = df/dI, B2 = dg/dI`` at
    ``(x0, z0, I0)``; matrices are scipy CSR, B1 and B2 dense vectors.
    """

    A11: sp.csr_matrix
    A12: sp.csr_matrix
    A21: sp.csr_matrix
    A22: sp.csr_matrix
    B1: np.ndarray
    B2: np.ndarray
    x0: np.ndarray
    z0: np.ndarray
    I0: float
    f0: np.ndarray
    g0: np.ndarray


@dataclass(frozen=True)
class OutputLinearization:
    """Scalar outputs near an operating point: ``y ~ y0 + Cx dx + Cz dz + D dI``.

    In the paper's notation (eq. 23, 31) ``C1 = Cx``, ``C2 = Cz`` and
    ``E = y0 - Cx x0 - Cz z0 - D I0``. Rows follow ``names``.
    """

    names: tuple[str, ...]
    y0: np.ndarray
    Cx: np.ndarray
    Cz: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    z0: np.ndarray
    I0: float

    def rows(self, names) -> np.ndarray:
        """Row indices of ``names``."""
        pos = {n: i for i, n in enumerate(self.names)}
        return np.array([pos[n] for n in names], dtype=int)


def _arr(E: float, R: float, T_ref: float, T: float) -> float:
    return np.exp(E / R * (1.0 / T_ref - 1.0 / T))


class DFN:
    """Doyle-Fuller-Newman model of one cell (per m^2 of plate area).

    Parameters
    ----------
    params : str or ParameterSet
        ``"paper"``, ``"marquis2019"``, ``"fastdfn"`` or a :class:`ParameterSet`.
    thermal : bool
        Lumped thermal model (True) or isothermal at the initial temperature (False).
    mesh : Mesh or tuple
        Cells per region ``(n_n, n_s, n_p)``; default (10, 5, 10).
    particle : str or object
        ``"pade3"`` (default), ``"fv"`` or ``("fv", n_shells)``.
    newton_tol : float
        Newton stops when the estimated error of every unknown, relative to its scale, is below
        this.
    max_substeps : int
        On Newton failure the step is retried as 2, 4, ... up to this many sub-steps.
    backend : {"compiled", "numpy"}
        ``"compiled"`` (default) assembles the Newton system in a numba kernel; ``"numpy"``
        uses the readable reference implementation (the same equations, slower).

    Examples
    --------
    >>> model = DFN("marquis2019", thermal=False)
    >>> state = model.initial_state(soc=0.8)
    >>> state2, out = model.step(state, current=24.0, dt=1.0)
    """

    def __init__(
        self,
        params: str | ParameterSet = "paper",
        thermal: bool = True,
        mesh: Mesh | tuple | None = None,
        particle="pade3",
        newton_tol: float = 1e-9,
        max_newton: int = 12,
        max_substeps: int = 32,
        backend: str = "compiled",
    ):
        self.params = p = get_params(params)
        self.thermal = boolean("thermal", thermal)
        self.mesh = m = make_mesh(mesh)
        self.particle = make_particle(particle)
        self.newton_tol = real("newton_tol", newton_tol, lo=0.0, lo_open=True, hi=1e-2)
        self.max_newton = integer("max_newton", max_newton, lo=1, hi=1000)
        self.max_substeps = integer("max_substeps", max_substeps, lo=1, hi=1 << 20)
        self.one_c = float(p.one_c)
        self.backend = choice("backend", backend, ("compiled", "numpy"))
        self._build_geometry(p, m)
        self._build_pattern()
        self._build_kernel_data()
        self._signature = _signature_of(self)
        self._rest_windows()
        p, L = self.params, self.params.L
        wn, wp = p.theta_n_window, p.theta_p_window
        self._face_bounds = (
            ("voltage", L, 0.0, np.inf),
            ("ce_x0", 0.0, 0.0, np.inf),
            ("ce_xL", L, 0.0, np.inf),
            ("theta_n_x0", 0.0, *wn),
            ("theta_n_xLn", p.L_n, *wn),
            ("theta_p_xLnLs", p.L_n + p.L_s, *wp),
            ("theta_p_xL", L, *wp),
        )
        nn, Ne = self.nn, self.Ne
        # face outputs: the electrode cells (e0 next to the face, e1 behind it) they extrapolate
        self._theta_faces = {
            "theta_n_x0": (0, 1),
            "theta_n_xLn": (nn - 1, nn - 2),
            "theta_p_xLnLs": (nn, nn + 1),
            "theta_p_xL": (Ne - 1, Ne - 2),
        }
        self._face_window = {n: (wn if n.startswith("theta_n") else wp) for n in self._theta_faces}

    # ------------------------------------------------------------------ state checks
    @property
    def signature(self) -> ModelSignature:
        """What a state must carry to be accepted by this model (see :meth:`check_state`)."""
        return self._signature

    @property
    def soc_window(self) -> tuple[float, float]:
        """``(soc_lo, soc_hi)``: the SOC range :meth:`initial_state` accepts (closed).

        The part of [0, 1] where the rest stoichiometries, theta_n from the set's SOC scale
        and theta_p from its lithium inventory, both lie in the OCP-fit windows the parameter
        set declares (``params.theta_n_window``, ``params.theta_p_window``).
        """
        return self._soc_window

    def _rest_windows(self) -> None:
        """The theta_n and SOC intervals of rest states inside both OCP-fit windows."""
        p = self.params
        wn, wp = p.theta_n_window, p.theta_p_window
        # theta_p(theta_n) is affine and decreasing: theta_p in wp <=> theta_n in [a, b]
        tp0 = float(p.theta_p_from_theta_n(0.0))
        slope = float(p.theta_p_from_theta_n(1.0)) - tp0
        a, b = sorted(((wp[1] - tp0) / slope, (wp[0] - tp0) / slope))
        lo_n, hi_n = max(wn[0], a), min(wn[1], b)
        if not lo_n < hi_n:
            raise ValueError(
                f"params: parameter set {p.name!r} has no rest state inside its OCP-fit "
                f"windows theta_n {_fmt(wn)}, theta_p {_fmt(wp)}"
            )
        self._theta_n_rest_window = (lo_n, hi_n)
        d = p.soc_theta_n_100 - p.soc_theta_n_0
        s1, s2 = sorted(((lo_n - p.soc_theta_n_0) / d, (hi_n - p.soc_theta_n_0) / d))
        lo, hi = max(0.0, s1), min(1.0, s2)
        if not lo < hi:
            raise ValueError(f"params: parameter set {p.name!r} has no SOC inside its windows")
        self._soc_window = (lo, hi)

    def check_state(self, state, name: str = "state") -> State:
        """``state`` if this model can advance it, else a ``ValueError`` naming ``name``.

        Refused: anything but a :class:`State`; a state made by another model (other mesh,
        particle model, parameter values or thermal flag, read from the signature every state
        carries); arrays of the wrong shape, dtype or layout; a non-finite entry; a state
        outside the model's domain (c_e <= 0, a surface stoichiometry outside (0, 1),
        T <= 0). States this model made pass by two identity compares (no array scan).
        """
        if not isinstance(state, State):
            raise ValueError(f"{name} must be a State, got {type(state).__name__}")
        sig = state.signature
        if sig is not self._signature:
            if sig is None:
                raise ValueError(
                    f"{name} carries no model signature: it was not made by a DFN "
                    "(use model.initial_state or model.step)"
                )
            if sig != self._signature:
                diff = "; ".join(self._signature.differences(sig)) or "another signature"
                raise ValueError(f"{name} was made by another model: {diff}")
        if state.__dict__.get("_verified") is not sig:
            self._verify_state(state, name)
            object.__setattr__(state, "_verified", sig)
        return state

    def _verify_state(self, state: State, name: str) -> None:
        """The array and domain checks behind :meth:`check_state` (states not made here)."""
        for fld, value, optional in (
            ("time", state.time, False),
            ("current", state.current, False),
            ("current_prev", state.current_prev, True),
            ("dt_prev", state.dt_prev, True),
        ):
            if optional and value is None:
                continue
            if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.number):
                raise ValueError(f"{name}.{fld} must be a real number, got {value!r}")
            if not np.isfinite(value) or (fld == "dt_prev" and value <= 0):
                raise ValueError(f"{name}.{fld} must be finite (and dt_prev > 0), got {value!r}")
        for fld, size, optional in (
            ("x", self.nx, False),
            ("z", self.nz, False),
            ("x_prev", self.nx, True),
            ("z_prev", self.nz, True),
            ("sens", self.n, True),
        ):
            a = getattr(state, fld)
            if optional and a is None:
                continue
            if not isinstance(a, np.ndarray) or a.dtype != np.float64:
                what = type(a).__name__ if not isinstance(a, np.ndarray) else f"dtype {a.dtype}"
                raise ValueError(f"{name}.{fld} must be a float64 array, got {what}")
            if a.shape != (size,):
                raise ValueError(f"{name}.{fld} must have shape ({size},), got {a.shape}")
            if not a.flags.c_contiguous:
                raise ValueError(f"{name}.{fld} must be a contiguous array")
            if not np.isfinite(a).all():
                k = int(np.flatnonzero(~np.isfinite(a))[0])
                raise ValueError(
                    f"{name}.{fld} has a non-finite entry ({float(a[k])} at index {k})"
                )
        if (state.x_prev is None) != (state.dt_prev is None):
            raise ValueError(f"{name}: x_prev and dt_prev must be given together")
        x = state.x
        c = x[: self.N]
        if c.min() <= 0.0:
            k = int(np.argmin(c))
            raise ValueError(f"{name}: c_e = {c[k]:.6g} <= 0 in cell {k} (outside the domain)")
        if x[self.i_T] <= 0.0:
            raise ValueError(f"{name}: T = {x[self.i_T]:.6g} K <= 0")
        th = self._theta_surf(x, state.z)
        bad = np.flatnonzero((th < self._th_lo_e) | (th > self._th_hi_e))
        if bad.size:
            e = int(bad[0])
            which = "theta_surf_n" if self.is_n[e] else "theta_surf_p"
            raise ValueError(
                f"{name}: {which} = {th[e]:.6g} outside its OCP-fit window "
                f"{_fmt((self._th_lo_e[e], self._th_hi_e[e]))} (outside the domain)"
            )

    def _trusted(self, state: State) -> State:
        """Mark a state made here (its arrays and domain are correct by construction)."""
        object.__setattr__(state, "_verified", self._signature)
        return state

    # ------------------------------------------------------------------ construction
    def _build_geometry(self, p: ParameterSet, m: Mesh) -> None:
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
        self._inv_scale = 1.0 / scale
        self._j_ref = j_ref
        # residual scales: x rows like their unknowns, charge balances by 1C, kinetics by RT/F
        rs = np.empty(self.n)
        rs[: self.nx] = self._inv_scale[: self.nx]
        rs[self.i_pe] = 1.0 / p.one_c
        rs[self.i_ps] = 1.0 / p.one_c
        rs[self.i_j] = p.F / (p.R_gas * p.T_ref)
        self._res_scale = rs
        self._project = True
        self._zeros_e = np.zeros(Ne)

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
        self._rows = np.concatenate(rows)
        self._cols = np.concatenate(cols)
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
        self._border = order  # banded index -> y index
        self._bpos = pos  # y index -> banded index (-1 for T)
        r, c = self._rows, self._cols
        # identity part of the step matrix for x rows (never T row handled separately)
        diag_x = np.arange(self.nx)
        self._rows_step = np.concatenate([r, diag_x])
        self._cols_step = np.concatenate([c, diag_x])
        rs, cs = self._rows_step, self._cols_step
        br, bc = pos[rs], pos[cs]
        inb = (br >= 0) & (bc >= 0)
        kl = int(np.max(br[inb] - bc[inb]))
        ku = int(np.max(bc[inb] - br[inb]))
        self._kl, self._ku, self._nb = kl, ku, nb
        ldab = 2 * kl + ku + 1
        self._ab_shape = (ldab, nb)
        self._flat_b = np.where(inb, (kl + ku + br - bc) * nb + bc, 0)
        self._m_b = inb
        self._m_u = (br >= 0) & (cs == self.i_T)  # column T
        self._m_v = (rs == self.i_T) & (bc >= 0)  # row T
        self._m_w = (rs == self.i_T) & (cs == self.i_T)
        self._u_idx = br[self._m_u]
        self._v_idx = bc[self._m_v]

    def _build_kernel_data(self) -> None:
        p = self.params
        sc = np.zeros(_k.N_SC)
        sc[_k.S_F], sc[_k.S_RG], sc[_k.S_TREF] = p.F, p.R_gas, p.T_ref
        sc[_k.S_ALPHA], sc[_k.S_TPLUS] = p.alpha, p.t_plus
        sc[_k.S_EDE], sc[_k.S_EKAP] = p.E_De, p.E_kappa
        sc[_k.S_H], sc[_k.S_TAMB], sc[_k.S_CTH] = p.h, p.T_amb, p.heat_capacity
        sc[_k.S_SIGN], sc[_k.S_SIGP], sc[_k.S_DVDI] = self.sig_n, self.sig_p, self.dV_dI
        sc[_k.S_CFLOOR], sc[_k.S_THEPS] = _C_FLOOR, _THETA_EPS
        sc[_k.S_WN_LO], sc[_k.S_WN_HI] = p.theta_n_window
        sc[_k.S_WP_LO], sc[_k.S_WP_HI] = p.theta_p_window
        self._th_lo_e = np.where(self.is_n, p.theta_n_window[0], p.theta_p_window[0])
        self._th_hi_e = np.where(self.is_n, p.theta_n_window[1], p.theta_p_window[1])
        self._sc = sc
        self._dims = np.array([self.N, self.Ne, self.nn, self.nr], dtype=np.int64)
        self._kargs = (
            self._dims,
            self.dx,
            self.eps,
            self.Bru,
            self.elec.astype(np.int64),
            self.is_n.astype(np.int64),
            self.aFdx,
            self.cmax_e,
            self.k_e,
            self.Ek_e,
            self.Rf_e,
            self.src_e,
            np.ascontiguousarray(self.A0_e),
            np.ascontiguousarray(self.B0_e),
            np.ascontiguousarray(self.C0_e),
            np.ascontiguousarray(self.Hw_e),
            self.d0_e,
            self.Ds_ref,
            self.E_Ds,
            bool(self.pm_n.diagonal),
            np.ascontiguousarray(self.Hd0_e),
        )
        self._bpos64 = self._bpos.astype(np.int64)
        self._border64 = self._border.astype(np.int64)
        mats = (p.ocp_n, p.ocp_p, p.dUdT_n, p.dUdT_p, p.D_e, p.kappa)
        self._fully_compiled = self.backend == "compiled" and all(
            f.compiled is not None for f in mats
        )
        if self._fully_compiled:
            mk = np.zeros(len(mats), dtype=np.int64)
            mp = np.zeros((len(mats), _k.MAX_MAT_PARAMS))
            for i, f in enumerate(mats):
                kind, coef = f.compiled
                mk[i] = kind
                mp[i, : len(coef)] = coef
            self._mk, self._mp = mk, mp

    def _buffers(self):
        """Residual and flat work array for the kernel (fresh per step: re-entrant models)."""
        L, nb = self._ab_shape
        return np.empty(self.n), np.zeros(L * nb + 2 * nb + 1)

    def _materials(self, x: np.ndarray, z: np.ndarray):
        """Material-function values and derivatives at an iterate (for the kernel)."""
        return self._materials_for(x, z, self.thermal)

    def _materials_for(self, x: np.ndarray, z: np.ndarray, thermal: bool):
        p = self.params
        N, Ne, nn, nr = self.N, self.Ne, self.nn, self.nr
        cc = np.maximum(x[:N], _C_FLOOR)
        De, dDe = p.D_e.value_and_deriv(cc)
        kap, dkap = p.kappa.value_and_deriv(cc)
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        if self.pm_n.diagonal:
            cs = P.sum(axis=1)
        else:
            _, _, Ds = self._temps(x[-1])
            cs = P[:, -1] + self.d0_e / np.where(self.is_n, Ds[0], Ds[1]) * z[N + Ne :]
        th = cs / self.cmax_e
        Un, dUn = p.ocp_n.value_and_deriv(th[:nn])
        Up, dUp = p.ocp_p.value_and_deriv(th[nn:])
        U = np.concatenate([Un, Up])
        dU = np.concatenate([dUn, dUp])
        if thermal:
            _, _, Ds = self._temps(x[-1])
            thb = (
                np.einsum("ei,ei->e", self.Hw_e, P)
                + self.Hd0_e / np.where(self.is_n, Ds[0], Ds[1]) * z[N + Ne :]
            ) / self.cmax_e
            a, b = p.ocp_n.value_and_deriv(thb[:nn])
            c, d = p.ocp_p.value_and_deriv(thb[nn:])
            e, f = p.dUdT_n.value_and_deriv(thb[:nn])
            g, h = p.dUdT_p.value_and_deriv(thb[nn:])
            Ub, dUb = np.concatenate([a, c]), np.concatenate([b, d])
            dUdT, ddUdT = np.concatenate([e, g]), np.concatenate([f, h])
        else:
            Ub = dUb = dUdT = ddUdT = self._zeros_e
        return (
            np.ascontiguousarray(De, dtype=float),
            np.ascontiguousarray(dDe, dtype=float),
            np.ascontiguousarray(kap, dtype=float),
            np.ascontiguousarray(dkap, dtype=float),
            U,
            dU,
            Ub,
            dUb,
            dUdT,
            ddUdT,
        )

    # ------------------------------------------------------------------ material helpers
    def _temps(self, T: float):
        p = self.params
        R, Tr = p.R_gas, p.T_ref
        A_De = _arr(p.E_De, R, Tr, T)
        A_k = _arr(p.E_kappa, R, Tr, T)
        Ds = self.Ds_ref * np.exp(self.E_Ds / R * (1.0 / Tr - 1.0 / T))
        return A_De, A_k, Ds

    # ------------------------------------------------------------------ residual + Jacobian
    def _eval(self, x: np.ndarray, z: np.ndarray, I: float, jac: bool):
        """Residual [f; g] and (optionally) the Jacobian values in the fixed pattern order."""
        p = self.params
        N, Ne, nr, nn = self.N, self.Ne, self.nr, self.nn
        F, Rg = p.F, p.R_gas
        c = x[:N]
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        T = x[-1]
        pe = z[:N]
        ps = z[N : N + Ne]
        j = z[N + Ne :]
        A_De, A_k, Ds = self._temps(T)
        E_over_RT2 = 1.0 / (Rg * T * T)
        Ds_e = np.where(self.is_n, Ds[0], Ds[1])
        dDs_e = Ds_e * np.where(self.is_n, self.E_Ds[0], self.E_Ds[1]) * E_over_RT2

        # ---- electrolyte diffusion
        cc = np.maximum(c, _C_FLOOR)
        De = p.D_e.value(cc)
        dx, dxl, dxr, Bl, Br = self.dx, self.dxl, self.dxr, self.Bl, self.Br
        rl = dxl / (2.0 * De[:-1] * Bl)
        rr_ = dxr / (2.0 * De[1:] * Br)
        rho = rl + rr_
        dc = c[1:] - c[:-1]
        q = A_De * dc / rho  # flux to the left (mol/m^2/s) = -N_f
        inv_vol = 1.0 / (dx * self.eps)
        fc = np.zeros(N)
        fc[:-1] += q * inv_vol[:-1]
        fc[1:] -= q * inv_vol[1:]
        fc[self.elec] += self.src_e * j

        # ---- particles
        AP = (
            np.einsum("eij,ej->ei", self.A0_e, P)
            if not self.pm_n.diagonal
            else (P * np.diagonal(self.A0_e, axis1=1, axis2=2))
        )
        fP = Ds_e[:, None] * AP + self.B0_e * j[:, None]

        # ---- kinetics
        cs = np.einsum("ei,ei->e", self.C0_e, P) + self.d0_e / Ds_e * j
        cmax = self.cmax_e
        th = cs / cmax
        csc = np.clip(cs, _THETA_EPS * cmax, (1 - _THETA_EPS) * cmax)
        ce_e = cc[self.elec]
        kT = self.k_e * np.exp(self.Ek_e / Rg * (1.0 / p.T_ref - 1.0 / T))
        i0 = kT * np.sqrt(ce_e * csc * (cmax - csc))
        u = F * j / (2.0 * i0)
        RT_aF = Rg * T / (p.alpha * F)
        ash = np.arcsinh(u)
        U = np.empty(Ne)
        dU = np.empty(Ne)
        thn, thp = th[:nn], th[nn:]
        U[:nn] = p.ocp_n.value(thn)
        U[nn:] = p.ocp_p.value(thp)
        gj = ps - pe[self.elec] - U - F * self.Rf_e * j - RT_aF * ash

        # ---- solid charge balance
        gs = self.aFdx * j
        isn = -self.sig_n * (ps[1:nn] - ps[: nn - 1]) / dx[0]  # interior faces, negative
        isp = -self.sig_p * (ps[nn + 1 :] - ps[nn:-1]) / dx[-1]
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
        ge[self.elec] -= self.aFdx * j
        ge[0] = pe[0]

        # ---- temperature (reaction heat at the bulk or the surface OCP, see heat_source)
        thb = (np.einsum("ei,ei->e", self.Hw_e, P) + self.Hd0_e / Ds_e * j) / cmax
        Ub = np.empty(Ne)
        dUdT = np.empty(Ne)
        Ub[:nn] = p.ocp_n.value(thb[:nn])
        Ub[nn:] = p.ocp_p.value(thb[nn:])
        dUdT[:nn] = p.dUdT_n.value(thb[:nn])
        dUdT[nn:] = p.dUdT_p.value(thb[nn:])
        V = ps[-1] - ps[0] + I * self.dV_dI
        heat_w = Ub - T * dUdT
        C = p.heat_capacity
        if self.thermal:
            fT = (p.h * (p.T_amb - T) - I * V - np.dot(self.aFdx * j, heat_w)) / C
        else:
            fT = 0.0

        res = np.concatenate([fc, fP.ravel(), [fT], ge, gs, gj])
        if not jac:
            return res, None

        # ================= Jacobian values, same order as _build_pattern
        vals = []
        # f_c
        dDe = p.D_e.deriv(cc) * (c > _C_FLOOR)
        drho_l = -dxl * dDe[:-1] / (2.0 * De[:-1] ** 2 * Bl)
        drho_r = -dxr * dDe[1:] / (2.0 * De[1:] ** 2 * Br)
        dq_l = A_De * (-1.0 / rho - dc / rho**2 * drho_l)
        dq_r = A_De * (1.0 / rho - dc / rho**2 * drho_r)
        dq_T = q * p.E_De * E_over_RT2
        for w in (inv_vol[:-1], -inv_vol[1:]):
            vals += [w * dq_l, w * dq_r, w * dq_T]
        vals.append(self.src_e.copy())
        # f_P
        vals.append(np.broadcast_to(Ds_e[:, None, None] * self.A0_e, (Ne, nr, nr)).ravel())
        vals.append(self.B0_e.ravel())
        vals.append((dDs_e[:, None] * AP).ravel())
        # f_T
        if self.thermal:
            dU_b = np.empty(Ne)
            ddUdT = np.empty(Ne)
            dU_b[:nn] = p.ocp_n.deriv(thb[:nn])
            dU_b[nn:] = p.ocp_p.deriv(thb[nn:])
            ddUdT[:nn] = p.dUdT_n.deriv(thb[:nn])
            ddUdT[nn:] = p.dUdT_p.deriv(thb[nn:])
            aFj = self.aFdx * j
            dq_dth = -aFj * (dU_b - T * ddUdT) / cmax / C  # d(-aFj heat_w / C)/d theta_h
            vals += [
                np.array([I / C]),
                np.array([-I / C]),
                -self.aFdx * heat_w / C + dq_dth * self.Hd0_e / Ds_e,
            ]
            vals.append((dq_dth[:, None] * self.Hw_e).ravel())
            vals.append(
                np.array(
                    [
                        (-p.h + np.dot(aFj, dUdT)) / C
                        + np.dot(dq_dth, -self.Hd0_e * j * dDs_e / Ds_e**2)
                    ]
                )
            )
        else:
            vals += [np.zeros(1), np.zeros(1), np.zeros(Ne), np.zeros(Ne * nr), np.zeros(1)]
        # g_e
        dsl = -dxl * p.kappa.deriv(cc[:-1]) / (2.0 * kap[:-1] ** 2 * Bl)
        dsr = -dxr * p.kappa.deriv(cc[1:]) / (2.0 * kap[1:] ** 2 * Br)
        live = (c > _C_FLOOR).astype(float)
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
        src = -self.aFdx.copy()
        src[0] = 0.0 if self.elec[0] == 0 else src[0]
        vals.append(src)
        # g_s
        dgs = np.zeros(Ne)
        dgs[: nn - 1] += self.sig_n / dx[0]
        dgs[1:nn] += self.sig_n / dx[0]
        dgs[nn:-1] += self.sig_p / dx[-1]
        dgs[nn + 1 :] += self.sig_p / dx[-1]
        vals.append(dgs)
        sg_in = np.concatenate(
            [np.full(nn - 1, -self.sig_n / dx[0]), np.full(self.npc - 1, -self.sig_p / dx[-1])]
        )
        vals += [sg_in, sg_in, self.aFdx.copy()]
        # g_j
        sq = 1.0 / np.sqrt(1.0 + u * u)
        live_cs = ((cs > _THETA_EPS * cmax) & (cs < (1 - _THETA_EPS) * cmax)).astype(float)
        dlni0_dcs = live_cs * (0.5 / csc - 0.5 / (cmax - csc))
        dU[:nn] = p.ocp_n.deriv(thn)
        dU[nn:] = p.ocp_p.deriv(thp)
        dg_dcs = -dU / cmax + RT_aF * sq * u * dlni0_dcs
        vals.append(np.ones(Ne))
        vals.append(-np.ones(Ne))
        vals.append(RT_aF * sq * u * 0.5 / ce_e * live[self.elec])
        vals.append((dg_dcs[:, None] * self.C0_e).ravel())
        dg_dj = -F * self.Rf_e - RT_aF * sq * F / (2.0 * i0) + dg_dcs * self.d0_e / Ds_e
        vals.append(dg_dj)
        dg_dT = (
            -Rg / (p.alpha * F) * ash
            + RT_aF * sq * u * self.Ek_e * E_over_RT2
            - dg_dcs * self.d0_e * j * dDs_e / Ds_e**2
        )
        vals.append(dg_dT)
        return res, vals

    # ------------------------------------------------------------------ public numerics
    def residual(self, x, z, current: float):
        """``(f, g)`` of the DAE at ``(x, z, I)``."""
        res, _ = self._eval(np.asarray(x, float), np.asarray(z, float), float(current), False)
        return res[: self.nx], res[self.nx :]

    def jacobian(self, x, z, current: float) -> sp.csr_matrix:
        """Exact Jacobian of ``[f; g]`` with respect to ``[x; z]`` (scipy CSR)."""
        x = np.asarray(x, float)
        z = np.asarray(z, float)
        _, vals = self._eval(x, z, float(current), True)
        v = self._fix_gauge(np.concatenate(vals))
        return sp.coo_matrix((v, (self._rows, self._cols)), shape=(self.n, self.n)).tocsr()

    def _fix_gauge(self, v: np.ndarray) -> np.ndarray:
        """The gauge row g_e[0] = phi_e[0]: put its 1 on (ge0, pe0) in the pattern."""
        if not hasattr(self, "_gauge_slot"):
            hit = np.flatnonzero((self._rows == self.i_pe[0]) & (self._cols == self.i_pe[0]))
            self._gauge_slot = hit
            others = np.flatnonzero(self._rows == self.i_pe[0])
            self._gauge_zero = np.setdiff1d(others, hit)
        v[self._gauge_zero] = 0.0
        v[self._gauge_slot] = 0.0
        v[self._gauge_slot[0]] = 1.0
        return v

    def d_dcurrent(self, x, z, current: float) -> tuple[np.ndarray, np.ndarray]:
        """``(df/dI, dg/dI)`` at ``(x, z, I)``: the paper's B1 and B2."""
        B = np.zeros(self.n)
        if self.thermal:
            nn = self.nn
            ps = np.asarray(z)[self.N : self.N + self.Ne]
            V = ps[-1] - ps[0] + current * self.dV_dI
            B[self.i_T] = -(V + current * self.dV_dI) / self.params.heat_capacity
            del nn
        B[self.i_ps[0]] = -1.0
        B[self.i_ps[-1]] = 1.0
        return B[: self.nx], B[self.nx :]

    def linearize(
        self, state: State, current: float | None = None, sparse: bool = True
    ) -> Linearization:
        """Jacobian blocks A11, A12, A21, A22, B1, B2 at ``(state.x, state.z, current)``.

        ``current`` defaults to ``state.current`` (the point the state is consistent with).
        With ``sparse=False`` the four matrices are dense arrays, assembled by the compiled
        kernel (the fast path for governors); both paths are tested equal.
        """
        state = self.check_state(state)
        I0 = state.current if current is None else _check_current(current)
        nx = self.nx
        if not sparse and self.backend == "compiled":
            J, res = self._dense_jacobian(state.x, state.z, I0)
            blocks = (J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:])
            f0, g0 = res[:nx], res[nx:]
        else:
            J = self.jacobian(state.x, state.z, I0)
            blocks = (J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:])
            if not sparse:
                blocks = tuple(b.toarray() for b in blocks)
            f0, g0 = self.residual(state.x, state.z, I0)
        B1, B2 = self.d_dcurrent(state.x, state.z, I0)
        return Linearization(
            *blocks, B1, B2, np.array(state.x), np.array(state.z), float(I0), f0, g0
        )

    def _dense_jacobian(self, x, z, current: float):
        """Dense ``d[f; g]/d[x; z]`` and ``[f; g]`` from the compiled step assembly.

        With ``gam = -1`` and ``hist = x`` the kernel's step system is
        ``[x - x + f; g]`` with matrix ``[[I + f_x, f_z], [g_x, g_z]]``.
        """
        x = np.ascontiguousarray(x, dtype=float)
        z = np.ascontiguousarray(z, dtype=float)
        if self._fully_compiled:  # materials, assembly and scatter in one compiled call
            rows, cols, flat, _ = self._dense_scatter_map()
            n = self.n
            J = np.empty((n, n))
            R = np.empty(n)
            _k.dense_system(
                x,
                z,
                float(current),
                self._sc,
                self._kargs,
                self._mk,
                self._mp,
                self._bpos64,
                self._kl,
                self._ku,
                rows,
                cols,
                flat,
                self._border64,
                J,
                R,
            )
            if not self.thermal:
                J[self.i_T, :] = 0.0
                R[self.i_T] = 0.0
            return J, R
        thermal = True  # always assemble the temperature couplings
        R, W = self._buffers()
        mats = self._materials_for(x, z, thermal)
        _k.step_system(
            x,
            z,
            float(current),
            x.copy(),
            -1.0,
            thermal,
            self._sc,
            *self._kargs,
            *mats,
            self._bpos64,
            self._kl,
            self._ku,
            R,
            W,
        )
        rows, cols, flat, off = self._dense_scatter_map()
        n, nb, iT = self.n, self._nb, self.i_T
        J = np.zeros((n, n))
        J[rows, cols] = W[flat]
        J[self._border, iT] = W[off : off + nb]
        J[iT, self._border] = W[off + nb : off + 2 * nb]
        J[iT, iT] = W[-1]
        J[np.arange(self.nx), np.arange(self.nx)] -= 1.0
        if not self.thermal:
            J[iT, :] = 0.0
            R[iT] = 0.0
        return J, R

    def _dense_scatter_map(self):
        """(rows, cols, flat index, border offset) from banded storage to the dense matrix."""
        if not hasattr(self, "_dense_map"):
            L, nb = self._ab_shape
            c, r = np.meshgrid(np.arange(nb), np.arange(L), indexing="ij")
            b = c + r - (self._kl + self._ku)
            ok = (b >= 0) & (b < nb)
            self._dense_map = (
                self._border[b[ok]].astype(np.int64),
                self._border[c[ok]].astype(np.int64),
                (c * L + r)[ok].astype(np.int64),
                L * nb,
            )
        return self._dense_map

    # ------------------------------------------------------------------ states
    def initial_state(
        self,
        soc: float | None = None,
        *,
        theta_n: float | None = None,
        theta_p: float | None = None,
        ocv: float | None = None,
        c_e0: float | None = None,
        T0: float | None = None,
    ) -> State:
        """A uniform state at rest, consistent at I = 0.

        Give exactly one of ``soc`` (the set's SOC definition, inside :attr:`soc_window`),
        ``theta_n`` (bulk negative stoichiometry; ``theta_p`` follows from the set's lithium
        inventory unless given too) or ``ocv`` [V]. Stoichiometries must lie in the set's
        OCP-fit windows (``params.theta_n_window``, ``params.theta_p_window``). ``c_e0``
        [mol/m^3] and ``T0`` [K] default to the set's values.

        Raises
        ------
        ValueError
            Naming the argument passed and the window it must lie in.
        """
        p = self.params
        wn, wp = p.theta_n_window, p.theta_p_window
        if theta_p is not None and theta_n is None:
            raise ValueError(
                "initial_state: theta_p needs theta_n (give both stoichiometries, or soc, "
                "theta_n or ocv alone)"
            )
        given = [v is not None for v in (soc, theta_n, ocv)]
        if sum(given) != 1:
            raise ValueError("initial_state: give exactly one of soc, theta_n or ocv")
        if soc is not None:
            soc = _finite("soc", soc)
            lo, hi = self._soc_window
            if not lo <= soc <= hi:
                raise ValueError(
                    f"soc must be in [{lo:.6g}, {hi:.6g}] for parameter set {p.name!r} "
                    f"(DFN.soc_window: where theta_n and theta_p at rest lie in the OCP-fit "
                    f"windows theta_n {_fmt(wn)}, theta_p {_fmt(wp)}), got {soc!r}"
                )
            theta_n = p.soc_theta_n_0 + soc * (p.soc_theta_n_100 - p.soc_theta_n_0)
            theta_n = min(max(theta_n, wn[0]), wn[1])  # the window edges exactly (round-off)
            theta_p = min(max(float(p.theta_p_from_theta_n(theta_n)), wp[0]), wp[1])
        elif ocv is not None:
            theta_n = self._theta_n_at_ocv(_finite("ocv", ocv))
        theta_n = _finite("theta_n", theta_n)
        if not wn[0] <= theta_n <= wn[1]:
            raise ValueError(
                f"theta_n must be in {_fmt(wn)} (the OCP-fit window of parameter set "
                f"{p.name!r}), got {theta_n!r}"
            )
        if theta_p is None:
            theta_p = float(p.theta_p_from_theta_n(theta_n))
            if not wp[0] <= theta_p <= wp[1]:
                lo, hi = self._theta_n_rest_window
                raise ValueError(
                    f"theta_n = {theta_n:.6g} gives theta_p = {theta_p:.6g} at rest (the set's "
                    f"lithium inventory), outside the theta_p window {_fmt(wp)}: theta_n must "
                    f"be in [{lo:.6g}, {hi:.6g}] alone, or give theta_p too"
                )
        else:
            theta_p = _finite("theta_p", theta_p)
            if not wp[0] <= theta_p <= wp[1]:
                raise ValueError(
                    f"theta_p must be in {_fmt(wp)} (the OCP-fit window of parameter set "
                    f"{p.name!r}), got {theta_p!r}"
                )
        c_e0 = p.c_e0 if c_e0 is None else _finite("c_e0", c_e0)
        if c_e0 <= 0:
            raise ValueError(f"c_e0 must be > 0, got {c_e0}")
        T0 = p.T_amb if T0 is None else _finite("T0", T0)
        if T0 <= 0:
            raise ValueError(f"T0 must be > 0 K, got {T0}")
        x = np.empty(self.nx)
        x[: self.N] = c_e0
        Pn = self.pm_n.uniform(theta_n * p.c_max_n)
        Pp = self.pm_p.uniform(theta_p * p.c_max_p)
        x[self.N : self.N + self.Ne * self.nr] = np.where(
            self.is_n[:, None], Pn[None, :], Pp[None, :]
        ).ravel()
        x[-1] = T0
        z = np.zeros(self.nz)
        Un = float(p.ocp_n(theta_n))
        Up = float(p.ocp_p(theta_p))
        z[self.N : self.N + self.Ne] = np.where(self.is_n, Un, Up)
        x.setflags(write=False)
        z.setflags(write=False)
        return self._trusted(State(0.0, 0.0, x, z, signature=self._signature))

    def _theta_n_at_ocv(self, v: float) -> float:
        from scipy.optimize import brentq

        p = self.params
        lo_n, hi_n = self._theta_n_rest_window  # rest states inside both OCP-fit windows
        th = np.linspace(lo_n, hi_n, 4001)
        resid = p.ocv(th, p.theta_p_from_theta_n(th)) - v
        s = np.flatnonzero(np.sign(resid[:-1]) != np.sign(resid[1:]))
        if s.size == 0:
            lo, hi = np.min(resid) + v, np.max(resid) + v
            raise ValueError(
                f"ocv must be in this set's rest range [{lo:.4f}, {hi:.4f}] V (rest states "
                f"inside the OCP-fit windows), got {v}"
            )
        k = s[0]
        return brentq(
            lambda t: float(p.ocv(t, p.theta_p_from_theta_n(t))) - v,
            th[k],
            th[k + 1],
            xtol=1e-14,
        )

    # ------------------------------------------------------------------ stepping
    def step(self, state: State, current: float, dt: float = 1.0) -> tuple[State, Outputs]:
        """Advance ``state`` by ``dt`` seconds at constant ``current`` [A/m^2, + = discharge].

        Returns the new state and its outputs; ``state`` itself is never modified.

        Raises
        ------
        ValueError
            ``current`` not a finite number or ``dt`` not a finite positive number.
        ModelDomainError
            The step would leave the model's domain.
        SolverError
            Newton failed even with sub-stepping.
        """
        current = _check_current(current)
        dt = _finite("dt", dt)
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        state = self.check_state(state)
        if self._fully_compiled:  # no BLAS/LAPACK on this path
            new = self._advance(state, current, dt)
        else:
            with single_threaded_blas():
                new = self._advance(state, current, dt)
        return new, self._outputs(self._trusted(new))

    def _advance(self, state: State, current: float, dt: float) -> State:
        """One step with every rescue the model has; ``step`` is exactly this transition.

        First :meth:`_advance_substepped` (current ramp, then sub-steps). If Newton still fails
        after a current change, the step is retried through the mid-point current: a step of
        ``min(1e-6 s, 1e-3 dt)`` at ``(I_old + I) / 2``, then the rest at ``I``. That cures
        large jumps towards zero current (e.g. +130 -> -5 A/m^2 on the paper set) that
        sub-stepping does not. If the retry fails too, the first error is raised.
        """
        try:
            return self._advance_substepped(state, current, dt)
        except SolverError as err:
            if current == state.current:
                raise
            eps = min(1e-6, 1e-3 * dt)
            mid = 0.5 * (state.current + current)
            try:
                s1 = self._advance_substepped(state, mid, eps)
                return self._advance_substepped(s1, current, dt - eps)
            except ModelError:
                raise err from None

    def _advance_substepped(self, state: State, current: float, dt: float) -> State:
        """One step, rescued if needed by a current ramp and then by sub-steps.

        A failed step after a current change is retried with the current ramped through
        1/4, 1/2, 3/4 of the change over the first 3e-6 dt (four tiny steps that only move
        the algebraic unknowns), then with 2, 4, ... ``max_substeps`` sub-steps (each with
        and without the ramp).
        """
        ramps = (False, True) if current != state.current else (False,)
        n_sub = 1
        last_err: Exception | None = None
        while n_sub <= self.max_substeps:
            for ramp in ramps:
                try:
                    return self._substeps(state, current, dt, n_sub, ramp)
                except _NewtonFailure as err:
                    last_err = err
            n_sub *= 2
        dom = getattr(last_err, "domain", None)
        if dom is not None:
            raise dom
        raise SolverError(
            f"Newton failed at t = {state.time:.6g} s, I = {current:.6g} A/m^2, dt = {dt:g} s "
            f"with up to {self.max_substeps} sub-steps: {last_err}"
        )

    def _substeps(self, s: State, current: float, dt: float, n_sub: int, ramp: bool) -> State:
        t_end = s.time + dt
        if ramp:
            h_ramp = 1e-6 * dt
            i0 = s.current
            for frac in (0.25, 0.5, 0.75):
                s = self._bdf_step(s, i0 + frac * (current - i0), h_ramp)
            dt = t_end - s.time
        h = dt / n_sub
        for _ in range(n_sub):
            s = self._bdf_step(s, current, h)
        return s

    def _bdf_step(self, s: State, I: float, h: float) -> State:
        xn = s.x
        omega = None if s.x_prev is None or s.dt_prev is None else h / s.dt_prev
        if omega is not None and omega <= 2.4:
            a1 = (1 + omega) ** 2 / (1 + 2 * omega)
            a2 = omega**2 / (1 + 2 * omega)
            gam = h * (1 + omega) / (1 + 2 * omega)
            hist = a1 * xn - a2 * s.x_prev
            xg = xn + omega * (xn - s.x_prev)  # predictor
            same_current = I == s.current == s.current_prev
            zg = s.z + omega * (s.z - s.z_prev) if same_current else s.z
        else:
            gam = h
            hist = np.array(xn)  # writable: the kernel is compiled for writable arrays
            xg = xn
            zg = s.z
        y = np.concatenate([xg, zg])
        if s.sens is not None and I != s.current and s.dt_prev == h:
            y += s.sens * (I - s.current)  # first-order response to the current change
        sens = np.empty(self.n) if self._fully_compiled else None
        y = self._newton(y, hist, gam, I, s.time + h, sens)
        x_new = y[: self.nx]
        z_new = y[self.nx :]
        x_new.setflags(write=False)
        z_new.setflags(write=False)
        if sens is not None:
            sens.setflags(write=False)
        return State(s.time + h, I, x_new, z_new, s.x, h, s.z, s.current, sens, self._signature)

    def _newton(self, y, hist, gam, I, t, sens=None):
        """Solve the step in place on ``y``; fills ``sens`` (dy/dI) when given (compiled)."""
        if self._fully_compiled:
            if sens is None:
                sens = np.empty(self.n)
            status, _, idx, val = _k.newton_step(
                y,
                hist,
                gam,
                I,
                self.thermal,
                self._sc,
                self._kargs,
                self._mk,
                self._mp,
                self._bpos64,
                self._border64,
                self._kl,
                self._ku,
                self._inv_scale,
                self._res_scale,
                self.newton_tol,
                self.max_newton,
                self._project,
                sens,
            )
            if status == 7:  # the kernel refused mismatched array sizes (never trusts them)
                raise SolverError("internal error: kernel arrays do not match the model layout")
            if status == 5:
                err = ModelDomainError("c_e", self.x_cells[idx], val, t)
                raise _NewtonFailure("domain", err)
            if status == 6:
                err = self._theta_error(idx, val, t)
                raise _NewtonFailure("domain", err)
            if status != 0:
                raise _NewtonFailure(_NEWTON_STATUS[status], self._near_domain_edge(y, t))
            return y
        nx = self.nx
        compiled = self.backend == "compiled"
        if compiled:
            R, W = self._buffers()
        prev_norm = None
        for _ in range(self.max_newton):
            x, z = y[:nx], y[nx:]
            if compiled:
                mats = self._materials(x, z)
                _k.step_system(
                    x,
                    z,
                    I,
                    hist,
                    gam,
                    self.thermal,
                    self._sc,
                    *self._kargs,
                    *mats,
                    self._bpos64,
                    self._kl,
                    self._ku,
                    R,
                    W,
                )
                delta = self._solve_banded(R, W)
            else:
                res, vals = self._eval(x, z, I, True)
                R = res.copy()
                R[:nx] = x - hist - gam * res[:nx]
                vj = self._fix_gauge(np.concatenate(vals))
                vj[self._rows < nx] *= -gam
                delta = self._solve(np.concatenate([vj, np.ones(nx)]), R)
            if not np.all(np.isfinite(delta)):
                raise _NewtonFailure("non-finite Newton update")
            y = y - delta
            norm = np.max(np.abs(delta) * self._inv_scale)
            if norm < self.newton_tol:
                return self._checked(y, t)
            if prev_norm is not None:
                rate = norm / prev_norm
                if rate >= 1.0:
                    raise _NewtonFailure(f"Newton diverging (rate {rate:.2g})")
                if rate / (1.0 - rate) * norm < self.newton_tol:
                    return self._checked(y, t)
            prev_norm = norm
        raise _NewtonFailure(f"no convergence in {self.max_newton} iterations")

    def _solve_banded(self, R, W) -> np.ndarray:
        """Solve the bordered banded Newton system [[Jb, u], [v^T, w]] d = R (LAPACK)."""
        L, nb = self._ab_shape
        ab = W[: L * nb].reshape(nb, L).T  # F-ordered (L, nb) view: no copy for dgbsv
        u = W[L * nb : L * nb + nb].copy()
        v = W[L * nb + nb : L * nb + 2 * nb]
        w = W[-1]
        bo = self._border
        rb = R[bo]
        out = np.empty(self.n)
        if self.thermal:
            rhs = np.column_stack([rb, u])
            _, _, sol, info = dgbsv(self._kl, self._ku, ab, rhs, overwrite_ab=1, overwrite_b=1)
            if info != 0:
                out.fill(np.nan)
                return out
            dT = (R[self.i_T] - v @ sol[:, 0]) / (w - v @ sol[:, 1])
            out[bo] = sol[:, 0] - sol[:, 1] * dT
        else:
            _, _, sol, info = dgbsv(self._kl, self._ku, ab, rb, overwrite_ab=1, overwrite_b=1)
            if info != 0:
                out.fill(np.nan)
                return out
            dT = R[self.i_T] / w
            out[bo] = sol
        out[self.i_T] = dT
        return out

    def _near_domain_edge(self, y: np.ndarray, t: float) -> ModelDomainError | None:
        """A failed Newton whose last iterate has c_e nearly zero is a domain exit."""
        c = y[: self.N]
        k = int(np.argmin(c))
        if c[k] < _DEPLETED * self.params.c_e0:
            return ModelDomainError("c_e", self.x_cells[k], c[k], t)
        th = self._theta_surf(y[: self.nx], y[self.nx :])
        margin = np.minimum(th - self._th_lo_e, self._th_hi_e - th)
        e = int(np.argmin(margin))
        if margin[e] < _THETA_EDGE:
            return self._theta_error(e, th[e], t)
        return None

    def _theta_error(self, e: int, value: float, t: float | None) -> ModelDomainError:
        """The domain error of surface stoichiometry ``value`` in electrode cell ``e``."""
        name = "theta_surf_n" if self.is_n[e] else "theta_surf_p"
        window = (float(self._th_lo_e[e]), float(self._th_hi_e[e]))
        return ModelDomainError(name, self.x_cells[self.elec[e]], value, t, window=window)

    def _checked(self, y: np.ndarray, t: float) -> np.ndarray:
        c = y[: self.N]
        if c.min() <= 0.0:
            k = int(np.argmin(c))
            raise _NewtonFailure("domain", ModelDomainError("c_e", self.x_cells[k], c[k], t))
        th = self._theta_surf(y[: self.nx], y[self.nx :])
        bad = (th < self._th_lo_e) | (th > self._th_hi_e)
        if bad.any():
            e = int(np.flatnonzero(bad)[0])
            raise _NewtonFailure("domain", self._theta_error(e, th[e], t))
        return y

    def _solve(self, v: np.ndarray, R: np.ndarray) -> np.ndarray:
        nb = self._nb
        bo = self._border
        ab = np.bincount(
            self._flat_b[self._m_b], weights=v[self._m_b], minlength=self._ab_shape[0] * nb
        ).reshape(self._ab_shape)
        rb = R[bo]
        iT = self.i_T
        if self.thermal:
            u = np.bincount(self._u_idx, weights=v[self._m_u], minlength=nb)
            vv = np.bincount(self._v_idx, weights=v[self._m_v], minlength=nb)
            w = v[self._m_w].sum()
            rhs = np.column_stack([rb, u])
            _, _, sol, info = dgbsv(self._kl, self._ku, ab, rhs, overwrite_ab=1, overwrite_b=1)
            if info != 0:
                return np.full(self.n, np.nan)
            y1, y2 = sol[:, 0], sol[:, 1]
            dT = (R[iT] - vv @ y1) / (w - vv @ y2)
            db = y1 - y2 * dT
        else:
            _, _, db, info = dgbsv(self._kl, self._ku, ab, rb, overwrite_ab=1, overwrite_b=1)
            if info != 0:
                return np.full(self.n, np.nan)
            dT = R[iT]  # identity row: T - T_n = 0 with f_T = 0
        out = np.empty(self.n)
        out[bo] = db
        out[iT] = dT
        return out

    # ------------------------------------------------------------------ outputs
    def _theta_surf(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        P = x[self.N : self.N + self.Ne * self.nr].reshape(self.Ne, self.nr)
        j = z[self.N + self.Ne :]
        cs = np.einsum("ei,ei->e", self.C0_e, P)
        if not self.pm_n.diagonal:
            _, _, Ds = self._temps(x[-1])
            cs = cs + self.d0_e / np.where(self.is_n, Ds[0], Ds[1]) * j
        return cs / self.cmax_e

    def outputs(self, state: State) -> Outputs:
        """The :class:`~battery_env.model.outputs.Outputs` of ``state`` (profiles lazily)."""
        return self._outputs(self.check_state(state))

    def _outputs(self, state: State) -> Outputs:
        if self._fully_compiled:
            vec = np.empty(len(_SCALAR_NAMES))
            _k.scalar_outputs(
                state.x,
                state.z,
                float(state.current),
                float(state.time),
                self._sc,
                self._dims,
                self.dx,
                self.Bru,
                self._kargs[5],
                self.cmax_e,
                self._kargs[14],
                np.ascontiguousarray(self.w_e),
                self.d0_e,
                self.Ds_ref,
                self.E_Ds,
                self._mk,
                self._mp,
                self.params.soc_theta_n_0,
                self.params.soc_theta_n_100,
                vec,
            )
            scalars = dict(zip(_SCALAR_NAMES, vec.tolist(), strict=False))
        else:
            scalars = self._scalars_reference(state)
        self._check_faces(scalars)
        return Outputs(scalars, profile_fn=lambda: self._profiles(state))

    def _check_faces(self, scalars: dict[str, float]) -> None:
        """Face values and the voltage inside their physical bounds, or ModelDomainError.

        The face outputs extrapolate the two cells next to a face (second order), so they
        can leave the bounds the cell values keep: a surface stoichiometry must stay in its
        OCP-fit window, a collector concentration above 0, and the terminal voltage above 0.
        Such a state is at the edge of what the discretisation resolves, and an output a
        constraint is evaluated on must be physically meaningful, so it is a domain exit.
        """
        for name, location, lo, hi in self._face_bounds:
            v = scalars[name]
            if not lo <= v <= hi:  # also catches NaN
                window = (lo, hi) if np.isfinite(hi) else None
                raise ModelDomainError(name, location, v, scalars["time"], window=window)

    def _profiles(self, state: State) -> dict[str, np.ndarray]:
        x, z = state.x, state.z
        N, Ne, nn, nr = self.N, self.Ne, self.nn, self.nr
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        ps = z[N : N + Ne]
        j = z[N + Ne :]
        th_s = self._theta_surf(x, z)
        th_b = np.einsum("ei,ei->e", self.w_e, P) / self.cmax_e
        el = self.elec
        return {
            "x": self.x_cells,
            "c_e": x[:N],
            "phi_e": z[:N],
            "x_n": self.x_cells[el[:nn]],
            "x_p": self.x_cells[el[nn:]],
            "phi_s_n": ps[:nn],
            "phi_s_p": ps[nn:],
            "j_n": j[:nn],
            "j_p": j[nn:],
            "theta_surf_n": th_s[:nn],
            "theta_surf_p": th_s[nn:],
            "theta_bulk_n": th_b[:nn],
            "theta_bulk_p": th_b[nn:],
        }

    def _scalars_reference(self, state: State) -> dict[str, float]:
        """The scalar outputs in NumPy (reference for the compiled ``scalar_outputs``)."""
        p = self.params
        x, z, I = state.x, state.z, state.current
        N, Ne, nn, nr = self.N, self.Ne, self.nn, self.nr
        c = x[:N]
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        T = float(x[-1])
        pe = z[:N]
        ps = z[N : N + Ne]
        th_s = self._theta_surf(x, z)
        th_b = np.einsum("ei,ei->e", self.w_e, P) / self.cmax_e
        V = float(ps[-1] - ps[0] + I * self.dV_dI)
        thbn, thbp = float(np.mean(th_b[:nn])), float(np.mean(th_b[nn:]))
        soc = (thbn - p.soc_theta_n_0) / (p.soc_theta_n_100 - p.soc_theta_n_0)
        # values at the collectors (zero-flux quadratic extrapolation) and at x = L_n
        ce_x0 = _bounded_face(c[0], c[1], 0.125, 0.0, np.inf)[0]
        ce_xL = _bounded_face(c[-1], c[-2], 0.125, 0.0, np.inf)[0]
        ps_Ln = (9.0 * ps[nn - 1] - ps[nn - 2]) / 8.0
        pe_Ln = self._phi_e_face(c, pe, T, nn - 1)
        return {
            "time": float(state.time),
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
                name: _bounded_face(th_s[e0], th_s[e1], 0.5, *self._face_window[name])[0]
                for name, (e0, e1) in self._theta_faces.items()
            },
            "ce_min": float(min(c.min(), ce_x0, ce_xL)),
            "ce_max": float(max(c.max(), ce_x0, ce_xL)),
        }

    def _phi_e_face(self, c, pe, T, k: int) -> float:
        """phi_e on the face between cells k and k+1, consistent with the face current."""
        p = self.params
        cl, cr = max(c[k], _C_FLOOR), max(c[k + 1], _C_FLOOR)
        nu = 2.0 * p.R_gas * T * (1.0 - p.t_plus) / p.F
        rl = self.dx[k] / (2.0 * float(p.kappa.value(cl)) * self.Bru[k])
        rr = self.dx[k + 1] / (2.0 * float(p.kappa.value(cr)) * self.Bru[k + 1])
        psi_l, psi_r = pe[k] - nu * np.log(cl), pe[k + 1] - nu * np.log(cr)
        psi_f = (psi_l / rl + psi_r / rr) / (1.0 / rl + 1.0 / rr)
        dl = self.dx[k] / (2.0 * float(p.D_e.value(cl)) * self.Bru[k])
        dr = self.dx[k + 1] / (2.0 * float(p.D_e.value(cr)) * self.Bru[k + 1])
        c_f = (cl / dl + cr / dr) / (1.0 / dl + 1.0 / dr)
        return float(psi_f + nu * np.log(c_f))

    def output_linearization(
        self, state: State, current: float | None = None, names=None
    ) -> OutputLinearization:
        """Affine map of the scalar outputs around ``(state.x, state.z, current)``.

        Returns an :class:`OutputLinearization` with ``y ~ y0 + Cx (x - x0) + Cz (z - z0)
        + D (I - I0)`` for ``names`` (default: every name of :data:`SCALAR_OUTPUTS`, rows in
        that order; a governor asks only for the outputs it constrains). Exact analytic
        derivatives except ``ce_min``/``ce_max``, which take the gradient of their
        arg-extremum. The state-independent rows are built once per model.
        """
        p = self.params
        state = self.check_state(state)
        I0 = state.current if current is None else _check_current(current)
        st = state if I0 == state.current else dataclasses.replace(state, current=I0)
        out = self._outputs(st)
        Cx0, Cz0, D0 = self._static_output_rows()
        if names is None:
            names = _SCALAR_NAMES
        else:
            names = tuple(names)
            bad = [n for n in names if n not in self._out_row]
            if bad:
                raise ValueError(f"names: unknown outputs {bad}; known: {list(_SCALAR_NAMES)}")
        sel = [self._out_row[n] for n in names]
        row = {n: i for i, n in enumerate(names)}
        x, z = state.x, state.z
        N, Ne, nn = self.N, self.Ne, self.nn
        Cx, Cz, D = Cx0[sel], Cz0[sel], D0[sel]  # fancy indexing: copies
        T = float(x[-1])
        if "power" in row:
            rp = row["power"]
            Cz[rp] = I0 * Cz0[self._out_row["voltage"]]
            D[rp] = out.voltage + I0 * self.dV_dI
        if "ocv" in row:  # slopes of the OCPs at the mean bulk stoichiometries
            iP, w = self.i_P, self.w_e
            P = x[N : N + Ne * self.nr].reshape(Ne, self.nr)
            thb = np.einsum("ei,ei->e", w, P) / self.cmax_e
            dUn, dUp = self._ocp_slopes(float(thb[:nn].mean()), float(thb[nn:].mean()))
            ro = row["ocv"]
            Cx[ro, iP[:nn]] = -dUn * w[:nn] / (self.cmax_e[:nn, None] * nn)
            Cx[ro, iP[nn:]] = dUp * w[nn:] / (self.cmax_e[nn:, None] * self.npc)
        # face values: bounded reconstruction, so their weights depend on the state
        theta_rows = [n for n in self._theta_faces if n in row]
        if theta_rows:
            th_s = self._theta_surf(x, z)
            if not self.pm_n.diagonal:  # the flux term of a finite-volume particle
                _, _, Ds = self._temps(T)
                Ds_e = np.where(self.is_n, Ds[0], Ds[1])
                dDs_e = Ds_e * np.where(self.is_n, self.E_Ds[0], self.E_Ds[1]) / (p.R_gas * T * T)
                jv = z[N + Ne :]
            for name in theta_rows:
                r = row[name]
                e0, e1 = self._theta_faces[name]
                _, g0, g1 = _bounded_face(th_s[e0], th_s[e1], 0.5, *self._face_window[name])
                for e, wt in ((e0, g0), (e1, g1)):
                    cm = self.cmax_e[e]
                    Cx[r, self.i_P[e]] += wt * self.C0_e[e] / cm
                    if not self.pm_n.diagonal:
                        Cz[r, N + Ne + e] += wt * self.d0_e[e] / (Ds_e[e] * cm)
                        Cx[r, -1] += -wt * self.d0_e[e] * jv[e] * dDs_e[e] / (Ds_e[e] ** 2 * cm)
        ce_rows = {}
        for name, a, b in (("ce_x0", 0, 1), ("ce_xL", N - 1, N - 2)):
            _, g0, g1 = _bounded_face(x[a], x[b], 0.125, 0.0, np.inf)
            ce_rows[name] = np.zeros(self.nx)
            ce_rows[name][a], ce_rows[name][b] = g0, g1
            if name in row:
                Cx[row[name]] = ce_rows[name]
        if "eta_sr" in row:  # phi_e on the face x = L_n (analytic derivative)
            re = row["eta_sr"]
            k = nn - 1
            d_c, d_pe, d_T = self._phi_e_face_gradient(x, z, T, k)
            Cx[re, k : k + 2] -= d_c
            Cz[re, k : k + 2] -= d_pe
            Cx[re, -1] -= d_T
        vals = out.as_dict()
        for name, pick in (("ce_min", np.argmin), ("ce_max", np.argmax)):
            if name not in row:
                continue
            c = x[:N]
            cand = np.concatenate([c, [out.ce_x0, out.ce_xL]])
            i = int(pick(cand))
            r = row[name]
            Cx[r] = 0.0
            if i < N:
                Cx[r, i] = 1.0
            else:
                Cx[r] = ce_rows["ce_x0" if i == N else "ce_xL"]
        y0 = np.array([vals[n] for n in names])
        return OutputLinearization(names, y0, Cx, Cz, D, np.array(x), np.array(z), I0)

    def _ocp_slopes(self, th_n: float, th_p: float) -> tuple[float, float]:
        """``dU_n/dtheta`` at ``th_n`` and ``dU_p/dtheta`` at ``th_p``."""
        p = self.params
        if self._fully_compiled:
            v, d = np.empty(1), np.empty(1)
            _k.eval_material(self._mk[0], self._mp[0], np.array([th_n]), v, d)
            dn = float(d[0])
            _k.eval_material(self._mk[1], self._mp[1], np.array([th_p]), v, d)
            return dn, float(d[0])
        return float(p.ocp_n.deriv(th_n)), float(p.ocp_p.deriv(th_p))

    def _phi_e_face_gradient(self, x, z, T: float, k: int):
        """:meth:`_phi_e_face_grad`, by the compiled kernel when the materials allow."""
        if self._fully_compiled:
            g = np.empty(5)
            _k.phi_e_face_grad(
                np.ascontiguousarray(x),
                np.ascontiguousarray(z),
                T,
                k,
                self._sc,
                self.dx,
                self.Bru,
                self._mk,
                self._mp,
                g,
            )
            return g[:2], g[2:4], float(g[4])
        N = self.N
        return self._phi_e_face_grad(x[:N], z[:N], T, k)

    def _static_output_rows(self):
        """The state-independent part of :meth:`output_linearization` (cached)."""
        if getattr(self, "_ol_static", None) is not None:
            return self._ol_static
        p = self.params
        names = _SCALAR_NAMES
        row = {n: i for i, n in enumerate(names)}
        self._out_row = row
        N, Ne, nn = self.N, self.Ne, self.nn
        Cx = np.zeros((len(names), self.nx))
        Cz = np.zeros((len(names), self.nz))
        D = np.zeros(len(names))
        D[row["current"]] = 1.0
        rv = row["voltage"]
        Cz[rv, N + Ne - 1], Cz[rv, N], D[rv] = 1.0, -1.0, self.dV_dI
        Cx[row["temperature"], -1] = 1.0
        iP, w = self.i_P, self.w_e
        dsoc = 1.0 / (p.soc_theta_n_100 - p.soc_theta_n_0)
        Cx[row["soc"], iP[:nn]] = dsoc * w[:nn] / (self.cmax_e[:nn, None] * nn)
        re = row["eta_sr"]
        Cz[re, N + nn - 1] += 9.0 / 8.0
        Cz[re, N + nn - 2] -= 1.0 / 8.0
        self._ol_static = (Cx, Cz, D)
        return self._ol_static

    def _phi_e_face_grad(self, c, pe, T: float, k: int):
        """Gradient of :meth:`_phi_e_face` with respect to (c_k, c_k+1), (phi_e_k, phi_e_k+1), T."""
        p = self.params
        cl, cr = max(c[k], _C_FLOOR), max(c[k + 1], _C_FLOOR)
        live = np.array([c[k] > _C_FLOOR, c[k + 1] > _C_FLOOR], dtype=float)
        cv = np.array([cl, cr])
        kap, dkap = p.kappa.value_and_deriv(cv)
        De, dDe = p.D_e.value_and_deriv(cv)
        B = self.Bru[k : k + 2]
        dxs = self.dx[k : k + 2]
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

    # ------------------------------------------------------------------ invariants
    def lithium_inventory(self, state: State) -> dict[str, float]:
        """Moles of lithium per m^2: ``solid``, ``electrolyte`` and ``total``."""
        x = self.check_state(state).x
        c = x[: self.N]
        P = x[self.N : self.N + self.Ne * self.nr].reshape(self.Ne, self.nr)
        cbar = np.einsum("ei,ei->e", self.w_e, P)
        eps_s = np.where(self.is_n, self.params.eps_s_n, self.params.eps_s_p)
        solid = float(np.sum(cbar * eps_s * self.dx_e))
        elec = float(np.sum(c * self.eps * self.dx))
        return {"solid": solid, "electrolyte": elec, "total": solid + elec}

    def __repr__(self) -> str:
        m = self.mesh
        return (
            f"DFN({self.params.name!r}, thermal={self.thermal}, mesh=({m.n_n}, {m.n_s}, "
            f"{m.n_p}), particle={self.particle.name!r}, one_c={self.one_c:g} A/m^2)"
        )


_NEWTON_STATUS = {
    1: "singular Newton matrix",
    2: "non-finite Newton update",
    3: "Newton diverging",
    4: "no Newton convergence",
}


class _NewtonFailure(Exception):
    def __init__(self, msg: str, domain: ModelDomainError | None = None):
        super().__init__(msg if domain is None else f"{msg}: {domain}")
        self.domain = domain


def _finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        if isinstance(value, np.ndarray) and value.size == 1:
            value = value.item()
        else:
            raise ValueError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _bounded_face(v0: float, v1: float, w: float, lo: float, hi: float):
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


def _fmt(window) -> str:
    return f"[{window[0]:.6g}, {window[1]:.6g}]"


def _check_current(current) -> float:
    return _finite("current", current)


def _signature_of(model: DFN) -> ModelSignature:
    """The interned signature of a model's state layout, parameter values and thermal flag."""
    p = model.params
    values = []
    for f in dataclasses.fields(p):
        if f.name == "notes":
            continue
        v = getattr(p, f.name)
        if isinstance(v, MaterialFunction):
            text = repr((v.name, v.compiled)) if v.compiled is not None else repr(v)
        else:
            text = repr(v)
        values.append((f.name, text))
    part = model.particle
    particle = part.name if part.name != "fv" else f"fv({part.n_shells})"
    m = model.mesh
    return intern_signature(
        (int(m.n_n), int(m.n_s), int(m.n_p)),
        particle,
        int(model.nx),
        int(model.nz),
        str(p.name),
        tuple(values),
        bool(model.thermal),
    )
