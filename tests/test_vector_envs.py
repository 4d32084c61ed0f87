"""Native vector environments against Gymnasium's SyncVectorEnv of single environments.

Every comparison is bit for bit: observations, rewards, terminations, truncations and every
info value (the vector info dicts with their masks) of ``gym.make_vec(...,
vectorization_mode="vector_entry_point")`` equal those of ``vectorization_mode="sync"`` (N
``gym.make`` environments) on the same seeds and actions.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import battery_env  # noqa: F401  (registers the ids)
from battery_env.envs import ENV_IDS, VECTOR_ENTRY_POINTS, CellVectorEnv


def assert_same(a, b, path="info"):
    """Exact equality of two (nested) vector infos or arrays; NaN equals NaN."""
    if isinstance(a, dict):
        assert isinstance(b, dict), path
        assert sorted(a) == sorted(b), f"{path}: keys {sorted(set(a) ^ set(b))}"
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a.dtype}{a.shape} {b.dtype}"
    if a.dtype == object:
        for x, y in zip(a.ravel(), b.ravel(), strict=True):
            if isinstance(x, dict | np.ndarray):
                assert_same(x, y, path)
            else:
                same = x == y or (isinstance(x, float) and x != x and y != y)
                assert same, f"{path}: {x!r} != {y!r}"
    elif a.dtype.kind == "f":
        np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert (a == b).all(), path


def run_pair(env_id, n, actions, seed=0, reset_options=None, **kwargs):
    """Step a native and a sync vector env with the same actions; compare every step.

    Returns the per-step results of the native env.
    """
    nat = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    syn = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kwargs)
    assert isinstance(nat, CellVectorEnv)
    o1, i1 = nat.reset(seed=seed, options=reset_options)
    o2, i2 = syn.reset(seed=seed, options=reset_options)
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "reset info")
    out = []
    for t, a in enumerate(actions):
        r1, r2 = nat.step(a), syn.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), r1, r2, strict=False):
            assert x.dtype == y.dtype, f"step {t} {name}"
            np.testing.assert_array_equal(x, y, err_msg=f"step {t} {name}")
        assert_same(r1[4], r2[4], f"step {t} info")
        out.append(r1)
    return out


def test_every_id_has_a_native_vector_env():
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.vector_entry_point == VECTOR_ENTRY_POINTS[env_id]
    env = gym.make_vec("battery_env/FastCharge-v0", num_envs=3)  # the default mode
    assert isinstance(env, VectorEnv) and isinstance(env, CellVectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.num_envs == 3 and env.max_episode_steps == 3600
    assert env.spec.id == "battery_env/FastCharge-v0"
    single = gym.make("battery_env/FastCharge-v0")
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space.shape == (3, 4) and env.action_space.shape == (3, 1)
    obs, info = env.reset(seed=1)
    assert obs.shape == (3, 4) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert info["_soc"].all() and info["soc"].shape == (3,)
    # every sub-env shares the one model
    assert all(e.model is env.model for e in env.envs)


def test_fast_charge_bit_identical_with_terminations_and_autoreset():
    # starts just below the target: episodes end ("target_reached") at different steps
    n, steps = 4, 40
    rng = np.random.default_rng(0)
    actions = [rng.uniform(0.0, 1.0, (n, 1)).astype(np.float32) for _ in range(steps)]
    out = run_pair(
        "battery_env/FastCharge-v0", n, actions, seed=5, initial_soc=(0.74, 0.79), target_soc=0.8
    )
    terms = np.array([o[2] for o in out])
    assert terms.sum() >= n  # every env finished at least once
    # NEXT_STEP autoreset: the step after an end is the reset of that env
    for t in range(1, steps):
        ended = terms[t - 1]
        if ended.any():
            obs, rew, term, trunc, info = out[t]
            assert (rew[ended] == 0.0).all() and not term[ended].any()
            assert not trunc[ended].any()
            assert info["_start_violation"][ended].all()  # a reset info
            assert not info["_start_violation"][~ended].any()
            assert (info["termination_reason"][ended] == None).all()  # noqa: E711
    ends = [t for t in range(steps) if terms[t].any()]
    info = out[ends[0]][4]
    done = terms[ends[0]]
    assert (info["termination_reason"][done] == "target_reached").all()
    assert info["_summary"][done].all() and not info["_summary"][~done].any()
    assert (info["summary"]["final_soc"][done] >= 0.8).all()


def test_time_limit_truncation_matches_time_limit_wrapper():
    n = 3
    actions = [np.full((n, 1), 0.5, np.float32)] * 7
    out = run_pair("battery_env/Cell-v0", n, actions, seed=2, max_episode_steps=3)
    trunc = np.array([o[3] for o in out])
    assert trunc[:, 0].tolist() == [False, False, True, False, False, False, True]


def test_full_observation_and_drive_cycle_bit_identical():
    n = 3
    rng = np.random.default_rng(1)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(6)]
    run_pair("battery_env/Cell-v0", n, acts, seed=3, observation="full", dt=2.0)
    out = run_pair("battery_env/DriveCycle-v0", n, acts, seed=4, cycle=("udds", "us06"), repeats=1)
    assert set(out[-1][4]["profile"]) <= {"UDDS", "US06", "udds", "us06"}


def test_long_env_steps_bit_identical():
    """Model steps above ``long_step_above`` (60 s; here ``substeps`` of 150 s) are
    error-controlled long steps in the single envs; the native env's batch runs them the
    same way (the batched kernel took one BDF step of each before)."""
    n = 3
    rng = np.random.default_rng(2)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(4)]
    run_pair("battery_env/Cell-v0", n, acts, seed=5, dt=300.0, substeps=2)
    # the batch takes every option of the env's model (BatchDFN.from_model)
    opts = {"long_step_rtol": 1e-3, "long_step_vtol": 3e-4}
    run_pair("battery_env/Cell-v0", n, acts, seed=5, dt=300.0, substeps=2, model_options=opts)


def test_per_env_failure_terminates_only_that_env_with_reason():
    # env 0 charges at 10C from SOC 0.9: its negative surface saturates (model_domain) within
    # a few steps; env 1 rests and goes on.
    n = 2
    a = np.array([[-1.0], [0.0]], dtype=np.float32)
    kw = {"c_rate_range": (-10.0, 10.0), "initial_soc": 0.89}
    out = run_pair("battery_env/Cell-v0", n, [a] * 12, seed=0, **kw)
    term = np.array([o[2] for o in out])
    first = int(np.argmax(term[:, 0]))
    assert term[first, 0] and not term[:, 1].any()
    info = out[first][4]
    assert info["termination_reason"][0] == "model_domain"
    assert info["_model_error"][0] and not info["_model_error"][1]
    assert info["model_error"]["type"][0] == "ModelDomainError"
    assert out[first][1][0] == -10.0  # the failure penalty
    # env 1 kept stepping: its clock advanced every step
    assert out[-1][4]["time"][1] - out[0][4]["time"][1] == len(out) - 1


def test_seeding_and_reset_mask():
    env = gym.make_vec("battery_env/FastCharge-v0", num_envs=3)
    o1, i1 = env.reset(seed=11)
    o2, i2 = env.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    socs = i1["soc"]
    assert len(set(socs.tolist())) == 3  # seeds 11, 12, 13 differ
    single = gym.make("battery_env/FastCharge-v0")
    assert single.reset(seed=12)[1]["soc"] == socs[1]
    o3, i3 = env.reset(seed=[13, None, 11])
    assert i3["soc"][0] == socs[2] and i3["soc"][2] == socs[0]
    mask = np.array([False, True, False])
    o4, i4 = env.reset(seed=12, options={"reset_mask": mask})
    assert i4["_soc"].tolist() == [False, True, False]
    assert i4["soc"][1] == single.reset(seed=13)[1]["soc"]  # env 1 gets seed + 1
    np.testing.assert_array_equal(o4[[0, 2]], o3[[0, 2]])  # the others are untouched
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(3, bool)})


def test_bad_actions_and_reset_needed():
    env = gym.make_vec("battery_env/Cell-v0", num_envs=2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 1), np.float32))
    env.reset(seed=0)
    before = [e.state for e in env.envs]
    with pytest.raises(ValueError, match="actions"):
        env.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([[0.0], [np.nan]], np.float32))
    with pytest.raises(TypeError, match="actions"):
        env.step(np.array([["a"], ["b"]]))
    with pytest.raises(ValueError, match="currents"):
        env.unwrapped.step_currents([0.0, np.inf])
    assert all(e.state is s for e, s in zip(env.envs, before, strict=True))  # untouched
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec("battery_env/Cell-v0", num_envs=0)


def test_step_currents_equals_step_current_of_single_envs():
    env = gym.make_vec("battery_env/Cell-v0", num_envs=2, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    singles = [gym.make("battery_env/Cell-v0").unwrapped for _ in range(2)]
    for k, s in enumerate(singles):
        s.reset(seed=k)
    cur = [-50.0, 1e4]  # the second is clipped to the range
    obs, rew, _, _, info = env.step_currents(cur)
    for k, s in enumerate(singles):
        o, r, *_ = s.step_current(cur[k])
        np.testing.assert_array_equal(obs[k], o)
        assert rew[k] == r
    assert info["current"][1] == singles[1].current_range[1]


def test_merge_infos_equals_gymnasium_add_info():
    from battery_env.envs.vector import merge_infos

    env = gym.make_vec("battery_env/Cell-v0", num_envs=4)
    pairs = [
        (0, {"a": 1.0, "b": {"c": 2, "d": True}, "s": "x", "v": np.arange(3.0)}),
        (2, {"a": 3.5, "n": None, "b": {"c": 7}, "v": np.ones(3)}),
        (3, {"b": {}, "i": np.int32(4), "l": [1, 2], "a": True}),
    ]
    ref: dict = {}
    for i, info in pairs:
        ref = env.unwrapped._add_info(ref, info, i)
    got = merge_infos(4, pairs)
    assert list(got) == list(ref)  # same keys in the same order
    assert_same(got, ref)
    assert got["a"].tolist() == [1.0, 0.0, 3.5, 1.0] and got["_a"].tolist() == [1, 0, 1, 1]
    assert got["l"][3] == [1, 2] and got["b"]["c"].tolist() == [2, 0, 7, 0]


def test_sb3_adapter_equals_dummy_vec_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from battery_env.envs.sb3 import SB3VecEnv, make_sb3_vec_env

    n, kw = 3, {"initial_soc": (0.76, 0.79), "target_soc": 0.8}
    ours = make_sb3_vec_env("battery_env/FastCharge-v0", n, **kw)
    ref = DummyVecEnv([lambda: gym.make("battery_env/FastCharge-v0", **kw)] * n)
    ours.seed(9)
    ref.seed(9)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    assert_same({"r": ours.reset_infos}, {"r": ref.reset_infos})
    rng = np.random.default_rng(3)
    n_done = 0
    for t in range(40):
        a = rng.uniform(0.5, 1, (n, 1)).astype(np.float32)
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {t}")
        assert r1.dtype == r2.dtype == np.float32
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for x, y in zip(i1, i2, strict=True):
            assert sorted(x) == sorted(y)
            for k in x:
                if k not in ("summary", "margins", "model_error"):
                    assert_same(np.asarray(x[k]), np.asarray(y[k]), f"step {t} {k}")
                else:
                    assert x[k] == y[k]
        n_done += int(d1.sum())
    assert n_done >= n  # autoresets happened (terminal_observation compared above)
    assert ours.get_attr("target_soc") == [0.8] * n
    assert ours.env_is_wrapped(gym.Wrapper) == [False] * n
    with pytest.raises(TypeError, match="venv"):
        SB3VecEnv(gym.make("battery_env/Cell-v0"))
    # a vector wrapper (e.g. a governor) would be skipped by SB3's step: refused, not lost
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(
        gym.make_vec("battery_env/FastCharge-v0", 2, vectorization_mode="vector_entry_point")
    )
    with pytest.raises(TypeError, match="venv: a wrapped vector env"):
        SB3VecEnv(wrapped)


def test_sb3_ppo_learns_on_the_native_vector_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from battery_env.envs.sb3 import make_sb3_vec_env

    venv = VecMonitor(
        make_sb3_vec_env("battery_env/FastCharge-v0", 8, initial_soc=(0.76, 0.79), dt=5.0)
    )
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    # episodes ended and were recorded by VecMonitor (the target is a few 5 s steps away)
    assert len(model.ep_info_buffer) >= 8
    assert all(np.isfinite(ep["r"]) for ep in model.ep_info_buffer)
