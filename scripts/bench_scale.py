"""Scale benchmark: cell-steps per second against the number of cells N, in one run.

Section ``model`` (this file's first section) measures, for every N of ``--n``:

* ``loop``: a Python loop over N single cells, each ``DFN.step`` plus its constraint margins
  (``ConstraintSet.margins`` of the step's outputs): what one gets without batching;
* ``batch tK``: :class:`battery_env.BatchDFN` with ``threads=K`` for every K of
  ``--threads``, one ``step`` call for all N cells plus the margins of all of them
  (``ConstraintSet.margins_batch``).

Every implementation does the same work: N cells from SOC 0.5 through the same per-cell
current sequence (uniform in [-1, 1] C per cell, new values every 10 steps, 1 s steps). The
machine is shared with other jobs, so the implementations are measured side by side: for
every N the loop and each batch run alternate ``--repeats`` times (each about
``--seconds``), and every ratio is taken between runs of the same round (median over rounds).
Read the ratios; the absolute rates move with the machine's load (the load average is
recorded). ``cpu_ratio_vs_loop`` is the same ratio in CPU seconds of this process and
``cpu_us_per_cell_step`` the CPU cost of one cell-step (both threads counted): the work,
whatever share of the machine the process got.

Section ``kernel`` (``--sections kernel``) gives the CPU cost of the parts of one compiled
Newton step of a single cell (assembly, banded LU, band solve, flux projection), written to
``<out>/kernel_parts.md`` and ``.json``.

Section ``long`` (``--sections long``): one ``BatchDFN.step`` of 3000 s for every cell (each
cell's error-controlled long step, in threads with ``threads=2``) against a loop of
``DFN.step``, and likewise ``BatchDFN.simulate_until`` (every cell's full discharge to its
voltage cut-off) against a loop of ``DFN.simulate_until``; chen2020 1C from SOC 1, N from
``--n`` up to 64; ``<out>/long_steps.md``.

More sections (the native vector env, SB3 vector envs, ...) register themselves in
:data:`SECTIONS` as ``name -> function(args) -> list of row dicts``; every row has at least
``section, impl, n, threads, cell_steps_per_s, ratio_vs_loop``.

Usage::

    python scripts/bench_scale.py [--sections model] [--params paper] \\
        [--n 1 4 16 64 256 1024] [--threads 1 2] [--seconds 1.0] [--repeats 3] \\
        [--out results/scale]

writes ``<out>/scale.csv``, ``<out>/scale.json``, ``<out>/scale.md`` (the README table)
and ``<out>/scaling.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# numba's OpenMP workers spin while they wait; on a shared machine that burns the share of
# the process (threads=2 ran at 0.1x of threads=1 at N = 4 here). Set before numba starts.
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

from battery_env import DFN, BatchDFN, constraints  # noqa: E402

SECTIONS: dict[str, Callable[[argparse.Namespace], list[dict]]] = {}


def section(name: str):
    """Register a benchmark section."""

    def deco(fn):
        SECTIONS[name] = fn
        return fn

    return deco


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def current_schedule(n: int, one_c: np.ndarray, n_steps: int, seed: int = 0) -> np.ndarray:
    """``(n_steps, n)`` per-cell currents: uniform in [-1, 1] C, new every 10 steps."""
    rng = np.random.default_rng(seed)
    blocks = rng.uniform(-1.0, 1.0, size=(n_steps // 10 + 1, n)) * one_c
    return np.repeat(blocks, 10, axis=0)[:n_steps]


def _loop_runner(model: DFN, cs, n: int, schedule: np.ndarray):
    """``run(steps)``: N single cells from SOC 0.5 through ``steps`` rows of the schedule."""
    sched = schedule.tolist()
    s0 = model.initial_state(soc=0.5)

    def run(steps: int) -> None:
        states = [s0] * n
        for k in range(steps):
            row = sched[k]
            for i in range(n):
                states[i], out = model.step(states[i], row[i], 1.0)
                cs.margins(out)

    return run


def _batch_runner(bm: BatchDFN, cs, schedule: np.ndarray):
    """``run(steps)``: the same trajectories in one BatchDFN."""
    bs0 = bm.initial_state(soc=0.5)

    def run(steps: int) -> None:
        bs = bs0
        for k in range(steps):
            bs, out = bm.step(bs, schedule[k], 1.0)
            cs.margins_batch(out)
            if out.failed.any():  # pragma: no cover - the schedule stays inside the domain
                raise RuntimeError(f"bench: a cell failed: {out.messages}")

    return run


def _timed(run, steps: int) -> tuple[float, float]:
    """(wall, CPU) seconds of ``run(steps)``."""
    w0, c0 = time.perf_counter(), time.process_time()
    run(steps)
    return time.perf_counter() - w0, time.process_time() - c0


@section("model")
def bench_model(args: argparse.Namespace) -> list[dict]:
    """Batched model (threads 1, 2, ...) against a Python loop of single cells.

    Every implementation does the same work in a round: N cells from SOC 0.5 at rest through
    the same ``steps`` rows of the current schedule (a multiple of 10, so whole blocks of
    constant current, sized from the loop's warm-up to take about ``--seconds``).
    """
    model = DFN(args.params)
    cs = constraints.default_for(model.params)
    rows = []
    for n in args.n:
        schedule = current_schedule(n, np.full(n, model.one_c), 400, seed=args.seed)
        impls = {"loop": (_loop_runner(model, cs, n, schedule), 1)}
        for t in args.threads:
            bm = BatchDFN(args.params, n, threads=t)
            runner = _batch_runner(bm, cs, schedule)
            runner(2)  # warm-up (and the compile on a cold cache)
            impls[f"batch t{t}"] = (runner, t)
        wall, _ = _timed(impls["loop"][0], 10)
        steps = int(np.clip(10 * round(args.seconds / wall), 10, 400))
        wall_rate: dict[str, list[float]] = {k: [] for k in impls}
        cpu_rate: dict[str, list[float]] = {k: [] for k in impls}
        for r in range(args.repeats):
            for name, (runner, _) in impls.items():
                wall, cpu = _timed(runner, steps)
                wall_rate[name].append(n * steps / wall)
                cpu_rate[name].append(n * steps / cpu)
            _progress(
                f"model N={n:5d} ({steps} steps) round {r + 1}/{args.repeats}: "
                + ", ".join(f"{k} {v[-1]:,.0f}" for k, v in wall_rate.items())
            )
        loop_w = np.array(wall_rate["loop"])
        loop_c = np.array(cpu_rate["loop"])
        for name, (_, t) in impls.items():
            w = np.array(wall_rate[name])
            c = np.array(cpu_rate[name])
            rows.append(
                {
                    "section": "model",
                    "impl": name if name == "loop" else "BatchDFN",
                    "n": n,
                    "threads": t,
                    "steps": steps,
                    "cell_steps_per_s": float(np.median(w)),
                    "ratio_vs_loop": float(np.median(w / loop_w)),
                    "cpu_ratio_vs_loop": float(np.median(c / loop_c)),
                    "cpu_us_per_cell_step": float(1e6 / np.median(c)),
                    "rounds_wall": [float(x) for x in w],
                }
            )
    return rows


# -- environment sections (branch vecenv): scripts/bench_scale_env.py -----------------------
@section("env")
def bench_env(args: argparse.Namespace) -> list[dict]:
    """Native vector env vs SyncVectorEnv, SB3 DummyVecEnv and SubprocVecEnv of single envs
    (FastCharge, same seeds and actions; native rows say whether the trajectory is identical
    to SyncVectorEnv's). ``ratio_vs_loop`` is over SyncVectorEnv."""
    from scripts.bench_scale_env import env_rows

    return env_rows(list(args.n), threads=list(args.threads), repeats=args.repeats, log=_progress)


@section("train")
def bench_train(args: argparse.Namespace) -> list[dict]:
    """SB3 PPO timesteps/s on the native vector env and on a DummyVecEnv (N = 16)."""
    from scripts.bench_scale_env import train_rows

    return train_rows(16, 2048, log=_progress)


@section("trajectory")
def bench_trajectory(args: argparse.Namespace) -> list[dict]:
    """Whole 1C discharge and charge to the voltage cut-off (marquis2019 and chen2020): our
    long steps with the kept factorisation (now) and with a fresh one in every solve
    (before), interleaved, our 1 s steps, and PyBaMM's IDAKLU solve when it can run
    (``--pybamm-python``); ``scripts/bench_model.whole_trajectory``."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_model import whole_trajectory

    rows = []
    for name in args.trajectory_sets:
        for r in whole_trajectory(
            name,
            passes=max(3, args.repeats),
            pybamm_mesh=args.pybamm_mesh,
            pybamm_python=args.pybamm_python,
            compare_reuse=True,
        ):
            r.update(section="trajectory", params=name)
            _progress(f"trajectory {name} {r['case']}: {r['method']}: {r['cpu_ms']:.1f} CPU ms")
            rows.append(r)
    return rows


@section("kernel")
def bench_kernel(args: argparse.Namespace) -> list[dict]:
    """CPU microseconds of the parts of one compiled Newton step (single cell, in numba).

    At the state after 20 steps of 1C from SOC 0.5, for the BDF2 step that follows: one
    residual + Jacobian assembly, one banded LU (with the copy it factorises), one band
    solve, one flux projection, and the whole ``newton_step``. Best of 5 runs of 2000 calls.
    """
    sys.path.insert(0, str(ROOT / "scripts"))
    from kernel_parts import make_parts, part_costs, probe

    from battery_env.model import kernel as _k

    names = {
        "assemble+jac": "assembly (residual + Jacobian)",
        "band_lu": "banded LU (+ copy)",
        "band_solve": "band solve",
        "_project_fluxes": "flux projection",
        "newton_step (whole)": "newton_step (whole)",
    }
    best, its = part_costs(
        make_parts(_k), probe("battery_env", args.params), which=[0, 2, 3, 5, 8], reps=2000
    )
    rows = [
        {"section": "kernel", "part": names[k], "cpu_us": float(us), "params": args.params}
        for k, us in best.items()
    ]
    rows[-1]["newton_iterations"] = int(its)
    for r in rows:
        _progress(f"kernel {r['part']}: {r['cpu_us']:.1f} us")
    return rows


#: the long-step section: chen2020 1C discharges of LONG_DT s as one step per cell
LONG_SET, LONG_DT = "chen2020", 3000.0


@section("long")
def bench_long(args: argparse.Namespace) -> list[dict]:
    """Long steps of many cells: one ``BatchDFN.step`` of ``LONG_DT`` s (each cell's
    error-controlled long step; its compiled loops release the GIL, so ``threads`` run them
    in Python threads) against a loop of single ``DFN.step`` calls, and one
    ``BatchDFN.simulate_until`` (each cell's discharge to its cut-off) against a loop of
    ``DFN.simulate_until``, 1C from SOC 1, per-cell
    rate constants spread 0.8-1.2x, isothermal; N from ``--n`` up to 64. Interleaved round
    by round; medians of ``--repeats`` rounds."""
    from battery_env.params import get

    base = get(LONG_SET)
    rows = []
    for n in [n for n in args.n if n <= 64]:
        k_n = base.k_n * np.linspace(0.8, 1.2, n)
        bms = {t: BatchDFN(LONG_SET, n, cell_params={"k_n": k_n}, thermal=False, threads=t)
               for t in args.threads}  # fmt: skip
        models = list(bms[args.threads[0]].models)
        bs0 = {t: bm.initial_state(soc=1.0) for t, bm in bms.items()}
        s0 = [m.initial_state(soc=1.0) for m in models]

        calls = {
            "step": (
                lambda m, s: m.step(s, m.one_c, LONG_DT),
                lambda bm, b: bm.step(b, bm.one_c, LONG_DT),
            ),
            "simulate_until": (
                lambda m, s: m.simulate_until(s, m.one_c, 4 * LONG_DT, "voltage"),
                lambda bm, b: bm.simulate_until(b, bm.one_c, 4 * LONG_DT, "voltage"),
            ),
        }
        impls = {}
        for call, (single, batch) in calls.items():
            impls[(call, "loop")] = (
                lambda f=single, ms=models, ss=s0: [f(m, s) for m, s in zip(ms, ss, strict=True)],
                1,
            )
            for t, bm in bms.items():
                impls[(call, f"batch t{t}")] = (lambda bm=bm, b=bs0[t], f=batch: f(bm, b), t)
        for fn, _ in impls.values():
            fn()  # warm-up
        times: dict[tuple, list[tuple[float, float]]] = {k: [] for k in impls}
        for r in range(args.repeats):
            for key, (fn, _) in impls.items():
                times[key].append(_timed(lambda _steps, fn=fn: fn(), 0))
            _progress(f"long N={n} round {r + 1}/{args.repeats}")
        for (call, name), (_, t) in impls.items():
            loop_w = np.array([w for w, _ in times[(call, "loop")]])
            w = np.array([x for x, _ in times[(call, name)]])
            c = np.array([x for _, x in times[(call, name)]])
            rows.append(
                {
                    "section": "long",
                    "call": call,
                    "impl": name if name == "loop" else "BatchDFN",
                    "n": n,
                    "threads": t,
                    "wall_ms": float(np.median(w) * 1e3),
                    "cpu_ms": float(np.median(c) * 1e3),
                    "cells_per_s": float(n / np.median(w)),
                    "speedup_vs_loop": float(np.median(loop_w / w)),
                }
            )
    return rows


def write_results(rows: list[dict], out: Path, meta: dict) -> None:
    """CSV, JSON, the markdown table and the scaling plot."""
    out.mkdir(parents=True, exist_ok=True)
    parts = [r for r in rows if "cpu_us" in r]
    traj = [r for r in rows if r.get("section") == "trajectory"]
    long = [r for r in rows if r.get("section") == "long"]
    if long:
        what = {
            "step": f"`step`, {LONG_DT:g} s",
            "simulate_until": "`simulate_until`, to `v_min`",
        }
        lines = [
            "| call (1C from SOC 1, every cell) | N | implementation | threads | wall ms "
            "| CPU ms | cells per s | speed-up vs loop |",
            "|---|---:|---|---:|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {what[r['call']]} | {r['n']} | {r['impl']} | {r['threads']} | "
            f"{r['wall_ms']:.1f} | {r['cpu_ms']:.1f} | {r['cells_per_s']:.0f} | "
            f"{r['speedup_vs_loop']:.2f}x |"
            for r in sorted(long, key=lambda r: (r["call"] != "step", r["n"]))
        ]
        (out / "long_steps.md").write_text("\n".join(lines) + "\n")
        (out / "long_steps.json").write_text(json.dumps({"meta": meta, "rows": long}, indent=1))
        print("\n".join(lines))
    rows = [r for r in rows if "cell_steps_per_s" in r]
    if traj:
        sys.path.insert(0, str(ROOT / "scripts"))
        from bench_model import pass_ratio

        lines = [
            "| set | case | method | wall ms | CPU ms | (internal) steps "
            "| vs 1 s: max dV [mV], event dt [s] | wall / long steps | CPU / long steps "
            "| CPU / long steps, median of passes |",
            "|---|---|---|---:|---:|---:|---|---:|---:|---:|",
        ]
        base = {
            (r["params"], r["case"]): r
            for r in traj
            if r["method"].startswith("battery_env long steps (simulate_until")
        }
        for r in traj:
            acc = f"{r['dv_mv']:.3f}, {r['dt_event']:+.3f}" if "dv_mv" in r else ""
            b = base[(r["params"], r["case"])]
            lines.append(
                f"| {r['params']} | {r['case']} | {r['method']} | {r['wall_ms']:.1f} "
                f"| {r['cpu_ms']:.1f} | {r['steps']} | {acc} "
                f"| {r['wall_ms'] / b['wall_ms']:.1f}x | {r['cpu_ms'] / b['cpu_ms']:.1f}x "
                f"| {pass_ratio(r)} |"
            )
        (out / "trajectory.md").write_text("\n".join(lines) + "\n")
        (out / "trajectory.json").write_text(json.dumps({"meta": meta, "rows": traj}, indent=1))
        print("\n".join(lines))
    if parts:
        lines = ["| part of one Newton step | CPU us |", "|---|---|"]
        lines += [f"| {r['part']} | {r['cpu_us']:.1f} |" for r in parts]
        (out / "kernel_parts.md").write_text("\n".join(lines) + "\n")
        (out / "kernel_parts.json").write_text(json.dumps({"meta": meta, "rows": parts}, indent=1))
        print("\n".join(lines))
    if not rows:
        return
    keys = ["section", "impl", "n", "threads", "steps", "cell_steps_per_s", "ratio_vs_loop"]
    keys += ["cpu_ratio_vs_loop", "cpu_us_per_cell_step"]
    with open(out / "scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (out / "scale.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    lines = [
        "| section | implementation | threads | "
        + " | ".join(f"N={n}" for n in sorted({r["n"] for r in rows}))
        + " |",
    ]
    ns = sorted({r["n"] for r in rows})
    lines.append("|" + "---|" * (3 + len(ns)))
    groups: dict[tuple, dict[int, dict]] = {}
    for r in rows:
        groups.setdefault((r["section"], r["impl"], r["threads"]), {})[r["n"]] = r
    for (sec, impl, t), by_n in groups.items():
        cells = []
        for n in ns:
            r = by_n.get(n)
            if r is None:
                cells.append("")
            elif impl == "loop":
                cells.append(f"{r['cell_steps_per_s']:,.0f}")
            else:
                cells.append(f"{r['cell_steps_per_s']:,.0f} ({r['ratio_vs_loop']:.1f}x)")
        lines.append(f"| {sec} | {impl} | {t} | " + " | ".join(cells) + " |")
    (out / "scale.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot_scaling(groups, meta, out / "scaling.png")


def plot_scaling(groups: dict[tuple, dict[int, dict]], meta: dict, path: Path) -> None:
    """Cell-steps per second against N: the model (left) and the environments (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.4), sharey=True)
    panels = {"model": axes[0], "env": axes[1], "train": axes[1]}
    colors = plt.get_cmap("tab10").colors
    used = {id(ax): 0 for ax in axes}
    for (sec, impl, t), by_n in groups.items():
        ax = panels.get(sec)
        if ax is None:
            continue
        x = sorted(by_n)
        y = [by_n[n]["cell_steps_per_s"] for n in x]
        c = colors[used[id(ax)] % len(colors)]
        used[id(ax)] += 1
        base = impl in ("loop", "SyncVectorEnv") or impl.startswith("SB3")
        label = f"{impl}" if sec != "train" else f"training: {impl}"
        if sec != "train":
            label += f" ({t} thread{'s' * (t > 1)})"
        ax.loglog(
            x, y, "--" if base else "-", color=c, marker="s" if sec == "train" else "o",
            ms=4, label=label,
        )  # fmt: skip
    titles = ("the batched model (BatchDFN) vs a loop", "environments")
    for ax, title in zip(axes, titles, strict=True):
        ax.axhline(50000, color="grey", lw=0.8, ls=":", label="goal: 50,000 at N = 256")
        ax.set_xlabel("cells N")
        ax.set_title(title, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylim(top=1e6)  # room for the legend above the goal line
        ax.legend(fontsize=6.5, loc="upper left", ncol=2)
    axes[0].set_ylabel("cell-steps per second (wall)")
    load = meta.get("loadavg_start", [float("nan")])[0]
    fig.suptitle(
        f"{meta['params']}: 1 s steps, currents in +-1C, margins computed; 2 cores "
        f"(load average {load:.1f} at the start)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def replot(out: Path) -> None:
    """Redraw ``out/scaling.png`` from ``out/scale.json`` (no benchmarking)."""
    data = json.loads((out / "scale.json").read_text())
    groups: dict[tuple, dict[int, dict]] = {}
    for r in data["rows"]:
        groups.setdefault((r["section"], r["impl"], r["threads"]), {})[r["n"]] = r
    plot_scaling(groups, data["meta"], out / "scaling.png")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sections", nargs="+", default=["model"])
    ap.add_argument("--params", default="paper")
    ap.add_argument("--n", nargs="+", type=int, default=[1, 4, 16, 64, 256, 1024])
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results" / "scale"))
    ap.add_argument("--trajectory-sets", nargs="+", default=["marquis2019", "chen2020"])
    ap.add_argument("--pybamm-mesh", nargs="+", type=int, default=[20])
    ap.add_argument("--pybamm-python", type=Path, default=None)
    ap.add_argument(
        "--replot", action="store_true", help="only redraw --out/scaling.png from its scale.json"
    )
    args = ap.parse_args(argv)
    if args.replot:
        replot(Path(args.out))
        return
    unknown = [s for s in args.sections if s not in SECTIONS]
    if unknown:
        ap.error(f"--sections: unknown {unknown}; known: {list(SECTIONS)}")
    load0 = os.getloadavg()
    t0 = time.time()
    rows: list[dict] = []
    for name in args.sections:
        rows += SECTIONS[name](args)
    meta = {
        "params": args.params,
        "n": args.n,
        "threads": args.threads,
        "seconds": args.seconds,
        "repeats": args.repeats,
        "cpu_count": os.cpu_count(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "platform": platform.platform(),
        "loadavg_start": load0,
        "loadavg_end": os.getloadavg(),
        "wall_s": time.time() - t0,
        "command": " ".join(["python", "scripts/bench_scale.py", *sys.argv[1:]]),
    }
    write_results(rows, Path(args.out), meta)
    _progress(f"load average start {load0}, end {meta['loadavg_end']}")


if __name__ == "__main__":
    main()
