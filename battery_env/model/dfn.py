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

Module layout: :mod:`~battery_env.model.layout` (geometry, index maps, banded order,
sparsity pattern), two engines with one interface chosen once at construction,
:mod:`~battery_env.model.reference` (readable NumPy) and :mod:`~battery_env.model.compiled`
(numba, :mod:`~battery_env.model.kernel`); this module keeps the API, the state checks, BDF
and the numerical rescue.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .._checks import boolean, choice, integer, real, single_threaded_blas
from ..params import MaterialFunction, ParameterSet
from ..params import get as get_params
from . import kernel as _k
from . import longstep as _ls
from .compiled import CompiledEngine
from .errors import ModelDomainError, ModelError, NewtonFailure, SolverError
from .layout import Layout, bounded_face
from .mesh import Mesh, make_mesh
from .outputs import SCALAR_OUTPUTS, Outputs
from .particle import make_particle
from .reference import ReferenceEngine
from .state import ModelSignature, State, intern_signature

_SCALAR_NAMES = tuple(SCALAR_OUTPUTS)
#: Layout attributes a model exposes as its own (sizes, index maps, geometry)
_LAYOUT_NAMES = (
    "N", "nn", "ns", "npc", "Ne", "nr", "nx", "nz", "n", "dx", "x_faces", "x_cells", "eps",
    "Bru", "elec", "is_n", "dx_e", "aFdx", "cmax_e", "pm_n", "pm_p", "i_c", "i_P", "i_T",
    "i_pe", "i_ps", "i_j", "C0_e", "w_e", "d0_e", "Ds_ref", "E_Ds", "dV_dI",
)  # fmt: skip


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


class DFN:
    """Doyle-Fuller-Newman model of one cell (per m^2 of plate area).

    Parameters
    ----------
    params : str or ParameterSet
        ``"paper"``, ``"marquis2019"``, ``"fastdfn"``, ``"chen2020"``, ``"prada2013"`` or a
        :class:`ParameterSet`.
    thermal : bool, optional
        Lumped thermal model (True) or isothermal at the initial temperature (False). Default
        (None): True for sets with thermal parameters (``params.has_thermal``), False for the
        others (``"prada2013"``), where True is refused.
    mesh : Mesh or tuple, optional
        Cells per region ``(n_n, n_s, n_p)``; default the set's ``default_mesh``, else
        (10, 5, 10).
    particle : str or object, optional
        ``"pade3"``, ``"fv"``, ``("fv", n_shells)`` or ``("fv", n_shells, grading)`` (shells
        thinner towards the surface, see :class:`FiniteVolumeParticle`); default the set's
        ``default_particle``, else ``"pade3"``.
    newton_tol : float
        Newton stops when the estimated error of every unknown, relative to its scale, is below
        this.
    max_substeps : int
        On Newton failure the step is retried as 2, 4, ... up to this many sub-steps.
    backend : {"compiled", "numpy"}
        The engine, chosen once: ``"compiled"`` (default, :mod:`~battery_env.model.compiled`)
        runs materials, assembly and Newton in numba kernels and needs every material
        function in compiled form; ``"numpy"`` (:mod:`~battery_env.model.reference`) is the
        readable reference implementation (the same equations, slower, any material
        function).
    long_step_above : float
        :meth:`step` calls with ``dt`` above this many seconds (default 60) are
        error-controlled long steps (adaptive internal steps, :mod:`~battery_env.model.
        longstep`); shorter ones are one BDF step as always. ``inf`` switches long steps off.
    long_step_rtol : float
        Local error tolerance of long steps and :meth:`simulate_until` (default 5e-3 of each
        concentration's scale and 5 mK; see :mod:`~battery_env.model.longstep`).
    long_step_vtol : float
        Local error tolerance of the terminal voltage in long steps and :meth:`simulate_until`
        [V] (default 7e-4, 0.7 mV per internal step; ``inf``: concentrations and temperature
        only, as before). With the default every parameter set's full 1C charge and
        discharge lands within 1 mV of 1 s stepping (see :mod:`~battery_env.model.longstep`).

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message (e.g. ``DFN(thermal="no")``,
        ``DFN(max_newton=0)``, ``DFN(newton_tol=-1)``).

    Examples
    --------
    >>> model = DFN("marquis2019", thermal=False)
    >>> state = model.initial_state(soc=0.8)
    >>> state2, out = model.step(state, current=24.0, dt=1.0)
    """

    def __init__(
        self,
        params: str | ParameterSet = "paper",
        thermal: bool | None = None,
        mesh: Mesh | tuple | None = None,
        particle=None,
        newton_tol: float = 1e-9,
        max_newton: int = 12,
        max_substeps: int = 32,
        backend: str = "compiled",
        long_step_above: float = _ls.DEFAULT_LONG_STEP_ABOVE,
        long_step_rtol: float = _ls.DEFAULT_RTOL,
        long_step_vtol: float = _ls.DEFAULT_VTOL,
    ):
        self.params = p = get_params(params)
        if thermal is None:
            thermal = p.has_thermal
        self.thermal = boolean("thermal", thermal)
        if self.thermal and not p.has_thermal:
            raise ValueError(
                f"thermal: parameter set {p.name!r} has no thermal parameters (heat capacity, "
                "heat-transfer coefficient); use thermal=False"
            )
        self.mesh = m = make_mesh(p.default_mesh if mesh is None else mesh)
        self.particle = make_particle(p.default_particle if particle is None else particle)
        self.newton_tol = real("newton_tol", newton_tol, lo=0.0, lo_open=True, hi=1e-2)
        self.max_newton = integer("max_newton", max_newton, lo=1, hi=1000)
        self.max_substeps = integer("max_substeps", max_substeps, lo=1, hi=1 << 20)
        self.one_c = float(p.one_c)
        self.backend = choice("backend", backend, ("compiled", "numpy"))
        self.long_step_above = (
            np.inf
            if isinstance(long_step_above, float) and long_step_above == np.inf
            else real("long_step_above", long_step_above, lo=0.0)
        )
        self.long_step_rtol = real("long_step_rtol", long_step_rtol, lo=0.0, lo_open=True, hi=0.1)
        self.long_step_vtol = _vtol("long_step_vtol", long_step_vtol)
        self.layout = lay = Layout(p, m, self.particle)
        for name in _LAYOUT_NAMES:  # the layout's sizes and maps, read often
            setattr(self, name, getattr(lay, name))
        self._reference = ReferenceEngine(lay, self.thermal)  # sparse Jacobian, always
        self._engine = (
            CompiledEngine(lay, self.thermal) if self.backend == "compiled" else self._reference
        )
        if self.backend == "compiled":
            _announce_compile()
        self._signature = _signature_of(self)
        self._out_row = {n: i for i, n in enumerate(_SCALAR_NAMES)}
        self._no_sens = np.zeros(0)
        self._no_sens.setflags(write=False)  # one compiled variant of bdf_guess
        # the jump predictor's level shift (kernel.shift_levels): compiled Pade models
        eng = self._engine
        self._shift_kd = eng.kd if self.backend == "compiled" else None
        self._shift_n = 3 * self.Ne + 3
        self._ol_static = self._static_output_rows()
        self._rest_windows()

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
        # an end within 1e-6 of SOC 0 or 1 is that end (the stoichiometry is clamped onto its
        # window, at most 1e-6 of the SOC scale away): soc = 1 stays a valid request
        lo = 0.0 if lo < 1e-6 else lo
        hi = 1.0 if hi > 1.0 - 1e-6 else hi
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
            state.__dict__["_verified"] = sig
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
            if not np.isfinite(value):
                raise ValueError(f"{name}.{fld} is non-finite: {value!r}")
            if fld == "dt_prev" and value <= 0:
                raise ValueError(f"{name}.dt_prev must be > 0, got {value!r}")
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
        if not (state.x_prev is None) == (state.dt_prev is None) == (state.z_prev is None):
            raise ValueError(f"{name}: x_prev, z_prev and dt_prev must be given together")
        x = state.x
        c = x[: self.N]
        if c.min() <= 0.0:
            k = int(np.argmin(c))
            raise ValueError(f"{name}: c_e = {c[k]:.6g} <= 0 in cell {k} (outside the domain)")
        if x[self.i_T] <= 0.0:
            raise ValueError(f"{name}: T = {x[self.i_T]:.6g} K <= 0")
        th = self.layout.theta_surf(x, state.z)
        bad = np.flatnonzero((th < self.layout.th_lo_e) | (th > self.layout.th_hi_e))
        if bad.size:
            e = int(bad[0])
            which = "theta_surf_n" if self.is_n[e] else "theta_surf_p"
            raise ValueError(
                f"{name}: {which} = {th[e]:.6g} outside its OCP-fit window "
                f"{_fmt((self.layout.th_lo_e[e], self.layout.th_hi_e[e]))} (outside the domain)"
            )

    def _trusted(self, state: State) -> State:
        """Mark a state made here (its arrays and domain are correct by construction)."""
        state.__dict__["_verified"] = self._signature  # frozen dataclass: not via setattr
        return state

    # ------------------------------------------------------------------ public numerics
    def _point(self, x, z, current) -> tuple[np.ndarray, np.ndarray, float]:
        """``(x, z, current)`` checked: finite float vectors of this model's sizes."""
        out = []
        for name, a, size in (("x", x, self.nx), ("z", z, self.nz)):
            try:
                a = np.asarray(a, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a float vector of length {size}") from None
            if a.shape != (size,):
                raise ValueError(f"{name} must have shape ({size},), got {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"{name} has a non-finite entry")
            out.append(a)
        return out[0], out[1], _check_current(current)

    def residual(self, x, z, current: float):
        """``(f, g)`` of the DAE at ``(x, z, I)``."""
        return self._reference.residual(*self._point(x, z, current))

    def jacobian(self, x, z, current: float) -> sp.csr_matrix:
        """Exact Jacobian of ``[f; g]`` with respect to ``[x; z]`` (scipy CSR)."""
        return self._reference.jacobian(*self._point(x, z, current))

    def d_dcurrent(self, x, z, current: float) -> tuple[np.ndarray, np.ndarray]:
        """``(df/dI, dg/dI)`` at ``(x, z, I)``: the paper's B1 and B2."""
        _, z, current = self._point(x, z, current)
        return self._d_dcurrent(z, current)

    def _d_dcurrent(self, z: np.ndarray, current: float) -> tuple[np.ndarray, np.ndarray]:
        B = np.zeros(self.n)
        if self.thermal:
            ps = z[self.N : self.N + self.Ne]
            V = ps[-1] - ps[0] + current * self.dV_dI
            B[self.i_T] = -(V + current * self.dV_dI) / self.params.heat_capacity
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
        if not sparse:
            J, res = self._engine.dense_jacobian(state.x, state.z, I0)
            blocks = (J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:])
            f0, g0 = res[:nx], res[nx:]
        else:
            J = self._reference.jacobian(state.x, state.z, I0)
            blocks = (J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:])
            f0, g0 = self._reference.residual(state.x, state.z, I0)
        B1, B2 = self._d_dcurrent(state.z, I0)
        return Linearization(
            *blocks, B1, B2, np.array(state.x), np.array(state.z), float(I0), f0, g0
        )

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
            soc = real("soc", soc)
            lo, hi = self._soc_window
            if not lo <= soc <= hi:
                raise ValueError(
                    f"soc must be in {_fmt((lo, hi))} for parameter set {p.name!r} "
                    f"(DFN.soc_window: where theta_n and theta_p at rest lie in the OCP-fit "
                    f"windows theta_n {_fmt(wn)}, theta_p {_fmt(wp)}), got {soc!r}"
                )
            theta_n = p.soc_theta_n_0 + soc * (p.soc_theta_n_100 - p.soc_theta_n_0)
            theta_n = min(max(theta_n, wn[0]), wn[1])  # the window edges exactly (round-off)
            theta_p = min(max(float(p.theta_p_from_theta_n(theta_n)), wp[0]), wp[1])
        elif ocv is not None:
            theta_n = self._theta_n_at_ocv(real("ocv", ocv))
        theta_n = real("theta_n", theta_n)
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
                    f"be in {_fmt((lo, hi))} alone, or give theta_p too"
                )
        else:
            theta_p = real("theta_p", theta_p)
            if not wp[0] <= theta_p <= wp[1]:
                raise ValueError(
                    f"theta_p must be in {_fmt(wp)} (the OCP-fit window of parameter set "
                    f"{p.name!r}), got {theta_p!r}"
                )
        c_e0 = p.c_e0 if c_e0 is None else real("c_e0", c_e0)
        if c_e0 <= 0:
            raise ValueError(f"c_e0 must be > 0, got {c_e0}")
        T0 = p.T_amb if T0 is None else real("T0", T0)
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

    def step(self, state: State, current: float, dt: float = 1.0) -> tuple[State, Outputs]:
        """Advance ``state`` by ``dt`` seconds at constant ``current`` [A/m^2, + = discharge].

        Returns the new state and its outputs; ``state`` itself is never modified. A step of
        at most :attr:`long_step_above` seconds (60 s by default: every closed-loop step) is
        one BDF step, sub-stepped only to rescue a failed Newton iteration. A longer step is
        error-controlled: adaptive internal steps with a local error of at most
        :attr:`long_step_rtol` in the concentrations and temperature and
        :attr:`long_step_vtol` in the terminal voltage (see :mod:`~battery_env.model.
        longstep`), so that one call can run a whole constant-current segment (measured: a 1C
        discharge as one step lands within 0.15 mV, 1e-12 SOC and 6 mK of 1 s stepping in
        about 70 internal steps on the paper cell (1500 s) and 0.02 mV in about 66 on
        chen2020 (3000 s); full 1C charges and discharges on every parameter set within
        0.7 mV; tests/test_long_steps.py). For a stop at a voltage cut-off or a constraint, see
        :meth:`simulate_until`.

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
        dt = real("dt", dt, lo=0.0, lo_open=True)
        state = self.check_state(state)
        if dt > self.long_step_above:
            with self._blas():
                new = _ls.integrate(
                    self, state, current, dt, rtol=self.long_step_rtol, vtol=self.long_step_vtol
                )
        elif not self._engine.needs_blas:
            new = self._advance(state, current, dt)
        else:
            with single_threaded_blas():
                new = self._advance(state, current, dt)
        return new, self._outputs(self._trusted(new))

    def _blas(self):
        """Single-threaded BLAS around the stepper when the engine calls BLAS at all."""
        if not self._engine.needs_blas:
            return contextlib.nullcontext()
        return single_threaded_blas()

    def simulate_until(
        self,
        state: State,
        current: float,
        duration: float,
        stop=None,
        *,
        rtol: float | None = None,
        vtol: float | None = None,
        max_step: float | None = None,
        event_tol: float = _ls.DEFAULT_EVENT_TOL,
    ) -> _ls.Segment:
        """Run at constant ``current`` for up to ``duration`` s, stopping at an event.

        One error-controlled segment (adaptive internal BDF2 steps, as a long :meth:`step`)
        that ends early when a constraint of ``stop`` reaches its limit: the full charge or
        discharge of a sweep in one call.

        Parameters
        ----------
        state : State
            The start; never modified.
        current : float
            Current density [A/m^2], + = discharge, held for the whole segment.
        duration : float
            Longest duration [s] (> 0).
        stop : Constraint, ConstraintSet, "voltage" or None
            The event: the first time the smallest margin of these constraints
            (:mod:`battery_env.constraints`) reaches zero. ``"voltage"`` is the set's
            cut-offs ``voltage_only(params.v_min, params.v_max)``. None: run the duration.
        rtol : float, optional
            Local error tolerance (default :attr:`long_step_rtol`, 5e-3; at most 0.1).
        vtol : float, optional
            Local error tolerance of the terminal voltage [V] (default
            :attr:`long_step_vtol`, 7e-4; ``inf``: none).
        max_step : float, optional
            Longest internal step [s] (default unbounded). Margins are checked on internal
            steps only, so this bounds how short an excursion of a constraint can be missed.
        event_tol : float
            The event time is located to this many seconds (default 0.01 s).

        Returns
        -------
        Segment
            ``state`` and ``outputs`` at the end, ``event`` (the constraint's name, or None
            when the duration ran out), ``trajectory`` (the scalar outputs at the start and
            at every internal step) and step counts. At an event every watched margin of
            ``stop`` is ``>= 0`` at the returned state and the crossing lies at most
            ``event_tol`` s later. A constraint violated at the start (``voltage_max`` at
            rest at 100 % SOC) is watched from the first internal step where it holds.

        Raises
        ------
        TypeError, ValueError
            A bad argument, named in the message.
        ModelDomainError
            The segment leaves the model's domain before any event.
        SolverError
            Newton failed even with the shortest internal step.

        Examples
        --------
        >>> model = DFN("marquis2019", thermal=False)
        >>> seg = model.simulate_until(model.initial_state(soc=1.0), 24.0, 7200.0, stop="voltage")
        >>> seg.event, seg.n_steps < 80
        ('voltage_min', True)
        """
        current = _check_current(current)
        duration = real("duration", duration, lo=0.0, lo_open=True)
        kw = self._segment_options(rtol, vtol, max_step, event_tol)
        return self._segment(self.check_state(state), current, duration, stop, kw)

    def _segment(self, state: State, current: float, duration: float, stop, kw: dict):
        """:meth:`simulate_until` on checked arguments (``kw`` from :meth:`_segment_options`)."""
        with self._blas():
            return _ls.integrate(self, state, current, duration, stop=stop, record=True, **kw)

    def _segment_options(self, rtol, vtol, max_step, event_tol) -> dict:
        """The checked options of :meth:`simulate_until` (defaults filled in), else an error
        naming the bad one (``stop`` is checked where its margins are built)."""
        rtol = self.long_step_rtol if rtol is None else real("rtol", rtol, lo=0.0, lo_open=True)
        if rtol > 0.1:
            raise ValueError(f"rtol must be <= 0.1, got {rtol}")
        vtol = self.long_step_vtol if vtol is None else _vtol("vtol", vtol)
        max_step = np.inf if max_step is None else real("max_step", max_step, lo=0.0, lo_open=True)
        event_tol = real("event_tol", event_tol, lo=0.0, lo_open=True)
        return dict(rtol=rtol, vtol=vtol, max_step=max_step, event_tol=event_tol)

    def _advance(self, state: State, current: float, dt: float) -> State:
        """One step with every rescue the model has; ``step`` with ``dt <= long_step_above`` is
        exactly this transition (and a long step starts with it after a current change).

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
                except NewtonFailure as err:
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

    def _bdf_step(
        self,
        s: State,
        I: float,
        h: float,
        guess: np.ndarray | None = None,
        tol: float | None = None,
        keep=None,
    ) -> State:
        """One variable-step BDF2 step of length ``h`` at current ``I`` (backward Euler when
        there is no history or the step grows by more than 2.4x). ``guess``: Newton's start
        ``[x; z]`` instead of the linear extrapolation, ``tol``: its tolerance instead of
        ``newton_tol``, ``keep``: a :class:`~battery_env.model.compiled.KeptFactorisation`
        whose factorised Newton matrix the step may reuse and updates (all three for long
        steps)."""
        xn = s.x
        omega = None if s.x_prev is None else h / s.dt_prev
        if omega is not None and omega <= 2.4:
            a1 = (1 + omega) ** 2 / (1 + 2 * omega)
            a2 = omega**2 / (1 + 2 * omega)
            gam = h * (1 + omega) / (1 + 2 * omega)
            xp, zp = s.x_prev, s.z_prev
            same_current = I == s.current == s.current_prev  # then z is extrapolated too
        else:
            a1, a2, omega, gam = 1.0, 0.0, 0.0, h
            xp, zp, same_current = xn, s.z, False
        use_sens = s.sens is not None and I != s.current and s.dt_prev == h
        dI = I - s.current if use_sens else 0.0  # first-order response to the current change
        # (then, for the compiled Pade models, kernel.shift_levels: the second-order part)
        y = np.empty(self.n)
        hist = np.empty(self.nx)
        sens_in = s.sens if use_sens else self._no_sens
        _k.bdf_guess(xn, xp, s.z, zp, sens_in, a1, a2, omega, same_current, dI, y, hist)
        if guess is not None:
            y[:] = guess
        elif use_sens and self._shift_kd is not None and self._engine.project:
            # the predictor's second-order part: electrode potential levels on the kinetics
            _k.shift_levels(y, self._shift_kd, np.empty(self._shift_n))
        tol = self.newton_tol if tol is None else tol
        if keep is None:
            y, sens = self._engine.newton(y, hist, gam, I, s.time + h, tol, self.max_newton)
        else:
            y, sens = self._engine.newton_keep(
                y, hist, gam, I, s.time + h, tol, self.max_newton, keep
            )
        x_new = y[: self.nx]
        z_new = y[self.nx :]
        x_new.setflags(write=False)
        z_new.setflags(write=False)
        if sens is not None:
            sens.setflags(write=False)
        return State(s.time + h, I, x_new, z_new, s.x, h, s.z, s.current, sens, self._signature)

    def outputs(self, state: State) -> Outputs:
        """The :class:`~battery_env.model.outputs.Outputs` of ``state`` (profiles lazily)."""
        return self._outputs(self.check_state(state))

    def _outputs(self, state: State) -> Outputs:
        scalars = self._engine.scalars(state.x, state.z, state.current, state.time)
        self._check_faces(scalars)
        return Outputs(scalars, profile_fn=lambda: self._profiles(state))

    def _check_faces(self, scalars: dict[str, float]) -> None:
        """The terminal voltage above 0, or ModelDomainError.

        Face values (``theta_*_x*``, ``ce_x0``, ``ce_xL``) need no check: their bounded
        reconstruction (:func:`~battery_env.model.layout.bounded_face`) keeps them inside the
        window whenever the cells are, and the cells are (Newton's domain check, or
        :meth:`check_state`). The voltage has no such guarantee at extreme currents.
        """
        v = scalars["voltage"]
        if not v > 0.0:  # also catches NaN
            raise ModelDomainError("voltage", self.params.L, v, scalars["time"])

    def _profiles(self, state: State) -> dict[str, np.ndarray]:
        x, z = state.x, state.z
        N, Ne, nn, nr = self.N, self.Ne, self.nn, self.nr
        P = x[N : N + Ne * nr].reshape(Ne, nr)
        ps = z[N : N + Ne]
        j = z[N + Ne :]
        th_s = self.layout.theta_surf(x, z)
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
        Cx0, Cz0, D0 = self._ol_static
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
            dUn, dUp = self._engine.ocp_slopes(float(thb[:nn].mean()), float(thb[nn:].mean()))
            ro = row["ocv"]
            Cx[ro, iP[:nn]] = -dUn * w[:nn] / (self.cmax_e[:nn, None] * nn)
            Cx[ro, iP[nn:]] = dUp * w[nn:] / (self.cmax_e[nn:, None] * self.npc)
        # face values: bounded reconstruction, so their weights depend on the state
        theta_rows = [n for n in self.layout.theta_faces if n in row]
        if theta_rows:
            th_s = self.layout.theta_surf(x, z)
            if not self.pm_n.diagonal:  # the flux term of a finite-volume particle
                _, _, Ds = self.layout.temps(T)
                Ds_e = np.where(self.is_n, Ds[0], Ds[1])
                dDs_e = Ds_e * np.where(self.is_n, self.E_Ds[0], self.E_Ds[1]) / (p.R_gas * T * T)
                jv = z[N + Ne :]
            for name in theta_rows:
                r = row[name]
                e0, e1 = self.layout.theta_faces[name]
                _, g0, g1 = bounded_face(th_s[e0], th_s[e1], 0.5, *self.layout.face_window[name])
                for e, wt in ((e0, g0), (e1, g1)):
                    cm = self.cmax_e[e]
                    Cx[r, self.i_P[e]] += wt * self.C0_e[e] / cm
                    if not self.pm_n.diagonal:
                        Cz[r, N + Ne + e] += wt * self.d0_e[e] / (Ds_e[e] * cm)
                        Cx[r, -1] += -wt * self.d0_e[e] * jv[e] * dDs_e[e] / (Ds_e[e] ** 2 * cm)
        ce_rows = {}
        for name, a, b in (("ce_x0", 0, 1), ("ce_xL", N - 1, N - 2)):
            _, g0, g1 = bounded_face(x[a], x[b], 0.125, 0.0, np.inf)
            ce_rows[name] = np.zeros(self.nx)
            ce_rows[name][a], ce_rows[name][b] = g0, g1
            if name in row:
                Cx[row[name]] = ce_rows[name]
        if "eta_sr" in row:  # phi_e on the face x = L_n (analytic derivative)
            re = row["eta_sr"]
            k = nn - 1
            d_c, d_pe, d_T = self._engine.phi_e_face_grad(x, z, T, k)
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

    def _static_output_rows(self):
        """The state-independent part of :meth:`output_linearization` (built once)."""
        p = self.params
        names = _SCALAR_NAMES
        row = self._out_row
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
        return Cx, Cz, D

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


_COMPILE_ANNOUNCED = False


def _announce_compile() -> None:
    """One line on stderr, once per process, when the compiled kernel is not cached yet.

    numba compiles the kernel on its first call (10-20 s, silently) unless its on-disk cache
    holds it; an empty or stale cache index means a compile is about to happen.
    """
    global _COMPILE_ANNOUNCED
    if _COMPILE_ANNOUNCED:
        return
    _COMPILE_ANNOUNCED = True
    try:
        cached = bool(_k.newton_call._cache._cache_file._load_index())
    except Exception:  # numba internals moved: say nothing rather than fail
        return
    if not cached:
        print(
            "battery_env: compiling the DFN kernel on first use (10-20 s, once; cached afterwards)",
            file=sys.stderr,
            flush=True,
        )


def _fmt(window) -> str:
    return f"[{window[0]:.10g}, {window[1]:.10g}]"


def _check_current(current) -> float:
    return real("current", current)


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
    particle = part.name if part.name != "fv" else part.label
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


def _vtol(name: str, value) -> float:
    """A voltage tolerance [V]: a positive number, ``inf`` switching the voltage row off."""
    if isinstance(value, (int, float, np.floating)) and float(value) == np.inf:
        return np.inf
    return real(name, value, lo=0.0, lo_open=True)
