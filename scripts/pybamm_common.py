"""PyBaMM helpers: reference DFN runs and ``solver.step`` timing (marquis2019, chen2020, prada2013).

PyBaMM is a validation tool only and never a dependency of ``battery_env``. Install it in a
separate virtual environment and run this module (or scripts that import it) there::

    python3 -m venv /work/pybamm-venv && /work/pybamm-venv/bin/pip install pybamm
    /work/pybamm-venv/bin/python scripts/pybamm_common.py time --mesh 20 \\
        --profile tests/data/pybamm/dynamic.csv

``pybamm`` is imported lazily inside the functions that need it, so the constants and the
profile helpers (:func:`dynamic_profile`, :func:`load_profile_csv`) also import without it.

Conventions (those of ``battery_env``): current is a density in A/m^2 of plate area, positive
= discharge (PyBaMM's "Current function [A]" is in A with the same sign, so it is the density
times the set's plate area, :data:`PLATE_AREA_M2` for marquis2019); x runs from the negative
current collector (x = 0) to the positive one (x = L; 225 um for marquis2019), with the
negative-electrode/separator interface at x = L_n (100 um for marquis2019). The parameter
sets are described by :data:`SETS` (:class:`ParameterSetSpec`); SOC is PyBaMM's: linear in
the stoichiometries between the 0 % and 100 % points of its electrode state-of-health (ESOH)
solve, ``pybamm.lithium_ion.get_min_max_stoichiometries`` (the set's lower and upper
open-circuit voltage limits at the cyclable lithium of its default initial concentrations).

Output quantities of :func:`run_profile` (one value per 1 s step, at the end of the step):

``voltage``
    "Voltage [V]" (terminal voltage; no contact resistance in this set).
``temperature``
    "Volume-averaged cell temperature [K]" (the set's ambient temperature throughout in the
    isothermal model: 298.15 K, or 298 K for prada2013).
``ce_x0``, ``ce_xL``
    Electrolyte concentration [mol/m^3] at x = 0 and x = L: ``pybamm.boundary_value`` of the
    negative (left end) and positive (right end) electrolyte concentration. PyBaMM's finite
    volume method (default options: linear value extrapolation, boundary conditions not used)
    extrapolates linearly from the two nodes nearest the boundary; on a uniform mesh of cell
    width h this is ``1.5 c_1 - 0.5 c_2`` (c_1 the node at h/2 from the boundary, c_2 at 3h/2).
``eta_sr``
    phi_s - phi_e [V] at x = L_n, PyBaMM's "Negative electrode surface potential difference at
    separator interface [V]" = ``pybamm.boundary_value(phi_s_n - phi_e_n, "right")``: the same
    linear extrapolation of the difference phi_s - phi_e from the two negative-electrode nodes
    nearest the interface, ``1.5 d_N - 0.5 d_{N-1}`` on a uniform mesh (nodes at h/2 and 3h/2
    from x = L_n), i.e. only negative-side values are used. This is the lithium-plating
    overpotential (plating OCP 0 V, no film resistance): plating is possible when it is < 0.
``x_n_bulk``
    "Average negative particle stoichiometry": the volume average of c_s/c_max over the negative
    electrode and its particles.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import casadi
    import pybamm

#: Plate area of the marquis2019 cell, 0.137 m x 0.207 m [m^2].
PLATE_AREA_M2: float = 0.137 * 0.207
#: 1C current density of the marquis2019 cell (0.680616 A h nominal) [A/m^2].
ONE_C_A_M2: float = 24.0
#: Cyclable capacity between 0 % and 100 % SOC, (x_100 - x_0) * 40.175 A h/m^2 [C/m^2].
SOC_CAPACITY_C_M2: float = (0.9493209875 - 0.18322252) * 40.17530551528304 * 3600.0
#: (x_n, y_p) at 100 % SOC (OCV 4.1 V), PyBaMM's SOC definition.
SOC_100: tuple[float, float] = (0.9493209875, 0.5125964131)
#: (x_n, y_p) at 0 % SOC (OCV 3.105 V).
SOC_0: tuple[float, float] = (0.18322252, 0.96102469)
#: (x_n, y_p) of the parameter set's default initial state (about 80 % SOC).
DEFAULT_STATE: tuple[float, float] = (0.8, 0.6)
#: Points per region and per particle of the reference mesh used for tests/data/pybamm.
REFERENCE_MESH: int = 50
#: PyBaMM's default mesh (points per region and per particle).
PYBAMM_DEFAULT_MESH: int = 20
#: Column order of :func:`run_profile` results and of the reference CSV files.
COLUMNS: tuple[str, ...] = (
    "t",
    "current",
    "voltage",
    "temperature",
    "ce_x0",
    "ce_xL",
    "eta_sr",
    "x_n_bulk",
)


@dataclass(frozen=True)
class ParameterSetSpec:
    """What the reference runs need to know about one PyBaMM parameter set.

    Stoichiometries follow PyBaMM's SOC definition: SOC s is the point
    ``theta_n = x_0 + s (x_100 - x_0)``, ``theta_p = y_0 - s (y_0 - y_100)`` between the 0 % and
    100 % points of ``pybamm.lithium_ion.get_min_max_stoichiometries(ParameterValues(name))``
    (ESOH at the set's "Open-circuit voltage at 0%/100% SOC [V]", with the cyclable lithium of
    its default initial particle concentrations). :func:`check_spec` re-derives them.

    Attributes
    ----------
    name
        battery_env's name of the set.
    pybamm_name
        ``pybamm.ParameterValues`` name.
    plate_area_m2
        Electrode height x width [m^2].
    one_c_a_m2
        "Nominal cell capacity [A.h]" / plate area [A/m^2].
    soc_0, soc_100
        (theta_n, theta_p) at 0 % and 100 % SOC.
    v_min, v_max
        "Lower/Upper voltage cut-off [V]" (the OCVs at 0 % and 100 % SOC).
    default_state
        (theta_n, theta_p) of the set's own initial concentrations.
    has_thermal
        Whether the set has the parameters of PyBaMM's lumped thermal model.
    diagnostics
        Record surface-stoichiometry and electrolyte extremes of every run (not done for
        marquis2019, whose stored summary predates them).
    """

    name: str
    pybamm_name: str
    plate_area_m2: float
    one_c_a_m2: float
    soc_0: tuple[float, float]
    soc_100: tuple[float, float]
    v_min: float
    v_max: float
    default_state: tuple[float, float]
    has_thermal: bool
    diagnostics: bool = True

    @property
    def soc_capacity_c_m2(self) -> float:
        """Charge between 0 % and 100 % SOC per plate area [C/m^2] (negative electrode).

        Uses the constants of :data:`SOC_CAPACITY_C_M2` for marquis2019 (its historical value)
        and (x_100 - x_0) c_max eps L F for the others (see :data:`_CAPACITY_C_M2`).
        """
        return _CAPACITY_C_M2[self.name]

    def soc_stoichiometries(self, soc: float) -> tuple[float, float]:
        """(theta_n, theta_p) at ``soc`` (a fraction) on the set's ESOH line."""
        (x0, y0), (x1, y1) = self.soc_0, self.soc_100
        return (x0 + soc * (x1 - x0), y0 - soc * (y0 - y1))


#: Charge between 0 % and 100 % SOC [C/m^2]; chen2020 and prada2013 from PyBaMM 26.10.1.1
#: ESOH, (x_100 - x_0) * c_max,n * eps_n * L_n * F (equal to the positive-electrode value).
_CAPACITY_C_M2: dict[str, float] = {
    "marquis2019": SOC_CAPACITY_C_M2,
    "chen2020": 180637.91600232283,
    "prada2013": 46069.019814478146,
}

#: The parameter sets with reference data (values from PyBaMM 26.10.1.1).
SETS: dict[str, ParameterSetSpec] = {
    "marquis2019": ParameterSetSpec(
        "marquis2019",
        "Marquis2019",
        PLATE_AREA_M2,
        ONE_C_A_M2,
        SOC_0,
        SOC_100,
        3.105,
        4.1,
        DEFAULT_STATE,
        True,
        diagnostics=False,
    ),
    # LG M50 (NMC811 / graphite-SiOx modelled as graphite), 5 A h, 0.065 m x 1.58 m.
    "chen2020": ParameterSetSpec(
        "chen2020",
        "Chen2020",
        0.065 * 1.58,
        5.0 / (0.065 * 1.58),
        (0.02634579027064577, 0.853974674630047),
        (0.9106180466524094, 0.2638452245913298),
        2.5,
        4.2,
        (29866.0 / 33133.0, 17038.0 / 63104.0),
        True,
    ),
    # A123 LFP / graphite (PyBaMM reuses Chen2020's LG M50 graphite), 2.3 A h, 0.6 m x 0.3 m.
    "prada2013": ParameterSetSpec(
        "prada2013",
        "Prada2013",
        0.6 * 0.3,
        2.3 / (0.6 * 0.3),
        (0.017617931791027226, 0.7035020209291313),
        (0.8100434952651947, 0.0037615921079256352),
        2.0,
        3.6,
        (24749.55 / 30555.0, 86.6628 / 22806.0),
        False,
    ),
}


def get_spec(param_set: str | ParameterSetSpec) -> ParameterSetSpec:
    """Return the :class:`ParameterSetSpec` of a set name (or the spec itself)."""
    if isinstance(param_set, ParameterSetSpec):
        return param_set
    try:
        return SETS[param_set]
    except KeyError:
        raise ValueError(f"param_set must be one of {sorted(SETS)}, got {param_set!r}") from None


def check_spec(spec: ParameterSetSpec, tol: float = 1e-8) -> dict[str, Any]:
    """Re-derive a spec's constants with the installed PyBaMM; raise if they moved.

    Parameters
    ----------
    spec
        The set to check.
    tol
        Largest accepted absolute (stoichiometries) or relative (areas, 1C, capacity) change.

    Returns
    -------
    dict
        The re-derived values (for metadata).
    """
    import pybamm

    params = pybamm.ParameterValues(spec.pybamm_name)
    x0, x100, y100, y0 = (float(v) for v in pybamm.lithium_ion.get_min_max_stoichiometries(params))
    area = params["Electrode height [m]"] * params["Electrode width [m]"]
    one_c = params["Nominal cell capacity [A.h]"] / area
    q_n = (
        (x100 - x0)
        * params["Maximum concentration in negative electrode [mol.m-3]"]
        * params["Negative electrode active material volume fraction"]
        * params["Negative electrode thickness [m]"]
        * pybamm.constants.F.value
    )
    derived = {
        "soc_0": (x0, y0),
        "soc_100": (x100, y100),
        "plate_area_m2": area,
        "one_c_a_m2": one_c,
        "soc_capacity_c_m2": q_n,
        "v_min": params["Lower voltage cut-off [V]"],
        "v_max": params["Upper voltage cut-off [V]"],
    }
    problems = []
    for key in ("soc_0", "soc_100"):
        if max(abs(a - b) for a, b in zip(derived[key], getattr(spec, key), strict=True)) > tol:
            problems.append(f"{key}: {derived[key]} vs {getattr(spec, key)}")
    for key in ("plate_area_m2", "one_c_a_m2", "soc_capacity_c_m2", "v_min", "v_max"):
        if not math.isclose(derived[key], getattr(spec, key), rel_tol=tol):
            problems.append(f"{key}: {derived[key]} vs {getattr(spec, key)}")
    if problems:
        raise RuntimeError(f"{spec.name}: PyBaMM {pybamm.__version__} differs: {problems}")
    return derived


_CURRENT_INPUT = "Current function [A]"
_CE_X0 = "Electrolyte concentration at x=0 [mol.m-3]"
_CE_XL = "Electrolyte concentration at x=L [mol.m-3]"
#: PyBaMM variable behind each output column (other than t and current).
PYBAMM_VARIABLES: dict[str, str] = {
    "voltage": "Voltage [V]",
    "temperature": "Volume-averaged cell temperature [K]",
    "ce_x0": _CE_X0,
    "ce_xL": _CE_XL,
    "eta_sr": "Negative electrode surface potential difference at separator interface [V]",
    "x_n_bulk": "Average negative particle stoichiometry",
}

#: PyBaMM variables whose extremes over every node and step are recorded per run (per-node
#: fields; only for sets with ``diagnostics``): they show which stoichiometry and electrolyte
#: ranges the material functions must cover.
DIAGNOSTIC_VARIABLES: dict[str, str] = {
    "x_n_surf": "Negative particle surface stoichiometry",
    "y_p_surf": "Positive particle surface stoichiometry",
    "c_e": "Electrolyte concentration [mol.m-3]",
}

StopCondition = Callable[[Mapping[str, float]], bool]


def mesh_points(mesh_pts: int | Mapping[str, int]) -> dict[str, int]:
    """Return PyBaMM ``var_pts`` for a mesh given as one number or per region.

    Parameters
    ----------
    mesh_pts
        Either one number of points used for every region (negative electrode, separator,
        positive electrode) and both particles, or a mapping with any of the keys ``x_n``,
        ``x_s``, ``x_p``, ``r_n``, ``r_p`` (missing keys take PyBaMM's default of 20).

    Returns
    -------
    dict
        ``{"x_n": ..., "x_s": ..., "x_p": ..., "r_n": ..., "r_p": ...}``.
    """
    keys = ("x_n", "x_s", "x_p", "r_n", "r_p")
    if isinstance(mesh_pts, Mapping):
        unknown = set(mesh_pts) - set(keys)
        if unknown:
            raise ValueError(f"unknown mesh keys {sorted(unknown)}; expected {keys}")
        return {k: int(mesh_pts.get(k, PYBAMM_DEFAULT_MESH)) for k in keys}
    return dict.fromkeys(keys, int(mesh_pts))


@dataclass
class PybammCell:
    """A built (parameterised and discretised) PyBaMM DFN ready for ``solver.step``.

    Attributes
    ----------
    model
        The discretised model (``pybamm.Simulation.built_model``).
    solver
        The ``pybamm.IDAKLUSolver`` the model is set up with.
    outputs
        CasADi function ``(t, y, p) -> [voltage, temperature, ce_x0, ce_xL, eta_sr, x_n_bulk]``.
    config
        The settings the cell was built with (for metadata).
    plate_area_m2
        Plate area that converts a current density to PyBaMM's current in A [m^2].
    diagnostics
        CasADi function ``(t, y, p) -> [x_n_surf (all x_n nodes), y_p_surf (all x_p nodes),
        c_e (all nodes)]`` or None (see :data:`DIAGNOSTIC_VARIABLES`).
    """

    model: pybamm.BaseModel
    solver: pybamm.IDAKLUSolver
    outputs: casadi.Function
    config: dict[str, Any] = field(default_factory=dict)
    plate_area_m2: float = PLATE_AREA_M2
    diagnostics: casadi.Function | None = None

    def step(
        self, solution: pybamm.Solution | None, current_a_m2: float, dt: float = 1.0
    ) -> pybamm.Solution:
        """Advance by ``dt`` seconds at a constant current density, like an environment step.

        Parameters
        ----------
        solution
            The solution returned by the previous step, or None to start from the initial state.
        current_a_m2
            Current density over the step [A/m^2], positive = discharge.
        dt
            Step length [s].

        Returns
        -------
        pybamm.Solution
            The solution of this step only (``save=False``).
        """
        inputs = {_CURRENT_INPUT: float(current_a_m2) * self.plate_area_m2}
        return self.solver.step(solution, self.model, dt, inputs=inputs, save=False)

    def observe(self, solution: pybamm.Solution, current_a_m2: float) -> dict[str, float]:
        """Return the output quantities at the end of ``solution``.

        Parameters
        ----------
        solution
            A solution returned by :meth:`step`.
        current_a_m2
            The current density of that step [A/m^2].

        Returns
        -------
        dict
            Values of :data:`PYBAMM_VARIABLES` keys plus ``t`` [s] and ``current`` [A/m^2].
        """
        values = self.outputs(solution.t[-1], solution.y[:, -1], current_a_m2 * self.plate_area_m2)
        row = {"t": float(solution.t[-1]), "current": float(current_a_m2)}
        row.update(zip(PYBAMM_VARIABLES, np.asarray(values, dtype=float).ravel(), strict=True))
        return row

    def extremes(self, solution: pybamm.Solution, current_a_m2: float) -> dict[str, float]:
        """Min and max of the :data:`DIAGNOSTIC_VARIABLES` at the end of ``solution``.

        Parameters
        ----------
        solution
            A solution returned by :meth:`step`.
        current_a_m2
            The current density of that step [A/m^2].

        Returns
        -------
        dict
            ``{"<key>_min": ..., "<key>_max": ...}`` per diagnostic (empty without them).
        """
        if self.diagnostics is None:
            return {}
        values = self.diagnostics(
            solution.t[-1], solution.y[:, -1], current_a_m2 * self.plate_area_m2
        )
        out: dict[str, float] = {}
        for key, value in zip(DIAGNOSTIC_VARIABLES, values, strict=True):
            arr = np.asarray(value, dtype=float).ravel()
            out[f"{key}_min"] = float(arr.min())
            out[f"{key}_max"] = float(arr.max())
        return out


def build_dfn(
    x_n: float = DEFAULT_STATE[0],
    y_p: float = DEFAULT_STATE[1],
    *,
    thermal: bool = False,
    mesh_pts: int | Mapping[str, int] = REFERENCE_MESH,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    keep_events: bool = False,
    parameter_updates: Mapping[str, Any] | None = None,
    param_set: str | ParameterSetSpec = "marquis2019",
) -> PybammCell:
    """Build PyBaMM's DFN with a parameter set of :data:`SETS` and an input current.

    Parameters
    ----------
    x_n, y_p
        Initial (uniform) stoichiometry of the negative and positive particles; they set
        "Initial concentration in negative/positive electrode [mol.m-3]" = stoichiometry x c_max.
        The electrolyte and the temperature start at the set's own initial values (marquis2019
        and chen2020: 1000 mol/m^3, 298.15 K; prada2013: 1200 mol/m^3, 298 K).
    thermal
        False: isothermal at the set's ambient temperature. True: ``{"thermal": "lumped"}``
        (only for sets with lumped thermal parameters).
    mesh_pts
        Points per region and per particle, see :func:`mesh_points`.
    rtol, atol
        ``pybamm.IDAKLUSolver`` tolerances.
    keep_events
        Keep PyBaMM's voltage cut-off events (3.105 V / 4.1 V). By default they are removed so
        that a run only stops on the caller's own condition, checked after each full step, as an
        environment does (and so that a 3C charge can continue past 4.1 V).
    parameter_updates
        Extra ``pybamm.ParameterValues`` entries to override.
    param_set
        Name of the set (a key of :data:`SETS`) or its spec. The default ``x_n``, ``y_p`` are
        marquis2019's default state; pass the stoichiometries for other sets.

    Returns
    -------
    PybammCell
        The built model with its solver and output function.
    """
    import casadi
    import pybamm

    spec = get_spec(param_set)
    if thermal and not spec.has_thermal:
        raise ValueError(f"{spec.name} has no lumped thermal parameters in PyBaMM")
    params = pybamm.ParameterValues(spec.pybamm_name)
    params.update(
        {
            _CURRENT_INPUT: "[input]",
            "Initial concentration in negative electrode [mol.m-3]": x_n
            * params["Maximum concentration in negative electrode [mol.m-3]"],
            "Initial concentration in positive electrode [mol.m-3]": y_p
            * params["Maximum concentration in positive electrode [mol.m-3]"],
        }
    )
    if parameter_updates:
        params.update(dict(parameter_updates))

    options = {"thermal": "lumped"} if thermal else {}
    model = pybamm.lithium_ion.DFN(options=options)
    model.variables[_CE_X0] = pybamm.boundary_value(
        model.variables["Negative electrolyte concentration [mol.m-3]"], "left"
    )
    model.variables[_CE_XL] = pybamm.boundary_value(
        model.variables["Positive electrolyte concentration [mol.m-3]"], "right"
    )
    if not keep_events:
        model.events = []

    var_pts = mesh_points(mesh_pts)
    solver = pybamm.IDAKLUSolver(rtol=rtol, atol=atol)
    sim = pybamm.Simulation(model, parameter_values=params, var_pts=var_pts, solver=solver)
    sim.build()
    built = sim.built_model

    t_sym = casadi.MX.sym("t")
    y_sym = casadi.MX.sym("y", built.len_rhs_and_alg)
    p_sym = casadi.MX.sym("p", 1)
    exprs = [
        built.get_processed_variable(name).to_casadi(t_sym, y_sym, inputs={_CURRENT_INPUT: p_sym})
        for name in PYBAMM_VARIABLES.values()
    ]
    outputs = casadi.Function("outputs", [t_sym, y_sym, p_sym], [casadi.vertcat(*exprs)])
    diagnostics = None
    if spec.diagnostics:
        diag = [
            built.get_processed_variable(name).to_casadi(
                t_sym, y_sym, inputs={_CURRENT_INPUT: p_sym}
            )
            for name in DIAGNOSTIC_VARIABLES.values()
        ]
        diagnostics = casadi.Function("diagnostics", [t_sym, y_sym, p_sym], diag)
    config = {
        "x_n0": x_n,
        "y_p0": y_p,
        "thermal": "lumped" if thermal else "isothermal",
        "var_pts": var_pts,
        "rtol": rtol,
        "atol": atol,
        "n_states": int(built.len_rhs_and_alg),
        "pybamm_version": pybamm.__version__,
    }
    if spec.name != "marquis2019":
        config["parameter_set"] = spec.pybamm_name
    return PybammCell(
        model=built,
        solver=solver,
        outputs=outputs,
        config=config,
        plate_area_m2=spec.plate_area_m2,
        diagnostics=diagnostics,
    )


@dataclass
class RunResult:
    """Per-step output of :func:`run_profile`.

    Attributes
    ----------
    data
        One array per name in :data:`COLUMNS` (one entry per completed 1 s step; row k is the
        state at the end of step k, ``current`` is the current held during that step).
    status
        ``"completed"``, ``"stopped: <reason>"`` or ``"solver failure at t=...: <message>"``.
    extremes
        Min/max of the cell's diagnostics over all nodes and completed steps (see
        :meth:`PybammCell.extremes`; empty without diagnostics).
    """

    data: dict[str, np.ndarray]
    status: str
    extremes: dict[str, float] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of completed steps."""
        return int(self.data["t"].size)


def voltage_below(v_min: float) -> StopCondition:
    """Stop condition: voltage < ``v_min`` [V]."""
    return lambda row: row["voltage"] < v_min


def voltage_above(v_max: float) -> StopCondition:
    """Stop condition: voltage > ``v_max`` [V]."""
    return lambda row: row["voltage"] > v_max


def ce_xl_below(c_min: float) -> StopCondition:
    """Stop condition: electrolyte concentration at x = L < ``c_min`` [mol/m^3]."""
    return lambda row: row["ce_xL"] < c_min


def ce_x0_below(c_min: float) -> StopCondition:
    """Stop condition: electrolyte concentration at x = 0 < ``c_min`` [mol/m^3]."""
    return lambda row: row["ce_x0"] < c_min


def run_profile(
    cell: PybammCell,
    profile: Sequence[float] | np.ndarray,
    *,
    dt: float = 1.0,
    stop: StopCondition | Mapping[str, StopCondition] | None = None,
) -> RunResult:
    """Step a piecewise-constant current profile with ``solver.step``, one call per interval.

    Parameters
    ----------
    cell
        A cell from :func:`build_dfn` (always restarted from its initial state).
    profile
        Current density per step [A/m^2], positive = discharge; entry k is held over
        ((k) dt, (k + 1) dt].
    dt
        Step length [s].
    stop
        Condition(s) evaluated on each step's output row (a dict with the :data:`COLUMNS`
        keys); the run ends after the first step for which one is true, and that step is
        included. A mapping names the conditions for the status string.

    Returns
    -------
    RunResult
        Arrays of the completed steps and how the run ended. A solver failure (exception, a
        truncated step or non-finite outputs) ends the run; the steps before it are returned.
    """
    import pybamm

    if stop is None:
        conditions: dict[str, StopCondition] = {}
    elif isinstance(stop, Mapping):
        conditions = dict(stop)
    else:
        conditions = {"condition": stop}

    rows: list[dict[str, float]] = []
    extremes: dict[str, float] = {}
    status = "completed"
    solution = None
    for k, current in enumerate(np.asarray(profile, dtype=float)):
        t_expected = (k + 1) * dt
        try:
            new = cell.step(solution, current, dt)
        except (pybamm.SolverError, RuntimeError, ValueError) as exc:
            status = f"solver failure at t={t_expected - dt:g} s: {exc}".splitlines()[0]
            break
        if new.termination != "final time" or not math.isclose(
            float(new.t[-1]), t_expected, rel_tol=0.0, abs_tol=1e-6 * dt
        ):
            status = (
                f"solver failure at t={t_expected - dt:g} s: step ended at "
                f"t={float(new.t[-1]):.6g} s ({new.termination})"
            )
            break
        row = cell.observe(new, current)
        if not all(math.isfinite(v) for v in row.values()):
            status = f"solver failure at t={t_expected - dt:g} s: non-finite output"
            break
        row["t"] = t_expected  # exact grid time (PyBaMM adds a nextafter shift per step)
        rows.append(row)
        for key, value in cell.extremes(new, current).items():
            pick = min if key.endswith("_min") else max
            extremes[key] = pick(extremes.get(key, value), value)
        solution = new
        hit = [name for name, cond in conditions.items() if cond(row)]
        if hit:
            status = f"stopped: {', '.join(hit)} at t={t_expected:g} s"
            break
    data = {c: np.array([r[c] for r in rows], dtype=float) for c in COLUMNS}
    return RunResult(data=data, status=status, extremes=extremes)


def time_steps(
    profile: Sequence[float] | np.ndarray,
    mesh_pts: int | Mapping[str, int],
    *,
    x_n: float = DEFAULT_STATE[0],
    y_p: float = DEFAULT_STATE[1],
    thermal: bool = False,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    dt: float = 1.0,
    n_warmup: int = 10,
    repeats: int = 1,
    param_set: str | ParameterSetSpec = "marquis2019",
) -> dict[str, Any]:
    """Wall-clock milliseconds per ``solver.step`` call over a current profile.

    The model is built and warmed up (``n_warmup`` steps, which also compile/set up the solver)
    and then restarted from its initial state; each timed call is exactly one environment step
    (``solver.step(previous, model, dt, inputs=..., save=False)``). Building, reading the outputs
    and Python bookkeeping are not timed.

    Parameters
    ----------
    profile
        Current density per step [A/m^2], positive = discharge.
    mesh_pts
        Points per region and per particle, see :func:`mesh_points`.
    x_n, y_p, thermal, rtol, atol
        As in :func:`build_dfn`.
    dt
        Step length [s].
    n_warmup
        Untimed steps taken before timing.
    repeats
        Number of timed passes over the profile (each restarts from the initial state).
    param_set
        As in :func:`build_dfn`.

    Returns
    -------
    dict
        ``ms_per_step`` (median), ``mean_ms``, ``p10_ms``, ``p90_ms``, ``min_ms``, ``max_ms``,
        ``n_steps`` (timed calls), ``ms`` (list of every call), ``failed`` (bool) and the cell
        configuration.
    """
    profile = np.asarray(profile, dtype=float)
    cell = build_dfn(
        x_n, y_p, thermal=thermal, mesh_pts=mesh_pts, rtol=rtol, atol=atol, param_set=param_set
    )
    solution = None
    for current in profile[: max(n_warmup, 0)]:
        solution = cell.step(solution, current, dt)

    ms: list[float] = []
    failed = False
    for _ in range(repeats):
        solution = None
        for current in profile:
            t0 = time.perf_counter()
            try:
                solution = cell.step(solution, current, dt)
            except Exception:  # a failure only ends the timing run
                failed = True
                break
            ms.append((time.perf_counter() - t0) * 1e3)
            if solution.termination != "final time":
                failed = True
                break
    arr = np.asarray(ms)
    return {
        "ms_per_step": float(np.median(arr)),
        "mean_ms": float(arr.mean()),
        "p10_ms": float(np.percentile(arr, 10)),
        "p90_ms": float(np.percentile(arr, 90)),
        "min_ms": float(arr.min()),
        "max_ms": float(arr.max()),
        "n_steps": int(arr.size),
        "failed": failed,
        "ms": arr.tolist(),
        **cell.config,
    }


#: Stoichiometry grid of the tabulated OCPs and particle diffusivities (step 5e-4).
MATERIAL_STO_GRID = np.linspace(0.0, 1.0, 2001)
#: Stoichiometry grid of functions of (stoichiometry, temperature) (step 2e-3).
MATERIAL_STO_GRID_2D = np.linspace(0.0, 1.0, 501)
#: Electrolyte-concentration grid of the tabulated electrolyte functions [mol/m^3].
MATERIAL_CE_GRID = np.linspace(0.0, 4000.0, 401)
#: Temperatures of the tabulated temperature-dependent functions [K].
MATERIAL_T_GRID = (263.15, 278.15, 298.0, 298.15, 318.15, 333.15)
#: Electrolyte concentrations and surface stoichiometries of the exchange-current table.
MATERIAL_J0_CE = (1.0, 100.0, 500.0, 1000.0, 1200.0, 2000.0, 3000.0)
MATERIAL_J0_STO = tuple(np.round(np.linspace(0.0, 1.0, 21), 10)) + (0.001, 0.999)

_MATERIAL_ARGUMENTS = {
    # PyBaMM input name prefix of a FunctionParameter -> grid kind
    "sto": "sto",
    "c_e": "c_e",
    "T": "T",
    "c_s_surf": "c_s_surf",
    "c_s_max": "c_s_max",
}


def _evaluate(function: Callable[..., Any], *args: np.ndarray) -> np.ndarray:
    """Evaluate a PyBaMM parameter function on numpy arrays through PyBaMM's expression tree."""
    import pybamm

    symbols = [pybamm.Vector(np.asarray(a, dtype=float).ravel()) for a in args]
    value = function(*symbols)
    if isinstance(value, pybamm.Symbol):
        value = value.evaluate()
    out = np.asarray(value, dtype=float).ravel()
    size = np.asarray(args[0]).size
    return np.broadcast_to(out, (size,)).copy() if out.size == 1 else out


def material_tables(param_set: str | ParameterSetSpec) -> dict[str, Any]:
    """Tabulate every function parameter of a set, plus its scalars, with PyBaMM itself.

    Each function of the set (``pybamm.ParameterValues`` entries that are callables) is
    evaluated exactly as the parameter set defines it (the raw function, through PyBaMM's
    expression tree: no clipping, no regularisation) on grids chosen by its argument names:
    ``sto`` on :data:`MATERIAL_STO_GRID`; ``(c_e, T)`` on :data:`MATERIAL_CE_GRID` x
    :data:`MATERIAL_T_GRID`; ``(sto, T)`` on :data:`MATERIAL_STO_GRID_2D` x temperatures;
    exchange-current densities ``(c_e, c_s_surf, c_s_max, T)`` on :data:`MATERIAL_J0_CE` x
    :data:`MATERIAL_J0_STO` (times the set's c_max) x temperatures. The OCP barrier that
    PyBaMM's DFN adds to every OCP, ``U_asymptotes(sto)``, is tabulated on the stoichiometry
    grid too (PyBaMM's model OCP is U_ref(clip(sto, 1e-10, 1 - 1e-10)) + (T - T_ref)
    dU/dT + U_asymptotes(sto)).

    Parameters
    ----------
    param_set
        Name of the set (a key of :data:`SETS`) or its spec.

    Returns
    -------
    dict
        ``{"scalars": {...}, "functions": {name: {"python_name", "arguments", "grids",
        "values"}}, "U_asymptotes": {...}, "pybamm_tolerances": {...}}`` (JSON-serialisable;
        values are flattened in C order over the listed grids).
    """
    import inspect

    import pybamm
    from pybamm.parameters.lithium_ion_parameters import U_asymptotes

    spec = get_spec(param_set)
    params = pybamm.ParameterValues(spec.pybamm_name)
    scalars: dict[str, Any] = {}
    functions: dict[str, Any] = {}
    for key in sorted(params.keys()):
        value = params[key]
        if not callable(value):
            scalars[key] = value if isinstance(value, str | list) else float(value)
            continue
        names = list(inspect.signature(value).parameters)
        if names == ["sto"]:
            grids = {"sto": MATERIAL_STO_GRID}
        elif names == ["c_e", "T"]:
            grids = {"T": np.array(MATERIAL_T_GRID), "c_e": MATERIAL_CE_GRID}
        elif names == ["sto", "T"]:
            grids = {"T": np.array(MATERIAL_T_GRID), "sto": MATERIAL_STO_GRID_2D}
        elif names == ["c_e", "c_s_surf", "c_s_max", "T"]:
            domain = "negative" if key.startswith("Negative") else "positive"
            c_max = float(params[f"Maximum concentration in {domain} electrode [mol.m-3]"])
            grids = {
                "T": np.array(MATERIAL_T_GRID),
                "c_e": np.array(MATERIAL_J0_CE),
                "c_s_surf": np.array(MATERIAL_J0_STO) * c_max,
                "c_s_max": np.array([c_max]),
            }
        else:
            raise ValueError(f"{spec.name}: no grid for function {key!r} of {names}")
        mesh = np.meshgrid(*grids.values(), indexing="ij")
        by_name = dict(zip(grids, mesh, strict=True))
        values = _evaluate(value, *(by_name[n] for n in names))
        functions[key] = {
            "python_name": value.__name__,
            "arguments": names,
            "grid_order": list(grids),
            "grids": {k: v.tolist() for k, v in grids.items()},
            "values": values.tolist(),
        }
    asym = _evaluate(U_asymptotes, MATERIAL_STO_GRID)
    return {
        "parameter_set": spec.pybamm_name,
        "pybamm_version": pybamm.__version__,
        "constants": {"F": pybamm.constants.F.value, "R": pybamm.constants.R.value},
        "scalars": scalars,
        "functions": functions,
        "U_asymptotes": {"sto": MATERIAL_STO_GRID.tolist(), "values": asym.tolist()},
        "pybamm_tolerances": dict(pybamm.settings.tolerances),
    }


def dynamic_profile(
    seed: int = 0,
    duration_s: int = 1200,
    *,
    soc0: float = 0.805,
    soc_bounds: tuple[float, float] = (0.25, 0.85),
    max_c_rate: float = 3.0,
    hold_s: tuple[int, int] = (5, 60),
    p_rest: float = 0.25,
    p_discharge: float = 0.7,
    one_c_a_m2: float = ONE_C_A_M2,
    soc_capacity_c_m2: float = SOC_CAPACITY_C_M2,
) -> np.ndarray:
    """Deterministic pseudo-random pulse/rest current profile on a 1 s grid.

    Segments hold a constant level for a random whole number of seconds in ``hold_s`` (equal
    consecutive levels, e.g. two rests, merge into one longer hold); a level is a rest (0) with
    probability ``p_rest``, otherwise a multiple of 0.5C with magnitude drawn uniformly from
    0.5C ... ``max_c_rate`` that discharges with probability ``p_discharge``. A level that would
    take the coulomb-counted SOC outside ``soc_bounds`` is reversed, or replaced by a rest.
    The defaults give the ``dynamic.csv`` reference profile: 1200 s, SOC 64-80.5 %, levels
    -3C ... +3C.

    Parameters
    ----------
    seed
        Seed of ``numpy.random.default_rng``.
    duration_s
        Length of the profile [s] (number of 1 s steps).
    soc0
        Initial SOC used for coulomb counting (x_n = 0.8 is about 80.5 %).
    soc_bounds
        SOC range the profile is kept within.
    max_c_rate
        Largest |current| in C.
    hold_s
        Shortest and longest hold [s].
    p_rest, p_discharge
        Probabilities of a rest segment and of a discharge (vs charge) level.
    one_c_a_m2, soc_capacity_c_m2
        1C [A/m^2] and the 0-100 % SOC charge [C/m^2] of the set (defaults: marquis2019; the
        same seed gives the same sequence of holds and C-rates for every set, up to the
        SOC-bound reversals).

    Returns
    -------
    numpy.ndarray
        Current density per second [A/m^2], positive = discharge.
    """
    rng = np.random.default_rng(seed)
    c_rates = np.arange(1, round(2 * max_c_rate) + 1) / 2.0  # 0.5C, 1C, ..., max_c_rate
    profile = np.zeros(duration_s)
    soc = soc0
    t = 0
    while t < duration_s:
        hold = int(min(rng.integers(hold_s[0], hold_s[1] + 1), duration_s - t))
        if rng.random() < p_rest:
            level = 0.0
        else:
            c_rate = float(rng.choice(c_rates))
            level = c_rate * one_c_a_m2 * (1.0 if rng.random() < p_discharge else -1.0)
        for candidate in (level, -level, 0.0):
            soc_end = soc - candidate * hold / soc_capacity_c_m2
            if soc_bounds[0] <= soc_end <= soc_bounds[1]:
                level = candidate
                break
        profile[t : t + hold] = level
        soc -= level * hold / soc_capacity_c_m2
        t += hold
    return profile


def load_profile_csv(path: str | Path, column: str = "current") -> np.ndarray:
    """Read a current profile [A/m^2] from a CSV file with a header line.

    Parameters
    ----------
    path
        CSV file, e.g. ``tests/data/pybamm/dynamic.csv``.
    column
        Name of the current column.

    Returns
    -------
    numpy.ndarray
        The column as floats.
    """
    data = np.genfromtxt(path, delimiter=",", names=True)
    return np.asarray(data[column], dtype=float)


def _main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    timing = sub.add_parser("time", help="ms per solver.step over a profile; prints JSON")
    timing.add_argument("--mesh", type=int, default=PYBAMM_DEFAULT_MESH)
    timing.add_argument(
        "--profile", default="dynamic", help="'dynamic' (built-in) or a CSV file with 'current'"
    )
    timing.add_argument("--rtol", type=float, default=1e-8)
    timing.add_argument("--atol", type=float, default=1e-8)
    timing.add_argument("--thermal", action="store_true")
    timing.add_argument("--repeats", type=int, default=1)
    timing.add_argument("--all-ms", action="store_true", help="include every call's time")
    args = parser.parse_args(argv)

    if args.command == "time":
        profile = dynamic_profile() if args.profile == "dynamic" else load_profile_csv(args.profile)
        result = time_steps(
            profile,
            args.mesh,
            thermal=args.thermal,
            rtol=args.rtol,
            atol=args.atol,
            repeats=args.repeats,
        )
        if not args.all_ms:
            result.pop("ms")
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    _main()
