"""The pack's native vector env against Gymnasium's SyncVectorEnv of single packs, bit for bit.

``gym.make_vec("battery_env/Pack-v0", vectorization_mode="vector_entry_point")`` steps the
cells of N packs in one batched model call per round of their current-split (and power)
iterations; every observation, reward, flag and info value must equal that of N ``gym.make``
packs on the same seeds and actions, through autoresets, per-pack failures and partial resets.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv
from test_vector_envs import assert_same

import battery_env  # noqa: F401  (registers the ids)
from battery_env.envs import PACK_ENV_IDS, PACK_VECTOR_ENTRY_POINTS, PackVectorEnv
from battery_env.envs.pack_vector import PackBatcher

ID = "battery_env/Pack-v0"
SPREAD = {"R_f_n": 0.1, "c_max_n": 0.03, "k_n": 0.2}


def run_packs(n, actions, seed=0, reset_options=None, currents=False, **kwargs):
    """Step a native and a sync pack vector env alike and compare every step.

    ``actions``: a list of (n, 1) arrays (or, with ``currents``, (n,) pack currents for
    ``step_currents`` / each pack's ``step_current``). Returns both envs and the native steps.
    """
    nat = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    syn = gym.make_vec(ID, num_envs=n, vectorization_mode="sync", **kwargs)
    assert isinstance(nat, PackVectorEnv)
    o1, i1 = nat.reset(seed=seed, options=reset_options)
    o2, i2 = syn.reset(seed=seed, options=reset_options)
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "reset info")
    out = []
    for t, a in enumerate(actions):
        if currents:
            r1 = nat.step_currents(a)
            r2 = _sync_step_currents(syn, a)
        else:
            r1, r2 = nat.step(a), syn.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), r1, r2, strict=False):
            assert x.dtype == y.dtype, f"step {t} {name}"
            np.testing.assert_array_equal(x, y, err_msg=f"step {t} {name}")
        assert_same(r1[4], r2[4], f"step {t} info")
        out.append(r1)
    return nat, syn, out


def _sync_step_currents(syn, currents):
    """SyncVectorEnv stepped with each pack's ``step_current`` (NEXT_STEP autoreset)."""
    n = syn.num_envs
    obs = np.zeros((n, *syn.single_observation_space.shape), np.float32)
    rew, te, tr = np.zeros(n), np.zeros(n, bool), np.zeros(n, bool)
    infos: dict = {}
    auto = getattr(syn, "_test_auto", np.zeros(n, bool))
    for i, env in enumerate(syn.envs):
        if auto[i]:
            obs[i], info = env.reset()
        else:
            obs[i], rew[i], te[i], tr[i], info = env.unwrapped.step_current(float(currents[i]))
        infos = syn._add_info(infos, info, i)
    syn._test_auto = te | tr
    return obs, rew, te, tr, infos


def test_pack_id_has_a_native_vector_env():
    for env_id in PACK_ENV_IDS:
        assert gym.spec(env_id).vector_entry_point == PACK_VECTOR_ENTRY_POINTS[env_id]
    env = gym.make_vec(ID, num_envs=3, n_series=2, n_parallel=2)  # the default mode
    assert isinstance(env, VectorEnv) and isinstance(env, PackVectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.num_envs == 3 and env.max_episode_steps == 3600 and env.spec.id == ID
    single = gym.make(ID, n_series=2, n_parallel=2)
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space.shape == (3, 6) and env.action_space.shape == (3, 1)
    # one batched model holds every cell of every pack; the packs share their small one
    assert env.batcher.batch.n_cells == 3 * 4
    assert all(e.batch is env.envs[0].batch for e in env.envs)
    assert env.envs[1].pack is not env.envs[0].pack


def test_current_control_with_spread_equals_sync_through_autoresets():
    # 3 packs 2s3p with a parameter and SOC spread; the 8 s limit ends episodes, and the
    # packs autoreset on the next step; random actions, charge and discharge
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (3, 1)).astype(np.float32) for _ in range(11)]
    nat, _, steps = run_packs(
        3,
        acts,
        seed=4,
        n_series=2,
        n_parallel=3,
        spread=SPREAD,
        soc_spread=0.01,
        time_limit_s=8.0,
        dt=2.0,
    )
    truncs = np.array([s[3] for s in steps])
    assert truncs[3].all() and truncs.sum() == 6  # periods 4 and 9 of 2 s end the episode
    info = steps[2][4]
    # per-cell arrays batch to (num_envs, n_cells); Kirchhoff per group in every pack
    cur = info["cell_current"].reshape(3, 2, 3)
    I = np.repeat(info["current"][:, None], 2, axis=1)
    np.testing.assert_allclose(cur.sum(axis=2), I, rtol=0, atol=1e-9)
    assert np.ptp(cur, axis=2).min() > 0  # the spread splits the current unevenly
    assert info["cell_margins"]["eta_sr_min"].shape == (3, 6)
    # each pack's batched calls: one round answered every pack's pending call
    assert nat.batcher.n_calls > 0


def test_power_control_equals_sync():
    acts = [np.array([[0.6], [-0.8]], np.float32)] * 4
    _, _, steps = run_packs(
        2, acts, seed=1, n_series=2, n_parallel=2, spread=SPREAD, control="power"
    )
    info = steps[-1][4]
    # the power is met: V I = P to the secant tolerance
    np.testing.assert_allclose(info["power"], info["voltage"] * info["current"], rtol=1e-12)
    assert info["power"][0] > 0 > info["power"][1]


def test_one_pack_fails_the_others_go_on():
    # pack 0 discharges at 3C from SOC 0.16: a cell leaves the model domain in the first
    # period; pack 1 rests; the next step autoresets pack 0 only
    a = np.array([[1.0], [0.0]], np.float32)
    _, _, steps = run_packs(
        2, [a, a, a], seed=0, n_series=1, n_parallel=2, initial_soc=0.16, dt=5.0
    )
    (_, rew, term, trunc, info) = steps[0]
    assert term.tolist() == [True, False] and not trunc.any()
    assert info["termination_reason"][0] == "model_domain"
    assert info["model_error"]["cell"][0] == 0 and info["_model_error"].tolist() == [True, False]
    assert rew[0] == -10.0  # the failure penalty
    assert not steps[1][2][0] and steps[1][1][0] == 0.0  # the autoreset step


def test_reset_mask_seed_list_and_step_currents_equal_sync():
    n = 3
    kw = {"n_series": 1, "n_parallel": 2, "spread": SPREAD, "soc_spread": 0.02}
    cur = [np.array([-40.0, 10.0, 1e6])] * 3  # the last is clipped to the current range
    nat, syn, _ = run_packs(n, cur, seed=[7, 11, 9], currents=True, **kw)
    # a partial reset of packs 0 and 2, with options for every reset pack, then a step
    mask = np.array([True, False, True])
    o1, i1 = nat.reset(seed=3, options={"reset_mask": mask, "soc": 0.5})
    o2, i2 = syn.reset(seed=3, options={"reset_mask": mask, "soc": 0.5})
    # (pack 1's row of o2 is stale: the sync env was stepped pack by pack above)
    np.testing.assert_array_equal(o1[mask], o2[mask])
    assert_same(i1, i2, "partial reset info")
    assert np.allclose(o1[mask, 3], 0.5, atol=0.06) and i1["_time"].tolist() == mask.tolist()
    a = np.array([[-0.5], [0.2], [0.9]], np.float32)
    r1, r2 = nat.step(a), syn.step(a)
    for x, y in zip(r1[:4], r2[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert_same(r1[4], r2[4], "step after the partial reset")
    with pytest.raises(ValueError, match="reset_mask"):
        nat.reset(options={"reset_mask": np.zeros(n, bool)})
    with pytest.raises(ValueError, match="seed"):
        nat.reset(seed=[1, 2])


def test_bad_arguments_are_named():
    env = gym.make_vec(ID, num_envs=2, n_series=1, n_parallel=2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 1), np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="currents"):
        env.step_currents([0.0, np.inf])
    with pytest.raises(ValueError, match="num_envs"):
        PackVectorEnv(0)
    with pytest.raises(ValueError, match="n_packs"):
        PackBatcher(env.envs[0], 0)
