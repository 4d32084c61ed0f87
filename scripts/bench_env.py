"""Benchmark the registered environments: steps/s and the overhead over bare ``model.step``.

For every environment id this measures, in one run:

* ``gymnasium.utils.performance.benchmark_step`` steps/s of ``gym.make(id)`` (random actions,
  resets included, as Gymnasium measures it);
* the environment's own cost per step, two ways, in CPU seconds of this process
  (``time.process_time``, so other processes on a shared machine matter less):

  - *difference*: the same seeded action sequence is run through the env and, separately,
    the exact ``model.step`` calls it made are replayed on the bare model; (env - bare) /
    env steps, best of ``--repeats`` alternating runs;
  - *stubbed*: the env is run again with ``model.step`` replaced by a stub returning the
    recorded results (no physics), so only the env's own work is left (action check,
    constraint margins, info, observation, reward, resets).

The machines are shared and noisy, so read the ratios; run it twice to see the spread.

Usage::

    python scripts/bench_env.py [--duration 5] [--steps 2000] [--repeats 3] [--seed 0]
    python scripts/bench_env.py --compare /path/to/old/checkout [--rounds 3]

prints a markdown table. ``--compare`` runs the same measurements on an old checkout of the
project and on this one in alternating subprocesses (old, new, old, new, ...), keeps each
one's best and prints new / old ratios: the way to show that a change did not make the
environment step slower on a shared, noisy machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.utils.performance import benchmark_step

ROOT = Path(__file__).resolve().parents[1]
if not os.environ.get("BENCH_ENV_WORKER"):  # a --compare worker imports its PYTHONPATH's
    sys.path.insert(0, str(ROOT))

import battery_env  # noqa: E402  (registers the environments)
from battery_env import ModelError  # noqa: E402
from battery_env.envs import ENV_IDS  # noqa: E402


def _actions(env: gym.Env, n: int, seed: int) -> list[np.ndarray]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n)]


def _run_env(env: gym.Env, actions: list[np.ndarray], seed: int) -> float:
    """CPU seconds to run ``actions`` through ``env`` (resetting at episode ends)."""
    t0 = time.process_time()
    env.reset(seed=seed)
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return time.process_time() - t0


def _record_calls(env: gym.Env, actions: list[np.ndarray], seed: int) -> list[tuple]:
    """``(state, current, dt, result or exception)`` of every ``model.step`` call."""
    model = env.unwrapped.model
    calls: list[tuple] = []
    original = model.step

    def recording(state, current, dt=1.0):
        try:
            result = original(state, current, dt)
        except ModelError as err:
            calls.append((state, current, dt, err))
            raise
        calls.append((state, current, dt, result))
        return result

    model.step = recording
    try:
        _run_env(env, actions, seed)
    finally:
        del model.step  # back to the class method
    return calls


def _replay(model, calls: list[tuple]) -> float:
    """CPU seconds to replay the recorded calls on the bare model."""
    t0 = time.process_time()
    for state, current, dt, _ in calls:
        try:
            model.step(state, current, dt)
        except ModelError:
            pass
    return time.process_time() - t0


def _run_stubbed(env: gym.Env, actions: list[np.ndarray], seed: int, calls: list) -> float:
    """CPU seconds of the env alone: ``model.step`` returns the recorded results."""
    model = env.unwrapped.model
    results = iter([c[3] for c in calls])

    def stub(state, current, dt=1.0):
        r = next(results)
        if isinstance(r, Exception):
            raise r
        return r

    model.step = stub
    try:
        return _run_env(env, actions, seed)
    finally:
        del model.step


def bench(env_id: str, duration: float, n_steps: int, repeats: int, seed: int) -> dict:
    """Throughput and overhead numbers of one environment id."""
    env = gym.make(env_id)
    _run_env(env, _actions(env, 50, seed), seed)  # warm-up (JIT caches, imports)
    rate = benchmark_step(env, target_duration=duration, seed=seed)

    actions = _actions(env, n_steps, seed)
    calls = _record_calls(env, actions, seed)
    model = env.unwrapped.model
    t_env, t_bare, t_stub = [], [], []
    for _ in range(repeats):
        t_env.append(_run_env(env, actions, seed))
        t_bare.append(_replay(model, calls))
        t_stub.append(_run_stubbed(env, actions, seed, calls))
    te, tb, ts = min(t_env), min(t_bare), min(t_stub)
    return {
        "id": env_id,
        "rate": rate,
        "env_rate": n_steps / te,
        "bare_rate": len(calls) / tb,
        "overhead_us": (te - tb) / n_steps * 1e6,
        "overhead_pct": 100.0 * (te - tb) / tb,
        "stub_us": ts / n_steps * 1e6,
        "calls_per_step": len(calls) / n_steps,
    }


#: Measurements compared by --compare: (key, label, larger is better).
_COMPARED = (
    ("rate", "benchmark_step [steps/s, wall]", True),
    ("env_rate", "env [steps/s, CPU]", True),
    ("stub_us", "env alone, model stubbed [us/step]", False),
)


def compare(old_root: Path, rounds: int, worker_args: list[str]) -> None:
    """Old checkout against this one in alternating subprocesses; best of each, ratios."""
    roots = {"old": Path(old_root).resolve(), "new": ROOT}
    best: dict[tuple[str, str, str], float] = {}
    for _ in range(rounds):
        for label, root in roots.items():
            env = dict(os.environ, PYTHONPATH=str(root), BENCH_ENV_WORKER="1")
            cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", *worker_args]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            for row in json.loads(out.stdout.strip().splitlines()[-1]):
                for key, _, larger in _COMPARED:
                    k = (label, row["id"], key)
                    v = row[key]
                    best[k] = v if k not in best else (max if larger else min)(best[k], v)
    print(f"Old: {roots['old']}\nNew: {roots['new']}\n")
    print(
        f"`python scripts/bench_env.py --compare {old_root} --rounds {rounds} "
        f"{' '.join(worker_args)}` (best of {rounds} alternating runs each)\n"
    )
    head = " | ".join(f"{lab}: old | new | new / old" for _, lab, _ in _COMPARED)
    print(f"| environment | {head} |")
    print("|---|" + "---:|" * (3 * len(_COMPARED)))
    for env_id in sorted({k[1] for k in best}):
        cells = []
        for key, _, _ in _COMPARED:
            o, n = best[("old", env_id, key)], best[("new", env_id, key)]
            fmt = "{:,.0f}" if key != "stub_us" else "{:.2f}"
            cells += [fmt.format(o), fmt.format(n), f"{n / o:.3f}"]
        print(f"| `{env_id}` | " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="benchmark_step seconds")
    parser.add_argument("--steps", type=int, default=2000, help="steps per overhead run")
    parser.add_argument("--repeats", type=int, default=5, help="alternating overhead runs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--compare", type=Path, help="an old checkout to time against this one")
    parser.add_argument("--rounds", type=int, default=3, help="alternations with --compare")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.compare is not None:
        worker_args = [
            f"--duration={args.duration:g}",
            f"--steps={args.steps}",
            f"--repeats={args.repeats}",
            f"--seed={args.seed}",
        ]
        compare(args.compare, args.rounds, worker_args)
        return
    rows = [bench(i, args.duration, args.steps, args.repeats, args.seed) for i in ENV_IDS]
    if args.worker:
        print(json.dumps(rows))
        return
    print(
        f"battery_env {battery_env.__version__}, gymnasium {gym.__version__}, "
        f"numpy {np.__version__}, Python {platform.python_version()}, {platform.machine()}"
    )
    print(
        f"`python scripts/bench_env.py --duration {args.duration:g} --steps {args.steps} "
        f"--repeats {args.repeats} --seed {args.seed}`\n"
    )
    print(
        "| environment | benchmark_step [steps/s, wall] | env [steps/s, CPU] "
        "| bare model.step [calls/s, CPU] | model calls per step "
        "| overhead, difference [us/step] | overhead [% of model] "
        "| env alone, model stubbed [us/step] |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| `{r['id']}` | {r['rate']:,.0f} | {r['env_rate']:,.0f} | {r['bare_rate']:,.0f} "
            f"| {r['calls_per_step']:.3f} | {r['overhead_us']:.1f} | {r['overhead_pct']:.1f} "
            f"| {r['stub_us']:.1f} |"
        )


if __name__ == "__main__":
    main()
