"""RL agents: training smoke runs, save/load, the zoo, the evaluation's output.

Smoke runs use a cheap FastCharge (10 s period in two 5 s model steps) and tiny networks
(:data:`agents.hyperparams.SMOKE_OVERRIDES`); they check the plumbing, not learning.
"""

from __future__ import annotations

import csv
import inspect
import json
import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import evaluate as ev  # noqa: E402
from agents import hyperparams as H  # noqa: E402
from agents import zoo  # noqa: E402
from agents.envs import MONITOR_KEYS, make_env  # noqa: E402
from agents.train import main as train_main  # noqa: E402

CHEAP_ENV = {"dt": 10.0, "substeps": 2}


def _has_output_feedback() -> bool:
    from governors import GovernorWrapper

    return "estimator" in inspect.signature(GovernorWrapper).parameters


needs_output_feedback = pytest.mark.skipif(
    not _has_output_feedback(), reason="GovernorWrapper without estimator support"
)


def _smoke(algo: str, out, governor: str = "none", steps: int = 1000, env=None, extra=()):
    return train_main(
        [
            *extra,
            "--algo",
            algo,
            "--governor",
            governor,
            "--timesteps",
            str(steps),
            "--seed",
            "3",
            "--out",
            str(out),
            "--smoke",
            "--env-kwargs",
            json.dumps(env or CHEAP_ENV),
            "--eval-freq",
            "500",
            "--eval-episodes",
            "1",
            "--checkpoint-freq",
            "500",
            "--no-progress-bar",
        ]
    )


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    return out, _smoke("ppo", out)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_training_smoke_off_policy(algo, tmp_path):
    cfg = _smoke(algo, tmp_path)
    assert cfg["timesteps_done"] >= 1000
    for f in ("model.zip", "vecnormalize.pkl", "config.json", "eval/evaluations.npz"):
        assert (tmp_path / f).is_file(), f
    assert list((tmp_path / "checkpoints").glob("model_*_steps.zip"))


def test_training_smoke_ppo_writes_everything(ppo_run):
    out, cfg = ppo_run
    assert cfg["timesteps_done"] >= 1000 and cfg["algo"] == "ppo"
    on_disk = json.loads((out / "config.json").read_text())
    assert on_disk["hyperparams"] == cfg["hyperparams"]
    assert on_disk["hyperparams"]["policy_kwargs"]["net_arch"] == [16, 16]
    assert on_disk["env_kwargs"] == CHEAP_ENV and on_disk["governor"] == "none"
    assert "--timesteps" in on_disk["command"]
    evals = np.load(out / "eval" / "evaluations.npz")
    assert "successes" in evals.files  # EvalCallback logged is_success
    assert list((out / "checkpoints").glob("model_vecnormalize_*_steps.pkl"))
    assert list((out / "tb").glob("ppo_*/events.out.tfevents.*"))
    with open(next((out / "monitor").glob("*.monitor.csv"))) as f:
        f.readline()
        header = next(csv.reader(f))
    assert set(MONITOR_KEYS) <= set(header)


def test_training_smoke_shielded(tmp_path):
    cfg = _smoke("ppo", tmp_path, governor="mrg", steps=256)
    assert cfg["governor_kwargs"] == H.GOVERNOR_DEFAULTS["mrg"]
    env = zoo.make_env(tmp_path)
    assert type(env.env).__name__ == "GovernorWrapper"
    gov = env.env.governor
    assert gov.horizon == 10.0 and gov.dt == 5.0  # one period, the env's sub-steps


def test_save_load_round_trip(ppo_run):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    out, cfg = ppo_run
    agent = zoo.load(out)
    env = zoo.make_env(out)
    venv = VecNormalize.load(str(out / "vecnormalize.pkl"), DummyVecEnv([lambda: env]))
    venv.training = False
    model = PPO.load(out / "model.zip", device="cpu")
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        a_loaded, _ = agent.predict(obs, deterministic=True)
        a_ref, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        np.testing.assert_array_equal(a_loaded, a_ref)
        batch, _ = agent.predict(np.stack([obs, obs]), deterministic=True)
        assert batch.shape == (2, 1)
        obs, *_ = env.step(a_loaded)
    assert zoo.config(out)["seed"] == 3


def test_zoo_lists_the_shipped_agents():
    names = zoo.list()
    for algo in ("ppo", "sac", "td3"):
        for shield in ("none", "mrg"):
            assert f"{algo}-fastcharge-{shield}" in names


@pytest.mark.parametrize("name", zoo.list())
def test_zoo_agents_act_in_their_env(name):
    agent = zoo.load(name)
    env = zoo.make_env(name)
    cfg = zoo.config(name)
    assert env.observation_space == agent.observation_space
    obs, info = env.reset(seed=1)
    shielded = cfg["governor"] != "none"
    output_feedback = cfg.get("estimator", "none") != "none"
    steps = 0
    while True:
        action, _ = agent.predict(obs)
        assert env.action_space.contains(action)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if shielded:
            assert "beta" in info
        if output_feedback:  # the shield's estimate next to the truth; no SOC in obs
            assert abs(info["soc_estimate"] - info["soc"]) < 4 * info["soc_std"] + 0.01
            assert "soc" not in env.unwrapped.observation_names
        if terminated or truncated or (not shielded and steps >= 20):
            break
    if shielded:  # a full episode: the shield keeps every hard constraint (from this start
        # also the output-feedback one, on its estimate; not on every start, see
        # results/agents/output_feedback/README.md)
        s = info["summary"]
        assert s["total_time_in_violation_s"] == 0.0
        assert s["charge_time_s"] is not None


def test_evaluation_output_columns(ppo_run, tmp_path):
    out, _ = ppo_run
    base = {s.name: s for s in ev.baseline_specs(cccv_c_rates=(1.0,), cc_c_rates=(3.0,))}
    specs = [base["CC-CV 1C"], base["CC 3C"], base["MRG max"], ev.agent_spec(out)]
    rows, episodes, trajs = ev.evaluate(specs, episodes=1, seed=7, progress=False)
    names = make_env().unwrapped.constraints.names
    paths = ev.write_outputs(tmp_path, rows, episodes, trajs, names, 1, 7)
    with open(paths["csv"]) as f:
        header = next(csv.reader(f))
    assert header[: len(ev.COLUMNS)] == list(ev.COLUMNS)
    assert {f"worst_margin_{n}" for n in names} <= set(header)
    by = {r["policy"]: r for r in rows}
    assert by["MRG max"]["time_in_violation_mean_s"] == 0.0
    assert by["MRG max"]["success_rate"] == 1.0
    assert by["MRG max"]["time_ratio_vs_mrg"] == pytest.approx(1.0)
    assert by["CC-CV 1C"]["speedup_vs_cccv"] == pytest.approx(0.0)
    # the same start state for every policy
    assert len({round(e["start_soc"], 12) for e in episodes}) == 1
    assert math.isfinite(by["CC 3C"]["charge_time_mean_s"])
    md = paths["md"].read_text()
    assert "| policy |" in md and "MRG max" in md
    for key in ("trajectories", "scatter"):
        assert paths[key].stat().st_size > 10_000


def test_config_repeats_a_run_exactly(tmp_path):
    """A run stopped inside a rollout (as by the time budget) is repeated from its config."""
    import torch
    from stable_baselines3 import PPO

    first = tmp_path / "first"
    cfg = train_main(
        [
            "--algo",
            "ppo",
            "--timesteps",
            "2000",
            "--stop-at-steps",
            "700",
            "--seed",
            "4",
            "--out",
            str(first),
            "--smoke",
            "--env-kwargs",
            json.dumps(CHEAP_ENV),
            "--eval-freq",
            "0",
            "--checkpoint-freq",
            "0",
            "--no-progress-bar",
            "--no-tensorboard",
        ]
    )
    assert cfg["timesteps_done"] == 700 and "--stop-at-steps 700" in cfg["command"]
    again = train_main(
        [
            "--config",
            str(first / "config.json"),
            "--out",
            str(tmp_path / "again"),
            "--no-progress-bar",
            "--no-tensorboard",
        ]
    )
    assert again["timesteps_done"] == 700
    a = PPO.load(first / "model.zip").policy.state_dict()
    b = PPO.load(tmp_path / "again" / "model.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


# ---------------------------------------------------------------- output feedback (issue 12)
def test_output_feedback_arguments_are_checked():
    with pytest.raises(ValueError, match="estimator"):
        make_env(env_kwargs={"observation": "sensors"}, estimator="ekf")  # no shield
    with pytest.raises(ValueError, match="estimator"):
        make_env(governor="mrg", estimator="ukf-that-does-not-exist")
    with pytest.raises(ValueError, match="backoff"):
        make_env(governor="mrg", backoff=2.0)  # a back-off needs an estimate
    with pytest.raises(ValueError, match="estimator"):
        train_main(["--algo", "td3", "--estimator", "ekf", "--out", "unused", "--smoke"])


def test_sensor_dict_in_env_kwargs_makes_a_sensor():
    import battery_env

    env = make_env(env_kwargs={**CHEAP_ENV, "observation": "sensors", "sensor": {"sigma_v": 0.004}})
    assert env.unwrapped.sensor == battery_env.Sensor(sigma_v=0.004)
    assert env.observation_space.shape == (4,)  # V, I, T, target: no SOC
    _, info = env.reset(seed=0)
    assert info["measured_voltage"] != info["voltage"]


@needs_output_feedback
def test_training_smoke_output_feedback(tmp_path):
    """TD3 on the sensor-only observation with an EKF in the MRG shield: config, zoo, info."""
    cfg = _smoke(
        "td3",
        tmp_path,
        governor="mrg",
        steps=300,
        extra=["--observation", "sensors", "--estimator", "ekf", "--backoff", "2.0"],
    )
    assert cfg["env_kwargs"] == {**CHEAP_ENV, "observation": "sensors"}
    assert cfg["estimator"] == "ekf" and cfg["backoff"] == 2.0
    assert "--estimator ekf" in cfg["command"] and "--backoff 2.0" in cfg["command"]
    assert cfg["timesteps_done"] >= 300
    env = zoo.make_env(tmp_path)
    wrapper = env.env
    assert type(wrapper).__name__ == "GovernorWrapper" and wrapper.backoff == 2.0
    agent = zoo.load(tmp_path)
    assert agent.observation_space == env.observation_space
    assert env.unwrapped.observation_names[-1] == "target_soc"
    obs, info = env.reset(seed=2)
    for _ in range(3):
        obs, _, terminated, _, info = env.step(agent.predict(obs)[0])
        # the policy sees the reading; the shield's estimate and the truth are in info
        assert obs[0] == np.float32(info["measured_voltage"])
        assert abs(info["soc_estimate"] - info["soc"]) < 5 * info["soc_std"] + 0.02
        assert 0.0 <= info["beta"] <= 1.0
    # the unshielded variant drops the estimator with the shield
    spec = ev.agent_spec(tmp_path, unshielded=True)
    assert spec.shield == "none" and "estimator" not in spec.env_args


@needs_output_feedback
def test_evaluation_output_feedback_rows(tmp_path):
    base = {s.name: s for s in ev.baseline_specs(cccv_c_rates=(1.0,), cc_c_rates=())}
    of = ev.output_feedback_specs(backoffs=(2.0,), env_kwargs={"substeps": 2})
    assert [s.name for s in of] == ["MRG max, EKF k=2"] and of[0].shield == "mrg+ekf k=2"
    base["MRG max"].env_args["env_kwargs"]["substeps"] = 2
    rows, episodes, _ = ev.evaluate([base["MRG max"], *of], episodes=1, seed=7, progress=False)
    by = {r["policy"]: r for r in rows}
    row = by["MRG max, EKF k=2"]
    assert row["shield"] == "mrg+ekf k=2" and row["episodes"] == 1
    # the true plant's numbers: reached, its violation time measured by the environment
    assert row["reached_rate"] == 1.0 and math.isfinite(row["time_in_violation_mean_s"])
    # output feedback with a back-off is no faster than the full-state governed maximum
    assert row["time_ratio_vs_mrg"] >= 1.0 - 1e-9
    assert len({round(e["start_soc"], 12) for e in episodes}) == 1


def test_default_evaluation_takes_the_agents_of_the_baselines_task():
    # plain `python -m agents.evaluate` must not mix agents whose episodes start elsewhere
    from agents.evaluate import same_task_agents

    same, other = same_task_agents(zoo.list())
    assert "td3-fastcharge-chen2020-mrg" in other
    assert "ppo-fastcharge-mrg" in same and "td3-fastcharge-sensors-ekf-mrg" in same
    same_c, other_c = same_task_agents(zoo.list(), {"params": "chen2020", "initial_soc": 0.1})
    assert same_c == ["td3-fastcharge-chen2020-mrg"]
    assert sorted(same + other) == sorted(same_c + other_c) == sorted(zoo.list())


# ---------------------------------------------------------------- fast training (issue 13)
#: Short episodes (start near the target) so that a few dozen steps see autoresets.
SHORT_ENV = {**CHEAP_ENV, "initial_soc": [0.70, 0.75]}


def test_native_governed_vec_env_equals_dummy_vec_env_of_shielded_envs():
    """``--vec native`` (one native vector env, batched MRG) is the DummyVecEnv of
    ``make_env(..., governor="mrg")`` envs: same observations, rewards, dones, governor
    entries, terminal observations and episode summaries, bit for bit."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.envs import env_factory
    from agents.train import GovernedSB3VecEnv, native_vec_env

    gk = H.GOVERNOR_DEFAULTS["mrg"]
    kw = dict(env_id="battery_env/FastCharge-v0", env_kwargs=SHORT_ENV, governor="mrg")
    native = native_vec_env(n_envs=2, governor_kwargs=gk, **kw)
    assert isinstance(native, GovernedSB3VecEnv) and native._reuse
    dummy = DummyVecEnv([env_factory(rank=i, governor_kwargs=gk, **kw) for i in range(2)])
    native.seed(5)
    dummy.seed(5)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(24):
        a = rng.uniform(0.2, 1.0, (2, 1)).astype(np.float32)
        o1, r1, d1, i1 = native.step(a)
        o2, r2, d2, i2 = dummy.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for x, y in zip(i1, i2, strict=True):
            for key in ("beta", "i_applied", "n_forward_sims", "limiting", "TimeLimit.truncated"):
                assert x[key] == y[key], key
            if "terminal_observation" in y:
                ends += 1
                np.testing.assert_array_equal(x["terminal_observation"], y["terminal_observation"])
                for key in MONITOR_KEYS:
                    assert x[key] == y[key] or (x[key] != x[key] and y[key] != y[key]), key
    assert ends >= 2  # autoresets were compared


def test_training_native_shielded_with_wall_budget(tmp_path):
    """``--vec native --wall-minutes``: the budget stops training and saves; the config keeps
    the training shield apart from the evaluation shield and repeats the run exactly."""
    import torch
    from stable_baselines3 import PPO

    first = tmp_path / "first"
    args = [
        "--algo",
        "ppo",
        "--governor",
        "mrg",
        "--vec",
        "native",
        "--n-envs",
        "4",
        "--train-governor-kwargs",
        json.dumps({"horizon": None, "dt": None, "tol": 0.02}),
        "--timesteps",
        "100000",
        "--wall-minutes",
        "0.05",
        "--seed",
        "2",
        "--smoke",
        "--hyperparams",
        json.dumps({"n_steps": 8, "batch_size": 16}),  # updates within the budget
        "--env-kwargs",
        json.dumps(SHORT_ENV),
        "--eval-freq",
        "0",
        "--checkpoint-freq",
        "0",
        "--no-progress-bar",
        "--no-tensorboard",
    ]
    cfg = train_main([*args, "--out", str(first)])
    assert cfg["stopped_by_time_budget"] and cfg["time_budget_s"] == pytest.approx(3.0)
    done = cfg["timesteps_done"]
    assert done >= 4 and done % 4 == 0 and f"--stop-at-steps {done}" in cfg["command"]
    assert cfg["vec"] == "native" and "--vec native" in cfg["command"]
    assert cfg["cpu_time_s"] > 0 and len(cfg["load_average"]["before"]) == 3
    assert cfg["episodes"] >= 1  # VecMonitor counted the (short) episodes
    with open(first / "monitor" / "vec.monitor.csv") as f:
        f.readline()
        assert set(MONITOR_KEYS) <= set(next(csv.reader(f)))
    # evaluated in the standard shield, not the coarse training one
    assert cfg["governor_kwargs"] == H.GOVERNOR_DEFAULTS["mrg"]
    assert cfg["train_governor_kwargs"]["tol"] == 0.02
    assert zoo.make_env(first).env.governor.tol == 0.005
    again = train_main(
        ["--config", str(first / "config.json"), "--out", str(tmp_path / "b"), *args[-2:]]
    )
    assert again["timesteps_done"] == done and not again["stopped_by_time_budget"]
    a = PPO.load(first / "model.zip").policy.state_dict()
    b = PPO.load(tmp_path / "b" / "model.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_native_vec_arguments_are_checked(tmp_path):
    from agents.train import train

    with pytest.raises(ValueError, match="vec"):
        train("ppo", vec="ray", out=tmp_path)
    # (the UKF has a batched form now: --vec native --estimator ukf, tests/test_batch_ukf.py)
    with pytest.raises(ValueError, match="needs a shield"):
        train("ppo", governor="none", estimator="ukf", vec="native", out=tmp_path)
    with pytest.raises(ValueError, match="train_governor_kwargs"):
        train("ppo", train_governor_kwargs={"tol": 0.02}, out=tmp_path)
    with pytest.raises(SystemExit):
        train_main(["--algo", "ppo", "--wall-minutes", "1", "--time-budget-s", "60", "--out", "x"])


def test_fast_preset_sets_defaults_and_explicit_options_win():
    from agents.train import _parse_args

    args = _parse_args(["--preset", "fast", "--out", "x"])
    fast = H.PRESETS["fast"]
    assert (args.algo, args.governor, args.vec, args.n_envs) == ("ppo", "mrg", "native", 16)
    assert args.wall_minutes == 10.0 and args.eval_freq == 0
    assert args.preset_hyperparams == fast["hyperparams"]
    args = _parse_args(["--preset", "fast", "--out", "x", "--n-envs", "8", "--time-budget-s", "9"])
    assert args.n_envs == 8 and args.time_budget_s == 9.0 and args.wall_minutes is None
    # layers: preset, then smoke, then the command line; policy_kwargs merged key by key
    hp = H.merge_overrides(
        fast["hyperparams"], H.SMOKE_OVERRIDES["ppo"], {"policy_kwargs": {"net_arch": [8]}}
    )
    assert hp["n_steps"] == 64 and hp["gamma"] == 0.95  # smoke's rollout, the preset's gamma
    assert hp["policy_kwargs"] == {"log_std_init": 0.0, "net_arch": [8]}
