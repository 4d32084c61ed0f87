"""The compiled engine: the same equations as the reference, in one numba kernel per task.

Material functions, assembly, the banded LU and the damped Newton iteration all run compiled
(:mod:`battery_env.model.kernel`), with no BLAS or LAPACK call and no Python in the loop. The
model's static data travel as one :class:`~battery_env.model.kernel.KernelData`.
"""

from __future__ import annotations

import numpy as np

from . import condensed as _cd
from . import kernel as _k
from . import kernel_reuse as _kr
from .errors import NEWTON_STATUS, ModelDomainError, NewtonFailure, SolverError
from .layout import C_FLOOR, THETA_EPS, Layout
from .outputs import SCALAR_OUTPUTS

_MATERIAL_FIELDS = _k.MATERIALS  # ParameterSet fields in KernelData.mk/.mp order

#: Closed-loop steps of models without the flux projection (finite-volume particles) solve
#: their Newton systems with the particle unknowns condensed out
#: (:func:`~battery_env.model.kernel_reuse.newton_step_cond`); False: the full banded
#: Newton everywhere (for comparisons; read when an engine is built).
CLOSED_LOOP_CONDENSE = True


class CompiledEngine:
    """Compiled engine of one model (``DFN(backend="compiled")``, the default).

    Parameters
    ----------
    layout : Layout
    thermal : bool

    Raises
    ------
    ValueError
        A material function of the parameter set has no compiled form
        (``MaterialFunction.compiled``): use ``backend="numpy"``.
    """

    #: no BLAS or LAPACK on this engine's paths
    needs_blas = False

    def __init__(self, layout: Layout, thermal: bool):
        self.lay = lay = layout
        self.thermal = thermal
        # Flux projection in the Newton line search (see kernel._project_fluxes): it globalises
        # Newton for the Pade particle, whose surface concentration does not depend on j; with
        # finite-volume shells (c_ss = c_last - j dr / 2 D) its fixed point can diverge, and
        # plain damped Newton converges (fuzzing at +-20C: 99 of 1141 steps failed with it,
        # 0 of 2415 without).
        self.project = bool(lay.pm_n.diagonal)
        p = lay.params
        missing = [f for f in _MATERIAL_FIELDS if getattr(p, f).compiled is None]
        if missing:
            raise ValueError(
                f"backend: 'compiled' needs compiled material functions, and {missing} of "
                f"parameter set {p.name!r} have none; use backend='numpy'"
            )
        sc = np.zeros(_k.N_SC)
        sc[_k.S_F], sc[_k.S_RG], sc[_k.S_TREF] = p.F, p.R_gas, p.T_ref
        sc[_k.S_ALPHA], sc[_k.S_TPLUS] = p.alpha, p.t_plus
        sc[_k.S_EDE], sc[_k.S_EKAP] = p.E_De, p.E_kappa
        sc[_k.S_H], sc[_k.S_TAMB], sc[_k.S_CTH] = p.h, p.T_amb, p.heat_capacity
        sc[_k.S_SIGN], sc[_k.S_SIGP], sc[_k.S_DVDI] = lay.sig_n, lay.sig_p, lay.dV_dI
        sc[_k.S_CFLOOR], sc[_k.S_THEPS] = C_FLOOR, THETA_EPS
        sc[_k.S_WN_LO], sc[_k.S_WN_HI] = p.theta_n_window
        sc[_k.S_WP_LO], sc[_k.S_WP_HI] = p.theta_p_window
        mk = np.zeros(len(_MATERIAL_FIELDS), dtype=np.int64)
        specs = [getattr(p, name).compiled for name in _MATERIAL_FIELDS]
        # one row per material, as wide as the set's longest vector (tabulated kinds can be
        # long); analytic-only sets keep the fixed width, so their kernels see the same data
        width = max([_k.MAX_MAT_PARAMS] + [len(coef) for _, coef in specs])
        mp = np.zeros((len(_MATERIAL_FIELDS), width))
        for i, (kind, coef) in enumerate(specs):
            mk[i] = int(kind)
            mp[i, : len(coef)] = coef
        c = np.ascontiguousarray
        self.kd = _k.KernelData(
            dims=np.array([lay.N, lay.Ne, lay.nn, lay.nr], dtype=np.int64),
            dx=c(lay.dx),
            eps=c(lay.eps),
            Bru=c(lay.Bru),
            elec=lay.elec.astype(np.int64),
            is_n=lay.is_n.astype(np.int64),
            aFdx=c(lay.aFdx),
            cmax_e=c(lay.cmax_e),
            k_e=c(lay.k_e),
            Ek_e=c(lay.Ek_e),
            Rf_e=c(lay.Rf_e),
            src_e=c(lay.src_e),
            A0_e=c(lay.A0_e),
            B0_e=c(lay.B0_e),
            C0_e=c(lay.C0_e),
            Hw_e=c(lay.Hw_e, dtype=float),
            d0_e=c(lay.d0_e, dtype=float),
            Ds_ref=c(lay.Ds_ref),
            E_Ds=c(lay.E_Ds),
            pade=bool(lay.pm_n.diagonal),
            Hd0_e=c(lay.Hd0_e, dtype=float),
            sc=sc,
            mk=mk,
            mp=mp,
            bpos=lay.bpos.astype(np.int64),
            border=lay.border.astype(np.int64),
            kl=int(lay.kl),
            ku=int(lay.ku),
            inv_scale=c(lay.inv_scale),
            res_scale=c(lay.res_scale),
        )
        kd = self.kd
        self.od = _k.OutputData(
            dims=kd.dims,
            dx=kd.dx,
            Bru=kd.Bru,
            is_n=kd.is_n,
            cmax_e=kd.cmax_e,
            C0_e=kd.C0_e,
            w_e=c(lay.w_e),
            d0_e=kd.d0_e,
            Ds_ref=kd.Ds_ref,
            E_Ds=kd.E_Ds,
            sc=sc,
            mk=mk,
            mp=mp,
            soc0=float(p.soc_theta_n_0),
            soc100=float(p.soc_theta_n_100),
            out_pos=np.array(
                [list(SCALAR_OUTPUTS).index(name) for name in _k.KERNEL_OUTPUTS], dtype=np.int64
            ),
        )
        self._names = tuple(SCALAR_OUTPUTS)
        if set(_k.KERNEL_OUTPUTS) != set(self._names):
            raise RuntimeError("kernel outputs and SCALAR_OUTPUTS differ")  # pragma: no cover
        # The condensed Newton matrix for closed-loop steps, where it pays: with
        # finite-volume particles (no flux projection) the banded matrix is wide (chen2020:
        # 490 unknowns, bandwidth 17 + 16; 130 of 5 + 4 and 30 particle blocks condensed) and
        # the condensed solve is 1.4-1.6x cheaper per step; with the Pade particle (3 states
        # per cell, the projection on) it was 0.91-0.96x, so those keep the banded Newton.
        self.cond: _cd.Condensation | None = None
        if CLOSED_LOOP_CONDENSE and not self.project:
            try:
                self.cond = _cd.build(lay)
            except ValueError:  # a layout the condensation does not cover: banded Newton
                self.cond = None
        self.keep_sizes = _cd.storage(self.kd, self.cond) if self.cond is not None else (0, 0)

    def newton(self, y, hist, gam, I, t, tol: float, max_iter: int):
        """Solve one implicit step in place on ``y``; returns ``(y, dy/dI)``: on the condensed
        matrix where the engine has one (``cond``; the banded Newton from the same guess if
        that Newton fails), else the banded one (:func:`~battery_env.model.kernel.newton_step`).

        Raises :class:`NewtonFailure` (with the domain error when the converged point, or the
        last iterate, is outside the domain).
        """
        sens = np.empty(self.lay.n)
        if self.cond is not None:
            guess = y.copy()
            nf, ni = self.keep_sizes
            status, _, idx, val = _kr.newton_cond_call(
                y, hist, gam, I, self.thermal, tol, max_iter, self.project, sens,
                np.empty(nf), np.zeros(ni, dtype=np.int64), np.zeros(_kr.KEEP_META),
                *self.cond, *self.kd,
            )  # fmt: skip
            if status == 0:
                return y, sens
            if not 1 <= status <= 4:  # converged out of the domain, or refused arrays
                self._fail(status, idx, val, y, t)
            y[:] = guess  # a solver failure: the banded Newton from the same guess
        status, _, idx, val = _k.newton_call(
            y, hist, gam, I, self.thermal, tol, max_iter, self.project, sens, *self.kd
        )
        if status == 0:
            return y, sens
        self._fail(status, idx, val, y, t)

    def new_keep(self) -> KeptFactorisation:
        """An empty :class:`KeptFactorisation` for :meth:`newton_keep`."""
        return KeptFactorisation(*_kr.keep_arrays(self.kd))

    def newton_keep(self, y, hist, gam, I, t, tol: float, max_iter: int, keep):
        """:meth:`newton` reusing the factorised Newton matrix held in ``keep`` (a
        :class:`KeptFactorisation`, updated in place) across calls
        (:func:`~battery_env.model.kernel_reuse.newton_step_keep`; long steps only)."""
        sens = np.empty(self.lay.n)
        status, _, idx, val = _kr.newton_keep_call(
            y, hist, gam, I, self.thermal, tol, max_iter, self.project, sens, keep.matrix,
            keep.pivots, keep.meta, keep.gam_tol, keep.max_rate, keep.far, *self.kd,
        )  # fmt: skip
        if status == 0:
            return y, sens
        self._fail(status, idx, val, y, t)

    def _fail(self, status: int, idx: int, val: float, y, t):
        """Raise the error of a failed Newton kernel call."""
        lay = self.lay
        if status == 7:  # the kernel refused mismatched array sizes (never trusts them)
            raise SolverError("internal error: kernel arrays do not match the model layout")
        if status == 5:
            raise NewtonFailure("domain", ModelDomainError("c_e", lay.x_cells[idx], val, t))
        if status == 6:
            raise NewtonFailure("domain", lay.theta_error(idx, val, t))
        raise NewtonFailure(NEWTON_STATUS[status], lay.near_domain_edge(y, t))

    def scalars(self, x: np.ndarray, z: np.ndarray, I: float, time: float) -> dict[str, float]:
        """The scalar outputs, in :data:`SCALAR_OUTPUTS` order."""
        vec = np.empty(len(self._names))
        _k.scalar_outputs_call(x, z, float(I), float(time), vec, *self.od)
        return dict(zip(self._names, vec.tolist(), strict=True))

    def dense_jacobian(self, x, z, current: float):
        """Dense ``d[f; g]/d[x; z]`` and ``[f; g]`` from the compiled step assembly.

        With ``gam = -1`` and ``hist = x`` the kernel's step system is ``[x - x + f; g]``
        with matrix ``[[I + f_x, f_z], [g_x, g_z]]``.
        """
        lay = self.lay
        x = np.ascontiguousarray(x, dtype=float)
        z = np.ascontiguousarray(z, dtype=float)
        rows, cols, flat, _ = lay.dense_map
        J = np.empty((lay.n, lay.n))
        R = np.empty(lay.n)
        _k.dense_system_call(x, z, float(current), rows, cols, flat, J, R, *self.kd)
        if not self.thermal:
            J[lay.i_T, :] = 0.0
            R[lay.i_T] = 0.0
        return J, R

    def ocp_slopes(self, th_n: float, th_p: float) -> tuple[float, float]:
        """``dU_n/dtheta`` at ``th_n`` and ``dU_p/dtheta`` at ``th_p``."""
        kd = self.od
        v, d = np.empty(1), np.empty(1)
        _k.eval_material(kd.mk[_k.M_OCP_N], kd.mp[_k.M_OCP_N], np.array([th_n]), v, d)
        dn = float(d[0])
        _k.eval_material(kd.mk[_k.M_OCP_P], kd.mp[_k.M_OCP_P], np.array([th_p]), v, d)
        return dn, float(d[0])

    def phi_e_face_grad(self, x, z, T: float, k: int):
        """Gradient of phi_e on the face between cells ``k`` and ``k + 1``:
        ``(d/d c_e[k:k+2], d/d phi_e[k:k+2], d/dT)``."""
        g = np.empty(5)
        x, z = np.ascontiguousarray(x), np.ascontiguousarray(z)
        _k.phi_e_face_grad_call(x, z, float(T), int(k), g, *self.od)
        return g[:2], g[2:4], float(g[4])


class KeptFactorisation:
    """A factorised Newton matrix kept between implicit steps (see
    :mod:`~battery_env.model.kernel_reuse`), with its reuse thresholds and counters.

    Parameters
    ----------
    matrix, pivots, meta : ndarray
        From :func:`~battery_env.model.kernel_reuse.keep_arrays`.
    gam_tol, max_rate, far : float
        Reuse while ``|gam / gam_f - 1| <= gam_tol``; refactorise when the simplified
        iteration contracts slower than ``max_rate``, or while the scaled update exceeds
        ``far``.
    """

    def __init__(
        self,
        matrix: np.ndarray,
        pivots: np.ndarray,
        meta: np.ndarray,
        gam_tol: float = _kr.GAM_TOL,
        max_rate: float = _kr.MAX_RATE,
        far: float = _kr.FAR,
    ):
        self.matrix, self.pivots, self.meta = matrix, pivots, meta
        self.gam_tol, self.max_rate, self.far = float(gam_tol), float(max_rate), float(far)

    @property
    def counts(self) -> dict[str, int]:
        """Newton calls, factorisations, iterations and residual assemblies so far."""
        m = self.meta
        return {
            "calls": int(m[_kr.KEEP_NCALL]),
            "factorisations": int(m[_kr.KEEP_NFAC]),
            "iterations": int(m[_kr.KEEP_NITER]),
            "assemblies": int(m[_kr.KEEP_NRES]),
        }
