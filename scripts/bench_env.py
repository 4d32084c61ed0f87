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

prints a markdown table.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.utils.performance import benchmark_step

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="benchmark_step seconds")
    parser.add_argument("--steps", type=int, default=2000, help="steps per overhead run")
    parser.add_argument("--repeats", type=int, default=5, help="alternating overhead runs")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    rows = [bench(i, args.duration, args.steps, args.repeats, args.seed) for i in ENV_IDS]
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
