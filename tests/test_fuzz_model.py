"""Seeded fuzzing of the model API: random operation and every kind of bad input.

Random episodes on every parameter set (thermal and isothermal, both particle models): start
SOC anywhere in the model's SOC window, currents up to +-20C, steps of 0.1-30 s and a few of
1 min to 1 h (long steps, :data:`LONG_STEP_SHARE`). Every step either succeeds with finite,
plausible outputs inside their physical bounds, or raises a documented model error
(:class:`ModelDomainError`, :class:`SolverError`). Bad inputs (states of other models, NaN
states, malformed arrays, bad arguments) must raise ``ValueError`` or ``TypeError``. The
campaign runs in a subprocess so that a crash of compiled code is counted instead of
killing the test run.

The CI test is short (a few seconds); the long campaign of issue 10 (>= 40k steps) is::

    PYTHONPATH=. python -m pytest -m slow tests/test_fuzz_model.py

or directly ``python tests/test_fuzz_model.py --seed 1 --steps 40000 --wall 900``.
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
#: model options per episode (a set without thermal parameters, prada2013, runs the thermal
#: configurations isothermally: see :func:`_options`)
CONFIGS = [
    dict(thermal=True),
    dict(thermal=False),
    dict(thermal=True, particle=("fv", 6)),
    dict(thermal=True, mesh=(5, 3, 5)),
]
#: share of steps with dt of 60 s to 1 h (the model's error-controlled long steps, a first
#: one from a fresh state included)
LONG_STEP_SHARE = 0.04


def _options(name: str, cfg: dict) -> dict:
    """``cfg`` for set ``name``: ``thermal=False`` where the set has no thermal parameters."""
    from battery_env.params import get

    return cfg if get(name).has_thermal else {**cfg, "thermal": False}


def _bad_inputs(models, rng):
    """``(label, callable)`` pairs that must raise ValueError or TypeError."""
    from battery_env import DFN
    from battery_env.model.state import State

    m = models[("marquis2019", 0)]
    s, _ = m.step(m.initial_state(soc=float(rng.uniform(0.2, 0.8))), 24.0, 1.0)
    cases = []
    for key, other in models.items():
        if key != ("marquis2019", 0) and other.signature is not m.signature:
            st = other.initial_state(soc=0.5)
            cases += [
                (f"foreign {key} step", lambda st=st: m.step(st, 24.0)),
                (f"foreign {key} outputs", lambda st=st: m.outputs(st)),
                (f"foreign {key} linearize", lambda st=st: m.linearize(st, sparse=False)),
                (f"foreign {key} output_lin", lambda st=st: m.output_linearization(st)),
            ]
    for field, size in (("x", m.nx), ("z", m.nz)):
        arr = np.array(getattr(s, field))
        k = int(rng.integers(size))
        for bad_value in (np.nan, np.inf, -np.inf):
            a = arr.copy()
            a[k] = bad_value
            st = dataclasses.replace(s, **{field: a})
            cases.append((f"{field}[{k}]={bad_value}", lambda st=st: m.step(st, 24.0)))
            cases.append((f"{field}[{k}]={bad_value} out", lambda st=st: m.outputs(st)))
        for label, a in (
            ("short", arr[:-1].copy()),
            ("long", np.concatenate([arr, [1.0]])),
            ("2-d", arr[None, :].copy()),
            ("float32", arr.astype(np.float32)),
            ("int", arr.astype(np.int64)),
            ("list", list(arr)),
            ("strided", np.repeat(arr, 2)[::2]),
            ("empty", np.zeros(0)),
        ):
            st = dataclasses.replace(s, **{field: a})
            cases.append((f"{field} {label}", lambda st=st: m.step(st, 24.0)))
    for label, st in (
        ("no signature", State(s.time, s.current, s.x, s.z)),
        ("time nan", dataclasses.replace(s, time=float("nan"))),
        ("current inf", dataclasses.replace(s, current=float("inf"))),
        ("dt_prev 0", dataclasses.replace(s, dt_prev=0.0)),
        ("sens short", dataclasses.replace(s, sens=s.sens[:-1].copy())),
        ("x_prev nan", dataclasses.replace(s, x_prev=np.full(m.nx, np.nan))),
        ("not a state", "state"),
        ("tuple", (s.x, s.z)),
    ):
        cases.append((f"state {label}", lambda st=st: m.step(st, 24.0)))
    for label, kwargs in (
        ("current nan", dict(current=float("nan"))),
        ("current str", dict(current="1")),
        ("current bool", dict(current=True)),
        ("dt 0", dict(current=1.0, dt=0.0)),
        ("dt -1", dict(current=1.0, dt=-1.0)),
        ("dt inf", dict(current=1.0, dt=float("inf"))),
    ):
        cases.append((f"step {label}", lambda kw=kwargs: m.step(s, **kw)))
    for kwargs in (
        dict(newton_tol=-1.0),
        dict(newton_tol=float("nan")),
        dict(max_newton=0),
        dict(max_substeps=0),
        dict(thermal="no"),
        dict(mesh=(5, 0, 5)),
        dict(particle="x"),
        dict(backend="gpu"),
    ):
        cases.append((f"DFN {kwargs}", lambda kw=kwargs: DFN("paper", **kw)))
    for kwargs in (
        dict(soc=1.5),
        dict(soc=float("nan")),
        dict(theta_p=0.5),
        dict(theta_n=1.2),
        dict(ocv=9.0),
        dict(soc=0.5, T0=-1.0),
    ):
        cases.append((f"initial_state {kwargs}", lambda kw=kwargs: m.initial_state(**kw)))
    return cases


def run_fuzz(seed: int, n_steps: int, wall_s: float) -> dict:
    """The campaign: counts of what happened (see the module docstring)."""
    from battery_env import DFN, ModelDomainError, SolverError

    rng = np.random.default_rng(seed)
    models = {
        (name, k): DFN(name, **_options(name, cfg))
        for name in SETS
        for k, cfg in enumerate(CONFIGS)
    }
    for m in models.values():  # compile (or load) the kernels before the clock starts
        s0 = m.initial_state(soc=0.5)
        m.step(m.step(s0, m.one_c, 1.0)[0], m.one_c, 30.0)
        m.linearize(s0, sparse=False)
        m.output_linearization(s0)
    t0 = time.perf_counter()
    counts = dict(
        steps=0,
        ok=0,
        domain_errors=0,
        solver_errors=0,
        other_errors=0,
        absurd=0,
        bad_inputs=0,
        bad_inputs_refused=0,
        bad_inputs_wrong=0,
        episodes=0,
        linearized=0,
        long_steps=0,
    )
    per_set = dict.fromkeys(SETS, 0)
    examples: list[str] = []
    while counts["steps"] < n_steps and time.perf_counter() - t0 < wall_s:
        name = min(SETS, key=per_set.get)  # the set with the fewest steps so far
        key = (name, int(rng.integers(len(CONFIGS))))
        m = models[key]
        lo, hi = m.soc_window
        u = rng.random()
        soc = lo if u < 0.05 else hi if u < 0.1 else float(rng.uniform(lo, hi))
        s = m.initial_state(soc=soc)
        counts["episodes"] += 1
        current = 0.0
        for _ in range(int(rng.integers(5, 120))):
            r = rng.random()
            if r < 0.6:
                current = float(rng.uniform(-20.0, 20.0)) * m.one_c
            elif r < 0.7:
                current = 0.0
            if rng.random() < LONG_STEP_SHARE:  # error-controlled long steps
                dt = float(np.exp(rng.uniform(math.log(60.0), math.log(3600.0))))
                counts["long_steps"] += 1
            else:
                dt = float(np.exp(rng.uniform(math.log(0.1), math.log(30.0))))
            counts["steps"] += 1
            per_set[key[0]] += 1
            try:
                s, out = m.step(s, current, dt)
            except ModelDomainError:
                counts["domain_errors"] += 1
                break
            except SolverError:
                counts["solver_errors"] += 1
                break
            except Exception as err:  # noqa: BLE001 - counted, the point of the fuzz
                counts["other_errors"] += 1
                examples.append(f"{key} soc={soc} I={current} dt={dt}: {err!r}"[:300])
                break
            problems = plausibility_problems(m.params, out.as_dict())
            if problems:
                counts["absurd"] += 1
                examples.append(f"{key} I={current} dt={dt}: {problems}"[:300])
            else:
                counts["ok"] += 1
            if rng.random() < 0.01:
                lin = m.linearize(s, sparse=False)
                ol = m.output_linearization(s)
                if not (np.isfinite(lin.A22).all() and np.isfinite(ol.Cx).all()):
                    counts["absurd"] += 1
                    examples.append(f"{key}: non-finite linearisation")
                counts["linearized"] += 1
        if counts["episodes"] % 25 == 1:
            try_bad_inputs(_bad_inputs(models, rng), counts, examples)
    counts["per_set"] = per_set
    counts["wall_s"] = round(time.perf_counter() - t0, 1)
    counts["examples"] = examples[:20]
    return counts


def _run_in_subprocess(seed: int, steps: int, wall: float) -> dict:
    args = ["--seed", str(seed), "--steps", str(steps), "--wall", str(wall)]
    return run_worker(__file__, args, wall)


def _assert_clean(c: dict) -> None:
    assert c["other_errors"] == 0, c["examples"]
    assert c["absurd"] == 0, c["examples"]
    assert c["bad_inputs_wrong"] == 0, c["examples"]
    assert c["bad_inputs_refused"] == c["bad_inputs"] > 0
    assert c["ok"] + c["domain_errors"] + c["solver_errors"] == c["steps"]


def test_fuzz_model_short():
    c = _run_in_subprocess(seed=0, steps=600, wall=30.0)
    _assert_clean(c)
    assert c["steps"] >= 300 and all(n > 0 for n in c["per_set"].values())
    assert c["long_steps"] > 0


@pytest.mark.slow
def test_fuzz_model_long():
    c = _run_in_subprocess(seed=1, steps=40_000, wall=1500.0)
    print(json.dumps(c, indent=1))
    _assert_clean(c)
    assert c["steps"] >= 40_000 and all(n >= 5_000 for n in c["per_set"].values())


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="model fuzz worker: prints its counts as JSON")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--wall", type=float, default=60.0)
    args = ap.parse_args()
    print(json.dumps(run_fuzz(args.seed, args.steps, args.wall)))
