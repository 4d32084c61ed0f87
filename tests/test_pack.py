"""The pack: series and parallel connection on the batched model, conservation, the split,
power control, per-cell margins and the pack governor."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import battery_env  # noqa: F401
from battery_env.envs.pack import PackEnv, parameter_spread
from governors.batch import GovernedPackEnv, PackMRG

SPREAD = {"R_f_n": 0.1, "c_max_n": 0.03, "k_n": 0.2}


def run(env, actions):
    out = []
    for a in actions:
        out.append(env.step(np.array([a], np.float32)))
    return out


def test_parallel_split_conserves_current_and_equalises_voltage():
    env = PackEnv(n_series=2, n_parallel=3, spread=SPREAD, soc_spread=0.01)
    env.reset(seed=0)
    steps = run(env, [-0.8] * 6 + [0.5] * 4)
    for _, _, term, _, info in steps:
        assert not term
        cur = info["cell_current"].reshape(2, 3)
        I = info["current"]
        # Kirchhoff: the parallel cells' currents add up to the pack current, per group
        np.testing.assert_allclose(cur.sum(axis=1), I, rtol=0, atol=1e-12 * abs(I))
        v = info["cell_voltage"].reshape(2, 3)
        assert np.ptp(v, axis=1).max() <= 1e-9  # one terminal voltage per group
        # series: the pack voltage is the sum of the group voltages
        assert info["voltage"] == pytest.approx(v.mean(axis=1).sum(), abs=1e-9)
        # different cells carry different currents
        assert np.ptp(cur, axis=1).min() > 1e-3 * abs(I)
    # charge throughput: every group passed the pack's charge
    summ = env.episode_summary()
    q = summ["cell_charge_Ah_m2"].reshape(2, 3).sum(axis=1)
    np.testing.assert_allclose(q, summ["charge_Ah_m2"], rtol=1e-12)
    # actions -0.8 and 0.5 are -2.4C and +1.5C of the pack's 1C
    q_pack = (-2.4 * 6 + 1.5 * 4) * env.one_c / 3600
    assert summ["charge_Ah_m2"] == pytest.approx(q_pack, rel=1e-6)


def test_each_cell_is_the_single_cell_model_at_its_current():
    env = PackEnv(n_series=1, n_parallel=2, spread=SPREAD)
    env.reset(seed=1, options={"soc": 0.5})
    bm = env.batch
    singles = [bm.model_of(k) for k in range(2)]
    states = [m.initial_state(soc=0.5) for m in singles]
    for _, _, _, _, info in run(env, [-0.6, -0.6, 0.3]):
        for k, m in enumerate(singles):
            states[k], o = m.step(states[k], float(info["cell_current"][k]), 1.0)
            assert o.voltage == pytest.approx(info["cell_voltage"][k], abs=1e-12)
            assert o.soc == pytest.approx(info["cell_soc"][k], abs=1e-12)


def test_series_cells_carry_the_pack_current_and_balancing_at_rest():
    env = PackEnv(n_series=3, n_parallel=1, spread=SPREAD)
    env.reset(seed=0)
    ((_, _, _, _, info),) = run(env, [-0.5])
    assert (info["cell_current"] == info["current"]).all()
    assert info["voltage"] == pytest.approx(info["cell_voltage"].sum(), rel=1e-15)
    # parallel cells at different SOC exchange charge at zero pack current
    env = PackEnv(n_series=1, n_parallel=2, soc_spread=0.05)
    env.reset(seed=3)
    ((_, _, _, _, info),) = run(env, [0.0])
    assert info["current"] == 0.0
    c = info["cell_current"]
    assert abs(c.sum()) <= 1e-12 and abs(c[0]) > 0.1  # A/m^2 flowing between the cells
    # the fuller cell discharges into the emptier one
    assert np.sign(c[0]) == np.sign(info["cell_soc"][0] - info["cell_soc"][1])


def test_power_control_delivers_the_power():
    env = PackEnv(n_series=2, n_parallel=2, control="power", spread=SPREAD)
    env.reset(seed=0)
    lo, hi = env.power_range
    for a in (0.5, -0.4):
        _, _, _, _, info = env.step(np.array([a], np.float32))
        p = lo + 0.5 * (float(np.float32(a)) + 1) * (hi - lo)  # the float32 action
        assert info["power"] == pytest.approx(p, rel=1e-9)


def test_margins_per_cell_and_pack_margin_is_the_worst_cell():
    env = gym.make("battery_env/Pack-v0", n_series=2, n_parallel=2, spread=SPREAD)
    assert env.spec.max_episode_steps == 3600
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    _, _, _, _, info = env.step(np.array([-1.0], np.float32))
    cm = info["cell_margins"]
    assert set(cm) == set(info["margins"])
    for name, arr in cm.items():
        assert arr.shape == (4,) and info["margins"][name] == arr.min()
    assert 0 <= info["limiting_cell"] < 4
    check_env(PackEnv(n_series=1, n_parallel=2), skip_render_check=True)


def test_pack_model_failure_terminates_with_the_cell():
    env = PackEnv(n_series=1, n_parallel=2, c_rate_range=(-15.0, 15.0), initial_soc=0.85)
    env.reset(seed=0)
    for _ in range(30):
        _, r, term, _, info = env.step(np.array([-1.0], np.float32))
        if term:
            break
    assert term and info["termination_reason"] in ("model_domain", "solver_failure")
    assert info["model_error"]["cell"] in (0, 1) and r == -10.0
    assert info["summary"]["termination_reason"] == info["termination_reason"]


def test_pack_governor_keeps_every_cell_feasible():
    kw = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "c_rate_range": (-10.0, 10.0)}
    env = GovernedPackEnv(PackEnv(initial_soc=0.6, **kw))
    env.reset(seed=0)
    gov = env.governor
    betas = []
    for _ in range(3):
        base = env.unwrapped
        state, split = base.state, base._split
        _, _, term, _, info = env.step(np.array([-1.0], np.float32))
        assert not term
        betas.append(info["beta"])
        assert min(info["margins"].values()) >= 0.0  # every cell, every constraint
        if info["beta"] < 1.0:
            assert info["limiting"] and 0 <= info["limiting_cell"] < 4
            # the guarantee: beta feasible, beta + tol (the bracket's top) infeasible
            i_ref = info["i_ref"]
            assert gov._trial(state, info["beta"] * i_ref, split)[0]
            assert not gov._trial(state, min(1.0, info["beta"] + gov.tol) * i_ref, split)[0]
    assert min(betas) < 1.0  # 10C charging is limited


def test_bad_pack_arguments():
    with pytest.raises(ValueError, match="n_series"):
        PackEnv(n_series=0)
    with pytest.raises(ValueError, match="spread"):
        parameter_spread("paper", 3, {"L_n": 0.1})
    with pytest.raises(ValueError, match="control"):
        PackEnv(control="voltage")
    with pytest.raises(ValueError, match="action"):
        env = PackEnv(n_series=1, n_parallel=1)
        env.reset(seed=0)
        env.step(np.array([np.nan]))
    with pytest.raises(TypeError, match="action"):
        env.step(["a"])
    with pytest.raises(TypeError, match="env"):
        PackMRG(gym.make("battery_env/Cell-v0"))
