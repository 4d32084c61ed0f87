"""Tests for the baseline policies of agents.baselines (SB3 ``predict`` signature)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import battery_env  # noqa: F401  (registers the environments)
from agents.baselines import (
    CCCVPolicy,
    ConstantCurrent,
    GovernedMaxCurrent,
    ProfileReplay,
    current_to_action_fn,
)
from battery_env import constraints
from governors import LMRG

ACTIVE = constraints.paper().select("ce_x0_min", "ce_xL_min", "eta_sr_min")


@pytest.fixture
def charge_env():
    env = gym.make("battery_env/FastCharge-v0", target_soc=0.95)
    yield env
    env.close()


def test_constant_current_maps_to_the_env_current(charge_env):
    pol = ConstantCurrent(-100.0, env=charge_env)
    obs, _ = charge_env.reset(seed=0, options={"soc": 0.5})
    action, state = pol.predict(obs)
    assert action.shape == (1,) and action.dtype == np.float32
    _, _, _, _, info = charge_env.step(action)
    assert info["current"] == pytest.approx(-100.0, rel=1e-6)
    one_c = charge_env.unwrapped.model.one_c
    assert ConstantCurrent(c_rate=-1.0, env=charge_env).current == pytest.approx(-one_c)
    assert ConstantCurrent(action=0.25)(obs)[0] == np.float32(0.25)
    with pytest.raises(ValueError, match="exactly one"):
        ConstantCurrent(-1.0, action=0.0, env=charge_env)
    with pytest.raises(ValueError, match="env"):
        ConstantCurrent(-100.0)


def test_current_to_action_inverts_action_to_current(charge_env):
    c2a = current_to_action_fn(charge_env)
    base = charge_env.unwrapped
    for i in (0.0, -50.0, -201.0):
        assert base.action_to_current(np.array([c2a(i)], np.float32)) == pytest.approx(i, abs=1e-4)


def test_profile_replay_counters_batches_and_ends():
    pol = ProfileReplay(actions=[0.1, 0.2, 0.3], after_end="hold")
    obs = np.zeros(4, np.float32)
    acts = [float(pol.predict(obs)[0][0]) for _ in range(5)]
    assert acts == pytest.approx([0.1, 0.2, 0.3, 0.3, 0.3])
    pol.reset()
    assert float(pol.predict(obs)[0][0]) == pytest.approx(0.1)
    # SB3 style: counters travel in `state`, episode_start restarts one environment
    batch = np.zeros((2, 4), np.float32)
    a, st = pol.predict(batch, state=None, episode_start=np.array([True, True]))
    assert a.shape == (2, 1) and np.all(st == 1)
    a, st = pol.predict(batch, state=st, episode_start=np.array([False, True]))
    assert a[:, 0] == pytest.approx([0.2, 0.1]) and list(st) == [2, 1]
    loop = ProfileReplay(actions=[0.5, -0.5], after_end="loop")
    assert [float(loop(obs)[0]) for _ in range(4)] == pytest.approx([0.5, -0.5, 0.5, -0.5])
    with pytest.raises(ValueError, match="currents"):
        ProfileReplay(actions=[0.1])._act(0, 5)
    with pytest.raises(ValueError, match="after_end"):
        ProfileReplay(actions=[0.1], after_end="stop")


def test_profile_replay_of_currents_rests_after_the_end():
    env = gym.make("battery_env/Cell-v0")
    pol = ProfileReplay([100.0, -50.0], env=env)
    obs, _ = env.reset(seed=0, options={"soc": 0.5})
    currents = []
    for _ in range(3):
        obs, _, _, _, info = env.step(pol.predict(obs)[0])
        currents.append(info["current"])
    assert currents == pytest.approx([100.0, -50.0, 0.0], abs=1e-4)
    env.close()


def test_cccv_policy_holds_4v2(charge_env):
    pol = CCCVPolicy(charge_env, c_rate=1.0, v_max=4.2)
    obs, _ = charge_env.reset(seed=0, options={"soc": 0.8})
    volts, cv = [], []
    for _ in range(250):
        action, _ = pol.predict(obs)
        obs, _, terminated, truncated, info = charge_env.step(action)
        volts.append(info["voltage"])
        cv.append(pol.last_results[0].limiting == "voltage_max")
        if terminated or truncated:
            break
    volts, cv = np.array(volts), np.array(cv)
    assert cv.sum() > 50 and not cv[0]
    assert np.abs(volts[cv] - 4.2).max() < 1e-3
    assert volts.max() < 4.2 + 1e-3


def test_governed_max_current_stays_safe(charge_env):
    pol = GovernedMaxCurrent(charge_env)  # MRG with the env's constraints (the paper set)
    assert pol.current == pytest.approx(-3.0 * charge_env.unwrapped.model.one_c)
    obs, _ = charge_env.reset(seed=0, options={"soc": 0.75})
    betas = []
    for _ in range(30):
        action, _ = pol.predict(obs)
        obs, _, terminated, _, info = charge_env.step(action)
        betas.append(pol.last_results[0].beta)
        assert min(info["margins"].values()) >= -1e-6 and not terminated
    assert min(betas) < 1.0
    lm = GovernedMaxCurrent(charge_env, governor=lambda m: LMRG(m, ACTIVE))
    obs, _ = charge_env.reset(seed=0, options={"soc": 0.75})
    lm.predict(obs, episode_start=np.array([True]))
    assert lm.last_results[0].current_limit is not None
    with pytest.raises(ValueError, match="direction"):
        GovernedMaxCurrent(charge_env, direction="up")


def test_baselines_work_with_sb3_evaluate_policy():
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: gym.make("battery_env/Cell-v0", time_limit_s=5.0)] * 2)
    for pol in (
        ConstantCurrent(action=0.0),
        ProfileReplay(actions=[0.1, -0.1], after_end="loop"),
        GovernedMaxCurrent(venv, direction="discharge"),
    ):
        mean, std = evaluate_policy(pol, venv, n_eval_episodes=2, warn=False)
        assert np.isfinite(mean) and np.isfinite(std)
    assert sb3.__version__


def test_governed_max_current_with_a_long_control_period():
    # a 10 s control period is longer than the paper's 5 s horizon: one period is used
    import gymnasium as gym

    from agents.baselines import GovernedMaxCurrent

    env = gym.make("battery_env/FastCharge-v0", dt=10.0)
    policy = GovernedMaxCurrent(env)
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs)
    _, _, _, _, info = env.step(action)
    assert info["current"] < 0.0  # it charges
