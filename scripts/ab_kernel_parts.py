"""CPU cost per call of the compiled kernel's parts, old package copy against this one, in one
process (timings interleaved, best of several repeats): the measurement behind the kernel's
per-part optimisations.

Usage::

    PYTHONPATH=.:/tmp/old_x python scripts/ab_kernel_parts.py --old battery_env_main \
        [--params paper chen2020 marquis2019]
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from kernel_parts import PARTS, make_parts, probe  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", required=True, help="importable name of the old package copy")
    ap.add_argument("--params", nargs="+", default=["paper", "chen2020", "marquis2019"])
    ap.add_argument("--reps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument(
        "--parts", nargs="+", type=int, default=list(range(len(PARTS))), help=f"of {PARTS}"
    )
    args = ap.parse_args(argv)
    pkgs = {"old": args.old, "new": "battery_env"}
    loops = {
        tag: make_parts(importlib.import_module(p + ".model.kernel")) for tag, p in pkgs.items()
    }
    for params in args.params:
        pr = {tag: probe(p, params) for tag, p in pkgs.items()}
        best = {(t, w): np.inf for t in pkgs for w in args.parts}
        for t in pkgs:
            for w in args.parts:
                loops[t](*pr[t], 1, w)
        for _ in range(args.repeats):
            for w in args.parts:
                for t in pkgs:
                    c0 = time.process_time()
                    loops[t](*pr[t], args.reps, w)
                    dt = (time.process_time() - c0) / args.reps * 1e6
                    best[t, w] = min(best[t, w], dt)
        print(f"\n{params}: CPU us per call (best of {args.repeats} x {args.reps})")
        print("| part | old | new | new/old |\n|---|---:|---:|---:|")
        for w in args.parts:
            o, n = best["old", w], best["new", w]
            print(f"| {PARTS[w]} | {o:.2f} | {n:.2f} | {n / o:.3f} |")


if __name__ == "__main__":
    main()
