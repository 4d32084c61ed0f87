"""Default constraints per parameter set, and envs / governors / baselines on every set (issue 11).

Every registered env id on every parameter set resets, steps and passes gymnasium's checker
with the set's default constraints, mesh, particle model and thermal flag; the MRG on each set
keeps every hard constraint of the set on a short 3C closed loop.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import battery_env  # noqa: F401  (registers the ids)
from battery_env import DFN, constraints
from battery_env.envs import ENV_IDS
from battery_env.params import get

SETS = ("paper", "marquis2019", "fastdfn", "chen2020", "prada2013")
IDS = sorted(ENV_IDS)


# ---------------------------------------------------------------------- default_for itself
@pytest.mark.parametrize("name", ["paper", "marquis2019", "fastdfn"])
def test_paper_cell_and_variants_keep_paper_constraints(name):
    assert constraints.default_for(name) == constraints.paper()
    assert constraints.default_for(get(name)) == constraints.paper()
    cs = constraints.default_for(name, plating_margin=0.005)
    assert cs["eta_sr_min"].limit == 0.005
    assert cs.with_limits(eta_sr_min=0.0) == constraints.paper()


@pytest.mark.parametrize("name", ["chen2020", "prada2013"])
def test_new_sets_get_their_declared_windows(name):
    p = get(name)
    cs = constraints.default_for(name)
    assert cs == constraints.chemistry(p)
    assert cs.names == constraints.paper().names  # same outputs and names as the paper's
    assert all(c.hard for c in cs)
    for out in ("theta_n_x0", "theta_n_xLn"):
        assert (cs[f"{out}_min"].limit, cs[f"{out}_max"].limit) == tuple(p.theta_n_window)
    for out in ("theta_p_xLnLs", "theta_p_xL"):
        assert (cs[f"{out}_min"].limit, cs[f"{out}_max"].limit) == tuple(p.theta_p_window)
    assert cs["ce_x0_min"].limit == 150.0 and cs["ce_xL_max"].limit == 3000.0
    assert cs["temperature_max"].limit == 318.15  # 45 C
    assert cs["eta_sr_min"].limit == 0.0
    assert constraints.default_for(name, plating_margin=0.005)["eta_sr_min"].limit == 0.005


def test_default_for_accepts_a_model_and_refuses_other_things():
    model = DFN("prada2013")
    assert constraints.default_for(model) == constraints.chemistry("prada2013")
    with pytest.raises(TypeError, match="params_or_model"):
        constraints.default_for(3.0)
    with pytest.raises(ValueError, match="t_max"):
        constraints.chemistry("chen2020", t_min=320.0, t_max=300.0)
    with pytest.raises(ValueError, match="ce_bounds"):
        constraints.chemistry("chen2020", ce_bounds=(500.0, 100.0))
    with pytest.raises(ValueError, match="plating_margin"):
        constraints.chemistry("chen2020", plating_margin=math.nan)


@pytest.mark.parametrize(
    ("name", "lo_max", "hi_min"),
    [("chen2020", 0.1, 0.8), ("prada2013", 0.05, 0.9), ("paper", 0.21, 0.8)],
)
def test_rest_window_holds_the_benchmark_starts(name, lo_max, hi_min):
    """The benchmark's 10 -> 80 % (Chen2020) and low-SOC LFP starts are feasible at rest."""
    model = DFN(name)
    lo, hi = constraints.default_for(model).feasible_rest_soc(model)
    assert lo <= lo_max and hi >= hi_min


# ---------------------------------------------------------------------- envs on every set
@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("env_id", IDS)
def test_every_env_on_every_set(env_id, name):
    env = gym.make(env_id, params=name)
    base = env.unwrapped
    p = get(name)
    assert base.model.params.name == name
    assert base.constraints == constraints.default_for(name)
    assert base.model.thermal == p.has_thermal
    if p.default_mesh is not None:
        m = base.model.mesh
        assert (m.n_n, m.n_s, m.n_p) == tuple(p.default_mesh)
    lo, hi = base.feasible_rest_soc
    obs, info = env.reset(seed=3)
    assert lo - 1e-9 <= info["soc"] <= hi + 1e-9
    assert all(m >= 0.0 for m in info["margins"].values())  # a feasible start
    env.action_space.seed(0)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert math.isfinite(reward)
        assert set(info["margins"]) == set(base.constraints.names)
        if terminated or truncated:
            break
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(base, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", ["chen2020", "prada2013"])
def test_fastcharge_current_range_is_in_the_sets_c_rate(name):
    env = gym.make("battery_env/FastCharge-v0", params=name, max_c_rate=3.0)
    env.reset(seed=0, options={"soc": 0.1})
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert info["current"] == pytest.approx(-3.0 * get(name).one_c, rel=1e-6)
    env.close()


# ---------------------------------------------------------------------- governors on every set
@pytest.mark.parametrize(
    ("name", "soc", "active"),
    [
        ("paper", 0.3, True),
        ("marquis2019", 0.3, False),
        ("fastdfn", 0.3, False),
        ("chen2020", 0.1, True),
        ("prada2013", 0.1, False),
    ],
)
def test_mrg_keeps_each_sets_constraints(name, soc, active):
    """A 3C reference for 120 s under the MRG (5 s horizon) on the set's default constraints:
    every hard margin >= 0 at every step; on the paper cell and Chen2020 the governor cuts the
    current within those 120 s (on the others 3C is still feasible that long)."""
    from governors import MRG, simulate

    model = DFN(name)
    cs = constraints.default_for(model)
    mrg = MRG(model, horizon=5.0)
    assert mrg.constraints == cs
    traj = simulate(model, model.initial_state(soc=soc), -3.0 * model.one_c, 120, governor=mrg)
    assert traj.error is None and len(traj.beta) == 120
    for c in cs:
        m = c.sign * (traj.outputs[c.output] - c.limit)
        assert m.min() >= -1e-9, (c.name, m.min())
    assert (traj.beta.min() < 1.0) == active
    assert traj.outputs["soc"][-1] > soc


def test_cccv_defaults_to_the_sets_v_max():
    from agents.baselines import CCCVPolicy
    from governors import CCCV

    for name, v in (("paper", 4.2), ("chen2020", 4.2), ("prada2013", 3.6)):
        assert CCCV(DFN(name)).v_max == v
    env = gym.make("battery_env/FastCharge-v0", params="prada2013")
    assert CCCVPolicy(env).v_max == 3.6
    assert CCCVPolicy(env, v_max=3.5).v_max == 3.5
    env.close()


# ---------------------------------------------------------------------- agents' code on any set
def test_evaluation_baselines_on_another_set():
    """``baseline_specs(env_kwargs=...)`` puts every baseline on the given set; an agent can be
    evaluated without its shield."""
    from agents import evaluate as ev
    from agents.envs import make_env

    specs = {
        s.name: s for s in ev.baseline_specs((1.0,), (3.0,), env_kwargs={"params": "prada2013"})
    }
    assert set(specs) == {"CC-CV 1C", "CC 3C", "MRG max", "LMRG max"}
    for spec in specs.values():
        assert spec.env_args["env_kwargs"] == {"dt": 10.0, "params": "prada2013"}
    env = make_env(**specs["CC-CV 1C"].env_args)
    assert env.unwrapped.model.params.name == "prada2013"
    assert specs["CC-CV 1C"].make_policy(env).v_max == 3.6
    env.close()
    env = make_env(**specs["MRG max"].env_args)
    shield = env.get_wrapper_attr("governor")
    assert shield.constraints == constraints.default_for("prada2013")
    env.close()
    spec = ev.agent_spec("td3-fastcharge-mrg", unshielded=True)
    assert spec.name == "td3-fastcharge-mrg (shield off)"
    assert spec.env_args["governor"] == "none" and spec.shield == "none"
    assert ev.agent_spec("td3-fastcharge-mrg").env_args["governor"] == "mrg"


@pytest.mark.parametrize("name", ["chen2020", "prada2013"])
def test_drive_cycle_paper_scaling_fits_each_cell(name):
    """US06x3 scaled as in the paper discharges the same fraction of each set's 1C charge
    (14 A h/m^2 on the 67 A/m^2 paper cell), so the whole profile runs on the LFP cell too."""
    from battery_env.envs import DriveCycleEnv

    p = get(name)
    assert DriveCycleEnv.paper_net_discharge(get("paper")) == pytest.approx(14.0)
    assert DriveCycleEnv.paper_net_discharge(p) == pytest.approx(14.0 * p.one_c / 67.0)
    env = gym.make("battery_env/DriveCycle-v0", params=name)
    obs, info = env.reset(seed=0)
    soc0 = info["soc"]
    ref = np.asarray(env.unwrapped._refs[0])
    net_Ah = float(ref.sum()) * env.unwrapped.dt / 3600.0
    assert net_Ah == pytest.approx(14.0 * p.one_c / 67.0, rel=1e-6)
    done = False
    while not done:  # track the reference (obs[4] is the coming period's, in C)
        action = env.unwrapped.current_to_action(float(obs[4]) * p.one_c)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert info["termination_reason"] == "end_of_cycle"
    assert info["summary"]["completed"]
    assert info["summary"]["net_discharge_Ah_m2"] == pytest.approx(net_Ah, rel=1e-3)
    assert 0.0 < soc0 - info["soc"] < 0.5
    env.close()


@pytest.mark.parametrize("name", ["chen2020", "prada2013"])
def test_sb3_check_env_on_the_new_sets(name):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make("battery_env/FastCharge-v0", params=name, dt=10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(env.unwrapped, warn=True)
    env.close()
