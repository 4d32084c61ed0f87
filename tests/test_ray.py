"""Ray recipes on a local Ray instance: RLlib on the registered envs and on the native vector
envs, the Tune sweeps' tables, and the paper reproduction's ``--backend ray`` against the local
pool (issue 13 item 4).

Ray's ``local_mode`` is gone (Ray >= 2.x: "no longer supported"), so one real local instance
with 2 CPUs serves the whole module; skipped without the ``ray`` extra.
"""

from __future__ import annotations

import csv
import math
import sys
from typing import Any

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from agents import ray_recipes as R  # noqa: E402
from governors.paper import pool  # noqa: E402
from governors.paper.runs import pulse_spec, run_all  # noqa: E402


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance for the module (unless the caller connected one already)."""
    started = not ray.is_initialized()
    R.init_ray(num_cpus=2)
    yield ray
    if started:
        ray.shutdown()


def _same(a: Any, b: Any, path: str = "") -> None:
    """Assert ``a`` and ``b`` are identical (arrays bit-for-bit, NaN where NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, path
        if a.dtype.kind in "fc":
            assert np.array_equal(a, b, equal_nan=True), path
        else:
            assert np.array_equal(a, b), path
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), path
    else:
        assert a == b, path


def _governed_step_in_a_worker(name: str) -> dict[str, float]:
    """Build a registered env from Ray's registry (as an RLlib env runner does) and step it."""
    from ray.tune.registry import ENV_CREATOR, _global_registry

    env = _global_registry.get(ENV_CREATOR, name)(
        {"dt": 10.0, "governor": "mrg", "governor_kwargs": {"tol": 0.005}}
    )
    try:
        env.reset(seed=3)
        _, _, _, _, info = env.step(env.action_space.high)
        one_c = env.unwrapped.model.one_c
    finally:
        env.close()
    return {
        "beta": info["beta"],
        "i_ref": info["i_ref"],
        "sims": info["n_forward_sims"],
        "one_c": one_c,
    }


def test_register_ray_envs_reaches_remote_workers(ray_local):
    import os

    from battery_env.envs import ENV_IDS, PACK_ENV_IDS

    names = R.register_ray_envs()
    assert names == [*ENV_IDS, *PACK_ENV_IDS]
    # this test module is not importable in the workers: ship its helper by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    task = ray.remote(num_cpus=1)(lambda name: (os.getpid(), _governed_step_in_a_worker(name)))
    pid, info = ray.get(task.remote("battery_env/FastCharge-v0"))
    assert pid != os.getpid()  # built in a Ray worker process, from the registry
    assert 0.0 <= info["beta"] <= 1.0 and info["sims"] >= 1
    assert info["i_ref"] == pytest.approx(-3.0 * info["one_c"])
    assert info == _governed_step_in_a_worker("battery_env/FastCharge-v0")  # deterministic


def test_ppo_config_rejects_bad_arguments():
    with pytest.raises(ValueError, match="governor"):
        R.ppo_config(governor="pid")
    with pytest.raises(ValueError, match="num_env_runners"):
        R.ppo_config(num_env_runners=-1)
    with pytest.raises(ValueError, match="algo"):
        R.algo_config("dqn")
    with pytest.raises(ValueError, match="vectorize"):
        R.ppo_config(vectorize="async")
    with pytest.raises(ValueError, match="plating_backoff_mV"):
        R.ppo_config(plating_backoff_mV=10.0)  # a back-off needs a governor
    with pytest.raises(ValueError, match="governor"):
        R.make_vector_env("battery_env/Pack-v0", 2, governor="cccv")


def _runner_episodes(cfg, steps):
    """What an RLlib env runner (built as the algorithms build theirs) samples."""
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    runner = SingleAgentEnvRunner(config=cfg)
    try:
        eps = runner.sample(num_timesteps=steps, explore=True)
        env = runner.env.unwrapped
        data = [(np.asarray(e.get_observations()), np.asarray(e.get_rewards())) for e in eps]
    finally:
        runner.stop()
    return env, data


def test_rllib_samples_the_native_vector_env_as_it_samples_single_envs(ray_local):
    from gymnasium.vector import SyncVectorEnv

    from battery_env.envs import FastChargeVectorEnv

    R.register_ray_envs()
    kw = {"dt": 10.0, "initial_soc": 0.7, "target_soc": 0.705}  # short episodes: autoresets
    native = R.ppo_config(env_kwargs=kw, smoke=True, seed=3)
    assert native.gym_env_vectorize_mode == "vector_entry_point"  # the default
    env, nat = _runner_episodes(native, 40)
    # ONE native vector env of the runner's 4 cells on one batched model
    assert isinstance(env, FastChargeVectorEnv) and env.num_envs == 4
    env, syn = _runner_episodes(
        R.ppo_config(env_kwargs=kw, smoke=True, seed=3, vectorize="sync"), 40
    )
    assert isinstance(env, SyncVectorEnv) and env.num_envs == 4
    # the same episodes, observation by observation (RLlib's policy, seeded, acts the same)
    assert len(nat) == len(syn) > 4 and sum(len(r) for _, r in nat) >= 40
    for (o1, r1), (o2, r2) in zip(nat, syn, strict=True):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)


def test_rllib_samples_the_pack_vector_env(ray_local):
    from battery_env.envs import PackVectorEnv

    R.register_ray_envs()
    cfg = R.algo_config(
        "ppo",
        "battery_env/Pack-v0",
        env_kwargs={"n_series": 2, "n_parallel": 2, "dt": 5.0},
        num_envs_per_env_runner=3,
        smoke=True,
    )
    env, data = _runner_episodes(cfg, 9)
    assert isinstance(env, PackVectorEnv) and env.batcher.batch.n_cells == 3 * 4
    assert len(data) == 3 and all(o.shape == (4, 6) for o, _ in data)


@pytest.mark.slow
def test_rllib_remote_env_runner_builds_the_governed_native_vector_env(ray_local):
    # a remote env runner (its own Ray worker process) builds the env from the registry
    cfg = R.ppo_config(governor="mrg", smoke=True, num_env_runners=1, num_envs_per_env_runner=3)
    run = R.train_rllib(cfg, iterations=1)
    assert run.env_steps >= 64
    algo = cfg.build_algo()
    try:
        kinds = algo.env_runner_group.foreach_env_runner(
            lambda r: (type(r.env.unwrapped).__name__, type(r.env.env).__name__, r.num_envs),
            local_env_runner=False,
        )
    finally:
        algo.stop()
    assert kinds == [("FastChargeVectorEnv", "GovernedVectorEnv", 3)]


def test_rllib_ppo_trains_one_iteration_on_the_governed_env(ray_local, tmp_path):
    # sampling in the driver (num_env_runners=0) from the governed native vector env
    # (GovernedVectorEnv, the batched MRG); remote runners build the env the way
    # test_register_ray_envs_reaches_remote_workers does
    cfg = R.ppo_config(governor="mrg", smoke=True, seed=0)
    assert cfg.env == "battery_env/FastCharge-v0" and cfg.env_config["governor"] == "mrg"
    assert cfg.num_env_runners == 0 and cfg.num_envs_per_env_runner == 4
    venv = R.env_from_config(cfg.env, {**cfg.env_config, "num_envs": 4})
    assert type(venv).__name__ == "GovernedVectorEnv" and venv.num_envs == 4
    run = R.train_rllib(cfg, iterations=1, out_dir=tmp_path)
    (row,) = run.history
    assert row["iteration"] == 1
    assert run.env_steps >= 64  # the smoke batch
    assert run.env_steps_per_s > 0
    with (tmp_path / "progress.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1 and int(rows[0]["env_steps"]) == run.env_steps
    assert run.checkpoint is not None and (tmp_path / "checkpoint").is_dir()


def test_governor_backoff_is_the_governors_only():
    # the shield keeps eta_sr >= 20 mV, the env still scores against its own limit (0 mV)
    env = R.env_from_config(
        "battery_env/FastCharge-v0", {"dt": 10.0, "governor": "mrg", "plating_backoff_mV": 20.0}
    )
    gov = env.env.governor
    assert gov.constraints["eta_sr_min"].limit == pytest.approx(0.020)
    assert env.unwrapped.constraints["eta_sr_min"].limit == 0.0
    venv = R.env_from_config(
        "battery_env/FastCharge-v0",
        {"dt": 10.0, "governor": "mrg", "plating_backoff_mV": 20.0, "num_envs": 2},
    )
    assert venv.governor.constraints["eta_sr_min"].limit == pytest.approx(0.020)
    assert venv.unwrapped.envs[0].constraints["eta_sr_min"].limit == 0.0
    # a pack: the pack governor (the most limiting cell decides) with the back-off
    pack = R.env_from_config(
        "battery_env/Pack-v0",
        {"n_series": 1, "n_parallel": 2, "governor": "mrg", "plating_backoff_mV": 20.0},
    )
    assert pack.governor.constraints["eta_sr_min"].limit == pytest.approx(0.020)
    pack.reset(seed=0)
    _, _, _, _, info = pack.step(np.array([-1.0], np.float32))
    assert 0.0 <= info["beta"] <= 1.0 and info["n_forward_sims"] >= 1
    # the same on the native pack vector env (num_envs): the batched pack governor
    venv = R.env_from_config(
        "battery_env/Pack-v0",
        {
            "n_series": 1,
            "n_parallel": 2,
            "governor": "mrg",
            "plating_backoff_mV": 20.0,
            "num_envs": 2,
        },
    )
    assert venv.governor.constraints["eta_sr_min"].limit == pytest.approx(0.020)
    assert venv.governor.horizon == 1.0 and venv.governor.n_packs == 2
    venv.reset(seed=0)
    _, _, _, _, vinfo = venv.step(np.full((2, 1), -1.0, np.float32))
    assert vinfo["beta"][0] == info["beta"] and vinfo["i_applied"][0] == info["i_applied"]
    # the pack LMRG, single and vector, with the same back-off
    lcfg = {"n_series": 1, "n_parallel": 2, "governor": "lmrg", "plating_backoff_mV": 20.0}
    lpack = R.env_from_config("battery_env/Pack-v0", lcfg)
    assert lpack.governor.constraints["eta_sr_min"].limit == pytest.approx(0.020)
    lpack.reset(seed=0)
    _, _, _, _, linfo = lpack.step(np.array([-1.0], np.float32))
    assert 0.0 <= linfo["beta"] <= 1.0
    lvenv = R.env_from_config("battery_env/Pack-v0", {**lcfg, "num_envs": 2})
    lvenv.reset(seed=0)
    _, _, _, _, lvinfo = lvenv.step(np.full((2, 1), -1.0, np.float32))
    assert lvinfo["beta"][0] == linfo["beta"] and lvinfo["i_applied"][0] == linfo["i_applied"]
    with pytest.raises(ValueError, match="governor"):
        R.env_from_config("battery_env/Pack-v0", {**lcfg, "governor": "cccv"})
    with pytest.raises(ValueError, match="plating_backoff_mV"):
        R.env_from_config("battery_env/FastCharge-v0", {"plating_backoff_mV": 5.0})


#: Short episodes (SOC 0.3 -> 0.4 at a 6C reference, 5 min limit) for the training sweeps.
_SHORT = {
    "params": "paper",
    "initial_soc": 0.3,
    "target_soc": 0.4,
    "max_c_rate": 6.0,
    "time_limit_s": 300.0,
}


def _check_training_table(res, keys):
    assert [(r["algo"], r["plating_backoff_mV"], r["seed"]) for r in res.rows] == keys
    for row in res.rows:
        assert row["env_steps"] >= 64 and row["eval_episodes"] == 1
        # the shield: no violation of the true limits, eta_sr kept above the back-off
        assert row["eval_time_in_violation_s"] == 0.0
        assert row["eval_min_eta_sr_mV"] >= row["plating_backoff_mV"] - 1e-6
        assert 0.0 <= row["eval_mean_beta"] <= 1.0
    with res.csv.open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(keys) and list(table[0]) == list(R.TRAINING_COLUMNS)
    md = res.md.read_text().splitlines()
    assert md[2].startswith("| algo | seed | plating_backoff_mV |")
    assert len(md) == 3 + 1 + len(keys)


def test_tune_training_sweep_over_algorithms_writes_one_table(ray_local, tmp_path):
    # CI size: PPO and SAC (tiny networks, 64 env steps) in two concurrent trials
    res = R.sweep_training(
        tmp_path,
        algos=("ppo", "sac"),
        seeds=(0,),
        backoffs_mV=(20.0,),
        env_steps=64,
        eval_episodes=1,
        env_kwargs=_SHORT,
        smoke=True,
    )
    _check_training_table(res, [("ppo", 20.0, 0), ("sac", 20.0, 0)])


@pytest.mark.slow
def test_tune_training_sweep_seeds_x_algorithms_x_backoff(ray_local, tmp_path):
    res = R.sweep_training(
        tmp_path,
        algos=("ppo", "sac"),
        seeds=(0, 1),
        backoffs_mV=(0.0, 20.0),
        env_steps=64,
        eval_episodes=1,
        env_kwargs=_SHORT,
        smoke=True,
    )
    keys = [(a, b, s) for a in ("ppo", "sac") for b in (0.0, 20.0) for s in (0, 1)]
    _check_training_table(res, keys)


def test_tune_sweep_writes_one_table_equal_to_direct_runs(ray_local, tmp_path):
    kw = {"params": "paper", "start_soc": 0.3, "target_soc": 0.4}
    res = R.sweep_charge_time(
        tmp_path,
        plating_margins_mV=(0.0, 20.0),
        max_c_rates=(6.0,),
        params=("paper",),
        start_soc=kw["start_soc"],
        target_soc=kw["target_soc"],
    )
    assert [(r["max_c_rate"], r["plating_margin_mV"]) for r in res.rows] == [
        (6.0, 0.0),
        (6.0, 20.0),
    ]
    for row in res.rows:
        direct = R.run_charge(
            plating_margin_mV=row["plating_margin_mV"], max_c_rate=row["max_c_rate"], **kw
        )
        assert row == direct  # a Tune trial is the same deterministic simulation
        # 6C is cut by the MRG, still faster than 2C's 1.83 min (beta = 1, 11 periods)
        assert row["final_soc"] >= 0.4 and row["time_in_violation_s"] == 0.0
        assert row["mean_beta"] < 1.0 and row["charge_time_min"] < 11 / 6
        assert row["min_eta_sr_mV"] >= row["plating_margin_mV"]
    slow = R.run_charge(max_c_rate=2.0, **kw)
    assert slow["mean_beta"] == 1.0 and slow["charge_time_min"] == pytest.approx(11 / 6)
    with res.csv.open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 2 and list(table[0]) == list(R.CHARGE_TIME_COLUMNS)
    assert float(table[1]["charge_time_min"]) == pytest.approx(res.rows[1]["charge_time_min"])
    md = res.md.read_text().splitlines()
    assert md[2].startswith("| params | plating_margin_mV |") and len(md) == 3 + 1 + 2


def test_reproduce_backend_ray_equals_local_pool(ray_local):
    specs = [pulse_spec("plating", "none"), pulse_spec("depletion", "mrg")]
    local, _ = run_all(specs, None, jobs=1, progress=False)
    remote, stats = run_all(specs, None, jobs=2, progress=False, backend="ray")
    assert stats.executed == 2
    for spec in specs:
        # everything but the measured timings (wall_s, cpu_s, cpu_model, ...)
        a = {k: v for k, v in local[spec].items() if not k.startswith(("wall", "cpu"))}
        b = {k: v for k, v in remote[spec].items() if not k.startswith(("wall", "cpu"))}
        assert len(a) >= 10 and a.keys() == b.keys()
        _same(a, b, spec.label)
    assert local[specs[1]]["outputs"]["ce_xL"].size > 100


def test_backend_is_checked():
    with pytest.raises(ValueError, match="backend"):
        run_all([pulse_spec("plating", "none")], None, backend="dask")
    assert pool.check_backend("ray") == "ray"


def test_reproduce_cli_takes_backend():
    from governors.paper import build_parser

    assert build_parser().parse_args(["--backend", "ray"]).backend == "ray"
    assert build_parser().parse_args([]).backend == "local"


@pytest.mark.parametrize("cmd", ["ray-train", "ray-sweep"])
def test_ray_subcommands_are_named_battery_env_and_every_option_explained(cmd):
    import argparse

    from agents.cli import build_parser

    (action,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    sub = action.choices[cmd]
    assert sub.prog == f"battery-env {cmd}"
    opts = [a for a in sub._actions if a.option_strings and a.dest != "help"]
    assert len(opts) >= 8 and all(a.help for a in opts), [a.dest for a in opts if not a.help]
    assert sub.parse_args(["--address", "auto"]).address == "auto"
    if cmd == "ray-sweep":
        a = sub.parse_args(["--study", "training", "--algos", "ppo", "sac", "--seeds", "0", "1"])
        assert a.study == "training" and a.algos == ["ppo", "sac"] and a.seeds == [0, 1]
    else:
        a = sub.parse_args(["--algo", "sac", "--vectorize", "sync", "--backoff-mv", "5"])
        assert (a.algo, a.vectorize, a.backoff_mv) == ("sac", "sync", 5.0)


def test_missing_ray_names_the_extra(monkeypatch, capsys):
    from agents.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ImportError, match=r'(?s)needs the "ray" extra.*battery_env\[ray\]'):
        pool.import_ray()
    with pytest.raises(ImportError, match='"ray" extra'):
        run_all([pulse_spec("plating", "none")], None, backend="ray", progress=False)
    with pytest.raises(SystemExit) as exc:
        main(["ray-sweep"])
    assert exc.value.code == 1
    assert 'battery-env ray-sweep needs the "ray" extra' in capsys.readouterr().err
