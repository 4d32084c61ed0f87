"""Seeded fuzzing of the batched governors: every cell of a :class:`BatchMRG` or
:class:`BatchLMRG` call against its own single governor, and bad inputs.

Each scenario draws from its own seed: a parameter set, the thermal flag, 2-6 cells (half of
the scenarios with per-cell parameters spread by up to 1.5x, governed on a
:class:`~battery_env.BatchDFN`), a constraint set (the set's defaults, the voltage
cut-offs only, or a random non-empty subset of the defaults), the governor's ``dt`` (1-10 s;
one in ten 90-150 s, long model steps) and horizon (1-3 steps), ``min_batch``, start SOCs
anywhere in the window, and per-cell references in +-20C that change between calls. Over
several calls (the plant, each cell's own model, applies the governed current for ``dt``;
a cell the plant cannot step restarts at rest) every cell's result must equal its single
governor's (the single governor keeps its own warm-start memory): ``beta``, current,
limiting constraint, number of forward simulations, feasibility and every simulated step
(states to 1e-12, outputs alike). Results must be finite with ``0 <= beta <= 1``. Bad
inputs must raise ``ValueError`` or ``TypeError``. The campaign runs in a subprocess.

The CI test is short; the long campaign::

    PYTHONPATH=. python -m pytest -m slow tests/test_fuzz_batch_governors.py
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import pytest
from fuzz_common import run_worker, try_bad_inputs

SETS = ("paper", "marquis2019", "fastdfn", "chen2020")
SPREAD = ("k_n", "D_s_n", "R_c", "sigma_p")
SPREAD_MAX = 1.5
TOL = 1e-12


def _constraints(rng, params):
    from battery_env import constraints

    cs = constraints.default_for(params)
    u = rng.random()
    if u < 0.4:
        return cs
    if u < 0.6:
        return constraints.voltage_only(params.v_min, params.v_max)
    items = list(cs)
    keep = [c for c in items if rng.random() < 0.5] or [items[int(rng.integers(len(items)))]]
    return constraints.ConstraintSet(keep)


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0), initial=0.0) <= TOL)


def _differences(a, b) -> list[str]:
    """How batched result ``a`` differs from single result ``b`` (empty if it does not)."""
    out = []
    for f in ("beta", "current", "i_ref", "current_limit", "power_capacity"):
        x, y = getattr(a, f), getattr(b, f)
        if not (x == y or (x != x and y != y) or abs(x - y) <= TOL * max(abs(y), 1.0)):
            out.append(f"{f} {x!r} vs {y!r}")
    for f in ("limiting", "n_forward_sims", "feasible"):
        if getattr(a, f) != getattr(b, f):
            out.append(f"{f} {getattr(a, f)!r} vs {getattr(b, f)!r}")
    if len(a.steps) != len(b.steps):
        out.append(f"{len(a.steps)} steps vs {len(b.steps)}")
    else:
        for k, ((s1, o1), (s2, o2)) in enumerate(zip(a.steps, b.steps, strict=True)):
            if not (_close(s1.x, s2.x) and _close(s1.z, s2.z)):
                out.append(f"step {k} state")
            d1, d2 = o1.as_dict(), o2.as_dict()
            if not _close(np.array(list(d1.values())), np.array(list(d2.values()))):
                out.append(f"step {k} outputs")
    return out


def _insane(r) -> list[str]:
    bad = []
    if not (0.0 <= r.beta <= 1.0):
        bad.append(f"beta {r.beta}")
    if not math.isfinite(r.current) or r.current != r.beta * r.i_ref:
        bad.append(f"current {r.current} for beta {r.beta}, i_ref {r.i_ref}")
    for f in ("current_limit", "power_capacity"):
        v = getattr(r, f)
        if v is not None and v != v:
            bad.append(f"{f} NaN")
    return bad


def _bad_inputs(gov, models, states, other_state):
    N = len(states)
    refs = [-models[0].one_c] * N
    return [
        ("too few states", lambda: gov(states[:-1], refs)),
        ("too few refs", lambda: gov(states, refs[:-1])),
        ("ref nan", lambda: gov(states, [float("nan")] + refs[1:])),
        ("ref inf", lambda: gov(states, [float("inf")] + refs[1:])),
        ("ref str", lambda: gov(states, ["1"] + refs[1:])),
        ("ref bool", lambda: gov(states, [True] + refs[1:])),
        ("cells out of range", lambda: gov(states[:1], refs[:1], cells=[N])),
        ("cells negative", lambda: gov(states[:1], refs[:1], cells=[-1])),
        ("cells duplicate", lambda: gov(states[:2], refs[:2], cells=[0, 0])),
        ("foreign state", lambda: gov([other_state] + states[1:], refs)),
        ("not a state", lambda: gov(["state"] + states[1:], refs)),
    ]


def run_scenario(seed: int, n_calls: int, counts: dict, examples: list) -> None:
    from battery_env import DFN, BatchDFN, ModelDomainError, SolverError
    from battery_env.params import get
    from governors import LMRG, MRG
    from governors.batch import BatchMRG
    from governors.batch_lmrg import BatchLMRG

    rng = np.random.default_rng(seed)
    name = SETS[seed % len(SETS)]
    base = get(name)
    thermal = bool(base.has_thermal and rng.random() < 0.5)
    N = int(rng.integers(2, 7))
    kind = "lmrg" if rng.random() < 0.4 else "mrg"
    dt = float(rng.uniform(1.0, 10.0)) if rng.random() < 0.9 else float(rng.uniform(90, 150))
    horizon = dt * int(rng.integers(1, 4))
    cs = _constraints(rng, base)
    kw = dict(constraints=cs, horizon=horizon, dt=dt)
    spread = rng.random() < 0.5 and kind == "mrg" or rng.random() < 0.3
    if spread:
        cp = {
            p: getattr(base, p) * np.exp(rng.uniform(-1, 1, N) * math.log(SPREAD_MAX))
            for p in SPREAD
            if rng.random() < 0.6
        } or {"k_n": base.k_n * np.exp(rng.uniform(-0.4, 0.4, N))}
        target = BatchDFN(name, N, cell_params=cp, thermal=thermal)
        models = [target.model_of(i) for i in range(N)]
    else:
        target = DFN(name, thermal=thermal)
        models = [target] * N
    label = f"seed {seed} {name} thermal={thermal} {kind} N={N} dt={dt:.3g} h={horizon:.3g}"
    label += f" spread={spread} cs={list(cs.names)}"
    if kind == "mrg":
        gov = BatchMRG(target, None if spread else N, min_batch=int(rng.integers(1, 4)), **kw)
        singles = [MRG(m, **kw) for m in models]
    else:
        gov = BatchLMRG(target, None if spread else N, **kw)
        singles = [LMRG(m, **kw) for m in models]
    counts["scenarios"] += 1
    counts[kind] += 1
    lo, hi = models[0].soc_window
    states = []
    for m in models:
        u = rng.random()
        soc = lo if u < 0.1 else hi if u < 0.2 else float(rng.uniform(lo, hi))
        states.append(m.initial_state(soc=soc))
    refs = rng.uniform(-20.0, 20.0, N) * models[0].one_c
    other = DFN("paper", mesh=(8, 5, 8)).initial_state(soc=0.5)
    for call in range(n_calls):
        change = rng.random(N) < 0.5
        refs = np.where(change, rng.uniform(-20.0, 20.0, N) * models[0].one_c, refs)
        refs = np.where(rng.random(N) < 0.1, 0.0, refs)
        counts["calls"] += 1
        try:
            got = gov(states, refs.tolist())
        except Exception as err:  # noqa: BLE001 - counted
            counts["crashes"] += 1
            examples.append(f"{label} call {call}: {err!r}"[:300])
            return
        for i in range(N):
            counts["cells"] += 1
            want = singles[i](states[i], float(refs[i]))
            diff = _differences(got[i], want)
            if diff:
                counts["mismatches"] += 1
                examples.append(f"{label} call {call} cell {i}: {diff[:3]}"[:300])
            bad = _insane(got[i])
            if bad:
                counts["insane"] += 1
                examples.append(f"{label} call {call} cell {i}: {bad}"[:300])
            counts["limited"] += got[i].beta < 1.0
            counts["infeasible"] += not got[i].feasible
            try:
                states[i] = models[i].step(states[i], got[i].current, dt)[0]
            except (ModelDomainError, SolverError):
                counts["plant_restarts"] += 1
                states[i] = models[i].initial_state(soc=float(rng.uniform(lo, hi)))
                gov.reset([i])
                singles[i].reset()
        if call == 0:
            try_bad_inputs(_bad_inputs(gov, models, states, other), counts, examples, f"{label} ")


def campaign(seeds, n_calls: int, wall_s: float) -> dict:
    counts = dict.fromkeys(
        (
            "scenarios", "mrg", "lmrg", "calls", "cells", "mismatches", "insane", "crashes",
            "limited", "infeasible", "plant_restarts", "bad_inputs", "bad_inputs_refused",
            "bad_inputs_wrong",
        ),
        0,
    )  # fmt: skip
    examples: list[str] = []
    t0 = time.perf_counter()
    for seed in seeds:
        if time.perf_counter() - t0 > wall_s:
            break
        run_scenario(seed, n_calls, counts, examples)
    counts["wall_s"] = round(time.perf_counter() - t0, 1)
    counts["examples"] = examples[:20]
    return counts


def _run_in_subprocess(first: int, n: int, calls: int, wall: float) -> dict:
    args = ["--first", str(first), "--n", str(n), "--calls", str(calls), "--wall", str(wall)]
    return run_worker(__file__, args, wall + 300)


def _assert_clean(c: dict) -> None:
    assert c["crashes"] == 0, c["examples"]
    assert c["mismatches"] == 0, c["examples"]
    assert c["insane"] == 0, c["examples"]
    assert c["bad_inputs_refused"] == c["bad_inputs"] > 0, c["examples"]


def test_fuzz_batch_governors_short():
    c = _run_in_subprocess(0, 4, 4, 120.0)
    _assert_clean(c)
    assert c["scenarios"] >= 2 and c["limited"] > 0


@pytest.mark.slow
def test_fuzz_batch_governors_long():
    c = _run_in_subprocess(100, 60, 8, 1500.0)
    print(json.dumps(c, indent=1))
    _assert_clean(c)
    assert c["scenarios"] >= 40 and c["mrg"] > 0 and c["lmrg"] > 0 and c["infeasible"] > 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="batched governor fuzz worker: counts as JSON")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--calls", type=int, default=4)
    ap.add_argument("--wall", type=float, default=120.0)
    args = ap.parse_args()
    print(json.dumps(campaign(range(args.first, args.first + args.n), args.calls, args.wall)))
