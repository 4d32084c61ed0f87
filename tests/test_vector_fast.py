"""The native vector env's array path (``CellVectorEnv`` fast steps) against SyncVectorEnv.

The fast path keeps every cell's state, outputs and constraint statistics in arrays and
builds the vector step without per-env Python; cells whose period fails or ends are stepped
by their own env. Everything here is compared bit for bit with Gymnasium's
``SyncVectorEnv`` of ``gym.make`` envs, including the order of the info keys.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from test_vector_envs import assert_same, run_pair

import battery_env  # noqa: F401  (registers the ids)


def same_key_order(a, b, path="info"):
    """The two vector infos list their keys in the same order (nested too)."""
    assert list(a) == list(b), f"{path}: {list(a)} != {list(b)}"
    for k, v in a.items():
        if isinstance(v, dict):
            same_key_order(v, b[k], f"{path}[{k!r}]")


def pair(env_id, n, **kw):
    nat = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    syn = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kw)
    return nat, syn


def step_both(nat, syn, a, t):
    r1, r2 = nat.step(a), syn.step(a)
    for name, x, y in zip(("obs", "reward", "terminated", "truncated"), r1, r2, strict=False):
        assert x.dtype == y.dtype, f"step {t} {name}"
        np.testing.assert_array_equal(x, y, err_msg=f"step {t} {name}")
    assert_same(r1[4], r2[4], f"step {t} info")
    same_key_order(r1[4], r2[4], f"step {t} info")
    return r1


def test_fast_path_runs_and_equals_sync_through_ends_and_autoresets():
    n, steps = 8, 30
    nat, syn = pair("battery_env/FastCharge-v0", n, initial_soc=(0.775, 0.795), target_soc=0.8)
    o1, i1 = nat.reset(seed=3)
    o2, i2 = syn.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(2)
    terms = 0
    fast_steps = 0
    for t in range(steps):
        a = rng.uniform(0.0, 1.0, (n, 1)).astype(np.float32)
        out = step_both(nat, syn, a, t)
        terms += int(out[2].sum())
        fast_steps += int(nat._stale.any())  # the arrays ran ahead of the sub-envs
    assert terms >= n  # every cell reached its target at least once
    assert fast_steps >= steps - 1  # every step but the first ran on the arrays


def test_failing_cells_mid_period_and_violations_equal_sync():
    # dt = 3 s in three sub-steps at 10C: env 0 charges from SOC 0.89 into the model's
    # domain limit (a failure part-way through a period), env 1 discharges, env 2 rests;
    # then the same with terminate_on_violation, which ends the violating episodes first
    n = 3
    a = np.array([[-1.0], [0.5], [0.0]], dtype=np.float32)
    for stop, want in ((False, "model_domain"), (True, "constraint_violation")):
        kw = {
            "c_rate_range": (-10.0, 10.0),
            "initial_soc": 0.89,
            "dt": 3.0,
            "terminate_on_violation": stop,
        }
        nat, syn = pair("battery_env/Cell-v0", n, **kw)
        nat.reset(seed=0)
        syn.reset(seed=0)
        reasons = set()
        for t in range(10):
            out = step_both(nat, syn, a, t)
            info = out[4]
            for i in np.flatnonzero(out[2]).tolist():
                reasons.add(info["termination_reason"][i])
                if want == "model_domain":
                    assert i == 0  # the others go on
                    assert info["_model_error"][i] and out[1][i] == -10.0
                    assert info["model_error"]["type"][i] == "ModelDomainError"
        assert reasons == {want}


def test_time_limit_full_observation_and_step_currents_equal_sync():
    n = 4
    kw = {"observation": "full", "time_limit_s": 4.0, "max_episode_steps": 6}
    nat, syn = pair("battery_env/FastCharge-v0", n, **kw)
    nat.reset(seed=1)
    syn.reset(seed=1)
    rng = np.random.default_rng(0)
    truncs = 0
    for t in range(9):
        out = step_both(nat, syn, rng.uniform(-1, 1, (n, 1)).astype(np.float32), t)
        truncs += int(out[3].sum())
        if t == 4:
            assert (out[4]["termination_reason"][out[3]] == "time_limit").all()
    assert truncs == 2 * n  # at 4 s, twice (the steps after are the autoresets)
    # step_currents on the arrays equals each single env's step_current
    venv = gym.make_vec("battery_env/Cell-v0", num_envs=2, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    singles = [gym.make("battery_env/Cell-v0").unwrapped for _ in range(2)]
    for k, s in enumerate(singles):
        s.reset(seed=k)
    for cur in ([-50.0, 1e4], [20.0, -1e4]):
        obs, rew, _, _, info = venv.step_currents(cur)
        assert venv._stale.all()
        for k, s in enumerate(singles):
            o, r, _, _, inf = s.step_current(cur[k])
            np.testing.assert_array_equal(obs[k], o)
            assert rew[k] == r and info["cost"][k] == inf["cost"]


def test_handing_out_sub_envs_brings_them_up_to_date():
    n = 4
    nat, syn = pair("battery_env/FastCharge-v0", n, initial_soc=(0.6, 0.7), target_soc=0.75)
    nat.reset(seed=7)
    syn.reset(seed=7)
    rng = np.random.default_rng(5)
    for t in range(12):
        a = rng.uniform(0.0, 1.0, (n, 1)).astype(np.float32)
        step_both(nat, syn, a, t)
        if t in (3, 8):
            # the sub-envs are the arrays' cells: state, outputs, statistics, counters
            for e1, e2 in zip(nat.envs, syn.envs, strict=True):
                u = e2.unwrapped
                s1, s2 = e1.state, u.state
                assert s1.time == s2.time and s1.current == s2.current
                np.testing.assert_array_equal(s1.x, s2.x)
                np.testing.assert_array_equal(s1.z, s2.z)
                np.testing.assert_array_equal(s1.sens, s2.sens)
                assert e1.last_outputs.as_dict() == u.last_outputs.as_dict()
                assert e1._tracker.worst == u._tracker.worst
                assert e1._tracker.time_in_violation == u._tracker.time_in_violation
                assert (e1._charge, e1._energy) == (u._charge, u._energy)
                assert e1.episode_summary() == u.episode_summary()
            assert not nat._stale.any()
        if t == 5:
            # a sub-env changed from outside: its own options from now on (per-env steps)
            nat.envs[1].target_soc = 0.7
            syn.envs[1].unwrapped.target_soc = 0.7
    assert nat.get_attr("target_soc") == (0.75, 0.7, 0.75, 0.75)


def test_drive_cycle_and_cell_ids_equal_sync():
    n = 3
    rng = np.random.default_rng(4)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(8)]
    run_pair("battery_env/DriveCycle-v0", n, acts, seed=2, cycle="udds", repeats=1)
    run_pair("battery_env/Cell-v0", n, acts, seed=2, cost_weight=2.5, dt=2.0)


def test_sb3_adapter_on_the_arrays_equals_dummy_vec_env_with_failures_and_time_limits():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from battery_env.envs.sb3 import make_sb3_vec_env

    n = 3
    kw = {"c_rate_range": (-10.0, 10.0), "initial_soc": 0.89, "dt": 2.0, "max_episode_steps": 4}
    ours = make_sb3_vec_env("battery_env/Cell-v0", n, **kw)
    ref = DummyVecEnv([lambda: gym.make("battery_env/Cell-v0", **kw)] * n)
    ours.seed(1)
    ref.seed(1)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    a = np.array([[-1.0], [0.3], [0.0]], dtype=np.float32)
    failed = limited = fast = 0
    for t in range(9):
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        fast += int(ours.venv._stale.any())  # stepped on the arrays
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {t}")
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for x, y in zip(i1, i2, strict=True):
            assert list(x) == list(y)  # same keys, same order
            for k in x:
                if isinstance(x[k], np.ndarray):
                    np.testing.assert_array_equal(x[k], y[k])
                else:
                    assert x[k] == y[k] and type(x[k]) is type(y[k]), f"step {t} {k}"
        failed += sum("model_error" in x for x in i1)
        limited += sum(x["TimeLimit.truncated"] for x in i1)
    assert failed >= 1 and limited >= 2 and fast >= 6
    assert ours.reset_infos == ref.reset_infos


def test_drive_cycle_on_the_arrays_through_the_end_of_its_profile():
    # two short profiles (drawn per episode) in 2 s periods with a reference preview:
    # every reward, observation and info of the fast path equals SyncVectorEnv's, through
    # the end of the cycle (truncation) and the autoreset
    from battery_env.cycles import CurrentProfile

    n = 3
    one_c = gym.make("battery_env/DriveCycle-v0").unwrapped.one_c

    def prof(name, c_rates):
        i = np.asarray(c_rates) * one_c
        t = np.arange(i.size, dtype=float)
        return CurrentProfile(name, t, i, 0 * t, one_c, name, 1, "none", 1.0, 1.0)

    profs = [prof("a", [0.5, 1.0, -0.5, 2.0, 0.0, 1.5, 1.2]), prof("b", [-1.0, 0.3, 0.8, -0.2])]
    kw = {"profile": profs, "reference_preview": 2, "dt": 2.0, "loss_weight": 0.3}
    nat, syn = pair("battery_env/DriveCycle-v0", n, **kw)
    nat.reset(seed=4)
    syn.reset(seed=4)
    rng = np.random.default_rng(1)
    fast = ends = 0
    for t in range(12):
        out = step_both(nat, syn, rng.uniform(-1, 1, (n, 1)).astype(np.float32), t)
        fast += int(nat._stale.any())
        ends += int(out[3].sum())
        if out[3].any():
            done = out[3]
            assert (out[4]["termination_reason"][done] == "end_of_cycle").all()
            assert out[4]["summary"]["completed"][done].all()
    assert ends >= n and fast >= 8


def test_row_sums_add_rows_in_order_as_python_sum():
    from battery_env.envs.vector import row_sums

    rng = np.random.default_rng(0)
    for k, n in ((17, 64), (16, 256), (3, 1), (40, 1000)):
        # magnitudes spread over 30 decades: any other order of the additions shows
        a = rng.standard_normal((k, n)) * 10.0 ** rng.integers(-15, 15, (k, n))
        got = row_sums(a)
        want = [sum(a[:, j].tolist()) for j in range(n)]
        assert got.tolist() == want
        assert row_sums(a[:, ::2]).tolist() == want[::2]  # a strided view too
    assert row_sums(np.zeros((0, 5))).tolist() == [0.0] * 5
