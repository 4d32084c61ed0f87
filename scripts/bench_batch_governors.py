"""Benchmark: N single MRGs (LMRGs) in a loop vs one BatchMRG (BatchLMRG) over N cells.

Usage::

    python scripts/bench_batch_governors.py                  # N = 16 and 64, MRG and LMRG
    python scripts/bench_batch_governors.py --cells 16 --calls 20 --profile
    python scripts/bench_batch_governors.py --governors lmrg --threads 1 2 --profile

N cells of the paper cell (all 15 constraints of :func:`battery_env.constraints.paper`) at
spread states of charge, each asked a fast-charge reference (2C-10C, so most governors are
active), are governed for ``--calls`` control steps of 1 s (horizon 5 s); each step applies
the governed current (the first simulated step of the governed trial). The same states go
to N single :class:`~governors.MRG` (each simulates its trials with ``DFN.step``) and to a
:class:`~governors.batch.BatchMRG`; their results are checked equal and the wall time of
each is the best of ``--passes`` runs. The robust figure is the ratio (single / batch), not
the absolute times. ``--compare-to REV`` also times the BatchMRG of git revision ``REV``
(its ``governors/batch.py`` loaded as a second module in the same process), so old and new
are measured side by side. ``--profile`` adds a cProfile of the BatchMRG calls. The rounds
per call and trials per round are the search statistics (``BatchMRG.round_sizes``).

LMRG (``--governors lmrg``): the same cells and references, ``--calls`` control steps; at
each step the N single :class:`~governors.LMRG` and a
:class:`~governors.batch_lmrg.BatchLMRG` per ``--threads`` value govern the same states
(interleaved, results checked bit-identical), then every cell steps with the governed
current. Only the governor calls are timed (summed over the calls; best of ``--passes``).
``--profile`` for the LMRG splits one single LMRG call into its parts (linearisation,
output linearisation, elimination of z, spectral bound, Chebyshev action, linear program,
the rest: Python around them), per cell.
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import importlib.util
import io
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from battery_env import DFN  # noqa: E402
from governors import LMRG, MRG  # noqa: E402
from governors import _lmrg_kernel as _lk  # noqa: E402
from governors.batch import BatchMRG  # noqa: E402
from governors.batch_lmrg import BatchLMRG  # noqa: E402
from governors.lmrg import solve_beta_lp  # noqa: E402


def scenario(model: DFN, n: int):
    """N start states and fast-charge references (A/m^2)."""
    one_c = 67.0
    socs = np.linspace(0.2, 0.8, n)
    c_rates = 2.0 + 8.0 * ((np.arange(n) * 7) % n) / max(n - 1, 1)
    return [model.initial_state(soc=float(s)) for s in socs], [-one_c * c for c in c_rates]


def run_singles(model, states, refs, calls):
    govs = [MRG(model) for _ in states]
    out = []
    for _ in range(calls):
        res = [g(s, r) for g, s, r in zip(govs, states, refs, strict=True)]
        out.append(res)
        states = [r.steps[0][0] for r in res]
    return out


def load_revision(rev: str):
    """``governors/batch.py`` of git revision ``rev`` as module ``governors._batch_old``."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:governors/batch.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    spec = importlib.util.spec_from_loader("governors._batch_old", loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "governors"
    sys.modules[spec.name] = mod
    exec(compile(src, f"{rev}:governors/batch.py", "exec"), mod.__dict__)
    return mod


def run_batch(model, states, refs, calls, stats=None, cls=BatchMRG):
    gov = cls(model, len(states))
    out = []
    for _ in range(calls):
        res = gov(states, refs)
        if stats is not None:
            stats.append(list(gov.round_sizes))
        out.append(res)
        states = [r.steps[0][0] for r in res]
    return out


ENV_ID = "battery_env/FastCharge-v0"
ENV_KW = {"max_c_rate": 10.0}  # up to 10C asked: the governors are active


def run_env(n: int, steps: int, make) -> list:
    """``steps`` steps of a governed vector env of N FastCharge cells (random actions, up to
    10C asked)."""
    env = make(n)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        a = rng.uniform(0.3, 1.0, (n, 1)).astype(np.float32)
        obs, rew, *_ = env.step(a)
        out.append((obs, rew))
    env.close()
    return out


def env_makers(kinds: dict) -> dict:
    """Vector env factories: a SyncVectorEnv of GovernorWrapper(MRG) envs, and the native
    GovernedVectorEnv of each BatchMRG module."""
    import gymnasium as gym

    from governors import GovernorWrapper

    def sync(n):
        return gym.vector.SyncVectorEnv(
            [lambda: GovernorWrapper(gym.make(ENV_ID, **ENV_KW), MRG)] * n
        )

    makers = {"sync of singles": sync}
    for name, cls in kinds.items():
        mod = sys.modules[cls.__module__]
        makers[name] = functools.partial(
            lambda n, mod, cls: mod.GovernedVectorEnv(
                gym.make_vec(ENV_ID, num_envs=n, **ENV_KW), cls
            ),
            mod=mod,
            cls=cls,
        )
    return makers


def check_same(a, b) -> None:
    for ra, rb in zip(a, b, strict=True):
        for x, y in zip(ra, rb, strict=True):
            assert (x.beta, x.current, x.n_forward_sims) == (y.beta, y.current, y.n_forward_sims)
            assert x.limiting == y.limiting and x.feasible == y.feasible
            assert len(x.steps) == len(y.steps)
            for (s1, o1), (s2, o2) in zip(x.steps, y.steps, strict=True):
                assert np.array_equal(s1.x, s2.x) and o1.as_dict() == o2.as_dict()


def best(fns, passes):
    """Best wall time of each function over ``passes`` interleaved passes, and its output."""
    t_best, outs = [np.inf] * len(fns), [None] * len(fns)
    for _ in range(passes):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[k] = fn()
            t_best[k] = min(t_best[k], time.perf_counter() - t0)
    return t_best, outs


LMRG_FIELDS = ("beta", "current", "limiting", "feasible", "current_limit", "power_capacity")


def bench_lmrg(model: DFN, n: int, calls: int, threads: list[int], passes: int) -> None:
    """N single LMRGs vs BatchLMRG (one per thread count) on one trajectory, interleaved."""
    states0, refs = scenario(model, n)
    names = ["singles"] + [f"batch, {t} thread{'s' * (t > 1)}" for t in threads]
    best_t = dict.fromkeys(names, np.inf)
    limited = 0
    for _ in range(passes):
        singles = [LMRG(model) for _ in range(n)]
        batches = [BatchLMRG(model, n, threads=t) for t in threads]
        for b in batches:
            assert b.batched
        tot = dict.fromkeys(names, 0.0)
        states = states0
        for _ in range(calls):
            t0 = time.perf_counter()
            want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
            tot["singles"] += time.perf_counter() - t0
            for name, b in zip(names[1:], batches, strict=True):
                t0 = time.perf_counter()
                got = b(states, refs)
                tot[name] += time.perf_counter() - t0
                for x, y in zip(got, want, strict=True):
                    for f in LMRG_FIELDS:
                        assert getattr(x, f) == getattr(y, f), (name, f)
            limited = sum(r.beta < 1.0 for r in want)
            states = [model.step(s, r.current, 1.0)[0] for s, r in zip(states, want, strict=True)]
        for k in names:
            best_t[k] = min(best_t[k], tot[k])
    print(f"LMRG, N={n}: {calls} calls ({limited} of {n} cells limited at the last call)")
    t0 = best_t["singles"]
    print(f"  {'singles':<18} {t0:8.4f} s   {t0 / (n * calls) * 1e6:7.1f} us per cell-call")
    for k in names[1:]:
        t = best_t[k]
        print(
            f"  {k:<18} {t:8.4f} s   {t / (n * calls) * 1e6:7.1f} us per cell-call   "
            f"singles/batch = {t0 / t:.2f}"
        )


def profile_lmrg(model: DFN, n: int, reps: int = 3) -> None:
    """Where one single LMRG call's time goes, per cell (the parts as LMRG._predict runs
    them), on N cells after one governed second (linearised at the previous state)."""
    from battery_env._checks import single_threaded_blas

    states, refs = scenario(model, n)
    prev = states
    states = [model.step(s, r, 1.0)[0] for s, r in zip(states, refs, strict=True)]
    g = LMRG(model)
    names = g.output_names
    nx = model.nx
    parts = dict.fromkeys(
        ["linearize", "output_linearization", "eliminate", "spectral bound (rebalanced)",
         "chebyshev_action", "lp_rows + solve_beta_lp"], 0.0,
    )  # fmt: skip
    full = 0.0
    c = np.ascontiguousarray
    with single_threaded_blas():
        for _ in range(reps):
            for s, ls, r in zip(states, prev, refs, strict=True):
                t = [time.perf_counter()]
                lin = model.linearize(ls, sparse=False)
                t.append(time.perf_counter())
                ol = model.output_linearization(ls, names=names)
                t.append(time.perf_counter())
                M, Ceff, Deff, e = _lk.eliminate(
                    c(lin.A11), c(lin.A12), c(lin.A21), c(lin.A22), lin.B1, lin.B2,
                    c(lin.f0), c(lin.g0), ol.Cx, ol.Cz, ol.D, ol.y0, True, 1.0,
                )  # fmt: skip
                t.append(time.perf_counter())
                d = _lk.balance(M, nx)
                rho = _lk.scaled_norm(M, nx, d)
                t.append(time.perf_counter())
                V = np.zeros((nx + 2, 2))
                V[:nx, 0] = s.x - lin.x0
                V[nx, 0], V[nx + 1, 0], V[nx, 1] = -lin.I0, 1.0, 1.0
                times = np.arange(1.0, g.n_steps + 1.0)
                kmax = int(1.5 * np.sqrt(2.0 * 0.5 * rho * times[-1] * np.log(1e12))) + 40
                Y, _ = _lk.chebyshev_action(M, V, Ceff, times, -rho, 0.0, g.tol, kmax)
                t.append(time.perf_counter())
                P, Q = e + Y[:, :, 0] - Deff * lin.I0, Y[:, :, 1] + Deff
                solve_beta_lp(*g.lp_rows(P, Q, r))
                t.append(time.perf_counter())
                for k, name in enumerate(parts):
                    parts[name] += t[k + 1] - t[k]
    for _ in range(reps):
        for s, ls, r in zip(states, prev, refs, strict=True):
            g._prev = ls
            t0 = time.perf_counter()
            g(s, r)
            full += time.perf_counter() - t0
    k = reps * n
    print(f"one single LMRG call, mean of {k} (N={n} cells x {reps}):")
    print(f"  {'whole call':<26} {full / k * 1e6:7.1f} us")
    for name, v in parts.items():
        print(f"  {name:<26} {v / k * 1e6:7.1f} us  {100 * v / full:5.1f} %")
    rest = full - sum(parts.values())
    print(f"  {'rest (Python, checks)':<26} {rest / k * 1e6:7.1f} us  {100 * rest / full:5.1f} %")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, nargs="+", default=[16, 64])
    p.add_argument("--calls", type=int, default=10)
    p.add_argument("--passes", type=int, default=3)
    p.add_argument("--compare-to", metavar="REV", help="also time this git revision's BatchMRG")
    p.add_argument("--profile", action="store_true")
    p.add_argument(
        "--env-steps", type=int, default=0, help="also time this many governed vector-env steps"
    )
    p.add_argument("--governors", nargs="+", choices=["mrg", "lmrg"], default=["mrg", "lmrg"])
    p.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="BatchLMRG threads to time"
    )
    a = p.parse_args(argv)
    model = DFN("paper")
    if "lmrg" in a.governors:
        for t in a.threads:  # compile (or load) the kernels
            BatchLMRG(model, 2, threads=t)(*scenario(model, 2))
        LMRG(model)(*[x[0] for x in scenario(model, 1)])
        if a.profile:
            profile_lmrg(model, min(a.cells))
        for n in a.cells:
            bench_lmrg(model, n, a.calls, a.threads, a.passes)
    if "mrg" not in a.governors:
        return
    kinds = {"batch": BatchMRG}
    if a.compare_to:
        kinds[f"batch@{a.compare_to}"] = load_revision(a.compare_to).BatchMRG
    for cls in kinds.values():
        run_batch(model, *scenario(model, 2), 1, cls=cls)  # compile the kernels
    for n in a.cells:
        states, refs = scenario(model, n)
        fns = [lambda: run_singles(model, states, refs, a.calls)]  # noqa: B023
        fns += [
            functools.partial(run_batch, model, states, refs, a.calls, cls=c)
            for c in kinds.values()
        ]
        times, outs = best(fns, a.passes)
        for o in outs[1:]:
            check_same(outs[0], o)
        stats: list = []
        run_batch(model, states, refs, a.calls, stats)
        trials = np.mean([r.n_forward_sims for res in outs[0] for r in res])
        rounds = np.mean([len(s) for s in stats])
        per_round = np.mean([k for s in stats for k in s])
        print(
            f"N={n}: {a.calls} calls, {trials:.2f} trials per cell and call, "
            f"{rounds:.2f} rounds per call, {per_round:.2f} trials per round"
        )
        print(f"  {'singles':<16} {times[0]:8.3f} s")
        for (name, _), t in zip(kinds.items(), times[1:], strict=True):
            print(f"  {name:<16} {t:8.3f} s   singles/batch = {times[0] / t:.2f}")
        if a.env_steps:
            makers = env_makers(kinds)
            fns = [functools.partial(run_env, n, a.env_steps, mk) for mk in makers.values()]
            times, outs = best(fns, a.passes)
            for o in outs[1:]:
                for (o1, r1), (o2, r2) in zip(outs[0], o, strict=True):
                    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
            print(f"  governed FastCharge vector env, {a.env_steps} steps of N={n}:")
            for name, t in zip(makers, times, strict=True):
                print(
                    f"    {name:<16} {n * a.env_steps / t:8.1f} env-steps/s   "
                    f"vs sync = {times[0] / t:.2f}"
                )
        if a.profile:
            pr = cProfile.Profile()
            pr.enable()
            run_batch(model, states, refs, a.calls)
            pr.disable()
            buf = io.StringIO()
            pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(25)
            print(buf.getvalue())


if __name__ == "__main__":
    main()
