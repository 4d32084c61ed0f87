"""Seeded fuzz campaign of the governors (issue 10): randomized closed loops and bad inputs.

Each scenario draws, from its own seed: a parameter set (paper, marquis2019, fastdfn), a
governor (MRG, LMRG, VoltageOnly, CC-CV), a constraint set (``paper()``, ``voltage_only()``
or a random non-empty subset of ``paper()``; CC-CV and VoltageOnly bring their own), a step
``dt`` and a horizon, a start SOC uniform in the window where the set holds at rest
(``ConstraintSet.feasible_rest_soc`` within ``DFN.soc_window``), and a piecewise-constant
reference in +-20C with sign changes. The closed loop runs the governor and the plant (the
same model, stepped independently of the governor) and counts:

- crashes: any exception from a governor call on valid input;
- NaN: a non-finite ``beta`` or ``current``, a NaN ``current_limit``/``power_capacity``, a
  ``beta`` outside [0, 1], ``current != beta * i_ref``;
- MRG violations after a feasible decision: whenever an MRG (or VoltageOnly) result says
  ``feasible``, every step it simulated (the whole horizon of the accepted trial) and the
  plant's own step must satisfy every constraint of its set, and the plant must not fail;
- mismatches: the plant's step differs from the governor's first simulated step;
- bad inputs: malformed states, references and constructor arguments must raise TypeError or
  ValueError naming the argument (a miss counts as a crash).

A second campaign runs the MRG through :class:`~governors.GovernorWrapper` on gym.make
environments (FastCharge and Cell, parameter sets, control periods 1-10 s sub-stepped in
1 s steps or fewer, horizons of one or two periods, random actions): whenever the governor
said feasible, the environment's own transition (``info["violation"]``, every sub-step) must
keep every hard constraint, and the environment must not have simulated the period again.

CI runs a few scenarios; the long campaigns (>= 200 closed-loop scenarios, 60 wrapped
episodes) are marked slow::

    PYTHONPATH=. python -m pytest -q -m slow tests/test_fuzz_governors.py -s
"""

from __future__ import annotations

import math
from collections import Counter
from functools import cache

import gymnasium as gym
import numpy as np
import pytest

import battery_env  # noqa: F401  (registers the environments)
from battery_env import DFN, ModelError, constraints
from governors import CCCV, LMRG, MRG, GovernorWrapper, VoltageOnly

SETS = ("paper", "marquis2019", "fastdfn")
KINDS = ("MRG", "LMRG", "VoltageOnly", "CCCV")
C_MAX = 20.0  # references in +-20C


@cache
def model_of(name: str, thermal: bool) -> DFN:
    return DFN(name, thermal=thermal)


def _constraint_set(rng: np.random.Generator):
    pick = rng.integers(3)
    if pick == 0:
        return constraints.paper()
    if pick == 1:
        return constraints.voltage_only()
    full = constraints.paper()
    k = int(rng.integers(1, len(full) + 1))
    return full.select(*rng.choice(full.names, size=k, replace=False))


def _reference(rng: np.random.Generator, one_c: float, n: int) -> list[float]:
    """Piecewise constant in +-20C; about one segment in three is rest or flips sign."""
    ref: list[float] = []
    level = float(rng.uniform(-C_MAX, C_MAX)) * one_c
    while len(ref) < n:
        ref += [level] * int(rng.integers(1, 6))
        u = rng.random()
        if u < 0.15:
            level = 0.0
        elif u < 0.45:
            level = -math.copysign(float(rng.uniform(0.0, C_MAX)) * one_c, level or 1.0)
        else:
            level = float(rng.uniform(-C_MAX, C_MAX)) * one_c
    return ref[:n]


def _build(rng: np.random.Generator, model: DFN):
    kind = KINDS[int(rng.integers(len(KINDS)))]
    dt = float(rng.choice([0.5, 1.0, 2.0]))
    horizon = dt * int(rng.integers(1, 11))
    if kind == "MRG":
        cs = _constraint_set(rng)
        gov = MRG(model, cs, horizon=horizon, dt=dt, warm_start=bool(rng.random() < 0.8))
    elif kind == "LMRG":
        cs = _constraint_set(rng)
        gov = LMRG(
            model,
            cs,
            horizon=horizon,
            dt=dt,
            linearize_at=str(rng.choice(["previous", "current"])),
            check=str(rng.choice(["all", "end"])),
        )
    elif kind == "VoltageOnly":
        v_min = float(rng.uniform(2.8, 3.4))
        gov = VoltageOnly(model, v_min, float(rng.uniform(3.9, 4.2)), horizon=horizon, dt=dt)
    else:
        gov = CCCV(model, v_max=float(rng.uniform(3.9, 4.2)), dt=dt)
    return kind, gov


def _expect_error(counts: Counter, call, name: str) -> None:
    """``call()`` must raise TypeError or ValueError with ``name`` in the message."""
    counts["bad_inputs"] += 1
    try:
        call()
    except (TypeError, ValueError) as err:
        if name not in str(err):
            counts["crashes"] += 1
            counts[f"crash: message without {name!r}: {err}"] += 1
        return
    except Exception as err:  # noqa: BLE001 - any other exception is a crash
        counts["crashes"] += 1
        counts[f"crash: {type(err).__name__} for bad {name}"] += 1
        return
    counts["crashes"] += 1
    counts[f"crash: no error for bad {name}"] += 1


def _malformed(rng: np.random.Generator, counts: Counter, model: DFN, gov, state) -> None:
    other = model_of("marquis2019" if model.params.name != "marquis2019" else "paper", True)
    bad_states = ["x", None, state.x, 1.0, other.initial_state(soc=0.5)]
    bad_refs = ["x", None, True, [1.0, 2.0], math.nan, -math.inf]
    s = bad_states[int(rng.integers(len(bad_states)))]
    _expect_error(counts, lambda: gov(s, -model.one_c), "state")
    r = bad_refs[int(rng.integers(len(bad_refs)))]
    _expect_error(counts, lambda: gov(state, r), "i_ref")
    makers = {
        "MRG": lambda **kw: MRG(model, constraints.paper(), **kw),
        "LMRG": lambda **kw: LMRG(model, constraints.paper(), **kw),
        "VoltageOnly": lambda **kw: VoltageOnly(model, **kw),
        "CCCV": lambda **kw: CCCV(model, **kw),
    }
    common = [("dt", -1.0), ("dt", "1"), ("dt", math.inf), ("dt", None)]
    horizon = [("horizon", 0.0), ("horizon", math.nan), ("horizon", "5"), ("horizon", 1.5)]
    bad_kwargs = {
        "MRG": common + horizon + [("tol", 0.0), ("max_iter", 0), ("max_iter", 2.5)],
        "LMRG": common + horizon + [("tol", 1.0), ("check", "x"), ("drift", "no")],
        "VoltageOnly": common + horizon + [("v_min", "2.8"), ("v_max", math.nan)],
        "CCCV": common + [("v_max", "4.2"), ("v_tol", -1.0), ("max_iter", 1)],
    }
    kind = KINDS[int(rng.integers(len(KINDS)))]
    arg, value = bad_kwargs[kind][int(rng.integers(len(bad_kwargs[kind])))]
    _expect_error(counts, lambda: makers[kind](**{arg: value}), arg)


def _check_result(counts: Counter, res, i_ref: float, names) -> bool:
    """Count NaN / out-of-range fields; True if the result is sound."""
    ok = (
        math.isfinite(res.beta)
        and 0.0 <= res.beta <= 1.0
        and math.isfinite(res.current)
        and res.current == res.beta * i_ref
        and res.i_ref == i_ref
        and (res.limiting is None or res.limiting in names or res.limiting == "model_error")
        and not (res.current_limit is not None and math.isnan(res.current_limit))
        and not (res.power_capacity is not None and math.isnan(res.power_capacity))
    )
    if not ok:
        counts["nan_or_bad_result"] += 1
    return ok


def run_scenario(seed: int, n_steps: int) -> Counter:
    """One randomized closed loop plus malformed inputs; returns its counts."""
    rng = np.random.default_rng(seed)
    counts: Counter = Counter(scenarios=1)
    name = SETS[int(rng.integers(len(SETS)))]
    model = model_of(name, bool(rng.random() < 0.75))
    kind, gov = _build(rng, model)
    counts[f"kind {kind}"] += 1
    counts[f"set {name}"] += 1
    cs = gov.constraints
    lo, hi = model.soc_window
    rest_lo, rest_hi = cs.feasible_rest_soc(model)
    lo, hi = max(lo, rest_lo), min(hi, rest_hi)
    state = model.initial_state(soc=float(rng.uniform(lo, hi)))
    _malformed(rng, counts, model, gov, state)
    names = cs.names
    guaranteed = isinstance(gov, MRG)  # MRG and VoltageOnly
    gov.reset()
    for i_ref in _reference(rng, model.one_c, n_steps):
        counts["calls"] += 1
        try:
            res = gov(state, i_ref)
        except Exception as err:  # noqa: BLE001 - a crash, recorded with its type
            counts["crashes"] += 1
            counts[f"crash: {type(err).__name__}: {err}"] += 1
            break
        if not _check_result(counts, res, i_ref, names):
            break
        certified = guaranteed and res.feasible
        if certified:
            counts["feasible_mrg_decisions"] += 1
            for _, out in res.steps:
                counts["checked_steps"] += 1
                if min(cs.margins(out).values()) < 0.0:
                    counts["mrg_violations"] += 1
            if i_ref != 0.0 and len(res.steps) != gov.n_steps:
                counts["mrg_violations"] += 1  # a feasible trial covers the whole horizon
        try:
            state_next, out = model.step(state, res.current, gov.dt)
        except ModelError:
            counts["plant_model_errors"] += 1
            if certified:
                counts["mrg_violations"] += 1
            break
        if res.steps:
            s0, _ = res.steps[0]
            if not (np.array_equal(s0.x, state_next.x) and np.array_equal(s0.z, state_next.z)):
                counts["prediction_mismatches"] += 1
        if certified:
            counts["checked_steps"] += 1
            if min(cs.margins(out).values()) < 0.0:
                counts["mrg_violations"] += 1
        if not all(math.isfinite(v) for v in out.as_dict().values()):
            counts["nan_outputs"] += 1
            break
        state = state_next
    return counts


def campaign(seeds, n_steps: int) -> Counter:
    total: Counter = Counter()
    for seed in seeds:
        total.update(run_scenario(seed, n_steps))
    return total


def _assert_clean(total: Counter) -> None:
    crashes = {k: v for k, v in total.items() if k.startswith("crash: ")}
    assert total["crashes"] == 0, crashes
    assert total["nan_or_bad_result"] == 0
    assert total["nan_outputs"] == 0
    assert total["mrg_violations"] == 0
    assert total["prediction_mismatches"] == 0
    assert total["not_reused"] == 0


class _RecordedMRG(MRG):
    """An MRG that keeps its last result (to see what the wrapper offered)."""

    last = None

    def __call__(self, state, i_ref):
        self.last = super().__call__(state, i_ref)
        return self.last


def run_wrapped_episode(seed: int, max_steps: int) -> Counter:
    """One random-action episode of the MRG through GovernorWrapper on a gym.make env."""
    rng = np.random.default_rng(seed)
    counts: Counter = Counter(episodes=1)
    env_id = str(rng.choice(["battery_env/FastCharge-v0", "battery_env/Cell-v0"]))
    dt = float(rng.choice([1.0, 2.0, 5.0, 10.0]))
    substeps = int(rng.choice([s for s in (1, 2, 5, 10) if s <= dt]))
    kwargs = {"dt": dt, "substeps": substeps, "params": str(rng.choice(SETS))}
    if env_id.endswith("Cell-v0"):
        kwargs["c_rate_range"] = (-float(rng.uniform(1.0, 10.0)), float(rng.uniform(1.0, 10.0)))
    env = gym.make(env_id, max_episode_steps=max_steps, **kwargs)
    base = env.unwrapped
    gov = _RecordedMRG(
        base.model, base.constraints, horizon=dt * int(rng.integers(1, 3)), dt=dt / substeps
    )
    env = GovernorWrapper(env, gov)
    env.action_space.seed(seed)
    hard = [c.name for c in base.constraints if c.hard]
    env.reset(seed=seed)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        done = terminated or truncated
        counts["steps"] += 1
        if not all(math.isfinite(info[k]) for k in ("voltage", "beta", "i_applied")):
            counts["nan_or_bad_result"] += 1
        if info["governor_feasible"]:
            counts["feasible_mrg_decisions"] += 1
            if info["violation"] or "model_error" in info:
                counts["mrg_violations"] += 1
            elif min(info["margins"][n] for n in hard) < 0.0:
                counts["mrg_violations"] += 1
            # the env took the governor's simulated period instead of simulating it again
            if base.state is not gov.last.steps[substeps - 1][0]:
                counts["not_reused"] += 1
    env.close()
    return counts


def test_fuzz_governors_short():
    total = campaign(range(8), n_steps=10)
    _assert_clean(total)
    assert total["scenarios"] == 8 and total["bad_inputs"] == 24
    assert total["feasible_mrg_decisions"] > 0


def test_fuzz_wrapper_short():
    total = Counter()
    for seed in range(2):
        total.update(run_wrapped_episode(seed, max_steps=8))
    _assert_clean(total)
    assert total["feasible_mrg_decisions"] > 0


@pytest.mark.slow
def test_fuzz_wrapper_long():
    n = 60
    total = Counter()
    for seed in range(2000, 2000 + n):
        total.update(run_wrapped_episode(seed, max_steps=60))
    print("\nwrapper fuzz:", dict(sorted(total.items())))
    _assert_clean(total)
    assert total["episodes"] == n


@pytest.mark.slow
def test_fuzz_governors_long():
    n = 240
    total = campaign(range(1000, 1000 + n), n_steps=25)
    print("\ngovernor fuzz:", dict(sorted(total.items())))
    _assert_clean(total)
    assert total["scenarios"] == n
    for kind in KINDS:
        assert total[f"kind {kind}"] >= n // 8
    for name in SETS:
        assert total[f"set {name}"] >= n // 6
