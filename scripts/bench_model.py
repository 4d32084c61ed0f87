"""Benchmark: milliseconds per 1 s DFN step, ours against PyBaMM's IDAKLU, in one run.

Usage::

    python scripts/bench_model.py            # ours only (PyBaMM not importable)
    /path/to/pybamm-venv/bin/python scripts/bench_model.py   # side by side, with ratios
    python scripts/bench_model.py --compare /path/to/old/checkout   # old code vs this one

``--compare`` times two checkouts of the project in alternating subprocesses (old, new, old,
new, ...) on the same profile and reports each one's best and the new/old ratio: the way to
show a change did not make the step slower on a shared, noisy machine.

The profile is the stored dynamic PyBaMM reference profile (tests/data/pybamm/dynamic.csv:
pulses between -3C and +3C on the Marquis2019 cell). Each figure is the best of a few passes
(the machines are shared); ours is timed per ``model.step`` call including its outputs,
PyBaMM's per ``solver.step`` call (its outputs not read), both after warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if not os.environ.get("BENCH_MODEL_WORKER"):  # a --compare worker imports its PYTHONPATH's
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from battery_env import DFN  # noqa: E402

PROFILE_CSV = ROOT / "tests" / "data" / "pybamm" / "dynamic.csv"


def load_profile() -> np.ndarray:
    rows = PROFILE_CSV.read_text().splitlines()
    col = rows[0].split(",").index("current")
    return np.array([float(r.split(",")[col]) for r in rows[1:]])


def time_ours(profile: np.ndarray, thermal: bool, mesh=None, passes: int = 3) -> dict:
    model = DFN("marquis2019", thermal=thermal, mesh=mesh)
    s0 = model.initial_state(theta_n=0.8, theta_p=0.6)
    model.step(s0, 1.0, 1.0)  # compile / load the kernel cache
    wall, cpu = [], []
    for _ in range(passes):
        s = s0
        w0, c0 = time.perf_counter(), time.process_time()
        for current in profile:
            s, _ = model.step(s, float(current), 1.0)
        wall.append((time.perf_counter() - w0) / len(profile) * 1e3)
        cpu.append((time.process_time() - c0) / len(profile) * 1e3)
    return {"wall_ms": min(wall), "cpu_ms": min(cpu)}


def compare(old_root: Path, rounds: int, passes: int) -> None:
    """Old checkout against this one, alternating subprocesses; best ms per step of each."""
    roots = {"old": Path(old_root).resolve(), "new": ROOT}
    best: dict[tuple[str, bool], float] = {}
    for _ in range(rounds):
        for label, root in roots.items():
            env = dict(os.environ, PYTHONPATH=str(root), BENCH_MODEL_WORKER="1")
            cmd = [sys.executable, str(Path(__file__).resolve()), "--worker"]
            cmd += ["--passes", str(passes)]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            for thermal, ms in json.loads(out.stdout.strip().splitlines()[-1]):
                key = (label, thermal)
                best[key] = min(best.get(key, np.inf), ms)
    print(f"Old: {roots['old']}\nNew: {roots['new']}\n")
    print("| model (Marquis2019, 10/5/10, Pade-3) | old ms/step | new ms/step | new / old |")
    print("|---|---:|---:|---:|")
    for thermal in (False, True):
        o, n = best[("old", thermal)], best[("new", thermal)]
        name = "lumped thermal" if thermal else "isothermal"
        print(f"| {name} | {o:.4f} | {n:.4f} | {n / o:.3f} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--compare", type=Path, help="an old checkout to time against this one")
    ap.add_argument("--rounds", type=int, default=5, help="alternations with --compare")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument(
        "--pybamm-mesh",
        type=int,
        nargs="*",
        default=[20, 40],
        help="PyBaMM points per region and per particle",
    )
    args = ap.parse_args(argv)
    if args.compare is not None:
        compare(args.compare, args.rounds, args.passes)
        return
    profile = load_profile()
    if args.worker:  # one timing per thermal flag, as JSON, for compare()
        res = [(t, time_ours(profile, t, passes=args.passes)["wall_ms"]) for t in (False, True)]
        print(json.dumps(res))
        return
    rows = []
    for thermal in (False, True):
        r = time_ours(profile, thermal, passes=args.passes)
        rows.append(
            (
                f"battery_env DFN 10/5/10, Pade-3, {'lumped thermal' if thermal else 'isothermal'}",
                r["wall_ms"],
                r["cpu_ms"],
            )
        )
    ours_iso = rows[0][1]
    try:
        import pybamm  # noqa: F401
        from pybamm_common import time_steps
    except ImportError:
        print("(PyBaMM not importable: ours only)\n")
        pybamm_rows = []
    else:
        pybamm_rows = []
        for pts in args.pybamm_mesh:
            best = min(
                time_steps(profile, pts, thermal=False)["ms_per_step"] for _ in range(args.passes)
            )
            pybamm_rows.append(
                (
                    f"PyBaMM {pybamm.__version__} DFN IDAKLU solver.step, {pts} pts",
                    best,
                    float("nan"),
                )
            )
    print(f"Profile: {len(profile)} steps of 1 s (tests/data/pybamm/dynamic.csv), Marquis2019\n")
    print("| model | ms per step (wall) | ms per step (CPU) | PyBaMM / ours (isothermal) |")
    print("|---|---:|---:|---:|")
    for name, wall, cpu in rows + pybamm_rows:
        ratio = f"{wall / ours_iso:.1f}x" if name.startswith("PyBaMM") else ""
        cpu_s = "" if np.isnan(cpu) else f"{cpu:.3f}"
        print(f"| {name} | {wall:.3f} | {cpu_s} | {ratio} |")


if __name__ == "__main__":
    main()
