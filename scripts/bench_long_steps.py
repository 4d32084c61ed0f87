"""Long steps on every parameter set: full 1C discharges and charges to the voltage cut-off
as one ``simulate_until`` call, against 1 s stepping of the same model, with their cost.

For each set and case (1C discharge from 100 % SOC, 1C charge from 10 %), isothermal and with
the lumped thermal model: the largest voltage difference [mV] from 1 s stepping over the
internal steps (1 s stepping interpolated linearly; also without the event point, where it is
the event time's difference times the steep slope at the cut-off), the event time minus the
interpolated 1 s crossing [s], internal steps (accepted + rejected + event re-steps), the
Newton counts of the kept factorisation, and the CPU time of the long steps (best of
``--passes``) next to the same integration without the kept factorisation and with the Python loop
(``longstep.REUSE_FACTORISATION = False``, the former Newton tolerance), interleaved pass by
pass in this process (``old/new``: median ratio of the pairs).

    PYTHONPATH=. python scripts/bench_long_steps.py [--sets paper chen2020] [--passes 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from battery_env import DFN, params  # noqa: E402
from battery_env.model import longstep as _ls  # noqa: E402
from battery_env.model.errors import ModelError  # noqa: E402

CASES = (("1C discharge 100 % -> v_min", 1.0, 1.0), ("1C charge 10 % -> v_max", 0.1, -1.0))


def _one_second(model: DFN, s0, current: float):
    """1 s steps to the cut-off: the voltages and the interpolated crossing time."""
    p = model.params
    lim = p.v_min if current > 0 else p.v_max
    sign = 1.0 if current > 0 else -1.0
    s, v = s0, [model.outputs(s0).voltage]
    while True:
        s, out = model.step(s, current, 1.0)
        v.append(out.voltage)
        if sign * (out.voltage - lim) < 0.0 or len(v) > 30000:
            break
    v = np.array(v)
    k = v.size - 1
    return v, (k - 1) + (v[k - 1] - lim) / (v[k - 1] - v[k])


def _timed(model, s0, current, reuse: bool):
    ntf = _ls.NEWTON_TOL_FACTOR
    _ls.REUSE_FACTORISATION = reuse
    _ls.NEWTON_TOL_FACTOR = ntf if reuse else 1e-4
    made = []
    new_keep = _ls._new_keep
    _ls._new_keep = lambda m: made.append(new_keep(m)) or made[-1]
    try:
        c0 = time.process_time()
        seg = model.simulate_until(s0, current, 30000.0, stop="voltage")
        c = time.process_time() - c0
    finally:
        _ls.REUSE_FACTORISATION = True
        _ls.NEWTON_TOL_FACTOR = ntf
        _ls._new_keep = new_keep
    counts = made[-1].counts if made and made[-1] is not None else {}
    return seg, c, counts


def run(sets: list[str], passes: int, thermals: list[bool]) -> list[dict]:
    rows = []
    for name in sets:
        for thermal in thermals:
            try:
                model = DFN(name, thermal=thermal)
            except ValueError as err:  # a set without thermal parameters
                print(f"{name:12s} thermal={thermal!s:5s} not run: {err}", flush=True)
                continue
            for case, soc, c_rate in CASES:
                s0 = model.initial_state(soc=soc)
                current = c_rate * model.one_c
                _timed(model, s0, current, True)  # warm-up (kernel cache)
                try:
                    _timed(model, s0, current, False)
                    old_err = None
                except ModelError as err:  # the comparison path fails on its own
                    old_err = f"{type(err).__name__}: {err}"
                new, old = [], []
                for _ in range(passes):
                    seg, c, counts = _timed(model, s0, current, True)
                    new.append(c)
                    if old_err is None:
                        old.append(_timed(model, s0, current, False)[1])
                v, t_cross = _one_second(model, s0, current)
                t = seg.trajectory["time"]
                v_ref = np.interp(t[1:], np.arange(v.size), v)
                dev = np.abs(seg.trajectory["voltage"][1:] - v_ref)
                dv = float(np.max(dev))
                # before the event point (there the difference is the event time's, on the
                # steep end of the curve, times its slope)
                dv_before = float(np.max(dev[:-1])) if dev.size > 1 else 0.0
                row = dict(
                    params=name,
                    thermal=thermal,
                    case=case,
                    event=seg.event,
                    t_end=seg.time,
                    dt_event=seg.time - t_cross,
                    dv_mv=dv * 1e3,
                    dv_mv_before_event=dv_before * 1e3,
                    steps=seg.n_steps,
                    rejected=seg.n_rejected,
                    event_steps=seg.n_event_steps,
                    cpu_ms=min(new) * 1e3,
                    cpu_ms_old=min(old) * 1e3 if old else None,
                    old_new=float(np.median(np.array(old) / np.array(new))) if old else None,
                    old_error=old_err,
                    **counts,
                )
                rows.append(row)
                print(
                    f"{name:12s} thermal={thermal!s:5s} {case:28s} {row['dv_mv']:.3f} mV "
                    f"({row['dv_mv_before_event']:.3f} before the event), "
                    f"event {row['dt_event']:+.3f} s, {seg.n_steps}+{seg.n_rejected}+"
                    f"{seg.n_event_steps} steps, {row['cpu_ms']:.2f} CPU ms "
                    + (
                        f"(old {row['cpu_ms_old']:.2f}, old/new {row['old_new']:.2f}x) "
                        if old
                        else f"(old failed: {old_err}) "
                    )
                    + str(counts),
                    flush=True,
                )
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", nargs="+", default=params.available())
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--thermal", nargs="+", choices=["off", "on"], default=["off", "on"])
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    ap.add_argument(
        "--newton-tol-factor",
        type=float,
        default=_ls.NEWTON_TOL_FACTOR,
        help="longstep.NEWTON_TOL_FACTOR for the long steps (Newton tolerance / rtol)",
    )
    args = ap.parse_args(argv)
    if not 0.0 < args.newton_tol_factor <= 1.0:
        ap.error("--newton-tol-factor must be in (0, 1]")
    _ls.NEWTON_TOL_FACTOR = args.newton_tol_factor
    unknown = [s for s in args.sets if s not in params.available()]
    if unknown:
        ap.error(f"--sets: unknown {unknown}; known: {params.available()}")
    if args.passes < 1:
        ap.error("--passes must be >= 1")
    rows = run(args.sets, args.passes, [t == "on" for t in args.thermal])
    worst = max(r["dv_mv"] for r in rows)
    before = max(r["dv_mv_before_event"] for r in rows)
    print(
        f"largest voltage difference from 1 s stepping: {worst:.3f} mV ({before:.3f} mV "
        "before the event points)"
    )
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
