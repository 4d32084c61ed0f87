"""PyBaMM helpers: reference DFN runs and ``solver.step`` timing for the marquis2019 cell.

PyBaMM is a validation tool only and never a dependency of ``battery_env``. Install it in a
separate virtual environment and run this module (or scripts that import it) there::

    python3 -m venv /work/pybamm-venv && /work/pybamm-venv/bin/pip install pybamm
    /work/pybamm-venv/bin/python scripts/pybamm_common.py time --mesh 20 \\
        --profile tests/data/pybamm/dynamic.csv

``pybamm`` is imported lazily inside the functions that need it, so the constants and the
profile helpers (:func:`dynamic_profile`, :func:`load_profile_csv`) also import without it.

Conventions (those of ``battery_env``): current is a density in A/m^2 of plate area, positive
= discharge (PyBaMM's "Current function [A]" is in A with the same sign, so it is the density
times :data:`PLATE_AREA_M2`); x runs from the negative current collector (x = 0) to the
positive one (x = L = 225 um), with the negative-electrode/separator interface at x = L_n =
100 um.

Output quantities of :func:`run_profile` (one value per 1 s step, at the end of the step):

``voltage``
    "Voltage [V]" (terminal voltage; no contact resistance in this set).
``temperature``
    "Volume-averaged cell temperature [K]" (298.15 K throughout in the isothermal model).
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
    """

    model: pybamm.BaseModel
    solver: pybamm.IDAKLUSolver
    outputs: casadi.Function
    config: dict[str, Any] = field(default_factory=dict)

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
        inputs = {_CURRENT_INPUT: float(current_a_m2) * PLATE_AREA_M2}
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
        values = self.outputs(solution.t[-1], solution.y[:, -1], current_a_m2 * PLATE_AREA_M2)
        row = {"t": float(solution.t[-1]), "current": float(current_a_m2)}
        row.update(zip(PYBAMM_VARIABLES, np.asarray(values, dtype=float).ravel(), strict=True))
        return row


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
) -> PybammCell:
    """Build PyBaMM's DFN with the Marquis2019 set and an input current.

    Parameters
    ----------
    x_n, y_p
        Initial (uniform) stoichiometry of the negative and positive particles; they set
        "Initial concentration in negative/positive electrode [mol.m-3]" = stoichiometry x c_max.
        The electrolyte starts at 1000 mol/m^3 and the cell at 298.15 K.
    thermal
        False: isothermal at 298.15 K. True: ``{"thermal": "lumped"}`` (ambient 298.15 K).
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

    Returns
    -------
    PybammCell
        The built model with its solver and output function.
    """
    import casadi
    import pybamm

    params = pybamm.ParameterValues("Marquis2019")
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
    return PybammCell(model=built, solver=solver, outputs=outputs, config=config)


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
    """

    data: dict[str, np.ndarray]
    status: str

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
        solution = new
        hit = [name for name, cond in conditions.items() if cond(row)]
        if hit:
            status = f"stopped: {', '.join(hit)} at t={t_expected:g} s"
            break
    data = {c: np.array([r[c] for r in rows], dtype=float) for c in COLUMNS}
    return RunResult(data=data, status=status)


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

    Returns
    -------
    dict
        ``ms_per_step`` (median), ``mean_ms``, ``p10_ms``, ``p90_ms``, ``min_ms``, ``max_ms``,
        ``n_steps`` (timed calls), ``ms`` (list of every call), ``failed`` (bool) and the cell
        configuration.
    """
    profile = np.asarray(profile, dtype=float)
    cell = build_dfn(x_n, y_p, thermal=thermal, mesh_pts=mesh_pts, rtol=rtol, atol=atol)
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
        Largest |current| in C (1C = 24 A/m^2).
    hold_s
        Shortest and longest hold [s].
    p_rest, p_discharge
        Probabilities of a rest segment and of a discharge (vs charge) level.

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
            level = c_rate * ONE_C_A_M2 * (1.0 if rng.random() < p_discharge else -1.0)
        for candidate in (level, -level, 0.0):
            soc_end = soc - candidate * hold / SOC_CAPACITY_C_M2
            if soc_bounds[0] <= soc_end <= soc_bounds[1]:
                level = candidate
                break
        profile[t : t + hold] = level
        soc -= level * hold / SOC_CAPACITY_C_M2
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
