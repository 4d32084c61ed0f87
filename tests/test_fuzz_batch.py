"""Seeded fuzzing of the batched model: every cell of a :class:`BatchDFN` step against its
single model, and every kind of bad input.

Random episodes on every parameter set (thermal and isothermal): 2-6 cells with per-cell
values of kinetics, transport and resistances spread by up to 1.6x either way, start SOCs
anywhere in the window (its ends included), per-cell currents up to +-20C, per-cell steps of
0.1-30 s and a few of 1 min to 1 h (long steps, :data:`LONG_STEP_SHARE`), random active masks,
per-cell resets, and one or two threads. Each step is checked cell by cell against the
cell's own :class:`DFN` stepped from the same state (the batch's transition is exactly
``DFN.step``): a cell the single model steps must have status OK or RESCUED and equal the
single result to :data:`TOL`; a cell the single model cannot step must report the same
error class (``DOMAIN_ERROR``/``SOLVER_ERROR``) and keep its state bit for bit; a skipped
cell keeps its state. Outputs of stepped cells must be finite and plausible. Episodes end
with a ``BatchDFN.simulate_until`` half the time (:data:`SEGMENT_SHARE`: per-cell currents
up to +-5C and durations of 1 min to 3 h, stopping at nothing, the cut-offs or the set's
constraints), each cell checked likewise against its model's ``simulate_until``: the same
event, step counts and trajectory, the end state to :data:`TOL`, or the same error. Bad inputs
(foreign and malformed batch states, bad currents, steps, masks, cells, SOCs and per-cell
parameters) must raise ``ValueError`` or ``TypeError`` and leave the state as it was. The
campaign runs in a subprocess so that a crash of compiled code is counted.

The CI test is short (a few seconds); the long campaign::

    PYTHONPATH=. python -m pytest -m slow tests/test_fuzz_batch.py

or directly ``python tests/test_fuzz_batch.py --seed 1 --steps 4000 --wall 900``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np
import pytest
from fuzz_common import plausibility_problems, run_worker, try_bad_inputs

SETS = ("paper", "marquis2019", "fastdfn", "chen2020", "prada2013")
#: per-cell parameters the campaign spreads (each present with probability 1/2)
SPREAD = ("k_n", "k_p", "D_s_n", "D_s_p", "R_c", "R_f_n", "sigma_p", "E_k_n")
#: largest factor of the spread (log-uniform in [1 / SPREAD_MAX, SPREAD_MAX])
SPREAD_MAX = 1.6
#: share of cell-steps of 1 min to 1 h (the single models' error-controlled long steps)
LONG_STEP_SHARE = 0.03
#: share of episodes that end with a ``simulate_until`` of every cell
SEGMENT_SHARE = 0.5
#: batch against single, relative to max(|value|, 1)
TOL = 1e-12
#: the same for the current sensitivity ``sens`` (the next step's Newton predictor): a
#: solve with the stiff Jacobian, which magnifies the round-off by which the two compiled
#: paths differ (1e-15 in ``x`` and ``z``) to 1.1e-11 (paper cell, -20C, seed 0) and 1.1e-9
#: (prada2013, 6.3C charge, seed 1); there one ulp of noise in the input state moves the
#: single model's own ``sens`` by up to 1.9e-9
SENS_TOL = 1e-8


def _state_fields(bm, bs, i: int) -> dict[str, np.ndarray]:
    """Row ``i`` of every field of ``bs`` (for bit-for-bit comparisons)."""
    return {
        f: np.array(getattr(bs, f)[i], copy=True)
        for f in ("time", "current", "x", "z", "x_prev", "z_prev", "dt_prev", "sens")
    }


def _rows_equal(a: dict, b: dict) -> bool:
    return all(np.array_equal(a[f], b[f], equal_nan=True) for f in a)


def _cell_problems(bm, new_bs, i, s_ref, out_ref, out) -> list[str]:
    """Why row ``i`` differs from the single model's step (empty if it does not)."""
    s = bm.cell_state(new_bs, i)
    problems = []
    for fld in ("x", "z", "x_prev", "z_prev", "sens"):
        a, b = getattr(s, fld), getattr(s_ref, fld)
        if (a is None) != (b is None):
            problems.append(f"{fld}: None mismatch")
        elif a is not None:
            d = float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)))
            if not d <= (SENS_TOL if fld == "sens" else TOL):
                problems.append(f"{fld} differs by {d:.3g}")
    if not abs(s.time - s_ref.time) <= 1e-9 * max(1.0, abs(s_ref.time)):
        problems.append(f"time {s.time} vs {s_ref.time}")
    ref = out_ref.as_dict()
    got = out.cell(i)
    for k, v in ref.items():
        if not abs(got[k] - v) <= TOL * max(abs(v), 1.0):
            problems.append(f"output {k} {got[k]} vs {v}")
    return problems


def _segment_problems(seg, ref) -> list[str]:
    """Why a batch cell's ``Segment`` differs from its single model's (empty if not)."""
    problems = []
    for f in ("event", "n_steps", "n_rejected", "n_event_steps"):
        if getattr(seg, f) != getattr(ref, f):
            problems.append(f"{f} {getattr(seg, f)!r} vs {getattr(ref, f)!r}")
    if problems:
        return problems
    for k, v in ref.trajectory.items():
        d = float(np.max(np.abs(seg.trajectory[k] - v) / np.maximum(np.abs(v), 1.0)))
        if not d <= TOL:
            problems.append(f"trajectory {k} differs by {d:.3g}")
    for fld in ("x", "z", "x_prev", "z_prev"):
        a, b = getattr(seg.state, fld), getattr(ref.state, fld)
        d = float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)))
        if not d <= TOL:
            problems.append(f"state {fld} differs by {d:.3g}")
    if seg.state.time != ref.state.time:
        problems.append(f"end time {seg.state.time} vs {ref.state.time}")
    return problems


def _segment_bad_inputs(bm, bs, other, rng):
    """``(label, callable)`` pairs of ``simulate_until`` that must raise ValueError or
    TypeError."""
    N = bm.n_cells
    I = bm.one_c.copy()
    k = int(rng.integers(N))
    seg = bm.simulate_until
    return [
        ("segment: foreign state", lambda: seg(other[1], I, 60.0)),
        ("segment: current nan", lambda: seg(bs, np.where(np.arange(N) == k, np.nan, I), 60.0)),
        ("segment: current shape", lambda: seg(bs, np.ones(N + 1), 60.0)),
        ("segment: duration 0", lambda: seg(bs, I, np.where(np.arange(N) == k, 0.0, 60.0))),
        ("segment: duration inf", lambda: seg(bs, I, np.inf)),
        ("segment: duration str", lambda: seg(bs, I, "60")),
        ("segment: stop str", lambda: seg(bs, I, 60.0, "volts")),
        ("segment: stop float", lambda: seg(bs, I, 60.0, 3.0)),
        ("segment: stop empty", lambda: seg(bs, I, 60.0, _empty_stop())),
        ("segment: rtol 1", lambda: seg(bs, I, 60.0, rtol=1.0)),
        ("segment: rtol 0", lambda: seg(bs, I, 60.0, rtol=0.0)),
        ("segment: vtol -1", lambda: seg(bs, I, 60.0, vtol=-1.0)),
        ("segment: max_step 0", lambda: seg(bs, I, 60.0, max_step=0.0)),
        ("segment: event_tol nan", lambda: seg(bs, I, 60.0, event_tol=np.nan)),
        ("segment: active int", lambda: seg(bs, I, 60.0, active=np.ones(N, dtype=np.int64))),
    ]


def _empty_stop():
    from battery_env import constraints

    return constraints.ConstraintSet([])


def _bad_inputs(bm, bs, other, rng):
    """``(label, callable)`` pairs that must raise ValueError or TypeError."""
    from battery_env import BatchDFN

    N = bm.n_cells
    I = bm.one_c.copy()
    k = int(rng.integers(N))
    cases = [
        ("foreign batch state", lambda: bm.step(other[1], I)),
        ("single State", lambda: bm.step(bm.cell_state(bs, 0), I)),
        ("not a state", lambda: bm.step("state", I)),
        ("current nan", lambda: bm.step(bs, np.where(np.arange(N) == k, np.nan, I))),
        ("current inf", lambda: bm.step(bs, np.inf)),
        ("current shape", lambda: bm.step(bs, np.ones(N + 1))),
        ("current 2-d", lambda: bm.step(bs, np.ones((N, 1)))),
        ("current str", lambda: bm.step(bs, np.array(["1"] * N))),
        ("current bool", lambda: bm.step(bs, True)),
        ("current None", lambda: bm.step(bs, None)),
        ("dt 0 in one cell", lambda: bm.step(bs, I, np.where(np.arange(N) == k, 0.0, 1.0))),
        ("dt -1", lambda: bm.step(bs, I, -1.0)),
        ("dt inf", lambda: bm.step(bs, I, np.inf)),
        ("dt nan", lambda: bm.step(bs, I, np.full(N, np.nan))),
        ("active int", lambda: bm.step(bs, I, active=np.ones(N, dtype=np.int64))),
        ("active shape", lambda: bm.step(bs, I, active=np.ones(N + 1, dtype=bool))),
        ("reset index", lambda: bm.reset(bs, [N], soc=0.5)),
        ("reset negative", lambda: bm.reset(bs, [-1], soc=0.5)),
        ("reset duplicate", lambda: bm.reset(bs, [0, 0], soc=0.5)),
        ("reset soc 1.5", lambda: bm.reset(bs, [0], soc=1.5)),
        ("reset soc nan", lambda: bm.reset(bs, [0], soc=float("nan"))),
        ("reset soc shape", lambda: bm.reset(bs, [0], soc=[0.5, 0.5])),
        ("reset float cells", lambda: bm.reset(bs, [0.5], soc=0.5)),
        ("cell_state index", lambda: bm.cell_state(bs, N)),
        ("stack short", lambda: bm.stack(bm.unstack(bs)[:-1])),
        ("stack foreign", lambda: bm.stack([other[0].cell_state(other[1], 0)] * N)),
        ("n_cells 0", lambda: BatchDFN(bm.params, 0)),
        ("cell_params name", lambda: BatchDFN(bm.params, 2, cell_params={"brug": [1.5, 1.6]})),
        ("cell_params shape", lambda: BatchDFN(bm.params, 2, cell_params={"k_n": [1.0] * 3})),
        ("cell_params nan", lambda: BatchDFN(bm.params, 2, cell_params={"k_n": [1e-5, np.nan]})),
        ("cell_params str", lambda: BatchDFN(bm.params, 2, cell_params={"k_n": ["a", "b"]})),
        ("cell_params list", lambda: BatchDFN(bm.params, 2, cell_params=[("k_n", [1, 2])])),
        ("threads 0", lambda: BatchDFN(bm.params, 2, threads=0)),
    ]
    # malformed states with this batch's owner token
    row = np.arange(N)[:, None] == k
    for fld in ("x", "z", "x_prev", "sens"):
        a = np.asarray(getattr(bs, fld))
        for bad in (np.nan, np.inf):
            st = dataclasses.replace(bs, **{fld: np.where(row, bad, a)})
            if fld == "sens" and not bs.has_sens[k]:
                st = dataclasses.replace(st, has_sens=np.ones(N, dtype=bool))
            if fld == "x_prev" and not np.isfinite(bs.dt_prev[k]):
                st = dataclasses.replace(st, dt_prev=np.ones(N))
            cases.append((f"state {fld}[{k}]={bad}", lambda st=st: bm.step(st, I)))
        for label, b in (
            ("short", a[:, :-1].copy()),
            ("few rows", a[:-1].copy()),
            ("float32", a.astype(np.float32)),
            ("fortran", np.asfortranarray(a)),
            ("list", a.tolist()),
        ):
            st = dataclasses.replace(bs, **{fld: b})
            cases.append((f"state {fld} {label}", lambda st=st: bm.step(st, I)))
    for fld, value in (
        ("time", np.where(np.arange(N) == k, np.nan, bs.time)),
        ("current", np.where(np.arange(N) == k, np.inf, bs.current)),
        ("dt_prev", np.where(np.arange(N) == k, -1.0, 1.0)),
        ("dt_prev", np.where(np.arange(N) == k, np.inf, 1.0)),
        ("has_sens", np.ones(N, dtype=np.int64)),
        ("time", list(bs.time)),
    ):
        st = dataclasses.replace(bs, **{fld: value})
        cases.append((f"state {fld} {value!r}"[:60], lambda st=st: bm.step(st, I)))
    x_out = np.array(bs.x)
    x_out[k, 0] = -1.0  # c_e <= 0: outside the domain
    st = dataclasses.replace(bs, x=x_out)
    cases.append(("state c_e <= 0", lambda st=st: bm.step(st, I)))
    return cases


def _batch(rng, name: str):
    """A random batch of set ``name``: thermal flag, cells, per-cell spread, threads."""
    from battery_env import BatchDFN
    from battery_env.params import get

    base = get(name)
    thermal = bool(base.has_thermal and rng.random() < 0.6)
    N = int(rng.integers(2, 7))
    cell_params = {}
    for p in SPREAD:
        if rng.random() < 0.5:
            f = np.exp(rng.uniform(-math.log(SPREAD_MAX), math.log(SPREAD_MAX), N))
            v = getattr(base, p) * f
            if rng.random() < 0.3:
                v[int(rng.integers(N))] = getattr(base, p)  # some cells share a model
            cell_params[p] = v
    threads = 2 if rng.random() < 0.3 else 1
    return BatchDFN(name, N, cell_params=cell_params or None, thermal=thermal, threads=threads)


def run_fuzz(seed: int, n_steps: int, wall_s: float) -> dict:
    """The campaign: counts of what happened (see the module docstring)."""
    from battery_env import BatchDFN, ModelDomainError, SolverError
    from battery_env.model import CellStatus
    from battery_env.params import get

    rng = np.random.default_rng(seed)
    for name in SETS:  # compile (or load) the kernels before the clock starts
        w = BatchDFN(name, 2)
        w.step(w.step(w.initial_state(soc=0.5), w.one_c, 1.0)[0], w.one_c, 1.0)
        w.step(w.initial_state(soc=0.5), w.one_c, np.array([1.0, 120.0]))  # a long step
    # foreign to every fuzzed batch: no batch draws these exact rate constants (a state of
    # an identical model is not foreign, and is accepted)
    k_n = get("marquis2019").k_n * np.array([1.01, 1.02, 1.03])
    other = BatchDFN("marquis2019", 3, cell_params={"k_n": k_n})
    other = (other, other.initial_state(soc=0.5))
    t0 = time.perf_counter()
    c = dict(
        batch_steps=0,
        cell_steps=0,
        ok=0,
        rescued=0,
        skipped=0,
        domain_errors=0,
        solver_errors=0,
        long_steps=0,
        resets=0,
        episodes=0,
        mismatches=0,
        absurd=0,
        other_errors=0,
        bad_inputs=0,
        bad_inputs_refused=0,
        bad_inputs_wrong=0,
        threaded_episodes=0,
        segments=0,
        segment_cells=0,
        segment_events=0,
        segment_errors=0,
    )
    per_set = dict.fromkeys(SETS, 0)
    examples: list[str] = []
    while c["batch_steps"] < n_steps and time.perf_counter() - t0 < wall_s:
        bm = _batch(rng, min(SETS, key=per_set.get))  # the set with the fewest steps so far
        N = bm.n_cells
        c["episodes"] += 1
        c["threaded_episodes"] += bm.threads > 1
        label = f"{bm.params.name} N={N} thermal={bm.thermal} spread={list(bm.cell_param_names)}"
        lo, hi = bm.models[0].soc_window
        u = rng.random(N)
        soc = np.where(u < 0.1, lo, np.where(u < 0.2, hi, rng.uniform(lo, hi, N)))
        try:
            bs = bm.initial_state(soc=soc)
        except ValueError:  # a spread cell's window can be narrower: start inside it
            bs = bm.initial_state(soc=0.5)
        current = np.zeros(N)
        for _ in range(int(rng.integers(5, 60))):
            r = rng.random(N)
            current = np.where(r < 0.5, rng.uniform(-20.0, 20.0, N) * bm.one_c, current)
            current = np.where((r >= 0.5) & (r < 0.6), 0.0, current)
            dt = np.exp(rng.uniform(math.log(0.1), math.log(30.0), N))
            if rng.random() < 0.5:
                dt[:] = dt[0]  # a common step, as the envs take
            long = rng.random(N) < LONG_STEP_SHARE
            dt = np.where(long, np.exp(rng.uniform(math.log(60.0), math.log(3600.0), N)), dt)
            active = rng.random(N) < 0.9 if rng.random() < 0.3 else None
            if rng.random() < 0.05:
                cells = np.flatnonzero(rng.random(N) < 0.5)
                bs = bm.reset(bs, cells, soc=float(rng.uniform(lo, hi)))
                c["resets"] += 1
            before = [_state_fields(bm, bs, i) for i in range(N)]
            c["batch_steps"] += 1
            per_set[bm.params.name] += 1
            try:
                new, out = bm.step(bs, current, dt, active=active)
            except Exception as err:  # noqa: BLE001 - counted, the point of the fuzz
                c["other_errors"] += 1
                examples.append(f"{label}: step raised {err!r}"[:300])
                break
            if not all(_rows_equal(before[i], _state_fields(bm, bs, i)) for i in range(N)):
                c["mismatches"] += 1
                examples.append(f"{label}: the input state changed")
            for i in range(N):
                st = int(out.status[i])
                if active is not None and not active[i]:
                    c["skipped"] += 1
                    if st != CellStatus.SKIPPED or not _rows_equal(
                        before[i], _state_fields(bm, new, i)
                    ):
                        c["mismatches"] += 1
                        examples.append(f"{label}: skipped cell {i} status {st} or changed")
                    continue
                c["cell_steps"] += 1
                c["long_steps"] += bool(dt[i] > bm.long_step_above)
                m = bm.model_of(i)
                s_in = bm.cell_state(bs, i)
                try:
                    s_ref, out_ref = m.step(s_in, float(current[i]), float(dt[i]))
                except (ModelDomainError, SolverError) as err:
                    want = (
                        CellStatus.DOMAIN_ERROR
                        if isinstance(err, ModelDomainError)
                        else CellStatus.SOLVER_ERROR
                    )
                    c["domain_errors" if want == CellStatus.DOMAIN_ERROR else "solver_errors"] += 1
                    ok = st == want and type(out.errors[i]) is type(err)
                    ok = ok and _rows_equal(before[i], _state_fields(bm, new, i))
                    if not ok:
                        c["mismatches"] += 1
                        examples.append(
                            f"{label} cell {i} I={current[i]:.4g} dt={dt[i]:.4g}: single "
                            f"raised {type(err).__name__}, batch status {st}"[:300]
                        )
                    continue
                if st not in (CellStatus.OK, CellStatus.RESCUED):
                    c["mismatches"] += 1
                    examples.append(
                        f"{label} cell {i} I={current[i]:.4g} dt={dt[i]:.4g}: single stepped, "
                        f"batch status {st}: {out.errors[i]!r}"[:300]
                    )
                    continue
                c["rescued" if st == CellStatus.RESCUED else "ok"] += 1
                problems = _cell_problems(bm, new, i, s_ref, out_ref, out)
                if problems:
                    c["mismatches"] += 1
                    examples.append(
                        f"{label} cell {i} status {st} I={current[i]:.4g} dt={dt[i]:.4g}: "
                        f"{problems[:3]}"[:300]
                    )
                problems = plausibility_problems(bm.model_of(i).params, out.cell(i))
                if problems:
                    c["absurd"] += 1
                    examples.append(f"{label} cell {i}: {problems}"[:300])
            bs = new
            if c["batch_steps"] % 40 == 1:
                snap = [_state_fields(bm, bs, i) for i in range(N)]
                try_bad_inputs(_bad_inputs(bm, bs, other, rng), c, examples)
                if not all(_rows_equal(snap[i], _state_fields(bm, bs, i)) for i in range(N)):
                    c["bad_inputs_wrong"] += 1
                    examples.append("a refused call changed the state")
        if rng.random() < SEGMENT_SHARE:
            _fuzz_segment(bm, bs, other, rng, c, examples, label)
    c["per_set"] = per_set
    c["wall_s"] = round(time.perf_counter() - t0, 1)
    c["examples"] = examples[:20]
    return c


def _fuzz_segment(bm, bs, other, rng, c: dict, examples: list, label: str) -> None:
    """One ``simulate_until`` of every (active) cell from ``bs``, each cell checked against
    its model's own, then its bad inputs (counted in ``c``)."""
    from battery_env import ModelDomainError, SolverError, constraints
    from battery_env.model import CellStatus

    N = bm.n_cells
    current = rng.uniform(-5.0, 5.0, N) * bm.one_c
    duration = np.exp(rng.uniform(math.log(60.0), math.log(10800.0), N))
    u = rng.random()
    stop = None if u < 0.2 else "voltage" if u < 0.7 else constraints.default_for(bm.params)
    kw = {}
    if rng.random() < 0.3:
        kw["rtol"] = float(np.exp(rng.uniform(math.log(1e-4), math.log(0.05))))
    if rng.random() < 0.2:
        kw["max_step"] = float(rng.uniform(10.0, 600.0))
    active = rng.random(N) < 0.8 if rng.random() < 0.3 else None
    before = [_state_fields(bm, bs, i) for i in range(N)]
    c["segments"] += 1
    try:
        res = bm.simulate_until(bs, current, duration, stop, active=active, **kw)
    except Exception as err:  # noqa: BLE001 - counted, the point of the fuzz
        c["other_errors"] += 1
        examples.append(f"{label}: simulate_until raised {err!r}"[:300])
        return
    if not all(_rows_equal(before[i], _state_fields(bm, bs, i)) for i in range(N)):
        c["mismatches"] += 1
        examples.append(f"{label}: simulate_until changed its input state")
    for i in range(N):
        st = int(res.status[i])
        where = f"{label} segment cell {i} I={current[i]:.4g} T={duration[i]:.4g} {kw}"
        if active is not None and not active[i]:
            if (
                st != CellStatus.SKIPPED
                or res.segments[i] is not None
                or not _rows_equal(before[i], _state_fields(bm, res.state, i))
            ):
                c["mismatches"] += 1
                examples.append(f"{where}: skipped cell has status {st} or changed")
            continue
        c["segment_cells"] += 1
        m = bm.model_of(i)
        try:
            ref = m.simulate_until(
                bm.cell_state(bs, i), float(current[i]), float(duration[i]), stop, **kw
            )
        except (ModelDomainError, SolverError) as err:
            c["segment_errors"] += 1
            want = (
                CellStatus.DOMAIN_ERROR
                if isinstance(err, ModelDomainError)
                else CellStatus.SOLVER_ERROR
            )
            ok = st == want and type(res.errors[i]) is type(err) and res.segments[i] is None
            if not ok or not _rows_equal(before[i], _state_fields(bm, res.state, i)):
                c["mismatches"] += 1
                examples.append(f"{where}: single raised {type(err).__name__}, batch {st}"[:300])
            continue
        if st != CellStatus.OK:
            c["mismatches"] += 1
            examples.append(f"{where}: single ran, batch status {st}: {res.errors[i]!r}"[:300])
            continue
        c["segment_events"] += ref.event is not None
        problems = _segment_problems(res.segments[i], ref)
        row = bm.cell_state(res.state, i)
        for fld in ("time", "current", "x", "z", "x_prev", "z_prev", "dt_prev"):
            if not np.array_equal(getattr(row, fld), getattr(res.segments[i].state, fld)):
                problems.append(f"the batch state's {fld} is not the segment's end state")
        if problems:
            c["mismatches"] += 1
            examples.append(f"{where}: {problems[:3]}"[:300])
        problems = plausibility_problems(m.params, ref.outputs.as_dict())
        if problems:
            c["absurd"] += 1
            examples.append(f"{where}: {problems}"[:300])
    snap = [_state_fields(bm, bs, i) for i in range(N)]
    try_bad_inputs(_segment_bad_inputs(bm, bs, other, rng), c, examples)
    if not all(_rows_equal(snap[i], _state_fields(bm, bs, i)) for i in range(N)):
        c["bad_inputs_wrong"] += 1
        examples.append("a refused simulate_until changed the state")


def _run_in_subprocess(seed: int, steps: int, wall: float) -> dict:
    args = ["--seed", str(seed), "--steps", str(steps), "--wall", str(wall)]
    return run_worker(__file__, args, wall)


def _assert_clean(c: dict) -> None:
    assert c["other_errors"] == 0, c["examples"]
    assert c["mismatches"] == 0, c["examples"]
    assert c["absurd"] == 0, c["examples"]
    assert c["bad_inputs_wrong"] == 0, c["examples"]
    assert c["bad_inputs_refused"] == c["bad_inputs"] > 0
    n = c["ok"] + c["rescued"] + c["domain_errors"] + c["solver_errors"]
    assert n == c["cell_steps"]


def test_fuzz_batch_short():
    c = _run_in_subprocess(seed=0, steps=250, wall=40.0)
    _assert_clean(c)
    assert c["batch_steps"] >= 100 and c["long_steps"] > 0 and c["skipped"] > 0
    assert c["segment_cells"] > 0 and c["segment_events"] > 0


@pytest.mark.slow
def test_fuzz_batch_long():
    c = _run_in_subprocess(seed=1, steps=4000, wall=1200.0)
    print(json.dumps(c, indent=1))
    _assert_clean(c)
    assert c["batch_steps"] >= 4000 and all(n >= 400 for n in c["per_set"].values())
    assert c["domain_errors"] > 0 and c["threaded_episodes"] > 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="batch fuzz worker: prints its counts as JSON")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--wall", type=float, default=60.0)
    args = ap.parse_args()
    print(json.dumps(run_fuzz(args.seed, args.steps, args.wall)))
