"""Plating-constrained fast charging of the LG M50 (Chen2020) and an LFP cell, in the DFN.

Usage::

    python scripts/bench_chemistries.py                      # full run -> results/chemistries/
    python scripts/bench_chemistries.py --tiny --out /tmp/x  # a short check (CI)

Redoes, in this project's DFN, the published SPMe benchmark quoted in issue 11 (a dashboard
with a bisection reference governor, cross-checked against PyBaMM): the LG M50 cell
(``"chen2020"``) charged from rest at 25 C from 10 % to 80 % SOC, and the LFP cell
(``"prada2013"``, isothermal at 298 K) from 10 % to 80 %. Protocols, each in closed loop on
the set's default model (``DFN(name)``: its default mesh, particle model and thermal flag),
control step 1 s:

- ``CC-CV 1C`` (and ``CC-CV 2C`` on the LFP cell, the anchor's): constant current until the
  set's ``v_max`` (4.2 V / 3.6 V), then the current that holds it (:class:`governors.CCCV`);
- ``fastest plating-free CC-CV``: the largest C-rate whose CC-CV charge keeps
  ``eta_sr >= 0`` at every step in the DFN, by bisection on the C-rate (``--bisect-tol``);
- ``MRG`` / ``LMRG``: the reference is the maximum current 3C (I <= 3C), governed on
  ``eta_sr >= 0`` (or ``>= 5 mV``) and ``T <= 45 C``, the anchor's constraints; horizon 5 s
  (the paper's), bisection tolerance 0.005;
- ``MRG, default set``: the MRG on the set's whole default constraint set
  (:func:`battery_env.constraints.default_for`: plating, the OCP windows, electrolyte
  150-3000 mol/m^3, 0-45 C).

Columns: charge time to the target SOC, minimum ``eta_sr`` (the plating overpotential at the
negative electrode's separator face) over the charge, the time spent below zero, peak
temperature, and CPU time (process time of the governor and the model) per simulated second.
The anchor's SPMe numbers stand beside ours. Writes ``README.md`` (the results page),
``results.csv``, ``results.json``, ``trajectories.csv`` and one PNG per cell (current,
voltage, eta_sr, T against time, every protocol) into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from battery_env import DFN, ModelError, constraints  # noqa: E402
from battery_env.constraints import Constraint, ConstraintSet  # noqa: E402
from governors import CCCV, LMRG, MRG  # noqa: E402

#: The issue's SPMe anchor (charge time [s], min plating overpotential [mV] or None).
ANCHOR: dict[str, dict[str, tuple[float | None, float | None, str]]] = {
    "chen2020": {
        "CC-CV 1C": (2580.0, -9.5, "plates: 276 s below zero"),
        "fastest plating-free CC-CV": (3544.0, None, "0.71C, plating-free"),
        "MRG, eta_sr >= 5 mV": (1662.0, None, "SPMe governor; -8 mV when replayed in a DFN"),
    },
    "prada2013": {
        "CC-CV 2C": (1260.0, None, ""),
        "MRG, eta_sr >= 0": (1080.0, None, "governed (anchor's constraint set not stated)"),
    },
}

ANCHOR["chen2020-isothermal"] = ANCHOR["chen2020"]  # the anchor's thermal setting: not stated

#: Cases: (set, start SOC, target SOC, CC-CV C-rates, bisection bracket in C).
#: ``chen2020-isothermal``: the same cell held at 25 C (``thermal=False``), as PyBaMM's
#: isothermal validation runs it: without self-heating the 1C charge plates.
CASES = {
    "chen2020": {
        "set": "chen2020",
        "thermal": True,
        "soc0": 0.1,
        "soc1": 0.8,
        "cccv": (1.0,),
        "bracket": (0.3, 3.0),
    },
    "chen2020-isothermal": {
        "set": "chen2020",
        "thermal": False,
        "soc0": 0.1,
        "soc1": 0.8,
        "cccv": (1.0,),
        "bracket": (0.3, 3.0),
    },
    "prada2013": {
        "set": "prada2013",
        "thermal": False,
        "soc0": 0.1,
        "soc1": 0.8,
        "cccv": (1.0, 2.0),
        "bracket": (0.3, 3.0),
    },
}
T_MAX = 318.15  # 45 C
#: The results page keeps whatever follows this line when the script rewrites it.
NOTES_MARK = "<!-- notes: written by hand, kept when the script rewrites this page -->"
MAX_C = 3.0


@dataclass
class Run:
    """One charge: its record and summary."""

    protocol: str
    c_rate: float | None
    time: list[float] = field(default_factory=list)
    current_c: list[float] = field(default_factory=list)
    voltage: list[float] = field(default_factory=list)
    eta_sr: list[float] = field(default_factory=list)
    temperature: list[float] = field(default_factory=list)
    soc: list[float] = field(default_factory=list)
    ce_min: float = math.inf
    ce_max: float = -math.inf
    cpu_s: float = 0.0
    reached: bool = False
    error: str | None = None

    def record(self, out: Any, one_c: float) -> None:
        d = out.as_dict()
        self.time.append(d["time"])
        self.current_c.append(-d["current"] / one_c)
        self.voltage.append(d["voltage"])
        self.eta_sr.append(d["eta_sr"])
        self.temperature.append(d["temperature"] - 273.15)
        self.soc.append(d["soc"])
        self.ce_min = min(self.ce_min, d["ce_x0"], d["ce_xL"])
        self.ce_max = max(self.ce_max, d["ce_x0"], d["ce_xL"])

    def summary(self) -> dict[str, Any]:
        eta = np.asarray(self.eta_sr)
        t = np.asarray(self.time)
        below = float(np.sum(np.diff(t)[eta[1:] < 0.0])) if len(t) > 1 else 0.0
        sim = t[-1] - t[0] if len(t) > 1 else 0.0
        return {
            "protocol": self.protocol,
            "c_rate": self.c_rate,
            "reached": self.reached,
            "charge_time_s": float(sim) if self.reached else math.nan,
            "min_eta_sr_mV": 1e3 * float(eta.min()),
            "time_below_zero_s": below,
            "peak_temperature_C": float(np.max(self.temperature)),
            "ce_min": self.ce_min,
            "ce_max": self.ce_max,
            "mean_c_rate": float(np.mean(self.current_c[1:])) if len(t) > 1 else 0.0,
            "cpu_per_sim_s": self.cpu_s / sim if sim > 0 else math.nan,
            "error": self.error,
        }


def charge(
    model: DFN,
    protocol: str,
    soc0: float,
    soc1: float,
    i_ref: float,
    governor: Any,
    *,
    c_rate: float | None = None,
    t_max_s: float = 4.0 * 3600.0,
    stop_below: float | None = None,
) -> Run:
    """Charge from rest at ``soc0`` until ``soc1`` with reference ``i_ref`` under ``governor``.

    The governor's own simulated step is the plant's when it simulated one (the same model);
    ``stop_below``: stop early once ``eta_sr`` falls below it (for the bisection).
    """
    run = Run(protocol, c_rate)
    one_c = model.one_c
    state = model.initial_state(soc=soc0)
    out = model.outputs(state)
    run.record(out, one_c)
    governor.reset()
    n = int(t_max_s)
    for _ in range(n):
        t0 = time.process_time()
        res = governor(state, i_ref)
        try:
            if res.steps:
                state, out = res.steps[0]
            else:
                state, out = model.step(state, res.current, 1.0)
        except ModelError as err:
            run.error = f"{type(err).__name__}: {err}"
            break
        run.cpu_s += time.process_time() - t0
        run.record(out, one_c)
        if out.soc >= soc1:
            run.reached = True
            break
        if stop_below is not None and out.eta_sr < stop_below:
            break
    return run


def anchor_set(margin: float) -> ConstraintSet:
    """The anchor's constraints: ``eta_sr >= margin`` and ``T <= 45 C`` (I <= 3C: the ref)."""
    return ConstraintSet(
        [Constraint.at_least("eta_sr", margin), Constraint.at_most("temperature", T_MAX)]
    )


def fastest_plating_free(
    model: DFN, soc0: float, soc1: float, bracket: tuple[float, float], tol: float, progress
) -> tuple[Run, list[tuple[float, bool]]]:
    """Bisection on the CC-CV C-rate for the largest one with ``eta_sr >= 0`` throughout."""
    lo, hi = bracket
    tried: list[tuple[float, bool]] = []
    gov = CCCV(model)

    def ok(c: float) -> tuple[bool, Run]:
        r = charge(model, "CC-CV", soc0, soc1, -c * model.one_c, gov, c_rate=c, stop_below=0.0)
        good = r.reached and min(r.eta_sr) >= 0.0
        tried.append((c, good))
        progress(f"bisection {c:.4f}C: {'plating-free' if good else 'plates'}")
        return good, r

    good_lo, best = ok(lo)
    if not good_lo:
        why = "plates" if best.reached or min(best.eta_sr) < 0.0 else "does not reach the target"
        raise RuntimeError(f"the bracket's lower end {lo}C {why}: lower the bracket")
    good_hi, r_hi = ok(hi)
    if good_hi:  # the whole bracket is plating-free: its top is the answer (a lower bound)
        lo, best = hi, r_hi
    while not good_hi and hi - lo > tol:
        mid = 0.5 * (lo + hi)
        good, r = ok(mid)
        if good:
            lo, best = mid, r
        else:
            hi = mid
    best.protocol = f"fastest plating-free CC-CV ({lo:.3f}C)"
    return best, tried


def run_case(name: str, case: dict, tiny: bool, bisect_tol: float, progress) -> dict[str, Any]:
    model = DFN(case["set"], thermal=case["thermal"])
    soc0, soc1 = case["soc0"], case["soc1"]
    i_max = -MAX_C * model.one_c
    runs: list[Run] = []
    for c in case["cccv"]:
        progress(f"{name}: CC-CV {c:g}C")
        runs.append(
            charge(model, f"CC-CV {c:g}C", soc0, soc1, -c * model.one_c, CCCV(model), c_rate=c)
        )
    progress(f"{name}: bisection for the fastest plating-free CC-CV")
    best, tried = fastest_plating_free(model, soc0, soc1, case["bracket"], bisect_tol, progress)
    runs.append(best)
    governed = [
        ("MRG, eta_sr >= 0", MRG(model, anchor_set(0.0), horizon=5.0)),
        ("MRG, eta_sr >= 5 mV", MRG(model, anchor_set(0.005), horizon=5.0)),
        ("LMRG, eta_sr >= 0", LMRG(model, anchor_set(0.0), horizon=5.0)),
        ("LMRG, eta_sr >= 5 mV", LMRG(model, anchor_set(0.005), horizon=5.0)),
        ("MRG, default set", MRG(model, constraints.default_for(model), horizon=5.0)),
    ]
    if tiny:
        governed = governed[:1] + governed[2:3]
    for label, gov in governed:
        progress(f"{name}: {label}")
        runs.append(charge(model, label, soc0, soc1, i_max, gov, c_rate=MAX_C))
    rows = [r.summary() for r in runs]
    ref = next(r for r in rows if r["protocol"].startswith("fastest"))
    for r in rows:
        r["set"] = name
        r["speedup_vs_fastest_safe_cccv"] = 1.0 - r["charge_time_s"] / ref["charge_time_s"]
        anchor = (None if tiny else ANCHOR.get(name, {})) or {}
        anchor = anchor.get(
            "fastest plating-free CC-CV" if r["protocol"].startswith("fastest") else r["protocol"]
        )
        r["anchor_time_s"] = anchor[0] if anchor else math.nan
        r["anchor_note"] = anchor[2] if anchor else ""
    return {
        "set": name,
        "params": case["set"],
        "soc0": soc0,
        "soc1": soc1,
        "one_c": model.one_c,
        "thermal": model.thermal,
        "mesh": [model.mesh.n_n, model.mesh.n_s, model.mesh.n_p],
        "particle": str(model.params.default_particle or "pade3"),
        "bisection": tried,
        "rows": rows,
        "runs": runs,
    }


# ---------------------------------------------------------------------- output
def _fmt(v: float, spec: str, dash: str = "-") -> str:
    return dash if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def markdown(results: list[dict], cmd: str, wall: float) -> str:
    lines = [
        "# Plating-constrained fast charging of NMC811 (LG M50) and LFP cells in the DFN",
        "",
        f"Made by `{cmd}` ({wall:.0f} s wall on 2 shared cores; CPU figures are noisy).",
        "",
        "Every protocol in closed loop on the set's default DFN (`DFN(name)`: its default mesh",
        "and particle model; Chen2020 with its lumped thermal model, ambient 25 C; Prada2013",
        "isothermal at 298 K), from a uniform cell at rest, 1 s control steps, until the target",
        "SOC. MRG / LMRG: reference 3C (I <= 3C), constraints `eta_sr >= 0` (or `>= 5 mV`) and",
        "`T <= 45 C` (the anchor's), horizon 5 s; `MRG, default set`: the MRG on",
        "`constraints.default_for(set)` (plating >= 0, OCP windows, electrolyte 150-3000",
        "mol/m^3, 0-45 C). min eta_sr is the plating overpotential at the negative electrode's",
        "separator face in the DFN itself. Anchor: the SPMe study quoted in issue 11.",
        "",
    ]
    for res in results:
        name = res["set"]
        lines += [
            f"## {name}: {res['soc0']:.0%} -> {res['soc1']:.0%} SOC "
            f"(1C = {res['one_c']:.2f} A/m^2, mesh {res['mesh']}, particle {res['particle']}, "
            f"{'lumped thermal' if res['thermal'] else 'isothermal'})",
            "",
            "| protocol | charge time [s] | anchor (SPMe) [s] | faster than fastest "
            "plating-free CC-CV | min eta_sr [mV] | time eta_sr < 0 [s] | peak T [C] | "
            "c_e range [mol/m^3] | CPU per sim. s [ms] |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in res["rows"]:
            anchor = _fmt(r["anchor_time_s"], ".0f")
            if r["anchor_note"]:
                anchor += f" ({r['anchor_note']})"
            ct = _fmt(r["charge_time_s"], ".0f", "not reached")
            lines.append(
                f"| {r['protocol']} | {ct} | {anchor} | "
                f"{_fmt(r['speedup_vs_fastest_safe_cccv'], '.0%')} | "
                f"{r['min_eta_sr_mV']:.2f} | {r['time_below_zero_s']:.0f} | "
                f"{r['peak_temperature_C']:.1f} | {r['ce_min']:.0f}-{r['ce_max']:.0f} | "
                f"{1e3 * r['cpu_per_sim_s']:.2f} |"
            )
        bis = ", ".join(f"{c:.3f}C {'ok' if g else 'plates'}" for c, g in res["bisection"])
        by = {r["protocol"]: r for r in res["rows"]}
        goals = []
        for label in ("MRG, eta_sr >= 0", "MRG, eta_sr >= 5 mV"):
            r = by.get(label)
            if r is None:
                continue
            free = r["reached"] and r["min_eta_sr_mV"] >= 0.0
            sp = r["speedup_vs_fastest_safe_cccv"]
            goals.append(
                f"{label}: {'plating-free' if free else 'PLATES'} in the DFN "
                f"(min {r['min_eta_sr_mV']:.2f} mV), {_fmt(sp, '.0%')} faster than the fastest "
                f"plating-free CC-CV (goal >= 40 %: {'met' if sp >= 0.4 else 'not met'})"
            )
        lines += [
            "",
            f"Bisection on the CC-CV C-rate (eta_sr >= 0 at every step): {bis}.",
            "",
            "Goals: " + "; ".join(goals) + ".",
            "",
            f"![{name}]({name}.png)",
            "",
        ]
    return "\n".join(lines) + "\n"


def plot(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), sharex=True)
    panels = [
        ("current_c", "charging current [C]"),
        ("voltage", "voltage [V]"),
        ("eta_sr", r"$\eta_{sr}(L_n)$ [mV] (plating < 0)"),
        ("temperature", "temperature [C]"),
    ]
    for i, run in enumerate(res["runs"]):
        t = np.asarray(run.time) / 60.0
        ls = "--" if run.protocol.startswith(("CC-CV", "fastest")) else "-"
        for ax, (key, _) in zip(axes.flat, panels, strict=True):
            y = np.asarray(getattr(run, key), dtype=float)
            if key == "eta_sr":
                y = 1e3 * y
            ax.plot(t, y, ls=ls, lw=1.3, color=f"C{i % 10}", label=run.protocol)
    for ax, (key, label) in zip(axes.flat, panels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if key == "eta_sr":
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_ylim(-20.0, 60.0)
    for ax in axes[1]:
        ax.set_xlabel("time [min]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{res['set']}: {res['soc0']:.0%} -> {res['soc1']:.0%} SOC from rest")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write(out: Path, results: list[dict], cmd: str, wall: float, plots: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows = [r for res in results for r in res["rows"]]
    keys = list(rows[0])
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    meta = [{k: v for k, v in res.items() if k != "runs"} for res in results]
    (out / "results.json").write_text(json.dumps({"command": cmd, "cases": meta}, indent=1))
    with open(out / "trajectories.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["set", "protocol", "time", "current_c", "voltage", "eta_sr", "T_C", "soc"])
        for res in results:
            for run in res["runs"]:
                for k in range(len(run.time)):
                    w.writerow(
                        [
                            res["set"],
                            run.protocol,
                            f"{run.time[k]:.1f}",
                            f"{run.current_c[k]:.5f}",
                            f"{run.voltage[k]:.5f}",
                            f"{run.eta_sr[k]:.6f}",
                            f"{run.temperature[k]:.3f}",
                            f"{run.soc[k]:.5f}",
                        ]
                    )
    if plots:
        for res in results:
            plot(out / f"{res['set']}.png", res)
    page = markdown(results, cmd, wall)
    readme = out / "README.md"
    if readme.is_file() and NOTES_MARK in readme.read_text():  # keep the hand-written notes
        page = page.rstrip("\n") + "\n\n" + NOTES_MARK + readme.read_text().split(NOTES_MARK, 1)[1]
    readme.write_text(page)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "chemistries")
    ap.add_argument("--sets", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--bisect-tol", type=float, default=0.005, help="C-rate tolerance")
    ap.add_argument(
        "--tiny",
        action="store_true",
        help="a short check: 10 -> 13 %% SOC, coarse bisection, MRG and LMRG at 0 V only",
    )
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from battery_env._checks import single_threaded_blas

    cases = {k: dict(CASES[k]) for k in args.sets}
    tol = args.bisect_tol
    if args.tiny:
        for c in cases.values():
            c["soc1"] = c["soc0"] + 0.03
            c["cccv"] = c["cccv"][:1]
        tol = max(tol, 0.5)
    try:
        from tqdm import tqdm
    except ModuleNotFoundError:  # pragma: no cover
        tqdm = None
    n_tasks = sum(len(c["cccv"]) + 1 + (2 if args.tiny else 5) for c in cases.values())
    bar = None if (args.no_progress or tqdm is None) else tqdm(total=n_tasks, unit="protocol")

    def progress(msg: str) -> None:
        if bar is None:
            return
        bar.set_description(msg[:60])
        if not msg.startswith("bisection"):
            bar.update(1)

    t0 = time.perf_counter()
    results = []
    with single_threaded_blas():
        for name, case in cases.items():
            results.append(run_case(name, case, args.tiny, tol, progress))
    if bar is not None:
        bar.close()
    cmd = "python scripts/bench_chemistries.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    write(args.out, results, cmd.strip(), time.perf_counter() - t0, not args.no_plots)
    print((args.out / "README.md").read_text())
    return results


if __name__ == "__main__":
    main()
