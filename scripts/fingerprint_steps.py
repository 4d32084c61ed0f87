"""Bit-for-bit fingerprints of closed-loop steps, to show a change keeps them identical.

Steps of at most 60 s must give the same bits before and after a speed-up (the paper
reproduction and the agents depend on them). This records, for six models (paper thermal and
isothermal, marquis2019, chen2020 thermal and isothermal, prada2013), a single cell through
random currents (jumps every 7 steps, -2.5C to 2.5C, step lengths 0.5 to 60 s, domain exits
restarted from rest) and a 6-cell ``BatchDFN`` with per-cell rate constants and contact
resistances (threads 1 and 2): every scalar output and state sum per step, and every batch
row of outputs, states, sensitivities and statuses. Run it on two checkouts and compare::

    PYTHONPATH=/path/to/old python scripts/fingerprint_steps.py /tmp/old.npz
    PYTHONPATH=. python scripts/fingerprint_steps.py /tmp/new.npz --compare /tmp/old.npz

The comparison prints ``identical`` when every array matches bit for bit (NaNs included).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from battery_env import DFN, BatchDFN
from battery_env.model.outputs import SCALAR_OUTPUTS

NAMES = tuple(SCALAR_OUTPUTS)
CASES = (
    ("paper", True, 400),
    ("paper", False, 200),
    ("marquis2019", False, 200),
    ("chen2020", False, 120),
    ("chen2020", True, 80),
    ("prada2013", False, 100),
)
DTS = (1.0, 1.0, 2.0, 10.0, 30.0, 60.0, 0.5)


def fingerprints() -> dict[str, np.ndarray]:
    """The fingerprint arrays, by case name."""
    out = {}
    rng = np.random.default_rng(1)
    for name, thermal, n in CASES:
        m = DFN(name, thermal=thermal)
        s = m.initial_state(soc=0.5)
        rows = []
        c = 0.0
        for k in range(n):
            if k % 7 == 0:
                c = float(rng.uniform(-2.5, 2.5)) * m.one_c
            try:
                s, o = m.step(s, c, DTS[(k // 7) % len(DTS)])
            except Exception:  # a domain exit: restart from rest
                rows.append(np.full(len(NAMES) + 3, -1.0))
                s = m.initial_state(soc=float(rng.uniform(0.3, 0.7)))
                continue
            d = o.as_dict()
            sens = 0.0 if s.sens is None else float(s.sens.sum())
            rows.append(np.array([d[k2] for k2 in NAMES] + [s.x.sum(), s.z.sum(), sens]))
        out[f"{name}_{thermal}"] = np.array(rows)
        n_cells = 6
        cp = {
            "k_n": m.params.k_n * np.linspace(0.5, 1.5, n_cells),
            "R_c": np.linspace(0.0, 2e-3, n_cells),
        }
        for threads in (1, 2):
            bm = BatchDFN(name, n_cells, thermal=thermal, cell_params=cp, threads=threads)
            bs = bm.initial_state(soc=np.linspace(0.3, 0.7, n_cells))
            r2 = np.random.default_rng(2)
            mats = []
            cur = np.zeros(n_cells)
            for k in range(n // 2):
                if k % 5 == 0:
                    cur = r2.uniform(-2.0, 2.0, n_cells) * bm.one_c
                bs, o = bm.step(bs, cur, DTS[(k // 5) % 6])
                mats.append(
                    np.concatenate(
                        [
                            o.matrix.ravel(),
                            bs.x.ravel(),
                            bs.z.ravel(),
                            bs.sens.ravel(),
                            o.status.astype(float),
                        ]
                    )  # fmt: skip
                )
            out[f"batch_{name}_{thermal}_t{threads}"] = np.array(mats)
    return out


def compare(a: dict, b: dict) -> int:
    """Print the arrays that differ; returns their number."""
    bad = 0
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if x is None or y is None or x.shape != y.shape:
            print(f"DIFF {k}: missing or shape")
            bad += 1
        elif not np.array_equal(x.view(np.int64), y.view(np.int64)):
            print(f"DIFF {k}: max |difference| {np.nanmax(np.abs(x - y)):.3g}")
            bad += 1
    print("identical" if bad == 0 else f"{bad} of {len(a)} arrays differ")
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="write the fingerprints here (.npz)")
    ap.add_argument("--compare", help="an earlier fingerprint file to compare with")
    args = ap.parse_args(argv)
    fp = fingerprints()
    np.savez(args.out, **fp)
    if args.compare:
        old = np.load(args.compare)
        return int(compare({k: old[k] for k in old.files}, fp) != 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
