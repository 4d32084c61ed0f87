"""Tests of the Gymnasium environments (battery_env.envs), parametrised over the registry."""

from __future__ import annotations

import dataclasses
import math
import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import battery_env
from battery_env import ModelDomainError, SolverError, constraints
from battery_env.cycles import build_profile
from battery_env.envs import ENV_IDS, CellEnv, DriveCycleEnv, FastChargeEnv

IDS = sorted(ENV_IDS)
BASE_KEYS = {
    "margins",
    "cost",
    "violation",
    "termination_reason",
    "time",
    "current",
    "voltage",
    "temperature",
    "soc",
    "power",
}


def make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, **kwargs)


def rollout(env: gym.Env, actions, seed: int = 0):
    """(obs, rewards, terminated, truncated, infos) of a seeded run, stopping at the end."""
    out = [env.reset(seed=seed)]
    for a in actions:
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            break
    return out


def random_actions(env: gym.Env, n: int, seed: int = 0) -> list[np.ndarray]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n)]


# ---------------------------------------------------------------- registry and checkers
def test_registered_on_import():
    assert gym.make("battery_env:battery_env/Cell-v0").spec.id == "battery_env/Cell-v0"
    for env_id in ("battery_env/Cell-v0", "battery_env/FastCharge-v0", "battery_env/DriveCycle-v0"):
        assert env_id in gym.registry
    assert battery_env.CellEnv is CellEnv


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_no_warning(env_id):
    env = make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_full_observation(env_id):
    env = make(env_id, observation="full")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    u = env.unwrapped
    assert env.observation_space.shape == (len(u.observation_names),)
    assert env.observation_space.shape[0] == u._n_measured + u.model.nx + u.model.nz


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env_no_warning(env_id):
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env.unwrapped, warn=True)
        # and through gym.make's wrappers, a few steps
        env.reset(seed=1)
        for a in random_actions(env, 5):
            env.step(a)


# ---------------------------------------------------------------- determinism, pickling
@pytest.mark.parametrize("env_id", IDS)
def test_seeded_determinism(env_id):
    a, b = make(env_id), make(env_id)
    actions = random_actions(a, 40, seed=3)
    ra, rb = rollout(a, actions, seed=7), rollout(b, actions, seed=7)
    assert data_equivalence(ra, rb, exact=True)
    if not env_id.endswith("DriveCycle-v0"):  # a random start SOC: another seed, another start
        rc = rollout(b, actions[:1], seed=8)
        assert not data_equivalence(ra[0][0], rc[0][0])


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip(env_id):
    env = make(env_id, render_mode="rgb_array")
    env.reset(seed=2)
    for a in random_actions(env, 5, seed=1):
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.model is not env.unwrapped.model
    actions = random_actions(env, 10, seed=5)
    for a in actions:
        assert data_equivalence(env.step(a), clone.step(a), exact=True)
    assert clone.render().shape == (480, 640, 3)


def test_subproc_vec_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(
        "battery_env/FastCharge-v0",
        n_envs=2,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "fork"},
        env_kwargs={"dt": 10.0},
    )
    try:
        venv.seed(0)
        obs = venv.reset()
        obs, rewards, dones, infos = venv.step(np.zeros((2, 1), np.float32))
        assert obs.shape == (2, 4) and rewards.shape == (2,)
        assert all("margins" in info for info in infos)
    finally:
        venv.close()


@pytest.mark.parametrize("env_id", IDS)
def test_reset_reuses_the_model(env_id):
    env = make(env_id)
    env.reset(seed=0)
    model = env.unwrapped.model
    for seed in range(3):
        env.reset(seed=seed)
        env.step(env.action_space.sample())
    assert env.unwrapped.model is model


# ---------------------------------------------------------------- info, costs, margins
@pytest.mark.parametrize("env_id", IDS)
def test_info_keys_and_costs_every_step(env_id):
    env = make(env_id)
    u = env.unwrapped
    names = u.constraints.names
    steps = rollout(env, random_actions(env, 60, seed=4), seed=4)
    infos = [steps[0][1]] + [s[4] for s in steps[1:]]
    for info in infos:
        assert BASE_KEYS <= info.keys()
        assert set(info["margins"]) == set(names)
        assert info["cost"] >= 0.0
        costs = [info[f"cost_{n}"] for n in names]
        assert all(c >= 0.0 for c in costs)
        assert info["cost"] == pytest.approx(sum(costs), rel=1e-12, abs=1e-12)
        for n in names:  # one sub-step per period: cost = max(0, -margin)
            assert info[f"cost_{n}"] == max(0.0, -info["margins"][n])
        assert info["violation"] == any(info["margins"][n] < 0 for n in names)
        assert all(isinstance(v, float) for v in info["margins"].values())
    for s in steps[1:]:
        assert isinstance(s[1], float) and math.isfinite(s[1])
    if env_id.endswith("FastCharge-v0"):
        assert all("is_success" in info for info in infos)


@pytest.mark.parametrize("env_id", IDS)
def test_margins_agree_with_model_outputs(env_id):
    env = make(env_id)
    u = env.unwrapped
    env.reset(seed=5)
    for a in random_actions(env, 20, seed=5):
        obs, _, term, trunc, info = env.step(a)
        out = u.model.outputs(u.state)
        expect = u.constraints.margins(out)
        for name, m in expect.items():
            assert info["margins"][name] == pytest.approx(m, rel=1e-12, abs=1e-12)
        assert info["voltage"] == pytest.approx(out.voltage, rel=1e-12)
        assert info["soc"] == pytest.approx(u.last_outputs.soc, rel=1e-12)
        assert obs[0] == np.float32(out.voltage)
        assert obs[3] == np.float32(out.soc)
        assert np.array_equal(u.observe(u.state, u.last_outputs), obs)
        assert np.array_equal(u.observe(u.state), obs)
        if term or trunc:
            break


def test_cost_scales_enter_the_reward():
    cs = constraints.voltage_only(v_min=2.8, v_max=3.0)  # violated from the start
    env = CellEnv(
        constraints=cs,
        initial_soc=0.5,
        cost_scales={"voltage_max": 0.5},
        allow_infeasible_start=True,
    )
    _, info0 = env.reset(seed=0)
    assert info0["start_violation"] == ["voltage_max"] and info0["violation"]
    _, reward, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["cost_voltage_max"] > 0 and info["violation"]
    assert reward == pytest.approx(-info["cost_voltage_max"] / 0.5)


# ---------------------------------------------------------------- actions
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(env_id, bad):
    env = make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    state = u.state
    with pytest.raises(ValueError, match="action"):
        u.step(np.array([bad], dtype=np.float32))
    with pytest.raises(ValueError, match="current"):
        u.step_current(bad)
    assert u.state is state  # untouched


def test_malformed_action_raises():
    env = CellEnv()
    env.reset(seed=0)
    for bad in (np.zeros(2), "x", "0.5", None, True, np.array([True]), [[0.1, 0.2]]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    for bad in ("0.5", None, True, np.zeros(2)):
        with pytest.raises(ValueError, match="current"):
            env.step_current(bad)
    with pytest.raises(gym.error.ResetNeeded):
        CellEnv().step(np.zeros(1))


@pytest.mark.parametrize("env_id", IDS)
def test_out_of_range_actions_are_clipped(env_id):
    env = make(env_id)
    u = env.unwrapped
    lo, hi = u.current_range
    ends = {u.action_to_current(np.array([-1.0])), u.action_to_current(np.array([1.0]))}
    assert ends == {lo, hi}
    assert u.action_to_current(np.array([7.5])) == u.action_to_current(np.array([1.0]))
    assert u.action_to_current([-3.0]) == u.action_to_current(np.array([-1.0]))
    for a in (-1.0, -0.3, 0.25, 1.0):
        i = u.action_to_current([a])
        assert float(u.current_to_action(i)[0]) == pytest.approx(a, abs=1e-6)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0], dtype=np.float32))
    assert info["current"] == u.action_to_current([1.0])
    env.reset(seed=0)
    _, _, _, _, info = u.step_current(10 * (hi - lo) + hi)  # physical currents clip too
    assert info["current"] == hi


# ---------------------------------------------------------------- episode ends
def test_huge_discharge_terminates_with_reason():
    env = gym.make("battery_env/Cell-v0", c_rate_range=(-20.0, 20.0), initial_soc=0.3)
    obs, info = env.reset(seed=0)
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(np.ones(1, np.float32))
        assert obs in env.observation_space
        if terminated:
            break
    assert terminated and not truncated
    assert info["termination_reason"] in ("model_domain", "solver_failure")
    assert info["model_error"]["type"] in ("ModelDomainError", "SolverError")
    assert reward == -env.unwrapped.failure_penalty
    assert info["summary"]["termination_reason"] == info["termination_reason"]
    # the reported state is the last valid one
    out = env.unwrapped.model.outputs(env.unwrapped.state)
    assert info["voltage"] == pytest.approx(out.voltage, rel=1e-12)


@pytest.mark.parametrize(
    "error",
    [
        ModelDomainError("c_e", 2.2e-4, -1.0, 3.0),
        SolverError("no convergence"),
        ZeroDivisionError("division by zero"),
    ],
)
def test_model_errors_become_termination(error, monkeypatch):
    env = CellEnv(initial_soc=0.5)
    obs0, _ = env.reset(seed=0)

    def fail(state, current, dt):
        raise error

    monkeypatch.setattr(env.model, "step", fail)
    obs, reward, terminated, truncated, info = env.step(np.array([0.5], np.float32))
    assert terminated and not truncated
    expect = "model_domain" if isinstance(error, ModelDomainError) else "solver_failure"
    assert info["termination_reason"] == expect
    assert np.array_equal(obs, obs0)
    if isinstance(error, ModelDomainError):
        assert info["model_error"]["variable"] == "c_e"
        assert info["model_error"]["value"] == -1.0


def test_time_limit_truncates_with_summary():
    env = CellEnv(time_limit_s=5.0, initial_soc=0.5)
    env.reset(seed=0)
    for k in range(5):
        _, _, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        assert truncated == (k == 4) and not terminated
    assert info["termination_reason"] == "time_limit"
    s = info["summary"]
    assert s["elapsed_s"] == 5.0
    assert set(s["worst_margins"]) == set(env.constraints.names)
    assert set(s["time_in_violation_s"]) == set(env.constraints.names)


def test_terminate_on_violation():
    env = CellEnv(
        constraints=constraints.voltage_only(3.0, 3.1),
        initial_soc=0.5,
        terminate_on_violation=True,
        allow_infeasible_start=True,
    )
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(1, np.float32))
    assert terminated and info["termination_reason"] == "constraint_violation"


def test_reset_options_soc_and_state():
    env = CellEnv()
    _, info = env.reset(seed=0, options={"soc": 0.4})
    assert info["soc"] == pytest.approx(0.4)
    for _ in range(3):
        env.step(np.array([0.5], np.float32))
    state = env.state
    _, info2 = env.reset(options={"state": state})
    assert env.state is state and env.time == 0.0
    assert info2["voltage"] == pytest.approx(env.model.outputs(state).voltage)
    with pytest.raises(ValueError, match="soc"):
        env.reset(options={"soc": 1.5})


def test_sub_stepping_control_period():
    env = FastChargeEnv(dt=5.0)
    assert env.substeps == 5
    _, info0 = env.reset(seed=0, options={"soc": 0.3})
    _, _, _, _, info = env.step(np.ones(1, np.float32))
    assert info["time"] - info0["time"] == pytest.approx(5.0)
    assert env.time == pytest.approx(5.0)


def test_invalid_arguments():
    with pytest.raises(ValueError, match="observation"):
        CellEnv(observation="pixels")
    with pytest.raises(ValueError, match="render_mode"):
        CellEnv(render_mode="human")
    with pytest.raises(ValueError, match="c_rate_range"):
        CellEnv(c_rate_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="dt"):
        CellEnv(dt=0.0)
    with pytest.raises(ValueError, match="target_soc"):
        FastChargeEnv(initial_soc=(0.2, 0.9), target_soc=0.8)
    with pytest.raises(ValueError, match="cost_scales"):
        CellEnv(cost_scales={"nope": 1.0})


# ---------------------------------------------------------------- rendering
def test_render_rgb_array():
    env = gym.make("battery_env/DriveCycle-v0", render_mode="rgb_array", cycle="udds", repeats=1)
    env.reset(seed=0)
    for _ in range(30):
        env.unwrapped.step_current(env.unwrapped.reference_current)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (480, 640, 3)
    assert frame.min() < 100 < frame.max()  # something is drawn
    with pytest.warns(UserWarning, match="render_mode"):
        assert CellEnv().render() is None  # no render_mode: nothing


# ---------------------------------------------------------------- FastCharge
def test_fast_charge_success_and_summary():
    env = gym.make("battery_env/FastCharge-v0", dt=20.0, target_soc=0.7)
    env.reset(seed=0, options={"soc": 0.6})
    a = env.unwrapped.current_to_action(-0.75 * env.unwrapped.one_c)  # 0.75C: safe
    total = 0.0
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(a)
        total += reward
        if terminated or truncated:
            break
    assert terminated and info["termination_reason"] == "target_reached"
    assert info["is_success"] and info["summary"]["success"]
    s = info["summary"]
    assert s["total_time_in_violation_s"] == 0.0
    assert s["charge_time_s"] == info["charge_time_s"] == s["elapsed_s"] > 0
    assert min(s["worst_margins"].values()) >= 0.0
    assert s["mean_charge_c_rate"] == pytest.approx(0.75)
    # reward: progress in % SOC minus minutes
    assert total == pytest.approx(100 * (s["final_soc"] - s["start_soc"]) - s["elapsed_s"] / 60)


def test_fast_charge_violation_is_not_success():
    env = FastChargeEnv(dt=10.0, initial_soc=0.3, target_soc=0.45)
    env.reset(seed=0, options={"soc": 0.3})
    while True:  # 3C all the way violates some constraint (plating, saturation)
        _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
        if terminated or truncated:
            break
    assert not info["is_success"]
    s = info["summary"]
    assert s["total_time_in_violation_s"] > 0
    worst = min(s["worst_margins"], key=s["worst_margins"].get)
    assert s["worst_margins"][worst] < 0
    assert s["time_in_violation_s"][worst] > 0


def test_fast_charge_action_map():
    env = FastChargeEnv(max_c_rate=2.0)
    assert env.action_to_current([-1.0]) == 0.0
    assert env.action_to_current([1.0]) == pytest.approx(-2.0 * env.one_c)
    assert env.current_range == (pytest.approx(-2.0 * env.one_c), 0.0)


def test_ppo_runs_on_fast_charge():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    env = gym.make("battery_env/FastCharge-v0", dt=5.0)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=192)
    assert model.num_timesteps == 192
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


# ---------------------------------------------------------------- DriveCycle
def test_drive_cycle_reference_tracking_and_end():
    prof = build_profile("us06", 1, one_c=67.0, scale="paper", k=1.0)
    env = DriveCycleEnv(profile=prof, dt=10.0, reference_preview=2)
    obs, info = env.reset(seed=0)
    refs = prof.current_A_m2.reshape(-1, 10).mean(axis=1)
    assert obs.shape == (7,) and info["reference_current"] == 0.0
    assert obs[4] == np.float32(refs[0] / env.one_c)
    assert obs[6] == np.float32(refs[2] / env.one_c)
    n = 0
    while True:
        ref = env.reference_current
        assert ref == pytest.approx(refs[n])
        obs, reward, terminated, truncated, info = env.step_current(ref)
        n += 1
        assert info["reference_current"] == ref and info["tracking_error"] == 0.0
        if terminated or truncated:
            break
    assert truncated and not terminated and n == 60
    assert info["termination_reason"] == "end_of_cycle"
    s = info["summary"]
    assert s["completed"] and s["tracking_mae_c_rate"] == 0.0
    assert s["net_discharge_Ah_m2"] == pytest.approx(prof.net_discharge_Ah_m2)


def test_drive_cycle_profiles_and_bounds():
    env = DriveCycleEnv(cycle=["us06", "udds"], repeats=1, k=1.2)
    assert len(env.profiles) == 2
    peak = max(float(np.max(np.abs(p.current_A_m2))) for p in env.profiles)
    assert env.current_range == (pytest.approx(-peak), pytest.approx(peak))
    _, info = env.reset(seed=0, options={"profile": "UDDS"})
    assert info["profile"] == "UDDS"
    seen = {env.reset(seed=s)[1]["profile"] for s in range(8)}
    assert seen == {"US06", "UDDS"}
    lo, hi = env.observation_space.low[4], env.observation_space.high[4]
    for p in env.profiles:
        assert lo <= p.current_A_m2.min() / env.one_c + 1e-6
        assert p.current_A_m2.max() / env.one_c <= hi + 1e-6


# ---------------------------------------------------------------- feasible starts
@pytest.mark.parametrize("env_id", IDS)
def test_default_starts_satisfy_every_hard_constraint(env_id):
    env = make(env_id)
    u = env.unwrapped
    lo, hi = u.feasible_rest_soc
    for seed in range(200):
        _, info = env.reset(seed=seed)
        assert info["start_violation"] == [] and not info["violation"]
        assert lo <= info["soc"] <= hi
        assert min(info["margins"].values()) >= 0.0


def test_default_start_ranges_are_the_documented_ones_within_the_window():
    fc = FastChargeEnv()
    lo, hi = fc.feasible_rest_soc
    # paper set with n_Li derived from the paper's 96 % equilibrium: theta_p <= 0.99 at rest
    # from SOC 0.1668 (it was 0.2082 with dfn_rg.m's n_Li), so the documented ranges fit
    assert 0.1667 < lo < 0.1668 and hi == pytest.approx(0.9, abs=2e-6)
    assert fc._initial_soc == (0.2, 0.5)  # U(0.2, 0.5), inside the window
    assert CellEnv()._initial_soc == (0.2, 0.8)
    # the finding, now refused: a start below the window
    with pytest.raises(ValueError, match=r"options\['soc'\].*theta_p_x"):
        fc.reset(seed=0, options={"soc": 0.16})
    # another set moves the window and the default with it
    vo = FastChargeEnv(constraints=constraints.voltage_only(3.7, 4.2))
    w_lo, _ = vo.feasible_rest_soc
    assert 0.39 < w_lo < 0.5 and vo._initial_soc == (w_lo, 0.5)  # 3.7 V at rest: SOC 0.3995
    with pytest.raises(ValueError, match="initial_soc: the default"):
        FastChargeEnv(constraints=constraints.voltage_only(3.8, 4.2))


def test_explicit_start_ranges_are_checked_at_construction():
    with pytest.raises(ValueError, match="initial_soc.*leaves"):
        FastChargeEnv(initial_soc=(0.155, 0.5))
    with pytest.raises(ValueError, match="initial_soc.*leaves"):
        gym.make("battery_env/Cell-v0", initial_soc=0.95)
    with pytest.raises(ValueError, match="initial_ocv"):
        DriveCycleEnv(initial_ocv=3.59, cycle="udds", repeats=1)  # SOC 0.159: infeasible
    env = FastChargeEnv(initial_soc=(0.155, 0.3), allow_infeasible_start=True)
    starts = [env.reset(seed=s)[1] for s in range(40)]
    flagged = [i for i in starts if i["start_violation"]]
    assert flagged and all(i["soc"] < env.feasible_rest_soc[0] for i in flagged)
    assert all(i["start_violation"] == ["theta_p_xLnLs_max", "theta_p_xL_max"] for i in flagged)
    with pytest.raises(ValueError, match="allow_infeasible_start"):
        CellEnv(allow_infeasible_start="yes")
    with pytest.raises(ValueError, match="thermal"):
        CellEnv(thermal="no")


def test_infeasible_start_options_are_refused_and_leave_the_env_as_it_was():
    env = CellEnv()
    env.reset(seed=0, options={"soc": 0.5})
    env.step(np.array([0.3], np.float32))
    state, t = env.state, env.time
    hot = env.model.initial_state(soc=0.5, T0=330.0)
    for options, name in (
        ({"soc": 0.1}, "options['soc']"),  # outside the model's start window
        ({"soc": 0.16}, "options['soc']"),  # a start, but theta_p > 0.99
        ({"state": hot}, "options['state']"),  # T above 45 deg C
    ):
        with pytest.raises(ValueError, match=re.escape(name)):
            env.reset(options=options)
        assert env.state is state and env.time == t
    env.step(np.array([0.3], np.float32))  # still usable

    def hot_start(model, rng):
        return model.initial_state(soc=0.5, T0=330.0)

    env = CellEnv(initial_state_fn=hot_start)
    with pytest.raises(ValueError, match="initial_state_fn.*temperature_max"):
        env.reset(seed=0)
    env = CellEnv(initial_state_fn=hot_start, allow_infeasible_start=True)
    _, info = env.reset(seed=0)
    assert info["start_violation"] == ["temperature_max"]


def test_bad_reset_under_gym_make_and_the_workaround():
    """The upstream PassiveEnvChecker behaviour documented in CellEnv, and its workaround."""
    env = gym.make("battery_env/FastCharge-v0", disable_env_checker=True)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options={"soc": 0.9})  # not below target_soc
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.2], np.float32))
    assert info["margins"]
    # every argument error that does not need a reset is raised by gym.make itself
    for kwargs, name in (
        ({"initial_soc": 0.1}, "initial_soc"),
        ({"target_soc": 0.3}, "target_soc"),
        ({"dt": -1.0}, "dt"),
        ({"substeps": 0}, "substeps"),
        ({"observation": "pixels"}, "observation"),
        ({"cost_scales": {"eta_sr_min": -1.0}}, "cost_scales"),
    ):
        with pytest.raises(ValueError, match=name):
            gym.make("battery_env/FastCharge-v0", **kwargs)


# ---------------------------------------------------------------- episode limits
@pytest.mark.parametrize("env_id", IDS)
def test_registered_episode_limits_match_the_env_limit(env_id):
    from battery_env.envs import MAX_EPISODE_STEPS

    env = make(env_id)
    u = env.unwrapped
    steps = env.spec.max_episode_steps
    assert steps == MAX_EPISODE_STEPS[env_id]
    if steps is None:  # DriveCycle: the profile sets the length
        assert u.time_limit_s is None
        assert len(u.period_references) == 1800  # US06 x 3 at dt = 1 s
    else:
        assert steps * u.dt == pytest.approx(u.time_limit_s)


def test_time_limit_and_registered_limit_end_an_episode_together():
    env = gym.make("battery_env/Cell-v0")
    env.reset(seed=0, options={"soc": 0.5})
    rest = env.unwrapped.current_to_action(0.0)
    n = 0
    while True:
        _, _, terminated, truncated, info = env.step(rest)
        n += 1
        if terminated or truncated:
            break
    assert n == env.spec.max_episode_steps == 3600
    assert truncated and not terminated
    assert info["termination_reason"] == "time_limit" and info["summary"]["elapsed_s"] == 3600


# ---------------------------------------------------------------- offer_transition
def _count_model_calls(monkeypatch, model):
    calls = []
    original = model.step

    def counting(state, current, dt=1.0):
        calls.append((state, current, dt))
        return original(state, current, dt)

    monkeypatch.setattr(model, "step", counting)
    return calls


def _simulate(model, state, current, h, n):
    steps, s = [], state
    for _ in range(n):
        s, out = model.step(s, current, h)
        steps.append((s, out))
    return steps


@pytest.mark.parametrize("env_id", IDS)
def test_an_offered_transition_is_used(env_id, monkeypatch):
    env = make(env_id, dt=5.0)
    u = env.unwrapped
    env.reset(seed=0)
    ref = make(env_id, dt=5.0)
    ref.reset(seed=0)
    i = 0.4 * u.current_range[0] + 0.6 * u.current_range[1]
    i = i if i != 0.0 else 0.5 * u.current_range[0]
    steps = _simulate(u.model, u.state, i, u.dt / u.substeps, u.substeps)
    calls = _count_model_calls(monkeypatch, u.model)
    u.offer_transition(u.state, i, steps)
    action = u.current_to_action(i)  # float32: not exactly i
    assert action.dtype == np.float32 and u.action_to_current(action) != i
    got = env.step(action)  # through every wrapper of gym.make
    assert calls == []  # no model call: the offered steps were used
    assert u.state is steps[-1][0]
    assert got[4]["current"] == i  # exactly the simulated current
    # the same as simulating it
    want = ref.unwrapped.step_current(i)
    assert data_equivalence(got, want, exact=True)


def test_a_mismatched_or_expired_offer_is_ignored(monkeypatch):
    env = CellEnv(dt=3.0)
    env.reset(seed=0, options={"soc": 0.5})
    h = env.dt / env.substeps
    calls = _count_model_calls(monkeypatch, env.model)

    def offer_and_step(start, current, steps, action_current):
        calls.clear()
        env.offer_transition(start, current, steps)
        env.step(env.current_to_action(action_current))
        return len(calls)

    s0 = env.state
    good = _simulate(env.model, s0, 40.0, h, 3)
    calls.clear()
    # another start object (an equal state is not the same state)
    twin = dataclasses.replace(s0)
    assert twin is not s0 and np.array_equal(twin.x, s0.x)
    assert offer_and_step(twin, 40.0, good, 40.0) == 3
    s1 = env.state
    good = _simulate(env.model, s1, 40.0, h, 3)
    # another current: the action asks for 41 A/m^2
    assert offer_and_step(s1, 40.0, good, 41.0) == 3
    assert env.last_outputs.current == pytest.approx(41.0, rel=1e-6)
    # expired: offered, then a step_current without offer use, then the next step
    s2 = env.state
    good = _simulate(env.model, s2, 40.0, h, 3)
    env.offer_transition(s2, 40.0, good)
    env.reset(seed=1, options={"soc": 0.5})  # a reset drops the offer
    s3 = env.state
    calls.clear()
    env.step(env.current_to_action(40.0))
    assert len(calls) == 3
    env.offer_transition(s3, 40.0, _simulate(env.model, s3, 40.0, h, 3))
    calls.clear()
    env.step(env.current_to_action(40.0))  # s3 is no longer the state
    assert len(calls) == 3
    # partial offers and offers that do not continue are completed by simulation
    s4 = env.state
    part = _simulate(env.model, s4, 40.0, h, 2)
    assert offer_and_step(s4, 40.0, part, 40.0) == 1
    s5 = env.state
    wrong_dt = _simulate(env.model, s5, 40.0, 0.5 * h, 3)
    assert offer_and_step(s5, 40.0, wrong_dt, 40.0) == 3
    s6 = env.state
    first = _simulate(env.model, s6, 40.0, h, 1)
    mixed = first + _simulate(env.model, first[0][0], 45.0, h, 1)  # 2nd at another current
    assert offer_and_step(s6, 40.0, mixed, 40.0) == 2
    assert env.last_outputs.current == 40.0


def test_offer_transition_arguments():
    env = CellEnv(dt=2.0)
    env.reset(seed=0, options={"soc": 0.5})
    s = env.state
    steps = _simulate(env.model, s, 10.0, 1.0, 2)
    with pytest.raises(ValueError, match="start"):
        env.offer_transition("state", 10.0, steps)
    with pytest.raises(ValueError, match="current"):
        env.offer_transition(s, math.nan, steps)
    with pytest.raises(ValueError, match="steps"):
        env.offer_transition(s, 10.0, steps + steps)
    with pytest.raises(ValueError, match=r"steps\[1\]"):
        env.offer_transition(s, 10.0, [steps[0], steps[1][0]])
    with pytest.raises(ValueError, match="steps"):
        env.offer_transition(s, 10.0, 5)
    other = battery_env.DFN("paper", mesh=(5, 3, 5))
    foreign = _simulate(other, other.initial_state(soc=0.5), 10.0, 1.0, 1)
    with pytest.raises(ValueError, match=r"steps\[0\]"):
        env.offer_transition(s, 10.0, foreign)
    assert env._offer is None  # a refused offer leaves nothing behind


def test_reset_refuses_a_state_of_another_model():
    env = CellEnv()
    env.reset(seed=0, options={"soc": 0.5})
    other = battery_env.DFN("paper", mesh=(5, 3, 5))
    with pytest.raises(ValueError, match=re.escape("options['state']")):
        env.reset(options={"state": other.initial_state(soc=0.5)})
    with pytest.raises(ValueError, match=re.escape("options['state']")):
        env.reset(options={"state": "not a state"})
    # the case: another parameter set, the same shapes, accepted silently before
    marquis = battery_env.DFN("marquis2019").initial_state(soc=0.5)
    assert marquis.x.shape == env.state.x.shape
    with pytest.raises(ValueError, match=re.escape("options['state']") + ".*another model"):
        env.reset(options={"state": marquis})
    nan_state = dataclasses.replace(env.state, x=np.full_like(env.state.x, np.nan))
    with pytest.raises(ValueError, match=re.escape("options['state']")):
        env.reset(options={"state": nan_state})
    env = CellEnv(initial_state_fn=lambda model, rng: other.initial_state(soc=0.5))
    with pytest.raises(ValueError, match="initial_state_fn"):
        env.reset(seed=0)


def test_float32_action_round_trip_is_within_the_offer_tolerance():
    for env in (CellEnv(), FastChargeEnv(), DriveCycleEnv(cycle="udds", repeats=1)):
        lo, hi = env.current_range
        for i in np.linspace(lo, hi, 101):
            back = env.action_to_current(env.current_to_action(float(i)))
            assert abs(back - i) <= 1e-6 * max(abs(i), env.one_c)


def test_render_labels_the_constraint_lines():
    env = CellEnv(render_mode="rgb_array", constraints=constraints.paper() + constraints.cccv())
    labels = {(k, round(v, 6)): text for k, v, text in env._render_limits()}
    assert labels[("temperature", 45.0)] == "T \N{LESS-THAN OR EQUAL TO} 45 \N{DEGREE SIGN}C"
    assert labels[("temperature", 0.0)].startswith("T \N{GREATER-THAN OR EQUAL TO} 0")
    assert labels[("voltage", 4.2)] == "V \N{LESS-THAN OR EQUAL TO} 4.2 V"
    assert "eta_s(L^-)" in labels[("eta_sr", 0.0)]


def test_the_env_transition_is_model_step():
    """One transition: the env calls DFN.step (which holds every rescue) and nothing else."""
    env = CellEnv(c_rate_range=(-2.5, 2.5), dt=2.0)
    env.reset(seed=0, options={"soc": 0.6})
    model = env.model
    for i in (130.0, -5.0, 160.0, 0.0, -150.0):  # large jumps, e.g. +130 -> -5 A/m^2
        s0 = env.state
        env.step_current(i)
        s, _ = model.step(s0, i, 1.0)
        s, out = model.step(s, i, 1.0)
        assert np.array_equal(env.state.x, s.x) and np.array_equal(env.state.z, s.z)
        assert env.last_outputs.voltage == out.voltage
    assert not hasattr(env, "_model_step")


def test_action_ends_map_exactly_onto_the_current_range():
    """Round-off in i_mid + i_half * a must not put a = +-1 outside current_range (an offer
    made for that current would then be refused); found by the env fuzz campaign."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        lo, hi = -rng.uniform(0.1, 300.0), rng.uniform(0.1, 300.0)
        env = CellEnv(current_range=(lo, hi))
        r_lo, r_hi = env.current_range
        assert env.action_to_current([-1.0]) == r_lo and env.action_to_current([1.0]) == r_hi
        assert r_lo <= env.action_to_current([rng.uniform(-1, 1)]) <= r_hi
