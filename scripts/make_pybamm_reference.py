"""Generate the PyBaMM reference data in tests/data/pybamm (run in the PyBaMM venv only).

Usage (from the repository root; PyBaMM is never a dependency of battery_env)::

    python3 -m venv /work/pybamm-venv && /work/pybamm-venv/bin/pip install pybamm
    /work/pybamm-venv/bin/python scripts/make_pybamm_reference.py --check-mesh
    /work/pybamm-venv/bin/python scripts/make_pybamm_reference.py --set chen2020
    /work/pybamm-venv/bin/python scripts/make_pybamm_reference.py --set chen2020 --check-mesh-only

Made with PyBaMM 26.10.1.1 (``pybamm.lithium_ion.DFN``, ``ParameterValues("Marquis2019")``,
``"Chen2020"`` or ``"Prada2013"``), ``IDAKLUSolver(rtol=1e-8, atol=1e-8)``, a uniform mesh of
50 points in each of the negative electrode, separator and positive electrode and 50 radial
points in each particle, stepped with ``solver.step`` once per 1 s of a piecewise-constant
current, as an environment would (see scripts/pybamm_common.py for how every column is
obtained).

``--set marquis2019`` (the default) writes to tests/data/pybamm: 1C discharge and charge, 3C
charge, 7C discharge, a dynamic profile and two lumped-thermal cases. ``--set chen2020`` and
``--set prada2013`` write to tests/data/pybamm/<set>/: 1C discharge from 100 % SOC to the
set's lower cut-off, 1C and 3C charge from 10 % to 80 % SOC (the 3C one stops earlier at the
upper cut-off or when c_e(x = 0) < 20 mol/m^3), the dynamic profile scaled to the set's 1C
from 80 % SOC and, for chen2020, a lumped-thermal 2C discharge (prada2013 has no thermal
parameters in PyBaMM), plus ``materials.json`` (every function parameter tabulated by PyBaMM,
every scalar). SOC is PyBaMM's ESOH definition (see ``pybamm_common.ParameterSetSpec``).

Writes one CSV per case (header line of column names, 6-7 significant digits; every 1 s step
for cases up to 1500 s, every 5 s plus the final step beyond), ``summary.json`` (plating-onset
and electrolyte-depletion times, mesh, tolerances, PyBaMM version, mesh-convergence check; for
the new sets also stoichiometries, 1C, SOC definition, all scalar parameters and the ranges of
surface stoichiometry and c_e each run visits) and ``README.md`` describing the cases and
columns. ``--check-mesh`` repeats the set's mesh-check cases (marquis2019: 1C discharge, 3C
charge, 7C discharge; the others: 1C discharge, 1C and 3C charge, dynamic) on a mesh twice as
fine and records the differences; ``--check-mesh-only [CASE ...]`` does only that, against the
stored CSV files (at their rows); ``--cases NAME ...`` reruns only those cases (updating their
entries in summary.json); ``--readme-only`` rewrites README.md from summary.json;
``--materials-only`` writes only materials.json. A full marquis2019 run with ``--check-mesh``
takes about 45 min on 2 cores (the lumped-thermal cases step about 10x slower than the
isothermal ones); see the per-set summary.json (``seconds``) for the others.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pybamm_common import (  # noqa: E402 - path set up above
    COLUMNS,
    DEFAULT_STATE,
    ONE_C_A_M2,
    REFERENCE_MESH,
    SETS,
    SOC_0,
    SOC_100,
    ParameterSetSpec,
    RunResult,
    StopCondition,
    build_dfn,
    ce_x0_below,
    ce_xl_below,
    check_spec,
    dynamic_profile,
    material_tables,
    run_profile,
    voltage_above,
    voltage_below,
)

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "tests" / "data" / "pybamm"
RTOL = ATOL = 1e-8
#: Cases up to this many steps are stored every 1 s, longer ones every 5 s (+ the last step).
FULL_RESOLUTION_MAX_S = 1500
COARSE_EVERY_S = 5
#: Threshold of c_e(x = L) that defines the 7C depletion time [mol/m^3].
DEPLETION_CE = 150.0
#: Columns written with 7 significant digits (the others get 6).
PRECISE_COLUMNS = ("voltage", "temperature")


@dataclass
class Case:
    """One reference case.

    Attributes
    ----------
    name
        File stem.
    description
        One-line description for README.md.
    profile
        Current density per 1 s step [A/m^2], positive = discharge (the maximum length).
    x_n, y_p
        Initial stoichiometries.
    thermal
        Lumped thermal model instead of isothermal.
    stop
        Named stop conditions checked after every step.
    metrics
        Derived quantities recorded in summary.json: ``"plating"`` (onset of eta_sr < 0,
        minimum eta_sr, time below 0), ``"depletion"`` (c_e(x=L) below :data:`DEPLETION_CE`).
    soc0
        Initial SOC (None when the case starts from a state given only by stoichiometries).
    """

    name: str
    description: str
    profile: np.ndarray
    x_n: float
    y_p: float
    thermal: bool = False
    stop: Mapping[str, StopCondition] = field(default_factory=dict)
    metrics: tuple[str, ...] = ()
    soc0: float | None = None

    def current_sign(self) -> int:
        """-1 if the profile has any charging step (current < 0), else +1."""
        return -1 if np.any(self.profile < 0) else 1


#: Cases whose 2x-mesh check ``--check-mesh`` runs, per set.
MESH_CHECK_CASES: dict[str, tuple[str, ...]] = {
    "marquis2019": ("cc_discharge_1C", "cc_charge_3C", "cc_discharge_7C"),
    "chen2020": ("cc_discharge_1C", "cc_charge_1C", "cc_charge_3C", "dynamic"),
    "prada2013": ("cc_discharge_1C", "cc_charge_1C", "cc_charge_3C", "dynamic"),
}
#: SOC window of the new sets' charge cases.
CHARGE_SOC = (0.1, 0.8)
#: Electrolyte concentration at x = 0 that ends the new sets' 3C charge [mol/m^3].
CHARGE_CE_MIN = 20.0
#: Initial SOC of the new sets' dynamic profile.
DYNAMIC_SOC0 = 0.8


def cases(param_set: str = "marquis2019") -> list[Case]:
    """Return the reference cases of a parameter set (marquis2019: 1C = 24 A/m^2)."""
    if param_set != "marquis2019":
        return _new_set_cases(SETS[param_set])
    dyn = dynamic_profile()
    return [
        Case(
            "cc_discharge_1C",
            "+24 A/m^2 (1C) from 100 % SOC until V < 3.105 V; isothermal 298.15 K",
            np.full(6000, ONE_C_A_M2),
            *SOC_100,
            stop={"V < 3.105 V": voltage_below(3.105)},
        ),
        Case(
            "cc_charge_1C",
            "-24 A/m^2 (1C charge) from 0 % SOC until V > 4.1 V; isothermal",
            np.full(6000, -ONE_C_A_M2),
            *SOC_0,
            stop={"V > 4.1 V": voltage_above(4.1)},
        ),
        Case(
            "cc_charge_3C",
            "-72 A/m^2 (3C charge) from 0 % SOC until V > 4.3 V (beyond the 4.1 V cut-off, so "
            "that eta_sr stays below 0 for about 30 s); isothermal",
            np.full(2500, -3 * ONE_C_A_M2),
            *SOC_0,
            stop={"V > 4.3 V": voltage_above(4.3)},
            metrics=("plating",),
        ),
        Case(
            "cc_discharge_7C",
            "+168 A/m^2 (7C) from the default state (x_n = 0.8, y_p = 0.6) until "
            "c_e(x=L) < 5 mol/m^3; isothermal",
            np.full(2000, 7 * ONE_C_A_M2),
            *DEFAULT_STATE,
            stop={"c_e(x=L) < 5 mol/m^3": ce_xl_below(5.0)},
            metrics=("depletion",),
        ),
        Case(
            "dynamic",
            "seeded pulse/rest profile (pybamm_common.dynamic_profile(), seed 0, 1200 s, "
            "-3C ... +3C, holds 5-60 s, SOC 64-80.5 %) from x_n = 0.8, y_p = 0.6; isothermal",
            dyn,
            *DEFAULT_STATE,
        ),
        Case(
            "thermal_discharge_2C",
            "+48 A/m^2 (2C) from 100 % SOC until V < 3.105 V; lumped thermal model, "
            "ambient and initial 298.15 K",
            np.full(4000, 2 * ONE_C_A_M2),
            *SOC_100,
            thermal=True,
            stop={"V < 3.105 V": voltage_below(3.105)},
        ),
        Case(
            "thermal_dynamic",
            "the dynamic profile from x_n = 0.8, y_p = 0.6 with the lumped thermal model",
            dyn,
            *DEFAULT_STATE,
            thermal=True,
        ),
    ]


def _charge_steps(spec: ParameterSetSpec, c_rate: float) -> int:
    """Whole 1 s steps at ``c_rate`` that take the cell from 10 % to (just past) 80 % SOC."""
    return int(
        math.ceil(
            (CHARGE_SOC[1] - CHARGE_SOC[0]) * spec.soc_capacity_c_m2 / (c_rate * spec.one_c_a_m2)
            - 1e-9
        )
    )


def _new_set_cases(spec: ParameterSetSpec) -> list[Case]:
    """The reference cases of chen2020 and prada2013 (see README_SET_TEMPLATE)."""
    one_c = spec.one_c_a_m2
    t_amb = "298 K" if spec.name == "prada2013" else "298.15 K"
    full = spec.soc_stoichiometries(1.0)
    low = spec.soc_stoichiometries(CHARGE_SOC[0])
    v_lo = f"V < {spec.v_min:g} V"
    out = [
        Case(
            "cc_discharge_1C",
            f"+{one_c:.6g} A/m^2 (1C) from 100 % SOC until {v_lo}; isothermal {t_amb}",
            np.full(6000, one_c),
            *full,
            stop={v_lo: voltage_below(spec.v_min)},
            soc0=1.0,
        ),
    ]
    for c_rate in (1, 3):
        n = _charge_steps(spec, c_rate)
        soc_end = CHARGE_SOC[0] + n * c_rate * one_c / spec.soc_capacity_c_m2
        stop: dict[str, StopCondition] = {}
        limit = ""
        if c_rate == 3:
            # a CC phase: stop at the upper cut-off, or where the electrolyte at x = 0 runs out
            # (PyBaMM evaluates D_e, kappa_e at max(c_e, 10 mol/m^3) below that)
            stop = {
                f"V > {spec.v_max:g} V": voltage_above(spec.v_max),
                f"c_e(x=0) < {CHARGE_CE_MIN:g} mol/m^3": ce_x0_below(CHARGE_CE_MIN),
            }
            limit = f" or until {' or '.join(stop)}"
        out.append(
            Case(
                f"cc_charge_{c_rate}C",
                f"-{c_rate * one_c:.6g} A/m^2 ({c_rate}C charge) from 10 % SOC for {n} s (to "
                f"{100 * soc_end:.2f} % SOC by coulomb counting){limit}"
                f"{'' if limit else ' (no voltage cut-off)'}; isothermal",
                np.full(n, -c_rate * one_c),
                *low,
                stop=stop,
                metrics=("plating",),
                soc0=CHARGE_SOC[0],
            )
        )
    dyn = dynamic_profile(
        soc0=DYNAMIC_SOC0, one_c_a_m2=one_c, soc_capacity_c_m2=spec.soc_capacity_c_m2
    )
    out.append(
        Case(
            "dynamic",
            "seeded pulse/rest profile (pybamm_common.dynamic_profile(seed 0, soc0=0.8, "
            f"one_c_a_m2={one_c:.6g}, soc_capacity_c_m2={spec.soc_capacity_c_m2:.6g}), 1200 s, "
            "-3C ... +3C, holds 5-60 s, SOC 25-85 % by coulomb counting) from 80 % SOC; "
            "isothermal",
            dyn,
            *spec.soc_stoichiometries(DYNAMIC_SOC0),
            metrics=("plating",),
            soc0=DYNAMIC_SOC0,
        )
    )
    if spec.has_thermal:
        out.append(
            Case(
                "thermal_discharge_2C",
                f"+{2 * one_c:.6g} A/m^2 (2C) from 100 % SOC until {v_lo}; PyBaMM lumped "
                "thermal model with the set's own thermal parameters, ambient and initial "
                "298.15 K",
                np.full(4000, 2 * one_c),
                *full,
                thermal=True,
                stop={v_lo: voltage_below(spec.v_min)},
                soc0=1.0,
            )
        )
    return out


def first_crossing_below(t: np.ndarray, f: np.ndarray, level: float) -> float | None:
    """Time at which ``f`` first falls below ``level``, linearly interpolated.

    Parameters
    ----------
    t, f
        Sample times and values.
    level
        Threshold.

    Returns
    -------
    float or None
        Interpolated crossing time, ``t[0]`` if already below there, None if never below.
    """
    below = np.flatnonzero(f < level)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - f[i - 1]) * (t[i] - t[i - 1]) / (f[i] - f[i - 1]))


def write_csv(path: Path, result: RunResult) -> int:
    """Write a run to CSV (subsampled for long runs); return the number of data rows."""
    data = result.data
    t = data["t"]
    if t.size and t[-1] > FULL_RESOLUTION_MAX_S:
        keep = np.flatnonzero(np.isclose(np.mod(t, COARSE_EVERY_S), 0.0))
        if keep.size == 0 or keep[-1] != t.size - 1:
            keep = np.append(keep, t.size - 1)
    else:
        keep = np.arange(t.size)
    formats = {c: "%.7g" if c in PRECISE_COLUMNS else "%.6g" for c in COLUMNS}
    formats["t"] = "%d"
    with path.open("w") as fh:
        fh.write(",".join(COLUMNS) + "\n")
        for k in keep:
            fh.write(",".join(formats[c] % data[c][k] for c in COLUMNS) + "\n")
    return int(keep.size)


def run_case(
    case: Case, mesh_pts: int, param_set: str = "marquis2019"
) -> tuple[RunResult, dict[str, Any], float]:
    """Build the cell for ``case`` and run it; return the result, the cell config, seconds."""
    t0 = time.perf_counter()
    cell = build_dfn(
        case.x_n,
        case.y_p,
        thermal=case.thermal,
        mesh_pts=mesh_pts,
        rtol=RTOL,
        atol=ATOL,
        param_set=param_set,
    )
    result = run_profile(cell, case.profile, stop=case.stop)
    return result, cell.config, time.perf_counter() - t0


def case_metrics(case: Case, result: RunResult) -> dict[str, float | None]:
    """Derived quantities of a case (see :attr:`Case.metrics`)."""
    d = result.data
    metrics: dict[str, float | None] = {}
    if "plating" in case.metrics:
        metrics["plating_onset_s"] = first_crossing_below(d["t"], d["eta_sr"], 0.0)
        metrics["eta_sr_min_V"] = float(d["eta_sr"].min())
        if case.soc0 is not None:  # (not recorded in marquis2019's summary)
            metrics["eta_sr_min_t_s"] = float(d["t"][int(d["eta_sr"].argmin())])
            metrics["time_below_zero_s"] = float(np.count_nonzero(d["eta_sr"] < 0.0))
    if "depletion" in case.metrics:
        metrics["depletion_time_s"] = first_crossing_below(d["t"], d["ce_xL"], DEPLETION_CE)
    return metrics


def read_csv(path: Path) -> RunResult:
    """Read a stored case back (its rows only: every 5 s for long cases)."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return RunResult(data={c: np.asarray(data[c], dtype=float) for c in COLUMNS}, status="")


def mesh_check(
    ref: dict[str, RunResult],
    mesh_pts: int,
    param_set: str = "marquis2019",
    out: Path | None = None,
    names: list[str] | None = None,
) -> dict[str, Any]:
    """Repeat cases on a mesh twice as fine and compare with the reference runs.

    The reference of a case is its run in ``ref`` or, when it was not run now, its stored CSV
    in ``out`` (compared at the stored rows). ``names`` defaults to
    :data:`MESH_CHECK_CASES` of the set.
    """
    fine = 2 * mesh_pts
    report: dict[str, Any] = {"reference_mesh": mesh_pts, "fine_mesh": fine}
    names = list(names or MESH_CHECK_CASES[param_set])
    for case in cases(param_set):
        if case.name not in names:
            continue
        if case.name in ref:
            reference = ref[case.name]
        elif out is not None and (out / f"{case.name}.csv").exists():
            reference = read_csv(out / f"{case.name}.csv")
        else:
            continue
        print(f"mesh check: {case.name} at {fine} points ...", flush=True)
        result, _, seconds = run_case(case, fine, param_set)
        a, b = reference.data, result.data
        # compare at the reference's rows that the fine run reached
        t_b = b["t"]
        rows = np.flatnonzero(a["t"] <= t_b[-1]) if t_b.size else np.array([], dtype=int)
        idx = np.searchsorted(t_b, a["t"][rows])
        dv = np.abs(a["voltage"][rows] - b["voltage"][idx]) * 1e3
        de = np.abs(a["eta_sr"][rows] - b["eta_sr"][idx]) * 1e3
        t_rows = a["t"][rows]
        entry: dict[str, Any] = {
            "status_fine": result.status,
            "max_abs_dV_mV": float(dv.max()),
            "rms_dV_mV": float(np.sqrt(np.mean(dv**2))),
            "t_of_max_dV_s": float(t_rows[int(dv.argmax())]),
            "end_time_s": [float(a["t"][-1]), float(b["t"][-1])],
            "seconds": round(seconds, 1),
        }
        late = t_rows >= 10.0
        entry["max_abs_dV_mV_after_10s"] = float(dv[late].max())
        if param_set != "marquis2019":
            entry["compared_rows"] = int(rows.size)
            entry["max_abs_d_eta_sr_mV"] = float(de.max())
            entry["max_abs_d_eta_sr_mV_after_10s"] = float(de[late].max())
            dt_ = np.abs(a["temperature"][rows] - b["temperature"][idx])
            entry["max_abs_dT_K"] = float(dt_.max())
        if case.name in ref:
            ref_metrics = case_metrics(case, ref[case.name])
        else:  # from the stored summary.json, if any
            stored = {}
            if out is not None and (out / "summary.json").exists():
                stored = json.loads((out / "summary.json").read_text())["cases"].get(case.name, {})
            ref_metrics = {k: stored.get(k) for k in case_metrics(case, result)}
        for key, value in case_metrics(case, result).items():
            entry[f"{key}_fine"] = value
            entry[f"{key}_reference"] = ref_metrics[key]
        report[case.name] = entry
    return report


README_TEMPLATE = """# PyBaMM reference data (marquis2019)

Generated by `scripts/make_pybamm_reference.py` (run it in a separate PyBaMM virtualenv;
PyBaMM is not a dependency of battery_env) with PyBaMM {version}: `pybamm.lithium_ion.DFN`,
`ParameterValues("Marquis2019")`, `IDAKLUSolver(rtol={rtol:g}, atol={atol:g})`, uniform mesh of
{mesh} points in each of the negative electrode, separator and positive electrode and {mesh}
radial points per particle. PyBaMM's voltage cut-off events are removed; each run is stepped
with `solver.step(..., dt=1 s, save=False)` and stops after the first step at which its stop
condition holds (that step is the last row). 1C = 24 A/m^2 of plate area (0.028359 m^2).

## Columns
Row k is the state at the end of the k-th 1 s step, t = k s (there is no t = 0 row; the
initial state is at rest with uniform concentrations, c_e = 1000 mol/m^3, T = 298.15 K).

| column | unit | meaning |
|---|---|---|
| t | s | end of the step |
| current | A/m^2 | current density held over (t - 1, t], positive = discharge (replay this) |
| voltage | V | terminal voltage |
| temperature | K | volume-averaged cell temperature (298.15 in isothermal cases) |
| ce_x0 | mol/m^3 | electrolyte concentration at x = 0 (negative collector) |
| ce_xL | mol/m^3 | electrolyte concentration at x = L = 225 um (positive collector) |
| eta_sr | V | phi_s - phi_e at x = L_n = 100 um (negative electrode/separator interface) |
| x_n_bulk | - | volume-averaged negative-particle stoichiometry |

Boundary values are PyBaMM's `boundary_value` (finite-volume linear extrapolation from the two
nodes nearest the boundary, 1.5 f_1 - 0.5 f_2 on the uniform mesh). ce_x0 and ce_xL extrapolate
the electrolyte concentration of the negative and positive electrode regions; eta_sr is PyBaMM's
"Negative electrode surface potential difference at separator interface [V]", the same
extrapolation of phi_s - phi_e from the two negative-electrode nodes next to x = L_n (only
negative-side values). It is the lithium-plating overpotential (0 V plating OCP, no film).

Files with more than {full} steps are stored every {every} s plus their last step; the others
every 1 s. Values have 7 (voltage, temperature) or 6 significant digits.

## Cases
| file | rows | end | description |
|---|---|---|---|
{case_rows}

## Derived times (see summary.json)
- Plating onset, cc_charge_3C: first time eta_sr < 0, linearly interpolated between the 1 s
  rows: **{onset} s**.
- Electrolyte depletion, cc_discharge_7C: first time c_e(x = L) < {dep_ce:g} mol/m^3, linearly
  interpolated: **{depletion} s**.

## PyBaMM details that matter when comparing
- Only the thermal cases depend on temperature: there, PyBaMM's OCPs are U_ref(sto) +
  (T - 298.15 K) dU/dT(sto) (besides the reversible heat), and the lumped heat balance uses the
  parameter "Cell volume [m3]" = 7.8e-6 (0.016 % more than plate area x 275 um).
- PyBaMM adds an OCP barrier term (`U_asymptotes`, 1 mV at sto = 0.001 or 0.999; at most
  0.33 mV in these runs, at the end of cc_charge_3C) and regularises near depletion (kappa and
  D_e at max(c_e, 10 mol/m^3)): the end of cc_discharge_7C, below about 10 mol/m^3 at x = L,
  reflects that.
- cc_charge_3C: plating starts when the graphite surface next to the separator is nearly
  full (max surface stoichiometry 0.9970 at 1395 s, 0.9988 at 1420 s: j0 ~ (c_max - c_s)^0.5
  becomes small). The run stops at 4.3 V because beyond it PyBaMM's `U_asymptotes` term grows
  (0.3 mV at 1420 s, 2.5 mV at 1430 s, 53 mV at 1465 s / 4.4 V) and would dominate eta_sr.

## Mesh convergence
{mesh_text}

The largest differences are in the first seconds after a current step from rest, when the
particle-surface diffusion layer (sqrt(D_s t), about 0.2 um after 1 s) is thinner than a
radial cell (0.2 um at 50 points); they come from the particle mesh. A separate check (not
repeated by the script) with 200 radial points and the same 50-point x mesh: cc_charge_3C
(from 0 % SOC, where both OCPs are steep) differs by 9.2 / 2.6 / 1.2 / 0.2 mV at t = 1 / 5 /
10 / 30 s, and dynamic.csv by at most 0.45 mV (RMS 0.06 mV; doubling the x mesh instead
changes it by at most 0.30 mV).
{other_sets}"""


def mesh_text(check: dict[str, Any] | None) -> str:
    """Human-readable mesh-check summary for README.md."""
    if not check:
        return "Not run (use `--check-mesh`)."
    lines = [
        f"Re-running on {check['fine_mesh']} points per region and per particle "
        f"(twice the {check['reference_mesh']}-point reference):"
    ]
    for name, e in check.items():
        if not isinstance(e, dict):
            continue
        text = (
            f"- {name}: max |dV| = {e['max_abs_dV_mV']:.3f} mV (at t = {e['t_of_max_dV_s']:g} s;"
            f" {e['max_abs_dV_mV_after_10s']:.3f} mV after 10 s), RMS {e['rms_dV_mV']:.3f} mV"
        )
        if "max_abs_d_eta_sr_mV" in e:
            text += (
                f"; max |d eta_sr| = {e['max_abs_d_eta_sr_mV']:.3f} mV "
                f"({e['max_abs_d_eta_sr_mV_after_10s']:.3f} mV after 10 s)"
            )
        for key in ("plating_onset_s", "depletion_time_s"):
            ref_v, fine_v = e.get(f"{key}_reference"), e.get(f"{key}_fine")
            if ref_v is not None and fine_v is not None:
                text += f"; {key} {ref_v:.2f} vs {fine_v:.2f} s"
            elif f"{key}_fine" in e:
                text += f"; {key} {ref_v} vs {fine_v}"
        if e.get("compared_rows"):
            text += f" ({e['compared_rows']} stored rows compared; {e['seconds']:g} s to run)"
        lines.append(text + ".")
    return "\n".join(lines)


def other_sets_text(out: Path) -> str:
    """README.md section pointing to the per-set folders (chen2020/, prada2013/) under ``out``."""
    lines = []
    for name in SETS:
        path = out / name / "summary.json"
        if name == "marquis2019" or not path.exists():
            continue
        summ = json.loads(path.read_text())
        onsets = ", ".join(
            f"{case} {e['plating_onset_s']:.2f} s"
            for case, e in summ["cases"].items()
            if e.get("plating_onset_s") is not None
        )
        lines.append(
            f"- [`{name}/`]({name}/README.md): PyBaMM `{summ['parameter_set']}`, "
            f"1C = {summ['one_c_A_m2']:.6g} A/m^2, {len(summ['cases'])} cases "
            f"({', '.join(summ['cases'])}) and `materials.json`; plating onset "
            f"(first eta_sr < 0): {onsets or 'none'}."
        )
    if (out / "materials.json").exists():
        lines.append(
            "- `materials.json` in this folder: Marquis2019's function parameters and scalars "
            "tabulated the same way (`--materials-only`; see chen2020/README.md)."
        )
    if not lines:
        return ""
    return (
        "\n## Other parameter sets\n"
        "Made by the same script with `--set NAME` (same columns and conventions, one folder "
        "per set, each with its own README.md, summary.json and materials.json):\n"
        + "\n".join(lines)
        + "\n"
    )


def write_readme(out: Path, summary: Mapping[str, Any]) -> None:
    """Write ``out/README.md`` from a summary (the content of summary.json)."""
    case_rows = "\n".join(
        f"| {name}.csv | {e['rows']} | {e['t_end_s']:g} s ({e['status']}) | {e['description']} |"
        for name, e in summary["cases"].items()
    )
    onset, depletion = summary["plating_onset_s"], summary["depletion_time_s"]
    readme = README_TEMPLATE.format(
        version=summary["pybamm_version"],
        rtol=summary["rtol"],
        atol=summary["atol"],
        mesh=summary["var_pts"]["x_n"],
        full=FULL_RESOLUTION_MAX_S,
        every=COARSE_EVERY_S,
        case_rows=case_rows,
        onset=f"{onset:.2f}" if onset is not None else "n/a",
        depletion=f"{depletion:.2f}" if depletion is not None else "n/a",
        dep_ce=DEPLETION_CE,
        mesh_text=mesh_text(summary.get("mesh_check")),
        other_sets=other_sets_text(out),
    )
    (out / "README.md").write_text(readme)


SET_README_TEMPLATE = """# PyBaMM reference data ({name})

Generated by `scripts/make_pybamm_reference.py --set {name}` (run it in a separate PyBaMM
virtualenv; PyBaMM is not a dependency of battery_env) with PyBaMM {version}:
`pybamm.lithium_ion.DFN` with default options (isothermal unless stated),
`ParameterValues("{pname}")` unchanged except the input current and the initial particle
concentrations,
`IDAKLUSolver(rtol={rtol:g}, atol={atol:g})`, uniform mesh of {mesh} points in each of the
negative electrode, separator and positive electrode and {mesh} radial points per particle.
PyBaMM's voltage cut-off events are removed; each run is stepped with
`solver.step(..., dt=1 s, save=False)` and stops after the first step at which its stop
condition holds (that step is the last row). Every scalar parameter of the set is in
summary.json (`parameters`), the function parameters are tabulated in materials.json.

## The cell
- Plate area {area:.6g} m^2 (electrode height x width); **1C = {one_c:.10g} A/m^2** = nominal
  capacity {cap:g} A h / plate area. The 0-100 % SOC charge is {qsoc:.8g} C/m^2
  ({qsoc_ah:.5g} A h for the cell, {qsoc_c:.4f} h at 1C).
- Thicknesses L_n / L_s / L_p = {ln:g} / {ls:g} / {lp:g} um (x = L = {lt:g} um; eta_sr is taken at
  x = L_n = {ln:g} um).
- Initial state: uniform particle stoichiometries (below), electrolyte {ce0:g} mol/m^3,
  temperature {t0:g} K.
- **SOC** is PyBaMM's: `pybamm.lithium_ion.get_min_max_stoichiometries(ParameterValues("{pname}"))`
  (ESOH with the cyclable lithium of the set's default initial concentrations, OCV
  {vmin:g} V at 0 % and {vmax:g} V at 100 % SOC) gives the 0 % and 100 % points; SOC s is
  theta_n = x_0 + s (x_100 - x_0), theta_p = y_0 - s (y_0 - y_100) (what PyBaMM's
  `initial_soc` / `get_initial_stoichiometries(s)` returns):

| SOC | theta_n | theta_p |
|---|---|---|
{soc_rows}

## Columns
The same as in ../README.md: t [s] (end of the 1 s step; no t = 0 row), current [A/m^2,
positive = discharge, held over (t - 1, t]], voltage [V], temperature [K, volume-averaged],
ce_x0 and ce_xL [mol/m^3, electrolyte at x = 0 and x = L], eta_sr [V, phi_s - phi_e at the
negative electrode/separator interface, PyBaMM's "Negative electrode surface potential
difference at separator interface [V]": lithium-plating overpotential, 0 V plating OCP, no
film] and x_n_bulk [-, volume-averaged negative stoichiometry]; boundary values are PyBaMM's
linear extrapolation from the two nodes nearest the boundary (1.5 f_1 - 0.5 f_2). Files with
more than {full} steps are stored every {every} s plus their last step.

## Cases
| file | rows | end | description |
|---|---|---|---|
{case_rows}

## Derived quantities (see summary.json, `cases`)
{derived}

Ranges PyBaMM's solution visits (over every node and step; `extremes` in summary.json):
{extremes}

## PyBaMM details that matter when comparing
{details}

## Mesh convergence
{mesh_text}

## materials.json
Every function parameter of the set evaluated by PyBaMM {version} itself (through its expression
tree, as the set defines it: no clipping, no regularisation), flattened in C order over the
listed grids (`grid_order`): OCPs on 2001 stoichiometries 0 ... 1, electrolyte functions on
c_e = 0 ... 4000 mol/m^3 (step 10) at each temperature of `material_T_grid_K`
(T = {tgrid} K), exchange-current densities on T x c_e x surface concentration (21
stoichiometries 0 ... 1 plus 0.001 and 0.999, times c_max) (values in A/m^2; the prefactor
is j0 / (c_e c_s (c_max - c_s))^0.5), plus PyBaMM's `U_asymptotes(sto)` (added by the DFN to
every OCP), PyBaMM's clipping tolerances (`pybamm_tolerances`) and all scalar parameters.
Functions of the set:
{functions}
"""

SET_DETAILS = {
    "chen2020": [
        "The default initial concentrations (29866 / 17038 mol/m^3: theta_n = 0.90139, "
        "theta_p = 0.27000) are close to, not at, 100 % SOC as defined above.",
        "Particle diffusivities are constants (D_n = 3.3e-14, D_p = 4e-15 m^2/s); the Nyman2008 "
        "electrolyte conductivity and diffusivity do not depend on temperature; both OCP "
        "entropic changes are 0 (so temperature enters only through the Arrhenius factors "
        "exp(E_r / R (1 / 298.15 - 1 / T)) of the exchange currents, E_r = 35000 (negative) and "
        "17800 (positive) J/mol, and the heat terms).",
        "Bruggeman coefficient (electrode) = 0: PyBaMM applies no porosity correction to the "
        "solid conductivities (215 and 0.18 S/m); electrolyte coefficient 1.5 everywhere.",
        'Lumped thermal model (thermal_discharge_2C): "Total heat transfer coefficient" '
        '10 W/m^2/K over "Cell cooling surface area" 0.00531 m^2 (small: a 2C discharge heats '
        'the cell by tens of K), "Cell volume" 2.42e-5 m^3; heat capacity from the layer '
        "densities and specific heats (current collectors included), see `parameters`.",
        "PyBaMM's DFN adds U_asymptotes(sto) to both OCPs (1 mV at sto = 0.001 / 0.999, "
        "tabulated in materials.json) and clips sto to [1e-10, 1 - 1e-10] inside the OCP; "
        "D_e and kappa_e are evaluated at max(c_e, 10 mol/m^3); the exchange-current powers "
        "are regularised (RegPower, delta = pybamm_tolerances['reg_power'] on c_e / c_e0, "
        "c_s / c_max, (c_max - c_s) / c_max).",
        "Electrolyte transport limits this cell: at 3C charge c_e(x = 0) falls below 150 "
        "mol/m^3 within about 30 s, so cc_charge_3C ends (c_e(x = 0) < 20 mol/m^3) after about "
        "2 min, near 20 % SOC; the 2C discharge and the dynamic profile take c_e above 3000 "
        "mol/m^3 at the other end, where the quadratic Nyman2008 D_e (minimum at 2260 "
        "mol/m^3) grows again: the extremes above say which c_e range the tables must cover.",
        "The 1C charge passes the 4.2 V upper cut-off before 80 % SOC (no cut-off is applied "
        "here; see t_above_v_max_s).",
    ],
    "prada2013": [
        "PyBaMM's Prada2013 reuses the LG M50 graphite of Chen2020 (OCP "
        "graphite_LGM50_ocp_Chen2020 and exchange current "
        "graphite_LGM50_electrolyte_exchange_current_density_Chen2020) with its own c_max,n "
        "= 30555 mol/m^3, particle radius 5 um and D_n = 3e-15 m^2/s; LFP OCP from Afshar2017, "
        "LFP exchange current from Kashkooli2017 (50 nm particles, D_p = 5.9e-18 m^2/s).",
        "Ambient, initial and reference temperature are 298 K (not 298.15 K), the electrolyte "
        "starts at 1200 mol/m^3 (D_e constant 2e-10 m^2/s, conductivity a quartic in c_e). "
        "The Arrhenius factors inside both exchange-current functions are written with "
        "1 / 298.15 K, so at 298 K they are exp(E_r / R (1/298.15 - 1/298)) = "
        "{arr_n:.10f} (graphite, E_r = 35000 J/mol) and {arr_p:.10f} (LFP, 39570 J/mol), "
        "not 1.",
        "No thermal parameters in PyBaMM: every case is isothermal at 298 K (no "
        "thermal_discharge_2C).",
        "OCP entropic changes are 0; Bruggeman coefficients 1.5 for electrolyte and electrode "
        "(solid conductivities 215 and 0.338 S/m are multiplied by eps_s^1.5).",
        "100 % SOC (theta_p = 0.00376) is on the steep left edge of the LFP OCP "
        "(0.5 exp(-150 theta_p)); 0 % SOC is negative-limited: theta_n = 0.0176 where the "
        "graphite OCP is about 1.4 V (2.0 V cell voltage), while theta_p = 0.70 only.",
        "PyBaMM's DFN adds U_asymptotes(sto) to both OCPs (1 mV at sto = 0.001 / 0.999, "
        "tabulated in materials.json) and clips sto to [1e-10, 1 - 1e-10] inside the OCP; "
        "D_e and kappa_e are evaluated at max(c_e, 10 mol/m^3); the exchange-current powers "
        "are regularised (RegPower, delta = pybamm_tolerances['reg_power']).",
    ],
}


def _fmt(value: float | None, unit: str = "s", digits: int = 2) -> str:
    return "n/a (never)" if value is None else f"{value:.{digits}f} {unit}"


def write_set_readme(out: Path, summary: Mapping[str, Any]) -> None:
    """Write ``out/README.md`` of chen2020 / prada2013 from their summary."""
    par = summary["parameters"]
    stoich = summary["stoichiometries"]
    soc_rows = "\n".join(
        f"| {label} | {v['theta_n']:.10f} | {v['theta_p']:.10f} |" for label, v in stoich.items()
    )
    case_rows = "\n".join(
        f"| {name}.csv | {e['rows']} | {e['t_end_s']:g} s ({e['status']}) | {e['description']} |"
        for name, e in summary["cases"].items()
    )
    derived = []
    for name, e in summary["cases"].items():
        if "plating_onset_s" in e:
            derived.append(
                f"- {name}: plating onset (first eta_sr < 0, linear interpolation between the "
                f"1 s steps) **{_fmt(e['plating_onset_s'])}**; min eta_sr "
                f"{1e3 * e['eta_sr_min_V']:.2f} mV at {e['eta_sr_min_t_s']:g} s; "
                f"{e['time_below_zero_s']:g} s below 0."
            )
        if e["thermal"] == "lumped":
            derived.append(
                f"- {name}: temperature rise {e['temperature_max_K'] - e['T0_K']:.3f} K "
                f"(max {e['temperature_max_K']:.3f} K)."
            )
        if e.get("t_above_v_max_s") is not None:
            derived.append(
                f"- {name}: voltage first above the {summary['v_max']:g} V upper cut-off "
                f"(no cut-off applied here) at {e['t_above_v_max_s']:.2f} s."
            )
        if "soc_end" in e:
            derived.append(f"- {name}: SOC at the end by coulomb counting {e['soc_end']:.5f}.")
    extremes = "\n".join(
        f"- {name}: x_n surface {e['extremes']['x_n_surf_min']:.5f} ... "
        f"{e['extremes']['x_n_surf_max']:.5f}, y_p surface {e['extremes']['y_p_surf_min']:.5f}"
        f" ... {e['extremes']['y_p_surf_max']:.5f}, c_e {e['extremes']['c_e_min']:.1f} ... "
        f"{e['extremes']['c_e_max']:.1f} mol/m^3."
        for name, e in summary["cases"].items()
        if e.get("extremes")
    )
    details = summary.get("details", [])
    readme = SET_README_TEMPLATE.format(
        name=summary["battery_env_name"],
        pname=summary["parameter_set"],
        version=summary["pybamm_version"],
        rtol=summary["rtol"],
        atol=summary["atol"],
        mesh=summary["var_pts"]["x_n"],
        area=summary["plate_area_m2"],
        one_c=summary["one_c_A_m2"],
        cap=par["Nominal cell capacity [A.h]"],
        qsoc=summary["soc_capacity_C_m2"],
        qsoc_ah=summary["soc_capacity_C_m2"] * summary["plate_area_m2"] / 3600.0,
        qsoc_c=summary["soc_capacity_C_m2"] / summary["one_c_A_m2"] / 3600.0,
        ln=1e6 * par["Negative electrode thickness [m]"],
        ls=1e6 * par["Separator thickness [m]"],
        lp=1e6 * par["Positive electrode thickness [m]"],
        lt=1e6
        * (
            par["Negative electrode thickness [m]"]
            + par["Separator thickness [m]"]
            + par["Positive electrode thickness [m]"]
        ),
        ce0=par["Initial concentration in electrolyte [mol.m-3]"],
        t0=par["Initial temperature [K]"],
        vmin=summary["v_min"],
        vmax=summary["v_max"],
        soc_rows=soc_rows,
        full=FULL_RESOLUTION_MAX_S,
        every=COARSE_EVERY_S,
        case_rows=case_rows,
        derived="\n".join(derived) or "none",
        extremes=extremes or "not recorded",
        details="\n".join(f"- {d}" for d in details),
        mesh_text=mesh_text(summary.get("mesh_check")),
        tgrid=", ".join(f"{t:g}" for t in summary["material_T_grid_K"]),
        functions="\n".join(f"- {k}: `{v}`" for k, v in summary["function_parameters"].items()),
    )
    (out / "README.md").write_text(readme)


def _arrhenius(e_r: float, t: float) -> float:
    return math.exp(e_r / 8.31446261815324 * (1.0 / 298.15 - 1.0 / t))


def set_metadata(param_set: str, materials: Mapping[str, Any]) -> dict[str, Any]:
    """Set-level entries of summary.json for chen2020 / prada2013."""
    spec = SETS[param_set]
    derived = check_spec(spec)
    par = materials["scalars"]
    details = list(SET_DETAILS.get(param_set, []))
    if param_set == "prada2013":
        details = [
            d.format(arr_n=_arrhenius(35000.0, 298.0), arr_p=_arrhenius(39570.0, 298.0))
            for d in details
        ]
    stoich = {
        f"{100 * soc:g} %": dict(
            zip(("theta_n", "theta_p"), spec.soc_stoichiometries(soc), strict=True)
        )
        for soc in (0.0, CHARGE_SOC[0], CHARGE_SOC[1], DYNAMIC_SOC0, 1.0)
    }
    stoich["0 %"] = dict(zip(("theta_n", "theta_p"), spec.soc_0, strict=True))
    stoich["100 %"] = dict(zip(("theta_n", "theta_p"), spec.soc_100, strict=True))
    stoich["default initial state"] = dict(
        zip(("theta_n", "theta_p"), spec.default_state, strict=True)
    )
    from pybamm_common import MATERIAL_T_GRID

    return {
        "battery_env_name": param_set,
        "plate_area_m2": spec.plate_area_m2,
        "one_c_A_m2": spec.one_c_a_m2,
        "one_c_definition": (
            f"Nominal cell capacity {par['Nominal cell capacity [A.h]']:g} A h / plate area "
            f"(Electrode height x width = {spec.plate_area_m2:.6g} m^2)"
        ),
        "soc_definition": (
            "PyBaMM's: pybamm.lithium_ion.get_min_max_stoichiometries(ParameterValues("
            f"'{spec.pybamm_name}')) -> (x_0, x_100, y_100, y_0) (ESOH, known cyclable lithium "
            "capacity from the default initial concentrations, OCV at 0 % = "
            f"{spec.v_min:g} V, at 100 % = {spec.v_max:g} V); SOC s: theta_n = x_0 + s "
            "(x_100 - x_0), theta_p = y_0 - s (y_0 - y_100) (= get_initial_stoichiometries(s))"
        ),
        "soc_capacity_C_m2": spec.soc_capacity_c_m2,
        "soc_capacity_definition": "(x_100 - x_0) c_max,n eps_n L_n F (= the positive value)",
        "stoichiometries": stoich,
        "v_min": spec.v_min,
        "v_max": spec.v_max,
        "esoh_check": {k: list(v) if isinstance(v, tuple) else v for k, v in derived.items()},
        "details": details,
        "parameters": par,
        "function_parameters": {k: v["python_name"] for k, v in materials["functions"].items()},
        "material_T_grid_K": list(MATERIAL_T_GRID),
        "pybamm_tolerances": materials["pybamm_tolerances"],
    }


def _case_entry(
    case: Case, result: RunResult, rows: int, seconds: float, t0: float
) -> dict[str, Any]:
    d = result.data
    entry: dict[str, Any] = {
        "description": case.description,
        "x_n0": case.x_n,
        "y_p0": case.y_p,
        "thermal": "lumped" if case.thermal else "isothermal",
        "status": result.status,
        "n_steps": result.n_steps,
        "t_end_s": float(d["t"][-1]) if result.n_steps else 0.0,
        "rows": rows,
        "voltage_range_V": [float(d["voltage"].min()), float(d["voltage"].max())],
        "temperature_max_K": float(d["temperature"].max()),
        "seconds": round(seconds, 1),
    }
    if case.soc0 is not None:
        entry["soc0"] = case.soc0
        entry["T0_K"] = t0
        entry["charge_C_m2"] = float(np.sum(d["current"]))  # 1 s steps
        entry["extremes"] = result.extremes
    return entry


def main(argv: list[str] | None = None) -> None:
    """Run the cases and write CSV files, summary.json and README.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--set",
        dest="param_set",
        choices=sorted(SETS),
        default="marquis2019",
        help="parameter set (default marquis2019, written to tests/data/pybamm; the others "
        "to tests/data/pybamm/<set>/)",
    )
    parser.add_argument("--mesh", type=int, default=REFERENCE_MESH, help="points per region")
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument("--check-mesh", action="store_true", help="also run at 2x the mesh")
    parser.add_argument(
        "--check-mesh-only",
        nargs="*",
        metavar="CASE",
        default=None,
        help="only run the 2x-mesh check (of these cases; default the set's) against the "
        "stored CSV files and update summary.json",
    )
    parser.add_argument(
        "--cases",
        nargs="*",
        help="rerun only these cases (default: all) and update their entries in summary.json",
    )
    parser.add_argument(
        "--readme-only", action="store_true", help="rewrite README.md from summary.json"
    )
    parser.add_argument("--materials-only", action="store_true", help="only write materials.json")
    args = parser.parse_args(argv)
    param_set = args.param_set
    new_set = param_set != "marquis2019"
    out = args.out or (OUT_DIR / param_set if new_set else OUT_DIR)
    readme = write_set_readme if new_set else write_readme
    if args.readme_only:
        readme(out, json.loads((out / "summary.json").read_text()))
        return
    out.mkdir(parents=True, exist_ok=True)
    materials = None
    if new_set or args.materials_only:
        materials = material_tables(param_set)
        (out / "materials.json").write_text(json.dumps(materials) + "\n")
        if args.materials_only:
            return
    summary_path = out / "summary.json"

    if args.check_mesh_only is not None:
        summary = json.loads(summary_path.read_text())
        check = mesh_check(
            {}, summary["var_pts"]["x_n"], param_set, out, args.check_mesh_only or None
        )
        summary["mesh_check"] = {**(summary.get("mesh_check") or {}), **check}
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
        readme(out, summary)
        print(json.dumps(check, indent=1), flush=True)
        return

    all_cases = cases(param_set)
    selected = [c for c in all_cases if not args.cases or c.name in args.cases]
    results: dict[str, RunResult] = {}
    summary: dict[str, Any] = {"cases": {}}
    config: dict[str, Any] = {}
    spec = SETS[param_set]
    t0 = float(materials["scalars"]["Initial temperature [K]"]) if materials else 298.15
    for case in selected:
        print(f"{case.name} ...", flush=True)
        result, config, seconds = run_case(case, args.mesh, param_set)
        results[case.name] = result
        rows = write_csv(out / f"{case.name}.csv", result)
        entry = _case_entry(case, result, rows, seconds, t0)
        if case.soc0 is not None:
            entry["soc_end"] = case.soc0 - entry["charge_C_m2"] / spec.soc_capacity_c_m2
        entry.update(case_metrics(case, result))
        if new_set and case.current_sign() < 0:  # charging through: when V passes v_max
            d = result.data
            entry["t_above_v_max_s"] = first_crossing_below(d["t"], -d["voltage"], -spec.v_max)
        summary["cases"][case.name] = entry
        print(
            f"  {result.status}; {rows} rows; {seconds:.0f} s; "
            f"{json.dumps(case_metrics(case, result))}",
            flush=True,
        )

    check = mesh_check(results, args.mesh, param_set) if args.check_mesh else None
    if args.cases and summary_path.exists():  # partial rerun: keep the other cases' entries
        old = json.loads(summary_path.read_text())
        summary["cases"] = {**old.get("cases", {}), **summary["cases"]}
        if check is not None and old.get("mesh_check"):
            check = {**old["mesh_check"], **check}
        elif check is None:
            check = old.get("mesh_check")
        if check:
            check = {k: v for k, v in check.items() if k in summary["cases"] or "mesh" in k}
    summary["cases"] = {
        c.name: summary["cases"][c.name] for c in all_cases if c.name in summary["cases"]
    }
    if new_set:
        onsets = {
            name: e["plating_onset_s"]
            for name, e in summary["cases"].items()
            if "plating_onset_s" in e
        }
        summary = {
            "pybamm_version": config.get("pybamm_version"),
            "parameter_set": spec.pybamm_name,
            "model": "pybamm.lithium_ion.DFN",
            "model_options": {"thermal": "isothermal, or lumped in thermal_* cases"},
            "solver": "IDAKLUSolver",
            "rtol": RTOL,
            "atol": ATOL,
            "dt_s": 1.0,
            "var_pts": config.get("var_pts"),
            "mesh": "PyBaMM default uniform submeshes (x and r), var_pts points per domain",
            **set_metadata(param_set, materials),
            "plating_onset_s": onsets,
            "plating_onset_definition": "first eta_sr < 0, linear interpolation between 1 s rows",
            "mesh_check": check,
            **summary,
        }
        # keep the summary a fixed order: cases last
        summary["cases"] = summary.pop("cases")
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
        write_set_readme(out, summary)
        if out.resolve() == (OUT_DIR / param_set).resolve():  # list it in ../README.md
            write_readme(OUT_DIR, json.loads((OUT_DIR / "summary.json").read_text()))
        print(json.dumps({"plating_onset_s": onsets}), flush=True)
        return

    onset = summary["cases"].get("cc_charge_3C", {}).get("plating_onset_s")
    depletion = summary["cases"].get("cc_discharge_7C", {}).get("depletion_time_s")
    summary = {
        "pybamm_version": config.get("pybamm_version"),
        "parameter_set": "Marquis2019",
        "model": "pybamm.lithium_ion.DFN",
        "solver": "IDAKLUSolver",
        "rtol": RTOL,
        "atol": ATOL,
        "dt_s": 1.0,
        "var_pts": config.get("var_pts"),
        "one_c_A_m2": ONE_C_A_M2,
        "plating_onset_s": onset,
        "plating_onset_definition": "cc_charge_3C: first eta_sr < 0, linear interpolation",
        "depletion_time_s": depletion,
        "depletion_definition": (
            f"cc_discharge_7C: first c_e(x=L) < {DEPLETION_CE:g} mol/m^3, linear interpolation"
        ),
        "mesh_check": check,
        **summary,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    write_readme(out, summary)
    print(json.dumps({"plating_onset_s": onset, "depletion_time_s": depletion}), flush=True)


if __name__ == "__main__":
    main()
