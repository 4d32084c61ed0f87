"""Parameter-set data types: numbers with units plus material functions with derivatives.

A parameter set is plain data: a frozen :class:`ParameterSet` whose fields are SI numbers
and whose material functions are :class:`MaterialFunction` objects carrying their analytic
derivative. Adding a chemistry means adding a file that builds one of these.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from functools import partial

import numpy as np

FloatFn = Callable[[np.ndarray], np.ndarray]


class MaterialKind(IntEnum):
    """Forms of material function the compiled engine evaluates (``MaterialFunction.compiled``).

    Each kind fixes the meaning of the coefficient vector that goes with it:

    * ``CONSTANT``: ``(c,)``, the value c.
    * ``FIT``: ``(k0, s, order, c0, c1, c2, n, a_1..a_n, b_1..b_n, m_1..m_n)``, the
      ``order``-th derivative (0, 1 or 2) of ``g(t) = c0 + c1 exp(c2 t) + sum_i a_i
      tanh(b_i + m_i t)`` at ``t = s x``, times ``k0`` (the DUALFOIL OCP fits).
    * ``EXP``: ``(p0, p1)``, ``p0 exp(p1 x)``.
    * ``POLY``: ``(n, p_0..p_{n-1})``, ``sum_i p_i x^i``.
    * ``EXP_TANH`` (20): ``(c0, c1, ne, e_1..e_ne, f_1..f_ne, g_1..g_ne, nt, a_1..a_nt,
      m_1..m_nt, b_1..b_nt)``, ``c0 + c1 x + sum_j e_j exp(f_j (x - g_j)) + sum_i a_i
      tanh(m_i (x - b_i))`` (PyBaMM's Chen2020 and Afshar2017 OCPs).
    * ``POWER_SUM`` (21): ``(s, n, a_1..a_n, p_1..p_n)``, ``sum_i a_i (s x)^p_i`` for x >= 0,
      each p_i 0 or >= 1 (the Nyman2008 and Prada2013 electrolyte functions).

    Tabulated functions (splines imported from PyBaMM) will be a new kind with its knots
    and coefficients as the vector; the kernel dispatches on the kind.
    """

    CONSTANT = 0
    FIT = 1
    EXP = 2
    POLY = 3
    EXP_TANH = 20
    POWER_SUM = 21


#: Longest coefficient vector of a compiled material function.
MAX_MATERIAL_COEFFS = 64


@dataclass(frozen=True)
class MaterialFunction:
    """A scalar function of one variable together with its analytic derivative.

    Parameters
    ----------
    name : str
        Human-readable description (with units) for documentation and errors.
    value : callable
        ``value(x) -> y``, vectorised over numpy arrays.
    deriv : callable
        ``deriv(x) -> dy/dx``, vectorised, analytic.
    vd : callable, optional
        ``vd(x) -> (y, dy/dx)`` in one pass (a speed-up; defaults to calling both).
    compiled : tuple, optional
        ``(kind, coefficients)``: a :class:`MaterialKind` and its coefficient vector, what
        the compiled engine evaluates. Functions without it need ``DFN(backend="numpy")``.
    """

    name: str
    value: FloatFn
    deriv: FloatFn
    vd: Callable | None = field(default=None, repr=False, compare=False)
    compiled: tuple | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if self.compiled is not None:
            kind, coef = self.compiled
            if not isinstance(kind, MaterialKind) or len(coef) > MAX_MATERIAL_COEFFS:
                raise ValueError(
                    f"compiled must be (MaterialKind, <= {MAX_MATERIAL_COEFFS} coefficients), "
                    f"got {self.compiled!r}"
                )

    def __call__(self, x):
        return self.value(x)

    def value_and_deriv(self, x):
        """``(value(x), deriv(x))``, in one pass where the function provides it."""
        if self.vd is not None:
            return self.vd(x)
        return self.value(x), self.deriv(x)


def _const(c: float, x):
    return np.full(np.shape(x), c)


def constant_function(name: str, c: float) -> MaterialFunction:
    """A material function that is the constant ``c`` (derivative zero)."""
    c = float(c)
    return MaterialFunction(
        name, partial(_const, c), partial(_const, 0.0), compiled=(MaterialKind.CONSTANT, (c,))
    )


@dataclass(frozen=True)
class ParameterSet:
    """One cell's parameters. SI units throughout; areal quantities per m^2 of plate area.

    Electrode quantities come in ``_n`` (negative, graphite) and ``_p`` (positive: LiCoO2,
    NMC or LFP) pairs; electrolyte porosities also have a separator value ``_s``.

    Attributes
    ----------
    name : str
        Registry name of the set.
    L_n, L_s, L_p : float
        Thicknesses of negative electrode, separator, positive electrode [m].
    R_n, R_p : float
        Particle radii [m].
    eps_s_n, eps_s_p : float
        Active-material volume fractions [-] (set the specific area a = 3 eps_s / R).
    eps_e_n, eps_e_s, eps_e_p : float
        Electrolyte volume fractions (porosities) [-].
    solid_frac_n, solid_frac_p : float
        Conducting solid fraction used in the Bruggeman correction of sigma [-].
    brug : float
        Bruggeman exponent [-] for both the electrolyte and the solid.
    sigma_n, sigma_p : float
        Solid conductivities [S/m].
    t_plus : float
        Cation transference number [-].
    F, R_gas : float
        Faraday constant [C/mol] and gas constant [J/(mol K)].
    alpha : float
        Symmetric charge-transfer coefficient [-].
    R_f_n, R_f_p : float
        Film resistances per unit particle surface [Ohm m^2].
    R_c : float
        Contact resistance [Ohm m^2].
    k_n, k_p : float
        Exchange-current prefactors at T_ref [A m^2.5 mol^-1.5]:
        i0 = k sqrt(c_e c_ss (c_max - c_ss)); molar flux (2 i0 / F) sinh(alpha F eta / RT).
    c_max_n, c_max_p : float
        Maximum solid concentrations [mol/m^3].
    D_s_n, D_s_p : float
        Solid diffusivities at T_ref [m^2/s].
    E_k_n, E_k_p, E_Ds_n, E_Ds_p, E_De, E_kappa : float
        Arrhenius activation energies [J/mol] of k, D_s, D_e and kappa.
    T_ref : float
        Arrhenius reference temperature [K].
    c_e0 : float
        Initial (uniform) electrolyte concentration [mol/m^3].
    T_amb : float
        Ambient temperature [K]; also the default initial temperature.
    heat_capacity : float
        Lumped areal heat capacity [J/(m^2 K)] (rho * c_p * thickness summed over layers).
        NaN for a set without thermal parameters (isothermal only, see ``has_thermal``).
    h : float
        Heat-transfer coefficient per plate area [W/(m^2 K)] (NaN without thermal data).
    n_li : float
        Cyclable lithium in the solid [mol/m^2]; couples the two stoichiometries at rest.
    v_min, v_max : float
        The set's nominal voltage window [V] (used for SOC scales and by baselines).
    one_c : float
        The current density this set calls 1C [A/m^2].
    soc_theta_n_0, soc_theta_n_100 : float
        Bulk negative stoichiometry at 0 % and 100 % SOC; SOC is linear in it in between.
        The paper's definition (SOC = bulk negative stoichiometry) is 0.0 and 1.0.
    ocp_n, ocp_p : MaterialFunction
        Open-circuit potentials U(theta) [V] as functions of stoichiometry.
    dUdT_n, dUdT_p : MaterialFunction
        Entropic coefficients dU/dT(theta) [V/K].
    D_e : MaterialFunction
        Electrolyte diffusivity D_e(c_e) at T_ref [m^2/s].
    kappa : MaterialFunction
        Electrolyte conductivity kappa(c_e) at T_ref [S/m].
    theta_n_window, theta_p_window : tuple of float
        Closed stoichiometry intervals ``(lo, hi)`` inside (0, 1) on which the set's OCP fits
        are valid (its SOC window follows from them). A surface or face stoichiometry outside
        its window is a :class:`~battery_env.ModelDomainError`.
    window_source : str
        Where the windows come from (the fit's source and the reasoning for the numbers).
    heat_source : {"bulk", "surface"}
        Where the reaction heat takes its OCP: ``"bulk"`` (the paper's eq. 7 and 11, U at the
        particle-averaged concentration) or ``"surface"`` (U at the particle surface, which
        is irreversible kinetic + reversible heat as in PyBaMM's lumped model).
    notes : str
        Provenance and the choices made where the sources are uncertain.
    default_mesh : tuple of int, optional
        ``(n_n, n_s, n_p)`` that ``DFN(params)`` uses when no mesh is given (None: the
        model's 10/5/10). Sets validated against PyBaMM state why their value suffices.
    default_particle : str or tuple, optional
        The particle model ``DFN(params)`` uses when none is given (None: ``"pade3"``).
    """

    name: str
    L_n: float
    L_s: float
    L_p: float
    R_n: float
    R_p: float
    eps_s_n: float
    eps_s_p: float
    eps_e_n: float
    eps_e_s: float
    eps_e_p: float
    solid_frac_n: float
    solid_frac_p: float
    brug: float
    sigma_n: float
    sigma_p: float
    t_plus: float
    F: float
    R_gas: float
    alpha: float
    R_f_n: float
    R_f_p: float
    R_c: float
    k_n: float
    k_p: float
    c_max_n: float
    c_max_p: float
    D_s_n: float
    D_s_p: float
    E_k_n: float
    E_k_p: float
    E_Ds_n: float
    E_Ds_p: float
    E_De: float
    E_kappa: float
    T_ref: float
    c_e0: float
    T_amb: float
    heat_capacity: float
    h: float
    n_li: float
    v_min: float
    v_max: float
    one_c: float
    soc_theta_n_0: float
    soc_theta_n_100: float
    ocp_n: MaterialFunction
    ocp_p: MaterialFunction
    dUdT_n: MaterialFunction
    dUdT_p: MaterialFunction
    D_e: MaterialFunction
    kappa: MaterialFunction
    theta_n_window: tuple[float, float] = (1e-8, 1.0 - 1e-8)
    theta_p_window: tuple[float, float] = (1e-8, 1.0 - 1e-8)
    window_source: str = field(default="", repr=False)
    heat_source: str = "bulk"
    notes: str = field(default="", repr=False)
    default_mesh: tuple[int, int, int] | None = None
    default_particle: str | tuple | None = None

    def __post_init__(self):
        for name in ("theta_n_window", "theta_p_window"):
            w = getattr(self, name)
            ok = (
                isinstance(w, tuple)
                and len(w) == 2
                and all(isinstance(v, float | int) and not isinstance(v, bool) for v in w)
                and 0.0 < w[0] < w[1] < 1.0
            )
            if not ok:
                raise ValueError(f"{name} must be a tuple (lo, hi) with 0 < lo < hi < 1, got {w!r}")

    # derived quantities -------------------------------------------------------------
    @property
    def has_thermal(self) -> bool:
        """Whether the set has lumped thermal parameters (finite heat capacity and h)."""
        return bool(np.isfinite(self.heat_capacity) and np.isfinite(self.h))

    @property
    def a_n(self) -> float:
        """Specific interfacial area of the negative electrode [1/m]."""
        return 3.0 * self.eps_s_n / self.R_n

    @property
    def a_p(self) -> float:
        """Specific interfacial area of the positive electrode [1/m]."""
        return 3.0 * self.eps_s_p / self.R_p

    @property
    def L(self) -> float:
        """Cell thickness L_n + L_s + L_p [m]."""
        return self.L_n + self.L_s + self.L_p

    @property
    def sigma_eff_n(self) -> float:
        return self.sigma_n * self.solid_frac_n**self.brug

    @property
    def sigma_eff_p(self) -> float:
        return self.sigma_p * self.solid_frac_p**self.brug

    def theta_p_from_theta_n(self, theta_n):
        """Positive bulk stoichiometry that holds ``n_li`` given the negative one (at rest)."""
        q_n = self.eps_s_n * self.L_n * self.c_max_n
        q_p = self.eps_s_p * self.L_p * self.c_max_p
        return (self.n_li - q_n * np.asarray(theta_n, dtype=float)) / q_p

    def ocv(self, theta_n, theta_p):
        """Open-circuit voltage U_p(theta_p) - U_n(theta_n) [V]."""
        return self.ocp_p(np.asarray(theta_p, float)) - self.ocp_n(np.asarray(theta_n, float))

    def replace(self, **changes) -> ParameterSet:
        """A copy with some fields changed (e.g. ``params.replace(c_e0=2000.0)``)."""
        return dataclasses.replace(self, **changes)
