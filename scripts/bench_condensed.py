"""Closed-loop 1 s steps with the condensed Newton against the banded one, in one process.

For each parameter set, two models of the same set: one built with
``battery_env.model.compiled.CLOSED_LOOP_CONDENSE`` on (the default: finite-volume-particle
models solve Newton with the particle unknowns condensed out), one with it off (the full
banded Newton of ``kernel.newton_step``). Both step the same trajectory from SOC 0.5
(currents uniform in [-1, 1] C, new every ``--every`` steps, 1 s steps), interleaved,
``--repeats`` times; reported: best CPU us per ``DFN.step`` of each, their ratio, and the
largest voltage difference between the two trajectories.

    python scripts/bench_condensed.py [--sets chen2020 prada2013 paper] [--every 10 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import battery_env.model.compiled as compiled  # noqa: E402
from battery_env import DFN  # noqa: E402


def _model(name: str, condensed: bool, thermal: bool | None) -> DFN:
    old = compiled.CLOSED_LOOP_CONDENSE
    compiled.CLOSED_LOOP_CONDENSE = condensed
    try:
        return DFN(name) if thermal is None else DFN(name, thermal=thermal)
    finally:
        compiled.CLOSED_LOOP_CONDENSE = old


def compare(name: str, every: int, steps: int, repeats: int, thermal: bool | None) -> dict:
    """One row: CPU us per step of the banded and the condensed Newton, interleaved."""
    rng = np.random.default_rng(0)
    sched = np.repeat(rng.uniform(-1.0, 1.0, steps // every + 1), every)[:steps]
    models = {flag: _model(name, flag, thermal) for flag in (False, True)}
    best = dict.fromkeys(models, np.inf)
    volts: dict[bool, np.ndarray] = {}
    for _ in range(repeats):
        for flag, m in models.items():
            s = m.initial_state(soc=0.5)
            v = np.empty(steps)
            c0 = time.process_time()
            for k in range(steps):
                s, out = m.step(s, float(sched[k]) * m.one_c, 1.0)
                v[k] = out.voltage
            best[flag] = min(best[flag], (time.process_time() - c0) / steps * 1e6)
            volts[flag] = v
    m = models[True]
    return {
        "set": name,
        "thermal": m.thermal,
        "condensed": m._engine.cond is not None,
        "every": every,
        "banded_us": best[False],
        "condensed_us": best[True],
        "ratio": best[False] / best[True],
        "max_dv": float(np.abs(volts[True] - volts[False]).max()),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", nargs="+", default=["chen2020", "prada2013", "paper"])
    ap.add_argument("--every", nargs="+", type=int, default=[10, 1])
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--thermal", choices=["default", "on", "off"], default="default")
    ap.add_argument("--out", type=Path, default=None, help="write the markdown table here")
    args = ap.parse_args(argv)
    if min(args.every) < 1 or args.steps < 1 or args.repeats < 1:
        ap.error("--every, --steps and --repeats must be >= 1")
    thermal = {"default": None, "on": True, "off": False}[args.thermal]
    load0 = os.getloadavg()
    lines = [
        "| set | thermal | condensed? | current changes | banded Newton | condensed Newton "
        "| banded / condensed | max dV |",
        "|---|---|---|---|---:|---:|---:|---:|",
    ]
    for name in args.sets:
        for every in args.every:
            r = compare(name, every, args.steps, args.repeats, thermal)
            lines.append(
                f"| {name} | {r['thermal']} | {'yes' if r['condensed'] else 'no'} "
                f"| every {every} s | {r['banded_us']:.1f} us | {r['condensed_us']:.1f} us "
                f"| {r['ratio']:.2f}x | {r['max_dv']:.1e} V |"
            )
            print(lines[-1], flush=True)
    head = (
        f"`python scripts/bench_condensed.py {' '.join(sys.argv[1:] if argv is None else argv)}`"
        f" (CPU us per 1 s `DFN.step`, best of {args.repeats} interleaved runs of {args.steps} "
        f"steps; load average {load0[0]:.1f} -> {os.getloadavg()[0]:.1f})\n\n"
    )
    text = head + "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
