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
pass in this process (``old/new``: median ratio of the pairs). With ``--compare-vtol``, also
the same long steps without the voltage row of the error test (``vtol = inf``: the error
control before ``long_step_vtol``), interleaved likewise (``novolt``: its voltage
difference, steps and CPU time; ``new/novolt``: median ratio of the pairs).

A case that cannot run is reported and skipped: the paper set's charge from 10 % is below
its SOC window (it starts at the window's lower end, 15.1 %), and its 1C discharge from
100 % leaves the model domain before v_min (theta_surf_p reaches 1 at 1765 s, V = 3.04 V
> 2.8 V; 1 s stepping alike), so it is run to the paper's constraint theta_p_xL <= 0.99
as well as the voltage cut-off.

    PYTHONPATH=. python scripts/bench_long_steps.py [--sets paper chen2020] [--passes 5] [--trace]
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

from battery_env import DFN, constraints, params  # noqa: E402
from battery_env.model import longstep as _ls  # noqa: E402
from battery_env.model.errors import ModelError  # noqa: E402

CASES = (("1C discharge 100 % -> v_min", 1.0, 1.0), ("1C charge 10 % -> v_max", 0.1, -1.0))


def _stop(model: DFN):
    """The stop of the full charges and discharges: the voltage cut-offs, and on the paper
    set (whose 1C discharge leaves the model domain before v_min) its ``theta_p_xL <= 0.99``."""
    p = model.params
    stop = constraints.voltage_only(p.v_min, p.v_max)
    if p.name == "paper":
        stop = constraints.ConstraintSet(
            list(stop) + [c for c in constraints.paper() if c.name == "theta_p_xL_max"]
        )
    return stop


def _one_second(model: DFN, s0, current: float, stop):
    """1 s steps to the event: the voltages and the interpolated crossing time."""
    s, out = s0, model.outputs(s0)
    watch = [c.margin(out) >= 0.0 for c in stop]  # watched from where it holds
    v, g = [out.voltage], [min((c.margin(out) for c in stop if c.margin(out) >= 0), default=0)]
    while True:
        s, out = model.step(s, current, 1.0)
        v.append(out.voltage)
        m = [c.margin(out) for c in stop]
        gm = min((mi for mi, w in zip(m, watch, strict=True) if w), default=np.inf)
        watch = [w or mi >= 0.0 for w, mi in zip(watch, m, strict=True)]
        g.append(gm)
        if gm < 0.0 or len(v) > 30000:
            break
    v = np.array(v)
    k = v.size - 1
    return v, (k - 1) + g[k - 1] / (g[k - 1] - g[k])


def _timed(model, s0, current, reuse: bool, stop, vtol=None):
    ntf = _ls.NEWTON_TOL_FACTOR
    _ls.REUSE_FACTORISATION = reuse
    _ls.NEWTON_TOL_FACTOR = ntf if reuse else 1e-4
    made = []
    new_keep = _ls._new_keep
    _ls._new_keep = lambda m: made.append(new_keep(m)) or made[-1]
    try:
        c0 = time.process_time()
        seg = model.simulate_until(s0, current, 30000.0, stop=stop, vtol=vtol)
        c = time.process_time() - c0
    finally:
        _ls.REUSE_FACTORISATION = True
        _ls.NEWTON_TOL_FACTOR = ntf
        _ls._new_keep = new_keep
    counts = made[-1].counts if made and made[-1] is not None else {}
    return seg, c, counts


def _dv(seg, v):
    """Largest |V - V_1s| [mV] over the internal steps, and before the event point."""
    t = seg.trajectory["time"]
    dev = np.abs(seg.trajectory["voltage"][1:] - np.interp(t[1:], np.arange(v.size), v))
    return float(np.max(dev)) * 1e3, (float(np.max(dev[:-1])) * 1e3 if dev.size > 1 else 0.0)


def run(
    sets: list[str], passes: int, thermals: list[bool], compare_vtol: bool, trace: bool = False
) -> list[dict]:
    rows = []
    for name in sets:
        for thermal in thermals:
            try:
                model = DFN(name, thermal=thermal)
            except ValueError as err:  # a set without thermal parameters
                print(f"{name:12s} thermal={thermal!s:5s} not run: {err}", flush=True)
                continue
            stop = _stop(model)
            for case, soc, c_rate in CASES:
                lo = model.soc_window[0]
                if soc < lo:  # start at the lowest SOC the set's OCP fits allow
                    soc = float(np.ceil(lo * 1e3) / 1e3)
                    case = case.replace("10 %", f"{100 * soc:.1f} %")
                s0 = model.initial_state(soc=soc)
                current = c_rate * model.one_c
                try:
                    _timed(model, s0, current, True, stop)  # warm-up (kernel cache)
                except ModelError as err:
                    print(f"{name:12s} thermal={thermal!s:5s} {case:28s} failed: {err}", flush=True)
                    continue
                try:
                    _timed(model, s0, current, False, stop)
                    old_err = None
                except ModelError as err:  # the comparison path fails on its own
                    old_err = f"{type(err).__name__}: {err}"
                new, old, nov = [], [], []
                for _ in range(passes):
                    seg, c, counts = _timed(model, s0, current, True, stop)
                    new.append(c)
                    if old_err is None:
                        old.append(_timed(model, s0, current, False, stop)[1])
                    if compare_vtol:
                        seg_nv, c_nv, _ = _timed(model, s0, current, True, stop, np.inf)
                        nov.append(c_nv)
                v, t_cross = _one_second(model, s0, current, stop)
                dv, dv_before = _dv(seg, v)
                row = dict(
                    params=name,
                    thermal=thermal,
                    case=case,
                    event=seg.event,
                    t_end=seg.time,
                    dt_event=seg.time - t_cross,
                    dv_mv=dv,
                    dv_mv_before_event=dv_before,
                    steps=seg.n_steps,
                    rejected=seg.n_rejected,
                    event_steps=seg.n_event_steps,
                    cpu_ms=min(new) * 1e3,
                    cpu_ms_old=min(old) * 1e3 if old else None,
                    old_new=float(np.median(np.array(old) / np.array(new))) if old else None,
                    old_error=old_err,
                    **counts,
                )
                if compare_vtol:
                    row.update(
                        novolt_dv_mv=_dv(seg_nv, v)[0],
                        novolt_steps=seg_nv.n_steps,
                        novolt_rejected=seg_nv.n_rejected,
                        novolt_event_steps=seg_nv.n_event_steps,
                        novolt_cpu_ms=min(nov) * 1e3,
                        new_novolt=float(np.median(np.array(new) / np.array(nov))),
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
                    + (
                        f"[novolt {row['novolt_dv_mv']:.3f} mV, {seg_nv.n_steps}+"
                        f"{seg_nv.n_rejected}+{seg_nv.n_event_steps} steps, "
                        f"{row['novolt_cpu_ms']:.2f} ms, new/novolt {row['new_novolt']:.3f}] "
                        if compare_vtol
                        else ""
                    )
                    + str(counts),
                    flush=True,
                )
                if trace:  # where the internal steps go
                    h = np.diff(seg.trajectory["time"])
                    print("    h [s]: " + " ".join(f"{x:.3g}" for x in h), flush=True)
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", nargs="+", default=params.available())
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--thermal", nargs="+", choices=["off", "on"], default=["off", "on"])
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    ap.add_argument(
        "--compare-vtol",
        action="store_true",
        help="also time the long steps without the voltage row (vtol = inf), interleaved",
    )
    ap.add_argument(
        "--flux-tol-factor",
        type=float,
        default=_ls.FLUX_TOL_FACTOR,
        help="longstep.FLUX_TOL_FACTOR (isothermal models: the pore-wall fluxes' Newton "
        "stopping tolerance / the others'; 1: all alike)",
    )
    ap.add_argument(
        "--trace",
        action="store_true",
        help="also print every internal step length [s] of the long steps",
    )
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
    if not args.flux_tol_factor >= 1.0:
        ap.error("--flux-tol-factor must be >= 1")
    _ls.FLUX_TOL_FACTOR = args.flux_tol_factor
    unknown = [s for s in args.sets if s not in params.available()]
    if unknown:
        ap.error(f"--sets: unknown {unknown}; known: {params.available()}")
    if args.passes < 1:
        ap.error("--passes must be >= 1")
    rows = run(
        args.sets, args.passes, [t == "on" for t in args.thermal], args.compare_vtol, args.trace
    )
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
