"""Reproduce Perez, Shahmohammadhamedani & Moura (IEEE/ASME T-Mech 2015), side by side.

One call runs every simulation the paper's Figs. 2, 3, 5-12, Tables I-III and Remark 2 need
(in worker processes, cached by their inputs), then writes PNG figures, ``REPORT.md`` (one table
per paper result: the paper's number, ours, and a sentence on the difference) and
``summary.json`` into the output directory, and returns the numbers::

    python scripts/reproduce_paper.py [--quick] [--appendix {full,all}] [--out DIR] [--jobs N]
        [--backend {local,ray}]
    battery-env reproduce [--quick] [--appendix {full,all}] [--out DIR] [--jobs N]

>>> from governors.paper import reproduce
>>> rep = reproduce(quick=True, jobs=2)  # into results/paper/quick/  # doctest: +SKIP
>>> print(rep.headline)  # doctest: +SKIP

``--quick`` runs the same code on less work (drive cycle US06x3 at 1.0I and 1.4I only; see
:mod:`governors.paper.plan`), by default into ``results/paper/quick/`` so that it never
overwrites the committed full report. ``--appendix all`` runs the complete sensitivity appendix
(every variant's drive cycles at every scale; about twice the full run's simulation time) where
the default full run, kept within its time budget, runs some of them at 1.4I only or not at all
(:mod:`governors.paper.plan`). Results are cached (``results/paper/cache/``, or
``DIR/cache/`` with ``--out DIR``) keyed by a hash of each run's specification and of the
sources that define it (:func:`governors.paper.runs.code_version`), so a rerun simulates
nothing (it only redraws the figures and the report) and a code change reruns what it may
affect.

This is a subpackage of :mod:`governors` because the paper it reproduces is the governors' paper
and it imports only :mod:`battery_env` and :mod:`governors`; nothing in :mod:`battery_env` or in
the governors' core imports it, and matplotlib is loaded only when figures are drawn.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .plan import Plan, make_plan
from .runs import RunSpec, RunStats, code_version, run_all

__all__ = ["Reproduction", "build_parser", "main", "make_plan", "reproduce", "run_from_args"]

#: Default output directory of the full run (its PNGs and REPORT.md are committed) ...
DEFAULT_OUT = Path("results/paper")
#: ... and of the quick run (so that it never overwrites the full run's report); both share
#: the cache ``results/paper/cache`` (ignored by git) unless ``--out`` is given.
DEFAULT_QUICK_OUT = DEFAULT_OUT / "quick"


@dataclass
class Reproduction:
    """What :func:`reproduce` made.

    Attributes
    ----------
    out_dir : Path
    plan : Plan
    results : dict
        RunSpec -> result dictionary (arrays; see :mod:`governors.paper.runs`).
    summary : dict
        Every number of the report (also written to ``summary.json``).
    headline : str
        The headline table (Markdown), paper vs ours.
    figures : list of Path
    report : Path
    stats : RunStats
        Cached / executed runs and the wall time of the simulations.
    wall_s : float
        Wall time of the whole call [s].
    """

    out_dir: Path
    plan: Plan
    results: dict[RunSpec, dict[str, Any]]
    summary: dict[str, Any]
    headline: str
    figures: list[Path]
    report: Path
    stats: RunStats
    wall_s: float


def _figures(results, plan: Plan, summary: dict[str, Any], out: Path) -> list[Path]:
    from . import figures as F
    from . import paper_numbers as PN

    R = results
    paths = []
    for sc, num, title in (
        ("plating", 2, "Fig. 2: 3C charge pulses (-201 A/m$^2$, 10 s on/off) from OCV 3.88 V"),
        (
            "depletion",
            3,
            "Fig. 3: 7C discharge pulses (+469 A/m$^2$, 10 s on/off) from OCV 3.765 V",
        ),
    ):
        runs = {g: R[plan.pulse(sc, g)] for g in ("none", "mrg", "lmrg", "lmrg_paper")}
        name = "plating_pulses" if sc == "plating" else "depletion_pulses"
        paths.append(F.fig_pulses(runs, sc, title, out / f"fig0{num}_{name}.png"))
        num2 = 6 if sc == "plating" else 7
        title2 = f"Fig. {num2}: MRG vs LMRG, " + title.split(": ", 1)[1]
        paths.append(F.fig_lmrg(runs, sc, title2, out / f"fig0{num2}_mrg_vs_lmrg_{sc}.png"))
    ch = summary["charge"]
    paths.append(
        F.fig_charge(
            R[plan.charge("cccv")],
            R[plan.charge("mrg")],
            {"cccv": ch["cccv"]["t95_min"], "mrg": ch["mrg"]["t95_min"]},
            out / "fig05_cccv_vs_mrg.png",
        )
    )
    if "US06x3" in plan.cycles:
        k = max(plan.scales)
        paths.append(
            F.fig_drive_traces(
                R[plan.drive("US06x3", k, "vo")],
                f"Fig. 8: US06x3 {k:.1f}I, voltage-only 2.8-3.9 V",
                out / "fig08_us06x3_vo.png",
            )
        )
        paths.append(
            F.fig_drive_traces(
                R[plan.drive("US06x3", k, "mrg")],
                f"Fig. 9: US06x3 {k:.1f}I, MRG on the paper's constraints",
                out / "fig09_us06x3_mrg.png",
                with_beta=True,
            )
        )
        per_k = {k: {g: R[plan.drive("US06x3", k, g)] for g in ("mrg", "vo")} for k in plan.scales}
        paths.append(F.fig_temperature_voltage(per_k, out / "fig10_temperature_voltage.png"))
        paths.append(F.fig_power(per_k, out / "fig11_power.png"))
        paths.append(F.fig_histograms(per_k, out / "fig12_power_histogram.png"))
    paths.append(
        F.fig_limits(
            R[plan.limits()],
            "Remark 2: LMRG current limits (eq. 38) and "
            "power capacity (eq. 39), US06x3 1.0I under the MRG",
            out / "remark2_limits.png",
        )
    )
    if summary.get("appendix"):
        from .appendix import fig_fig5_anatomy, fig_sensitivity

        paths.append(fig_sensitivity(summary, out / "appendix_sensitivity.png"))
        paths.append(fig_fig5_anatomy(results, plan, summary, out / "appendix_fig5.png"))
    ours = {(d["cycle"], d["k"]): d["benefits"] for d in summary["drive"].values()}
    paper = {}
    for j, k in enumerate(PN.SCALES):
        for c in PN.CYCLES:
            paper[(c, k)] = {
                "discharge": PN.TABLE_II[(c, "Discharge")][j],
                "charge": PN.TABLE_II[(c, "Charge")][j],
                "energy": PN.TABLE_III[c][j],
            }
    paths.append(
        F.fig_benefits(
            ours, paper, list(plan.scales), list(plan.cycles), out / "tables_2_3_benefits.png"
        )
    )
    return paths


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return _jsonable(x.item())
    return x


def reproduce(
    out_dir: str | os.PathLike | None = None,
    quick: bool = False,
    jobs: int = 1,
    progress: bool = True,
    cache: bool | str | os.PathLike = True,
    command: str | None = None,
    backend: str = "local",
    appendix: str = "full",
) -> Reproduction:
    """Run (or load from the cache) every simulation, write the figures and the report.

    Parameters
    ----------
    out_dir : path, optional
        Output directory (figures, ``REPORT.md``, ``summary.json``); default
        :data:`DEFAULT_OUT` (full) or :data:`DEFAULT_QUICK_OUT` (quick).
    quick : bool
        The quick plan (same code paths, less work; :func:`make_plan`).
    jobs : int
        Worker processes for independent runs (1: in this process).
    progress : bool
        Show a progress bar.
    cache : bool or path
        Where to read and write cached runs: a directory, True (``out_dir/cache``, or
        ``results/paper/cache`` when ``out_dir`` is the default) or False (no cache).
    command : str, optional
        The command line to quote in the report.
    backend : {"local", "ray"}
        Where the runs execute: a local process pool, or Ray tasks on the connected (or a
        local) Ray cluster (:mod:`governors.paper.pool`; same results, ``ray`` extra).
    appendix : {"full", "all"}
        The sensitivity appendix of the full run, or the complete one (every variant's drive
        cycles at every scale; :func:`governors.paper.plan.make_plan`). Ignored with ``quick``.

    Returns
    -------
    Reproduction
    """
    from .report import headline_table, render_report, summarize

    w0 = time.perf_counter()
    if out_dir is None:
        out = DEFAULT_QUICK_OUT if quick else DEFAULT_OUT
        cache_dir = DEFAULT_OUT / "cache"
    else:
        out = Path(out_dir)
        cache_dir = out / "cache"
    if cache is False:
        cache_dir = None
    elif cache is not True:
        cache_dir = Path(cache)
    out.mkdir(parents=True, exist_ok=True)
    plan = make_plan(quick, appendix)
    specs = plan.specs()
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    results, stats = run_all(specs, cache_dir, jobs=jobs, progress=progress, backend=backend)
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    history = (
        None
        if cache_dir is None
        else cache_dir / f"last_run_{'quick' if quick else plan.appendix}.json"
    )
    if history is not None and stats.executed:
        history.write_text(
            json.dumps(
                {
                    "executed": stats.executed,
                    "wall_s": stats.wall_s,
                    "jobs": jobs,
                    "version": code_version(),
                    "load_avg_1min": [load0, load1],
                }
            )
        )
    last = json.loads(history.read_text()) if history is not None and history.is_file() else None
    summary = summarize(results, plan)
    figs = _figures(results, plan, summary, out)
    wall = time.perf_counter() - w0
    meta = {
        "command": command
        or (
            "python scripts/reproduce_paper.py"
            + (" --quick" if quick else "")
            + (" --appendix all" if plan.appendix == "all" and not quick else "")
            + f" --jobs {jobs}"
        ),
        "n_runs": len(specs),
        "cached": stats.cached,
        "jobs": jobs,
        "appendix": None if quick else plan.appendix,
        "wall_s": wall,
        "version": code_version(),
        "last_run": last if last and last.get("version") == code_version() else None,
    }
    report = out / "REPORT.md"
    report.write_text(render_report(summary, meta))
    summary["meta"] = meta
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1))
    return Reproduction(
        out, plan, results, summary, headline_table(summary), figs, report, stats, wall
    )


def build_parser(
    prog: str = "reproduce_paper.py", add_help: bool = True
) -> argparse.ArgumentParser:
    """The command-line arguments of the reproduction (``add_help=False``: as a parent parser,
    e.g. of ``battery-env reproduce``)."""
    ap = argparse.ArgumentParser(
        prog=prog,
        add_help=add_help,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Reproduce the paper's Figs. 2-3, 5-12, Tables I-III and Remark 2 side by "
        "side with its numbers (figures, REPORT.md, summary.json).",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="less work, same code paths (drive cycle US06x3 at 1.0I and 1.4I only; about a "
        "minute on 2 cores)",
    )
    ap.add_argument(
        "--appendix",
        choices=("full", "all"),
        default="full",
        help="the full run's sensitivity appendix (within its time budget: some variants' "
        "drive cycles at 1.4I only or not at all), or all of it (every variant's drive cycles "
        "at every scale; about twice the simulation time)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"output directory (if not given: {DEFAULT_OUT}/, with --quick "
        f"{DEFAULT_QUICK_OUT}/; the cache is then {DEFAULT_OUT}/cache/, else DIR/cache/)",
    )
    ap.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes for independent runs (default here: min(2, CPUs))",
    )
    ap.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where the runs execute: local worker processes, or Ray tasks (at most --jobs at "
        "once) on the cluster of RAY_ADDRESS or a local Ray instance; same results (ray extra)",
    )
    ap.add_argument("--no-cache", action="store_true", help="ignore and do not fill the cache")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv: list[str] | None = None, prog: str = "reproduce_paper.py") -> Reproduction:
    """Command-line entry point: run, print the headline table and where things went."""
    return run_from_args(build_parser(prog).parse_args(argv), prog)


def run_from_args(args: argparse.Namespace, prog: str = "reproduce_paper.py") -> Reproduction:
    """Run the reproduction for parsed arguments of :func:`build_parser` (``prog`` is the command
    quoted in the report)."""
    appendix = getattr(args, "appendix", "full")
    cmd = prog + (" --quick" if args.quick else "")
    cmd += " --appendix all" if appendix == "all" and not args.quick else ""
    cmd += (f" --out {args.out}" if args.out is not None else "") + f" --jobs {args.jobs}"
    backend = getattr(args, "backend", "local")
    cmd += " --backend ray" if backend == "ray" else ""
    rep = reproduce(
        args.out,
        quick=args.quick,
        jobs=args.jobs,
        progress=not args.no_progress,
        cache=not args.no_cache,
        command=cmd,
        backend=backend,
        appendix=appendix,
    )
    print(rep.headline)
    print(
        f"\n{rep.stats.executed} runs simulated, {rep.stats.cached} from the cache; "
        f"report: {rep.report}; {len(rep.figures)} figures in {rep.out_dir}/; "
        f"wall time {rep.wall_s:.1f} s"
    )
    sys.stdout.flush()
    return rep
