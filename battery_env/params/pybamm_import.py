"""Import a PyBaMM parameter set as a :class:`~battery_env.params.ParameterSet`.

``from_pybamm("Mohtat2020")`` (or a ``pybamm.ParameterValues``) reads the parameters that
PyBaMM's default DFN (``pybamm.lithium_ion.DFN()``, with ``{"thermal": "lumped"}`` for the
thermal ones) uses and turns them into this package's set. PyBaMM is needed only here (the
``pybamm`` extra: ``pip install battery_env[pybamm]``); the result can be saved
(:meth:`ParameterSet.save`) and loaded (:func:`battery_env.params.load`) without it.

Mapping (PyBaMM name -> field; n/p stand for "Negative"/"Positive")
------------------------------------------------------------------
=====================================================================  ========================
``{n,p} electrode thickness [m]``, ``Separator thickness [m]``           ``L_n``, ``L_p``, ``L_s``
``{n,p} particle radius [m]``                                            ``R_n``, ``R_p``
``{n,p} electrode active material volume fraction``                      ``eps_s_n``, ``eps_s_p``
``{n,p} electrode porosity``, ``Separator porosity``                     ``eps_e_n/p``, ``eps_e_s``
``... Bruggeman coefficient (electrolyte)`` (one value in all regions)   ``brug``
``{n,p} electrode Bruggeman coefficient (electrode)`` b                  ``solid_frac = (1 - eps_e)
                                                                         ** (b / brug)``
``{n,p} electrode conductivity [S.m-1]`` (constant)                      ``sigma_n``, ``sigma_p``
``Cation transference number`` (constant)                                ``t_plus``
PyBaMM's default symmetric Butler-Volmer, ``2 j0 sinh(F eta / 2RT)``   ``alpha = 0.5``
``{n,p} electrode exchange-current density [A.m-2]``                     ``k`` and ``E_k``:
    must be ``k(T) sqrt(c_e c_s (c_max - c_s))`` with Arrhenius ``k(T)``
``{n,p} particle diffusivity [m2.s-1]`` (independent of stoichiometry)   ``D_s`` and ``E_Ds``
``Maximum concentration in {n,p} electrode [mol.m-3]``                   ``c_max_n``, ``c_max_p``
``Initial concentration in {n,p} electrode [mol.m-3]``                   ``n_li`` (cyclable Li)
``{n,p} electrode OCP [V]``                                              ``ocp_n``, ``ocp_p``
``{n,p} electrode OCP entropic change [V.K-1]``                          ``dUdT_n``, ``dUdT_p``
``Electrolyte diffusivity [m2.s-1]`` = f(c_e) x Arrhenius                ``D_e``, ``E_De``
``Electrolyte conductivity [S.m-1]`` = f(c_e) x Arrhenius                ``kappa``, ``E_kappa``
``Initial concentration in electrolyte [mol.m-3]``                       ``c_e0``
``Reference temperature [K]``, ``Ambient temperature [K]``               ``T_ref``, ``T_amb``
``... density``, ``... specific heat capacity``, thicknesses (5 layers),  ``heat_capacity`` =
``Cell volume [m3]``, ``Electrode height/width [m]``, ``Number of        sum(rho c_p L) V /
electrodes connected in parallel to make a cell``                        (L n_par A)
``Total heat transfer coefficient``, ``Cell cooling surface area [m2]``  ``h`` = h_tot A_cool /
                                                                         (n_par A)
``Lower/Upper voltage cut-off [V]``                                      ``v_min``, ``v_max``
``Nominal cell capacity [A.h]`` / (n_par A)                              ``one_c`` [A/m^2]
``Open-circuit voltage at 0%/100% SOC [V]``                              ``soc_theta_n_0/100``
``Thermodynamic factor`` (must be 1), ``Contact resistance [Ohm]``       checked, not stored
=====================================================================  ========================

``F`` and ``R_gas`` are PyBaMM's constants; there is no film (``R_f = 0``, PyBaMM's default
SEI option ``"none"``) and no contact resistance (its default option ``"false"``). The
heat-capacity and cooling terms are PyBaMM's lumped model per electrode-pair area: it solves
``rho_c_p_eff dT/dt = (Q_Wm2 n_par A - h A_cool (T - T_amb)) / V`` with
``rho_c_p_eff = sum(rho c_p L) / L``; the reaction heat takes the OCP at the particle surface
(``heat_source="surface"``). SOC is PyBaMM's: linear in the negative stoichiometry between
the states of the set's cyclable lithium at the two SOC voltages.

Function parameters
-------------------
Functions of stoichiometry (OCPs, entropic changes) are sampled on 1001 uniform knots of
[0, 1] and functions of c_e on 801 knots of [0, c_hi] (``c_hi = max(4 c_e0, 4000)``
mol/m^3) and become C2 cubic splines (:mod:`battery_env.params.spline`, compiled kind
``MaterialKind.SPLINE``) with exact derivatives. Temperature: a function f(y, T) is accepted
when it is f(y, T_ref) times an Arrhenius factor ``exp(E/R (1/T_ref - 1/T))`` with one E at
all y (checked at T_ref -+ 25 K to 1e-6 relative, which also recovers E); otherwise the
import is refused (the DFN here has no 2-D material functions). The interpolation error of
each spline against PyBaMM's function (at the interval midpoints) is recorded in ``notes``.
PyBaMM 24+ adds an asymptote barrier to each OCP (1 mV at stoichiometry 0.001, 1 V at 0);
it is not tabulated: the OCP windows are ``(0.001, 0.999)`` by default (``windows=``), where
the barrier is below 1 mV, and the model's domain check stops a state outside them.

Refused
-------
:class:`PybammImportError` (a ``ValueError``) lists the offending parameters: non-default
model options; parameters of particle-size distributions, of a second particle phase
("Primary: "/"Secondary: "), of lithium plating, loss of active material or particle
cracking with values that switch them on; any parameter PyBaMM's default DFN uses that is
not in the table above, and mapped parameters whose form this DFN cannot represent
(stoichiometry-dependent D_s or sigma, position-dependent porosity, a non-separable
temperature dependence, a thermodynamic factor other than 1,
different electrolyte Bruggeman exponents per region). The SEI parameters that nearly every
PyBaMM set carries are not used by PyBaMM's default DFN either, and are ignored (listed in
``notes``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from .base import ParameterSet, constant_function
from .spline import tabulate

#: Knots (intervals) of the splines in stoichiometry and in c_e.
N_STO = 1000
N_CE = 800
#: Relative tolerance of the constant / Arrhenius-separable checks.
SEPARABLE_RTOL = 1e-6
#: Default OCP windows (PyBaMM's asymptote barrier is below 1 mV inside).
DEFAULT_WINDOW = (1e-3, 1.0 - 1e-3)
_DT_CHECK = 25.0


class PybammImportError(ValueError):
    """The PyBaMM set uses physics or forms this DFN does not model.

    Attributes
    ----------
    offending : list of str
        The PyBaMM parameter (or option) names, each with the reason.
    """

    def __init__(self, set_name: str, offending: list[str]):
        self.offending = list(offending)
        lines = "\n  ".join(self.offending)
        super().__init__(
            f"name_or_values: PyBaMM set {set_name!r} cannot be represented by this DFN; "
            f"offending parameters:\n  {lines}"
        )


# parameters PyBaMM's default DFN uses that are mapped (or checked) here; ``{D}`` is
# Negative/Positive, ``{d}`` negative/positive
_DOMAIN_KEYS = (
    "{D} electrode thickness [m]",
    "{D} particle radius [m]",
    "{D} electrode active material volume fraction",
    "{D} electrode porosity",
    "{D} electrode Bruggeman coefficient (electrolyte)",
    "{D} electrode Bruggeman coefficient (electrode)",
    "{D} electrode conductivity [S.m-1]",
    "{D} electrode exchange-current density [A.m-2]",
    "{D} particle diffusivity [m2.s-1]",
    "Maximum concentration in {d} electrode [mol.m-3]",
    "Initial concentration in {d} electrode [mol.m-3]",
    "{D} electrode OCP [V]",
    "{D} electrode OCP entropic change [V.K-1]",
    "{D} electrode density [kg.m-3]",
    "{D} electrode specific heat capacity [J.kg-1.K-1]",
    "{D} current collector thickness [m]",
    "{D} current collector density [kg.m-3]",
    "{D} current collector specific heat capacity [J.kg-1.K-1]",
    "{D} current collector conductivity [S.m-1]",
)
_CELL_KEYS = (
    "Separator thickness [m]",
    "Separator porosity",
    "Separator Bruggeman coefficient (electrolyte)",
    "Separator density [kg.m-3]",
    "Separator specific heat capacity [J.kg-1.K-1]",
    "Cation transference number",
    "Thermodynamic factor",
    "Electrolyte diffusivity [m2.s-1]",
    "Electrolyte conductivity [S.m-1]",
    "Initial concentration in electrolyte [mol.m-3]",
    "Reference temperature [K]",
    "Ambient temperature [K]",
    "Initial temperature [K]",
    "Total heat transfer coefficient [W.m-2.K-1]",
    "Cell cooling surface area [m2]",
    "Cell volume [m3]",
    "Electrode height [m]",
    "Electrode width [m]",
    "Number of electrodes connected in parallel to make a cell",
    "Number of cells connected in series to make a battery",
    "Lower voltage cut-off [V]",
    "Upper voltage cut-off [V]",
    "Nominal cell capacity [A.h]",
    "Current function [A]",
    "Open-circuit voltage at 0% SOC [V]",
    "Open-circuit voltage at 100% SOC [V]",
)
#: Parameters of the lumped thermal model; a set without them is imported isothermal.
_THERMAL = (
    "Total heat transfer coefficient [W.m-2.K-1]",
    "Cell cooling surface area [m2]",
    "Cell volume [m3]",
    "density [kg.m-3]",
    "specific heat capacity [J.kg-1.K-1]",
    "current collector thickness [m]",
)
#: Substrings of parameters of physics this DFN does not model (refused when switched on).
_PSD = ("particle-size", "minimum particle radius", "maximum particle radius")
_PHASES = ("Primary: ", "Secondary: ")
#: (substring, predicate on the value that means "switched on")
_SWITCHES = (
    ("lithium plating kinetic rate constant", "positive"),
    ("Initial plated lithium concentration", "positive"),
    ("Dead lithium decay constant", "positive"),
    ("plating", "function"),
    ("LAM constant proportional term", "positive"),
    ("reaction-driven LAM factor", "positive"),
    ("current-driven LAM rate", "function"),
    ("cracking rate", "positive"),
    ("Initial crack length", "positive"),
)


def _keys() -> set[str]:
    out = set(_CELL_KEYS)
    for D, d in (("Negative", "negative"), ("Positive", "positive")):
        out.update(k.format(D=D, d=d) for k in _DOMAIN_KEYS)
    return out


class _Evaluator:
    """Evaluate PyBaMM parameters (numbers, functions, interpolants) on NumPy arrays."""

    def __init__(self, pybamm, pv):
        self.pybamm = pybamm
        self.pv = pv

    def __call__(self, name: str, *args) -> np.ndarray:
        pb = self.pybamm
        arrays = np.broadcast_arrays(*[np.atleast_1d(np.asarray(a, dtype=float)) for a in args])
        inputs = {f"arg{i}": pb.Vector(a) for i, a in enumerate(arrays)}
        sym = pb.FunctionParameter(name, inputs)
        val = self.pv.process_symbol(sym).evaluate()
        shape = arrays[0].shape if arrays else (1,)
        return np.broadcast_to(np.asarray(val, dtype=float).reshape(-1), shape).copy()

    def scalar(self, name: str, *args) -> float:
        return float(self(name, *args)[0])


def _arrhenius(values_ref, values_lo, values_hi, T_ref, dT, R):
    """``(E, ok)`` if v(T) = v(T_ref) exp(E/R (1/T_ref - 1/T)) holds at T_ref -+ dT."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r_hi = values_hi / values_ref
        r_lo = values_lo / values_ref
    if not (np.all(np.isfinite(r_hi)) and np.all(np.isfinite(r_lo))) or np.any(r_hi <= 0):
        return 0.0, False
    x_hi = 1.0 / T_ref - 1.0 / (T_ref + dT)
    x_lo = 1.0 / T_ref - 1.0 / (T_ref - dT)
    E = float(R * np.log(np.median(r_hi)) / x_hi)
    pred_hi = np.exp(E / R * x_hi)
    pred_lo = np.exp(E / R * x_lo)
    ok = np.allclose(r_hi, pred_hi, rtol=SEPARABLE_RTOL, atol=0) and np.allclose(
        r_lo, pred_lo, rtol=SEPARABLE_RTOL, atol=0
    )
    return E, bool(ok)


def from_pybamm(
    name_or_values: Any,
    *,
    name: str | None = None,
    options: Mapping[str, Any] | None = None,
    windows: tuple[tuple[float, float], tuple[float, float]] | None = None,
    ignore: Iterable[str] = (),
    n_sto: int = N_STO,
    n_ce: int = N_CE,
    default_mesh: tuple[int, int, int] | None = None,
    default_particle: str | tuple | None = None,
) -> ParameterSet:
    """A PyBaMM parameter set as a :class:`ParameterSet` usable as ``DFN(params)``.

    Parameters
    ----------
    name_or_values : str or pybamm.ParameterValues
        A PyBaMM set name (``"Marquis2019"``, ``"Ramadass2004"``, ...) or parameter values.
    name : str, optional
        The returned set's name (default: ``"pybamm_" + set name`` lower-cased).
    options : mapping, optional
        PyBaMM model options the set is meant for; any non-default one is refused.
    windows : ((lo, hi), (lo, hi)), optional
        OCP stoichiometry windows of the negative and positive electrodes (default
        :data:`DEFAULT_WINDOW` for both).
    ignore : iterable of str
        PyBaMM parameter names to drop knowingly (they are then listed in ``notes``).
    n_sto, n_ce : int
        Spline intervals in stoichiometry and in c_e.
    default_mesh, default_particle : optional
        Stored as the set's :attr:`ParameterSet.default_mesh` / ``default_particle`` (what
        ``DFN(params)`` uses when given none; None: the model's 10/5/10 Pade-3). PyBaMM does
        not say; slow particles (R^2 / D_s of thousands of seconds) need finite volumes.

    Returns
    -------
    ParameterSet

    Raises
    ------
    ImportError
        PyBaMM is not installed.
    PybammImportError
        The set uses physics this DFN does not model; the message lists the parameters.
    """
    try:
        import pybamm
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "from_pybamm needs PyBaMM: pip install 'battery_env[pybamm]' (saved sets load "
            "without it: battery_env.params.load)"
        ) from exc

    if isinstance(name_or_values, str):
        set_name = name_or_values
        pv = pybamm.ParameterValues(name_or_values)
    elif isinstance(name_or_values, pybamm.ParameterValues):
        set_name = name or "ParameterValues"
        pv = name_or_values.copy()
    else:
        raise TypeError(
            "name_or_values: a PyBaMM parameter-set name or a pybamm.ParameterValues, got "
            f"{type(name_or_values).__name__}"
        )
    ignore = set(ignore)
    offending: list[str] = []

    # options: only PyBaMM's defaults (plus the lumped thermal model, which we have)
    if options:
        defaults = pybamm.BatteryModelOptions({})
        for k, v in dict(options).items():
            if k == "thermal" and v in ("isothermal", "lumped"):
                continue
            if k not in defaults or defaults[k] != v:
                offending.append(f"option {k!r} = {v!r} (only PyBaMM's default DFN is modelled)")

    keys = {k for k in pv.keys() if k not in ignore and k != "citations"}
    used = set(pybamm.lithium_ion.DFN({"thermal": "lumped"}).get_parameter_info())
    mapped = _keys()
    for k in sorted(used - mapped - ignore):
        if k in keys:
            offending.append(f"{k} (used by PyBaMM's DFN, not mapped)")
    missing = sorted((used & mapped) - keys - ignore - {"Current function [A]"})
    thermal_missing = [k for k in missing if any(k.endswith(t) for t in _THERMAL)]
    # collectors are ideal conductors here (PyBaMM's 1-D DFN uses sigma_cc only for their
    # Ohmic heat): not needed
    optional = [k for k in missing if k.endswith("current collector conductivity [S.m-1]")]
    offending += [
        f"{k} (missing)" for k in missing if k not in thermal_missing and k not in optional
    ]

    ev = _Evaluator(pybamm, pv)

    def is_function(k):
        v = pv[k]
        return not isinstance(v, int | float | np.number)

    for k in sorted(keys):
        if any(s in k for s in _PSD):
            offending.append(f"{k} (particle-size distribution)")
        elif any(k.startswith(s) for s in _PHASES):
            offending.append(f"{k} (several particle phases)")
        else:
            for sub, kind in _SWITCHES:
                if sub.lower() in k.lower():
                    on = (
                        is_function(k)
                        if kind == "function"
                        else (not is_function(k) and float(pv[k]) > 0)
                    )
                    if on:
                        offending.append(f"{k} (side reaction / degradation not modelled)")
                    break
    if offending:
        raise PybammImportError(set_name, offending)

    R = float(pybamm.constants.R.value)
    F = float(pybamm.constants.F.value)
    T_ref = float(pv["Reference temperature [K]"])
    T_amb = ev.scalar("Ambient temperature [K]", 0.0, 0.0, 0.0)
    T_grid = (T_ref, T_ref - _DT_CHECK, T_ref + _DT_CHECK)
    notes: list[str] = []

    def const(k, *args):
        """A parameter that must be constant over the given sample arguments."""
        v = ev(k, *args) if args else ev(k)
        if not np.allclose(v, v[0], rtol=SEPARABLE_RTOL, atol=0):
            offending.append(
                f"{k} (varies over its arguments, {v.min():.4g}..{v.max():.4g}; only a "
                "constant is modelled)"
            )
        return float(v[0])

    xs = np.linspace(0.0, 1.0, 7)

    def geometric(k):
        if not is_function(k):
            return float(pv[k])
        # functions of (x, y, z) or (x): sample the cell thickness
        return const(k, xs * 1e-4, xs * 0.0, xs * 0.0)

    L = {
        d: float(pv[f"{D} electrode thickness [m]"])
        for d, D in (("n", "Negative"), ("p", "Positive"))
    }
    L_s = float(pv["Separator thickness [m]"])
    out: dict[str, Any] = {"L_n": L["n"], "L_p": L["p"], "L_s": L_s}
    brug_e = {}
    for d, D in (("n", "Negative"), ("p", "Positive")):
        out[f"R_{d}"] = geometric(f"{D} particle radius [m]")
        out[f"eps_s_{d}"] = geometric(f"{D} electrode active material volume fraction")
        out[f"eps_e_{d}"] = geometric(f"{D} electrode porosity")
        brug_e[d] = float(pv[f"{D} electrode Bruggeman coefficient (electrolyte)"])
    out["eps_e_s"] = geometric("Separator porosity")
    brug_e["s"] = float(pv["Separator Bruggeman coefficient (electrolyte)"])
    if len(set(brug_e.values())) != 1:
        offending.append(
            "Negative/Separator/Positive Bruggeman coefficient (electrolyte) differ "
            f"({brug_e}); one exponent is modelled"
        )
    brug = brug_e["n"]
    out["brug"] = brug

    temps = np.array(T_grid)
    for d, D, dd in (("n", "Negative", "negative"), ("p", "Positive", "positive")):
        b_s = float(pv[f"{D} electrode Bruggeman coefficient (electrode)"])
        out[f"solid_frac_{d}"] = (1.0 - out[f"eps_e_{d}"]) ** (b_s / brug)
        out[f"sigma_{d}"] = const(f"{D} electrode conductivity [S.m-1]", np.full(3, 0.5), temps)
        c_max = float(pv[f"Maximum concentration in {dd} electrode [mol.m-3]"])
        out[f"c_max_{d}"] = c_max
        # solid diffusivity: constant in stoichiometry, Arrhenius in T
        kD = f"{D} particle diffusivity [m2.s-1]"
        sto = np.linspace(0.01, 0.99, 41)
        vals = [ev(kD, sto, np.full_like(sto, T)) for T in T_grid]
        if not np.allclose(vals[0], vals[0][0], rtol=SEPARABLE_RTOL, atol=0):
            offending.append(
                f"{kD} (depends on stoichiometry: {vals[0].min():.3g}..{vals[0].max():.3g}; "
                "a constant D_s is modelled)"
            )
        E, ok = _arrhenius(vals[0], vals[1], vals[2], T_ref, _DT_CHECK, R)
        if not ok:
            offending.append(f"{kD} (temperature dependence not Arrhenius)")
        out[f"D_s_{d}"], out[f"E_Ds_{d}"] = float(vals[0][0]), E
        # exchange current: k(T) sqrt(c_e c_s (c_max - c_s))
        kj = f"{D} electrode exchange-current density [A.m-2]"
        ce, th = np.meshgrid(np.linspace(200.0, 3000.0, 8), np.linspace(0.05, 0.95, 10))
        ce, cs = ce.ravel(), th.ravel() * c_max
        base = np.sqrt(ce * cs * (c_max - cs))
        vals = [ev(kj, ce, cs, np.full_like(ce, c_max), np.full_like(ce, T)) / base for T in T_grid]
        if not np.allclose(vals[0], vals[0][0], rtol=1e-5, atol=0):
            offending.append(
                f"{kj} (not k sqrt(c_e c_s (c_max - c_s)): j0 / sqrt(...) ranges "
                f"{vals[0].min():.4g}..{vals[0].max():.4g})"
            )
        E, ok = _arrhenius(vals[0], vals[1], vals[2], T_ref, _DT_CHECK, R)
        if not ok:
            offending.append(f"{kj} (temperature dependence not Arrhenius)")
        out[f"k_{d}"], out[f"E_k_{d}"] = float(vals[0][0]), E

    tp = const("Cation transference number", np.linspace(200, 3000, 5), np.full(5, T_ref))
    tp_T = const("Cation transference number", np.full(3, 1000.0), temps)
    if tp != tp_T:
        offending.append("Cation transference number (temperature dependent)")
    out["t_plus"] = tp
    tdf = ev("Thermodynamic factor", np.linspace(200, 3000, 5), np.full(5, T_ref))
    if not np.allclose(tdf, 1.0, rtol=1e-12, atol=0):
        offending.append("Thermodynamic factor (not 1: an ideal electrolyte is modelled)")
    if offending:
        raise PybammImportError(set_name, offending)

    # material functions -------------------------------------------------------------
    c_e0 = float(pv["Initial concentration in electrolyte [mol.m-3]"])
    c_hi = max(4.0 * c_e0, 4000.0)
    mats: dict[str, Any] = {}
    for d, D in (("n", "Negative"), ("p", "Positive")):
        k = f"{D} electrode OCP [V]"
        mats[f"ocp_{d}"], err = tabulate(
            f"U_{d}(theta) [V] ({set_name})", lambda s, k=k: ev(k, s), 0.0, 1.0, n_sto
        )
        notes.append(f"{k}: spline error {err:.2g} V")
        k = f"{D} electrode OCP entropic change [V.K-1]"
        if is_function(k):
            mats[f"dUdT_{d}"], err = tabulate(
                f"dU_{d}/dT(theta) [V/K] ({set_name})", lambda s, k=k: ev(k, s), 0.0, 1.0, n_sto
            )
            notes.append(f"{k}: spline error {err:.2g} V/K")
        else:
            mats[f"dUdT_{d}"] = constant_function(f"dU_{d}/dT [V/K]", float(pv[k]))
    c_grid = np.linspace(50.0, 0.9 * c_hi, 31)
    for field, k, e_field in (
        ("D_e", "Electrolyte diffusivity [m2.s-1]", "E_De"),
        ("kappa", "Electrolyte conductivity [S.m-1]", "E_kappa"),
    ):
        vals = [ev(k, c_grid, np.full_like(c_grid, T)) for T in T_grid]
        E, ok = _arrhenius(vals[0], vals[1], vals[2], T_ref, _DT_CHECK, R)
        if not ok:
            offending.append(
                f"{k} (temperature dependence not f(c_e) x Arrhenius; a 2-D material "
                "function is not modelled)"
            )
            continue
        out[e_field] = E
        if is_function(k):
            mats[field], err = tabulate(
                f"{field}(c_e) at T_ref ({set_name})",
                lambda c, k=k: ev(k, c, np.full_like(c, T_ref)),
                0.0,
                c_hi,
                n_ce,
            )
            notes.append(f"{k}: spline error {err:.2g} on [0, {c_hi:g}] mol/m^3, E = {E:.6g}")
        else:
            mats[field] = constant_function(f"{field} [SI]", float(pv[k]))
    if offending:
        raise PybammImportError(set_name, offending)

    # thermal --------------------------------------------------------------------------
    A = float(pv["Electrode height [m]"]) * float(pv["Electrode width [m]"])
    n_par = float(pv["Number of electrodes connected in parallel to make a cell"])
    if thermal_missing:
        _isothermal(out, notes, thermal_missing)
    else:
        _lumped_thermal(pv, const, temps, out, n_par, A)
    if offending:
        raise PybammImportError(set_name, offending)

    # lithium inventory, SOC and 1C -----------------------------------------------------
    r = np.linspace(0.0, 1.0, 5)
    c0 = {}
    for d, dd in (("n", "negative"), ("p", "positive")):
        k = f"Initial concentration in {dd} electrode [mol.m-3]"
        c0[d] = float(pv[k]) if not is_function(k) else const(k, r * 1e-6, r * 1e-4)
    if offending:
        raise PybammImportError(set_name, offending)
    n_li = out["eps_s_n"] * L["n"] * c0["n"] + out["eps_s_p"] * L["p"] * c0["p"]
    v_lo = float(pv["Open-circuit voltage at 0% SOC [V]"])
    v_hi = float(pv["Open-circuit voltage at 100% SOC [V]"])

    w = windows if windows is not None else (DEFAULT_WINDOW, DEFAULT_WINDOW)
    w_n, w_p = (tuple(float(v) for v in w[0]), tuple(float(v) for v in w[1]))
    params = ParameterSet(
        name=name or f"pybamm_{set_name.lower()}",
        sigma_n=out.pop("sigma_n"),
        sigma_p=out.pop("sigma_p"),
        F=F,
        R_gas=R,
        alpha=0.5,
        R_f_n=0.0,
        R_f_p=0.0,
        R_c=0.0,
        T_ref=T_ref,
        c_e0=c_e0,
        T_amb=T_amb,
        n_li=n_li,
        v_min=float(pv["Lower voltage cut-off [V]"]),
        v_max=float(pv["Upper voltage cut-off [V]"]),
        one_c=float(pv["Nominal cell capacity [A.h]"]) / (n_par * A),
        soc_theta_n_0=0.5,
        soc_theta_n_100=0.5,
        heat_source="surface",
        theta_n_window=w_n,
        theta_p_window=w_p,
        default_mesh=None if default_mesh is None else tuple(int(n) for n in default_mesh),
        default_particle=default_particle,
        window_source=(
            f"imported from PyBaMM {set_name}: OCP windows {w_n}, {w_p} (PyBaMM's OCP "
            "asymptote barrier is below 1 mV inside (0.001, 0.999)); PyBaMM states no fit range"
        ),
        **out,
        **mats,
    )
    th0 = _theta_at_ocv(params, v_lo)
    th100 = _theta_at_ocv(params, v_hi)
    ignored = sorted(k for k in keys if k not in used and k not in mapped)
    note = (
        f"Imported from PyBaMM {pybamm.__version__} parameter set {set_name!r} by "
        "battery_env.params.from_pybamm (mapping table: battery_env/params/pybamm_import.py). "
        f"SOC: PyBaMM's, 0 % at OCV {v_lo} V (theta_n {th0:.8f}), 100 % at {v_hi} V "
        f"(theta_n {th100:.8f}). "
        + "; ".join(notes)
        + f". Not used by PyBaMM's default DFN, ignored: {ignored}"
        + (f"; dropped on request: {sorted(ignore)}" if ignore else "")
        + (f". Citations: {pv['citations']}" if "citations" in pv.keys() else "")
    )
    return params.replace(soc_theta_n_0=th0, soc_theta_n_100=th100, notes=note)


def _isothermal(out: dict, notes: list, missing: list[str]) -> None:
    """No thermal parameters: an isothermal set (heat capacity and h NaN, ``has_thermal``
    False: ``DFN(..., thermal=True)`` is refused)."""
    out["heat_capacity"] = float("nan")
    out["h"] = float("nan")
    notes.append(
        "isothermal only: the PyBaMM set has no lumped-thermal parameters (missing "
        f"{missing}); heat_capacity = h = NaN"
    )


def _lumped_thermal(pv, const, temps, out: dict, n_par: float, A: float) -> None:
    """PyBaMM's lumped thermal model per electrode-pair area (see the module docstring)."""
    rho_cp_L = 0.0
    L_tot = 0.0
    for layer in (
        "Negative current collector",
        "Negative electrode",
        "Separator",
        "Positive electrode",
        "Positive current collector",
    ):
        rho = const(f"{layer} density [kg.m-3]", temps)
        cp = const(f"{layer} specific heat capacity [J.kg-1.K-1]", temps)
        Ll = float(pv[f"{layer} thickness [m]"])
        rho_cp_L += rho * cp * Ll
        L_tot += Ll
    V_cell = float(pv["Cell volume [m3]"])
    out["heat_capacity"] = rho_cp_L / L_tot * V_cell / (n_par * A)
    out["h"] = (
        float(pv["Total heat transfer coefficient [W.m-2.K-1]"])
        * float(pv["Cell cooling surface area [m2]"])
        / (n_par * A)
    )


def _theta_at_ocv(params: ParameterSet, v: float) -> float:
    """Negative bulk stoichiometry at which the rest OCV of the set's lithium is ``v``."""
    from scipy.optimize import brentq

    def f(th):
        return float(params.ocv(th, params.theta_p_from_theta_n(th))) - v

    grid = np.linspace(1e-4, 1.0 - 1e-4, 2001)
    tp = params.theta_p_from_theta_n(grid)
    ok = (tp > 1e-4) & (tp < 1.0 - 1e-4)
    g, tp = grid[ok], tp[ok]
    vals = params.ocv(g, tp) - v
    idx = np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))
    if idx.size == 0:
        raise PybammImportError(
            params.name, [f"Open-circuit voltage at 0%/100% SOC [V] = {v} is not reached"]
        )
    i = idx[0]
    return float(brentq(f, g[i], g[i + 1], xtol=1e-14, rtol=1e-14))
