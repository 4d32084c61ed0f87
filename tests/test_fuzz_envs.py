"""Seeded fuzz tests of the registered environments: random arguments, actions and resets.

Each episode draws constructor arguments from the documented space of its id (parameter set,
thermal option, current range, control period and sub-steps, start SOC, constraint set,
observation mode including ``"sensors"``, a random BMS sensor, task options), resets with
random seeds and options (a SOC anywhere in [0, 1], the state another episode ended in, a
profile), and steps with random actions that include the extremes, out-of-range values and
malformed ones (NaN, inf, wrong shape, a string), sometimes through
:meth:`CellEnv.offer_transition`. It checks: no exception except a ``ValueError`` naming the
bad argument (the env then unchanged), no NaN or infinity in an observation, a reward or an
``info`` number, observations inside the observation space, a reason and a summary for every
end of an episode, ``info["margins"]`` and costs equal to the constraint set's margins of the
env's outputs, and with a sensor its reading in ``info["measured_*"]``, in
``env.unwrapped.measurement`` and (in ``"sensors"`` mode, clipped to the box) in the
observation.

The short version runs in CI; the long one (>= 50 episodes per id) is ``-m slow``::

    python -m pytest tests/test_fuzz_envs.py -m slow -s
"""

from __future__ import annotations

import math
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest

import battery_env  # noqa: F401  (registers the environments)
from battery_env import Sensor, State, constraints
from battery_env.cycles import available_cycles
from battery_env.envs import ENV_IDS

IDS = sorted(ENV_IDS)
PARAMS = ("paper", "marquis2019", "fastdfn")
MALFORMED = (
    np.array([np.nan], np.float32),
    np.array([np.inf], np.float32),
    np.array([-np.inf]),
    np.zeros(2, np.float32),
    np.zeros((1, 1, 2)),
    "0.5",
    None,
    [[0.1, 0.2]],
)


def _constraint_set(rng: np.random.Generator) -> constraints.ConstraintSet | None:
    k = int(rng.integers(6))
    if k == 0:
        return None  # the default, paper()
    if k == 1:
        return constraints.paper()
    if k == 2:
        return constraints.voltage_only(float(rng.uniform(2.5, 3.0)), float(rng.uniform(4.0, 4.3)))
    if k == 3:
        return constraints.cccv(float(rng.uniform(4.0, 4.3)))
    if k == 4:
        return constraints.paper() + constraints.cccv(4.2)
    return constraints.plating()


def _sensor(rng: np.random.Generator) -> Sensor:
    """A random BMS sensor: noise, offset, gain error and quantisation over wide ranges."""
    return Sensor(
        sigma_v=float(rng.choice([0.0, rng.uniform(0.0, 0.05)])),
        sigma_i_rel=float(rng.uniform(0.0, 0.05)),
        sigma_i_abs=float(rng.uniform(0.0, 2.0)),
        current_offset=float(rng.uniform(-5.0, 5.0)),
        current_gain_error=float(rng.uniform(-0.1, 0.1)),
        sigma_t=float(rng.uniform(0.0, 3.0)),
        v_step=float(rng.choice([0.0, 1e-3, 0.02])),
        i_step=float(rng.choice([0.0, 0.01, 1.0])),
        t_step=float(rng.choice([0.0, 0.1, 1.0])),
    )


def _kwargs(env_id: str, rng: np.random.Generator) -> dict:
    """Random constructor arguments from the documented space of ``env_id``."""
    kw: dict = {"params": PARAMS[int(rng.integers(len(PARAMS)))]}
    if rng.random() < 0.3:
        kw["thermal"] = bool(rng.random() < 0.5)
    cs = _constraint_set(rng)
    if cs is not None:
        kw["constraints"] = cs
    dt = float(np.exp(rng.uniform(np.log(0.1), np.log(30.0))))
    kw["dt"] = dt
    if rng.random() < 0.3:
        kw["substeps"] = int(rng.integers(1, 6))
    r = rng.random()
    if r < 0.25:
        kw["observation"] = "full"
    elif r < 0.5:
        kw["observation"] = "sensors"  # Sensor() unless one is drawn below
    if rng.random() < 0.3:
        kw["sensor"] = _sensor(rng)
    if rng.random() < 0.3:
        kw["terminate_on_violation"] = True
    if rng.random() < 0.2:
        kw["time_limit_s"] = float(rng.uniform(5.0, 600.0))
    if rng.random() < 0.2:
        kw["allow_infeasible_start"] = True
    if rng.random() < 0.2:
        kw["render_mode"] = "rgb_array"
    if env_id.endswith("Cell-v0"):
        if rng.random() < 0.5:
            kw["c_rate_range"] = (float(rng.uniform(-8.0, -0.2)), float(rng.uniform(0.2, 8.0)))
        elif rng.random() < 0.5:
            kw["current_range"] = (float(rng.uniform(-300, 0)), float(rng.uniform(1, 300)))
        if rng.random() < 0.4:
            lo = float(rng.uniform(0.0, 1.0))
            kw["initial_soc"] = (lo, float(rng.uniform(lo, 1.0))) if rng.random() < 0.7 else lo
    elif env_id.endswith("FastCharge-v0"):
        kw["target_soc"] = float(rng.uniform(0.55, 0.9))
        if rng.random() < 0.5:
            kw["max_c_rate"] = float(rng.uniform(0.3, 8.0))
        if rng.random() < 0.3:
            lo = float(rng.uniform(0.1, 0.5))
            kw["initial_soc"] = (lo, float(rng.uniform(lo, 0.55)))
    else:
        cycles = available_cycles()
        n = int(rng.integers(1, 3))
        kw["cycle"] = [str(c) for c in rng.choice(cycles, size=n, replace=False)]
        kw["repeats"] = int(rng.integers(1, 3))
        kw["k"] = float(rng.choice([1.0, 1.2, 1.4, rng.uniform(0.3, 2.0)]))
        kw["reference_preview"] = int(rng.integers(0, 4))
        if rng.random() < 0.3:
            kw["initial_ocv"] = float(rng.uniform(3.4, 4.1))
        elif rng.random() < 0.3:
            kw["initial_soc"] = float(rng.uniform(0.1, 0.95))
        if rng.random() < 0.3:
            kw["current_headroom"] = float(rng.uniform(1.0, 2.0))
    return kw


def _action(env: gym.Env, rng: np.random.Generator):
    """A random action: mostly valid (samples, extremes, out of range), sometimes malformed."""
    r = rng.random()
    if r < 0.5:
        return env.action_space.sample(), True
    if r < 0.7:
        return np.array([rng.choice([-1.0, 1.0, 0.0])], np.float32), True
    if r < 0.85:
        return np.array([rng.uniform(-20.0, 20.0)], np.float32), True
    if r < 0.9:
        return float(rng.uniform(-1, 1)), True  # a plain float is one number too
    return MALFORMED[int(rng.integers(len(MALFORMED)))], False


def _reset_options(env: gym.Env, rng: np.random.Generator, last_state: State | None):
    u = env.unwrapped
    r = rng.random()
    if r < 0.4:
        return None
    if r < 0.65:
        return {"soc": float(rng.uniform(0.0, 1.0))}
    if r < 0.8 and last_state is not None:
        return {"state": last_state}
    if r < 0.9 and hasattr(u, "profiles"):
        return {"profile": int(rng.integers(-1, len(u.profiles) + 1))}
    return {"soc": float(rng.uniform(*u.feasible_rest_soc))}


def _finite_numbers(obj, path="info"):
    """Every number in a nested info dict is finite (None and strings allowed)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _finite_numbers(v, f"{path}[{k!r}]")
    elif isinstance(obj, list | tuple):
        for k, v in enumerate(obj):
            _finite_numbers(v, f"{path}[{k}]")
    elif isinstance(obj, bool | np.bool_) or obj is None or isinstance(obj, str):
        return
    elif isinstance(obj, int | float | np.number):
        assert math.isfinite(float(obj)), f"{path} = {obj!r}"


def _check_reading(env, obs, info, counts):
    """The sensor's reading in ``info``, in ``measurement`` and (clipped) in the observation."""
    u = env.unwrapped
    keys = ("measured_voltage", "measured_current", "measured_temperature")
    if u.sensor is None:
        assert not set(keys) & set(info) and u.observation_mode != "sensors"
        return
    m = u.measurement
    assert (m.voltage, m.current, m.temperature) == tuple(info[k] for k in keys)
    if u.observation_mode == "sensors":
        lo, hi = env.observation_space.low, env.observation_space.high
        want = (m.voltage, m.current / u.one_c, m.temperature - u.model.params.T_amb)
        for k, v in enumerate(want):
            assert obs[k] == np.float32(min(max(v, float(lo[k])), float(hi[k])))
        assert "soc" not in u.observation_names
    counts["readings"] += 1


def _check_step(env, obs, reward, terminated, truncated, info, counts):
    u = env.unwrapped
    assert np.all(np.isfinite(obs)) and obs in env.observation_space
    _check_reading(env, obs, info, counts)
    assert isinstance(reward, float) and math.isfinite(reward)
    _finite_numbers(info)
    margins = u.constraints.margins(u.last_outputs)
    assert info["margins"].keys() == margins.keys()
    for name, m in margins.items():
        assert info["margins"][name] == pytest.approx(m, rel=1e-12, abs=1e-12)
        cost = info[f"cost_{name}"]
        assert cost >= max(0.0, -m) - 1e-12  # the largest over the period's sub-steps
        if u.substeps == 1 and "model_error" not in info:
            assert cost == pytest.approx(max(0.0, -m), rel=1e-12, abs=1e-15)
    hard_now = any(m < 0 for c, m in zip(u.constraints, margins.values(), strict=True) if c.hard)
    if hard_now and "model_error" not in info:
        assert info["violation"]
    if terminated or truncated:
        reason = info["termination_reason"]
        assert isinstance(reason, str) and reason, "an episode end without a reason"
        assert info["summary"]["termination_reason"] == reason
        counts["end:" + reason] += 1
    else:
        assert info["termination_reason"] is None


def _episode(env_id: str, rng: np.random.Generator, counts: Counter, max_steps: int) -> None:
    kwargs = _kwargs(env_id, rng)
    try:
        env = gym.make(env_id, **kwargs)
    except ValueError as err:  # an argument outside what the env can start from
        msg = str(err)
        assert any(k in msg for k in (*kwargs, "constraints")), msg
        counts["refused_construction"] += 1
        return
    u = env.unwrapped
    counts["episodes"] += 1
    env.action_space.seed(int(rng.integers(2**31)))
    # the first reset without options (PassiveEnvChecker: see CellEnv, "Errors and gym.make")
    obs, info = env.reset(seed=int(rng.integers(2**31)))
    assert (
        obs in env.observation_space and info["start_violation"] == [] or (u.allow_infeasible_start)
    )
    _finite_numbers(info)
    _check_reading(env, obs, info, counts)
    last_state = None
    n_resets = 1 + int(rng.integers(0, 3))
    for _ in range(n_resets):
        for _ in range(max_steps):
            action, valid = _action(env, rng)
            whole_offer = None  # the last state of a complete, correct offer
            if valid and rng.random() < 0.15:  # a governor-like offer, correct or not
                i = u.action_to_current(action)
                h = u.dt / u.substeps
                try:
                    steps, s, exact = [], u.state, True
                    for _ in range(int(rng.integers(0, u.substeps + 1))):
                        wrong = rng.random() < 0.1
                        exact = exact and not wrong
                        s, out = u.model.step(s, i + 1.0 if wrong else i, h)
                        steps.append((s, out))
                    u.offer_transition(u.state, i, steps)
                    counts["offers"] += 1
                    if exact and len(steps) == u.substeps:
                        whole_offer = steps[-1][0]
                except battery_env.ModelError:
                    pass
            before, reading = u.state, u.measurement
            if not valid:
                with pytest.raises(ValueError):
                    env.step(action)
                assert u.state is before and u.measurement is reading
                counts["malformed_refused"] += 1
                continue
            obs, reward, terminated, truncated, info = env.step(action)
            counts["steps"] += 1
            if whole_offer is not None:  # used as offered, not simulated again
                assert u.state is whole_offer
                counts["offers_used_whole"] += 1
            _check_step(env, obs, reward, terminated, truncated, info, counts)
            if terminated or truncated:
                last_state = u.state
                break
        else:
            counts["cut_by_fuzz_step_cap"] += 1
            last_state = u.state
        if u.render_mode is not None:
            frame = env.render()
            assert frame.shape == (480, 640, 3)
        options = _reset_options(env, rng, last_state)
        try:
            obs, info = env.reset(seed=int(rng.integers(2**31)), options=options)
        except ValueError as err:
            assert "options" in str(err) or "reset" in str(err), str(err)
            counts["refused_reset"] += 1
            obs, info = env.reset()
        assert obs in env.observation_space
        _finite_numbers(info)
        _check_reading(env, obs, info, counts)
        if not u.allow_infeasible_start:
            assert info["start_violation"] == []
    env.close()


def _fuzz(env_id: str, n_episodes: int, max_steps: int, seed: int) -> Counter:
    rng = np.random.default_rng([seed, IDS.index(env_id)])
    counts: Counter = Counter()
    while counts["episodes"] < n_episodes:
        _episode(env_id, rng, counts, max_steps)
    print(f"\n{env_id}: {dict(sorted(counts.items()))}")
    return counts


@pytest.mark.parametrize("env_id", IDS)
def test_fuzz_envs_short(env_id):
    counts = _fuzz(env_id, n_episodes=3, max_steps=15, seed=0)
    assert counts["episodes"] == 3 and counts["steps"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", IDS)
def test_fuzz_envs_long(env_id):
    counts = _fuzz(env_id, n_episodes=50, max_steps=150, seed=1)
    assert counts["episodes"] >= 50
    assert counts["steps"] >= 50 * 20
