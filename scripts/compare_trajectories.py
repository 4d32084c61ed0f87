"""Old against new model, trajectory by trajectory: how far a kernel change moves the results.

For a change that is allowed to move result bits (a cheaper Newton rule, cheaper material
functions), this measures by how much, side by side in one process against another
checkout's package copied under another name (as for ``scripts/speed_compare.py``). Every
parameter set, isothermal and (where it has thermal data) thermal, runs ``--cells`` cells of
a :class:`~battery_env.BatchDFN` through three closed-loop schedules of 1 s steps:

* ``hold10``: currents uniform in [-1, 1] C, new every 10 steps (the scale benchmark's);
* ``jump``: the same, new every step;
* ``charge``: charging currents uniform in [-3, 0] C, new every step (the FastCharge env's);

and one long step per set (``DFN.simulate_until`` of a 1C discharge to the voltage cut-off).
Printed per case: the largest terminal-voltage difference, the largest difference of a
differential state (concentrations, temperature) relative to its largest magnitude on the
trajectory, the largest difference of every
unknown in Newton's scales (the units of the Newton tolerance), and the long step's end time
and voltage differences.

Usage::

    rm -rf /tmp/old && mkdir /tmp/old && cp -r /work/main/battery_env /tmp/old/battery_env_main
    sed -i -E 's/(from|import) battery_env([. ])/\\1 battery_env_main\\2/g' \\
        $(grep -rl battery_env /tmp/old/battery_env_main --include=*.py)
    PYTHONPATH=.:/tmp/old python scripts/compare_trajectories.py --old battery_env_main
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import battery_env as new_pkg  # noqa: E402
from battery_env.model.outputs import SCALAR_OUTPUTS  # noqa: E402

V_POS = list(SCALAR_OUTPUTS).index("voltage")
SCHEDULES = {"hold10": (10, -1.0, 1.0), "jump": (1, -1.0, 1.0), "charge": (1, -3.0, 0.0)}


def _run(pkg, params: str, thermal: bool, sched: np.ndarray, soc: np.ndarray):
    """Voltages (steps, cells), differential states and all unknowns after every step."""
    bm = pkg.BatchDFN(params, sched.shape[1], thermal=thermal, threads=1)
    bs = bm.initial_state(soc=soc)
    vs, xs, ys, ok = [], [], [], []
    for k in range(sched.shape[0]):
        bs, out = bm.step(bs, sched[k], 1.0)
        vs.append(out.matrix[V_POS].copy())
        xs.append(bs.x.copy())
        ys.append(np.concatenate([bs.x, bs.z], axis=1))
        ok.append(out.ok.copy())
    return np.array(vs), np.array(xs), np.array(ys), np.array(ok)


def compare_case(old_pkg, params: str, thermal: bool, name: str, n_cells: int, steps: int):
    """The differences of one case and schedule: a dict of maxima."""
    every, lo, hi = SCHEDULES[name]
    m = new_pkg.DFN(params, thermal=thermal)
    rng = np.random.default_rng(7)
    blocks = rng.uniform(lo, hi, size=(steps // every + 1, n_cells)) * m.one_c
    sched = np.repeat(blocks, every, axis=0)[:steps]
    soc = np.linspace(0.25, 0.6, n_cells) if name == "charge" else np.linspace(0.3, 0.7, n_cells)
    vo, xo, yo, oko = _run(old_pkg, params, thermal, sched, soc)
    vn, xn, yn, okn = _run(new_pkg, params, thermal, sched, soc)
    both = oko & okn
    inv = m._engine.kd.inv_scale if hasattr(m._engine, "kd") else 1.0
    dv = np.abs(vo - vn)[both]
    # relative to each state's largest magnitude (Pade particle states pass through zero)
    scale = np.maximum(np.abs(xo).max(axis=(0, 1)), 1e-300)
    dx = (np.abs(xo - xn) / scale)[both]
    dy = (np.abs(yo - yn) * inv)[both]
    return {
        "dV": float(dv.max(initial=0.0)),
        "rel_dx": float(dx.max(initial=0.0)),
        "scaled_dy": float(dy.max(initial=0.0)),
        "cell_steps": int(both.sum()),
        "same_status": bool(np.array_equal(oko, okn)),
    }


def compare_long(old_pkg, params: str, thermal: bool):
    """A 1C discharge from full as one ``simulate_until`` (long steps): end time and voltage."""
    res = []
    for pkg in (old_pkg, new_pkg):
        m = pkg.DFN(params, thermal=thermal)
        try:
            seg = m.simulate_until(m.initial_state(soc=1.0), m.one_c, 7200.0, stop="voltage")
        except Exception as err:  # a domain exit before the cut-off: compared as such
            res.append((type(err).__name__, str(err)))
            continue
        res.append((seg.state.time, seg.outputs.voltage, seg.n_steps))
    if any(isinstance(r[0], str) for r in res):
        return {"errors": res}
    (t0, v0, n0), (t1, v1, n1) = res
    return {"dt_end": abs(t1 - t0), "dV_end": abs(v1 - v0), "steps": (n0, n1)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", required=True, help="importable name of the old package copy")
    ap.add_argument("--params", nargs="+", default=None, help="default: every built-in set")
    ap.add_argument("--cells", type=int, default=6)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--no-long", action="store_true", help="skip the long-step comparison")
    args = ap.parse_args(argv)
    old_pkg = importlib.import_module(args.old)
    names = args.params or new_pkg.params.available()
    print("| set | thermal | schedule | max dV [V] | max rel dx | max scaled dy | cell-steps "
          "| same failures |")  # fmt: skip
    print("|---|---|---|---:|---:|---:|---:|---|", flush=True)
    worst = {"dV": 0.0, "rel_dx": 0.0, "scaled_dy": 0.0}
    longs = []
    for params in names:
        p = new_pkg.params.get(params)
        for thermal in (False, True) if p.has_thermal else (False,):
            for sched in SCHEDULES:
                r = compare_case(old_pkg, params, thermal, sched, args.cells, args.steps)
                for k in worst:
                    worst[k] = max(worst[k], r[k])
                print(
                    f"| {params} | {thermal} | {sched} | {r['dV']:.1e} | {r['rel_dx']:.1e} "
                    f"| {r['scaled_dy']:.1e} | {r['cell_steps']} | {r['same_status']} |",
                    flush=True,
                )
            if not args.no_long:
                longs.append((params, thermal, compare_long(old_pkg, params, thermal)))
    print(
        f"\nworst: dV {worst['dV']:.1e} V, relative dx {worst['rel_dx']:.1e}, "
        f"scaled dy {worst['scaled_dy']:.1e}"
    )
    if longs:
        print("\n| set | thermal | 1C discharge (long steps): end time diff [s] | end dV [V] "
              "| internal steps old/new |")  # fmt: skip
        print("|---|---|---:|---:|---|")
        for params, thermal, r in longs:
            if "errors" in r:
                print(f"| {params} | {thermal} | old: {r['errors'][0]} | new: {r['errors'][1]} | |")
                continue
            print(
                f"| {params} | {thermal} | {r['dt_end']:.1e} | {r['dV_end']:.1e} "
                f"| {r['steps'][0]}/{r['steps'][1]} |"
            )


if __name__ == "__main__":
    main()
