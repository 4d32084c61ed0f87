"""Generate the PyBaMM reference data in tests/data/pybamm (run in the PyBaMM venv only).

Usage (from the repository root; PyBaMM is never a dependency of battery_env)::

    python3 -m venv /work/pybamm-venv && /work/pybamm-venv/bin/pip install pybamm
    /work/pybamm-venv/bin/python scripts/make_pybamm_reference.py --check-mesh

Made with PyBaMM 26.10.1.1 (``pybamm.lithium_ion.DFN``, ``ParameterValues("Marquis2019")``),
``IDAKLUSolver(rtol=1e-8, atol=1e-8)``, a uniform mesh of 50 points in each of the negative
electrode, separator and positive electrode and 50 radial points in each particle, stepped
with ``solver.step`` once per 1 s of a piecewise-constant current, as an environment would
(see scripts/pybamm_common.py for how every column is obtained).

Writes one CSV per case (header line of column names, 6-7 significant digits; every 1 s step
for cases up to 1500 s, every 5 s plus the final step beyond), ``summary.json`` (plating-onset
and electrolyte-depletion times, mesh, tolerances, PyBaMM version, mesh-convergence check) and
``README.md`` describing the cases and columns. ``--check-mesh`` repeats the 1C discharge, 3C
charge and 7C discharge on a mesh twice as fine and records the differences; ``--cases NAME ...``
reruns only those cases (updating their entries in summary.json); ``--readme-only`` rewrites
README.md from summary.json. A full run with ``--check-mesh`` takes about 45 min on 2 cores
(the lumped-thermal cases step about 10x slower than the isothermal ones).
"""

from __future__ import annotations

import argparse
import json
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
    SOC_0,
    SOC_100,
    RunResult,
    StopCondition,
    build_dfn,
    ce_xl_below,
    dynamic_profile,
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
    """

    name: str
    description: str
    profile: np.ndarray
    x_n: float
    y_p: float
    thermal: bool = False
    stop: Mapping[str, StopCondition] = field(default_factory=dict)


def cases() -> list[Case]:
    """Return the reference cases (all Marquis2019, 1C = 24 A/m^2)."""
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
        ),
        Case(
            "cc_discharge_7C",
            "+168 A/m^2 (7C) from the default state (x_n = 0.8, y_p = 0.6) until "
            "c_e(x=L) < 5 mol/m^3; isothermal",
            np.full(2000, 7 * ONE_C_A_M2),
            *DEFAULT_STATE,
            stop={"c_e(x=L) < 5 mol/m^3": ce_xl_below(5.0)},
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


def run_case(case: Case, mesh_pts: int) -> tuple[RunResult, dict[str, Any], float]:
    """Build the cell for ``case`` and run it; return the result, the cell config, seconds."""
    t0 = time.perf_counter()
    cell = build_dfn(
        case.x_n, case.y_p, thermal=case.thermal, mesh_pts=mesh_pts, rtol=RTOL, atol=ATOL
    )
    result = run_profile(cell, case.profile, stop=case.stop)
    return result, cell.config, time.perf_counter() - t0


def case_metrics(name: str, result: RunResult) -> dict[str, float | None]:
    """Derived times of a case: plating onset (3C charge) and depletion (7C)."""
    d = result.data
    metrics: dict[str, float | None] = {}
    if name == "cc_charge_3C":
        metrics["plating_onset_s"] = first_crossing_below(d["t"], d["eta_sr"], 0.0)
        metrics["eta_sr_min_V"] = float(d["eta_sr"].min())
    if name == "cc_discharge_7C":
        metrics["depletion_time_s"] = first_crossing_below(d["t"], d["ce_xL"], DEPLETION_CE)
    return metrics


def mesh_check(ref: dict[str, RunResult], mesh_pts: int) -> dict[str, Any]:
    """Repeat three cases on a mesh twice as fine and compare with the reference runs."""
    fine = 2 * mesh_pts
    report: dict[str, Any] = {"reference_mesh": mesh_pts, "fine_mesh": fine}
    for case in cases():
        if case.name not in ("cc_discharge_1C", "cc_charge_3C", "cc_discharge_7C"):
            continue
        if case.name not in ref:
            continue
        print(f"mesh check: {case.name} at {fine} points ...", flush=True)
        result, _, seconds = run_case(case, fine)
        a, b = ref[case.name].data, result.data
        n = min(a["t"].size, b["t"].size)
        dv = np.abs(a["voltage"][:n] - b["voltage"][:n]) * 1e3
        entry: dict[str, Any] = {
            "status_fine": result.status,
            "max_abs_dV_mV": float(dv.max()),
            "rms_dV_mV": float(np.sqrt(np.mean(dv**2))),
            "t_of_max_dV_s": float(a["t"][int(dv.argmax())]),
            "end_time_s": [float(a["t"][-1]), float(b["t"][-1])],
            "seconds": round(seconds, 1),
        }
        late = a["t"][:n] >= 10.0
        entry["max_abs_dV_mV_after_10s"] = float(dv[late].max())
        for key, value in case_metrics(case.name, result).items():
            entry[f"{key}_fine"] = value
            entry[f"{key}_reference"] = case_metrics(case.name, ref[case.name])[key]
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
"""


def mesh_text(check: dict[str, Any] | None) -> str:
    """Human-readable mesh-check summary for README.md."""
    if not check:
        return "Not run (use `--check-mesh`)."
    lines = [
        f"Re-running on {check['fine_mesh']} points per region and per particle "
        f"(twice the {check['reference_mesh']}-point reference):"
    ]
    for name in ("cc_discharge_1C", "cc_charge_3C", "cc_discharge_7C"):
        if name not in check:
            continue
        e = check[name]
        text = (
            f"- {name}: max |dV| = {e['max_abs_dV_mV']:.3f} mV (at t = {e['t_of_max_dV_s']:g} s;"
            f" {e['max_abs_dV_mV_after_10s']:.3f} mV after 10 s), RMS {e['rms_dV_mV']:.3f} mV"
        )
        for key in ("plating_onset_s", "depletion_time_s"):
            if f"{key}_fine" in e:
                text += f"; {key} {e[f'{key}_reference']:.2f} vs {e[f'{key}_fine']:.2f} s"
        lines.append(text + ".")
    return "\n".join(lines)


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
    )
    (out / "README.md").write_text(readme)


def main(argv: list[str] | None = None) -> None:
    """Run the cases and write CSV files, summary.json and README.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", type=int, default=REFERENCE_MESH, help="points per region")
    parser.add_argument("--out", type=Path, default=OUT_DIR)
    parser.add_argument("--check-mesh", action="store_true", help="also run at 2x the mesh")
    parser.add_argument(
        "--cases",
        nargs="*",
        help="rerun only these cases (default: all) and update their entries in summary.json",
    )
    parser.add_argument(
        "--readme-only", action="store_true", help="rewrite README.md from summary.json"
    )
    args = parser.parse_args(argv)
    if args.readme_only:
        write_readme(args.out, json.loads((args.out / "summary.json").read_text()))
        return

    args.out.mkdir(parents=True, exist_ok=True)
    selected = [c for c in cases() if not args.cases or c.name in args.cases]
    results: dict[str, RunResult] = {}
    summary: dict[str, Any] = {"cases": {}}
    config: dict[str, Any] = {}
    for case in selected:
        print(f"{case.name} ...", flush=True)
        result, config, seconds = run_case(case, args.mesh)
        results[case.name] = result
        rows = write_csv(args.out / f"{case.name}.csv", result)
        d = result.data
        entry = {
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
            **case_metrics(case.name, result),
        }
        summary["cases"][case.name] = entry
        print(f"  {result.status}; {rows} rows; {seconds:.0f} s", flush=True)

    check = mesh_check(results, args.mesh) if args.check_mesh else None
    summary_path = args.out / "summary.json"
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
        c.name: summary["cases"][c.name] for c in cases() if c.name in summary["cases"]
    }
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
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    write_readme(args.out, summary)
    print(json.dumps({"plating_onset_s": onset, "depletion_time_s": depletion}), flush=True)


if __name__ == "__main__":
    main()
