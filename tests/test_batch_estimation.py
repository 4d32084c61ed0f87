"""The batched EKF equals N single EKFs; output feedback on the native vector env equals a
SyncVectorEnv of GovernorWrapper(env, MRG, estimator=EKF) environments (issue 13)."""

from __future__ import annotations

import functools
import json

import gymnasium as gym
import numpy as np
import pytest
from test_vector_envs import assert_same

import battery_env  # noqa: F401
from battery_env import DFN, ModelDomainError, SolverError
from battery_env.estimation import EKF, BatchEKF, GaussianSum, Measurement, Sensor
from governors import LMRG, MRG, GovernorWrapper
from governors.batch import BatchLMRG, BatchMRG, GovernedVectorEnv

#: the relative agreement the issue asks of the batch (it is bit for bit in practice)
RTOL = 1e-10


@pytest.fixture(scope="module")
def model():
    return DFN("paper")


def rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


def assert_same_estimate(got, want, what: str) -> None:
    assert got is not None, what
    assert rel(got.state.x, want.state.x) <= RTOL, what
    assert rel(got.state.z, want.state.z) <= RTOL, what
    assert rel(got.covariance, want.covariance) <= RTOL, what
    assert abs(got.soc - want.soc) <= RTOL * abs(want.soc), what
    assert abs(got.soc_std - want.soc_std) <= RTOL * want.soc_std, what
    assert got.outputs.keys() == want.outputs.keys()
    for k in want.outputs:
        assert abs(got.outputs[k] - want.outputs[k]) <= RTOL * abs(want.outputs[k]), (what, k)
        assert abs(got.output_std[k] - want.output_std[k]) <= RTOL * want.output_std[k] + 1e-300


def pulses(model, steps: int, n: int, seed: int = 0):
    """Per step, the measurements of ``n`` plants (SOC 0.6, 1 s at rest, then 1C/0.3C 30 s
    pulses, a different amplitude per cell, own sensor noise) and their true SOCs."""
    sensor = Sensor()
    rngs = [np.random.default_rng(seed + c) for c in range(n)]
    truth = [model.initial_state(soc=0.6)] * n
    out = []
    for k in range(steps):
        meas, socs = [], []
        for c in range(n):
            amp = 1.0 + 0.25 * c if (k // 30) % 2 == 0 else 0.3
            amp = 0.0 if k == 0 else amp  # a BMS starts from a rest reading
            truth[c], o = model.step(truth[c], amp * model.one_c, 1.0)
            meas.append(sensor.measure(o, rngs[c]))
            socs.append(o.soc)
        out.append((meas, socs))
    return out


def run_against_singles(model, steps: int) -> tuple[BatchEKF, list[float]]:
    # guesses: a 20 % SOC error, the truth, -10 %, and a BMS start from the first reading
    guesses = [model.initial_state(soc=s) for s in (0.4, 0.6, 0.7)] + [None]
    n = len(guesses)
    data = pulses(model, steps, n)
    singles = [EKF(model, initial_state=g) for g in guesses]
    batch = BatchEKF(model, n, initial_state=guesses)
    assert batch.started.tolist() == [True, True, True, False]
    for k, (meas, _) in enumerate(data):
        want = [f.step(m) for f, m in zip(singles, meas, strict=True)]
        got = batch.step(meas)
        assert not batch.failed.any()
        for c in range(n):
            assert_same_estimate(got[c], want[c], f"step {k} cell {c}")
    errors = (batch.soc - np.array(data[-1][1])).tolist()
    return batch, errors


def test_batch_ekf_equals_single_ekfs(model):
    batch, errors = run_against_singles(model, 40)
    assert batch.soc.shape == batch.soc_std.shape == (4,)
    assert batch.covariances.shape == (4, model.nx, model.nx)
    # the 20 % error is being corrected (0.2 at the start)
    assert abs(errors[0]) < 0.1


@pytest.mark.slow
def test_batch_ekf_equals_single_ekfs_over_300_steps(model):
    _, errors = run_against_singles(model, 300)
    # every filter converged from its guess (20 % off, -10 %, a rest-voltage start)
    assert max(abs(e) for e in errors) < 0.02


def test_batch_ekf_substeps_reset_and_start_equal_single(model):
    """predict/update in sub-steps, a per-cell reset and start() as the single filter does."""
    g = model.initial_state(soc=0.45)
    batch = BatchEKF(model, 3, initial_state=g, soc_std0=0.1, max_iterations=3)
    singles = [EKF(model, initial_state=g, soc_std0=0.1, max_iterations=3) for _ in range(3)]
    data = pulses(model, 12, 3, seed=4)
    for k, (meas, _) in enumerate(data):
        for _ in range(2):
            batch.predict([m.current for m in meas], 0.5)
            for f, m in zip(singles, meas, strict=True):
                f.predict(m.current, 0.5)
        got = batch.update(meas)
        want = [f.update(m) for f, m in zip(singles, meas, strict=True)]
        for c in range(3):
            assert_same_estimate(got[c], want[c], f"step {k} cell {c}")
        if k == 5:  # cells 1 and 2 start afresh: a new guess, and the construction's one
            batch.reset([1])
            batch.reset([2], initial_state=[model.initial_state(soc=0.7)])
            singles[1] = EKF(model, initial_state=g, soc_std0=0.1, max_iterations=3)
            singles[2] = EKF(model, initial_state=model.initial_state(soc=0.7), soc_std0=0.1,
                             max_iterations=3)  # fmt: skip
            got = batch.start([data[k][0][1], data[k][0][2]], cells=[1, 2])
            want = [singles[1].update(data[k][0][1]), singles[2].update(data[k][0][2])]
            for a, b in zip(got, want, strict=True):
                assert_same_estimate(a, b, "start")


def test_batch_ekf_long_prediction_equals_single(model):
    """A 120 s prediction (past ``long_step_above``: the single model's error-controlled long
    step, not one batched BDF step) equals the single filters'; it differed by up to 86
    mol/m^3 in x before."""
    g = model.initial_state(soc=0.5)
    batch = BatchEKF(model, 2, initial_state=g)
    singles = [EKF(model, initial_state=g) for _ in range(2)]
    assert 120.0 > model.long_step_above
    batch.predict([20.0, 30.0], 120.0)
    for f, c in zip(singles, [20.0, 30.0], strict=True):
        f.predict(c, 120.0)
    got = batch.update([Measurement(3.8, 20.0, 298.15), Measurement(3.8, 30.0, 298.15)])
    want = [f.update(Measurement(3.8, c, 298.15)) for f, c in zip(singles, [20.0, 30.0],
                                                                   strict=True)]  # fmt: skip
    for c in range(2):
        assert_same_estimate(got[c], want[c], f"cell {c}")


def test_a_failing_cell_fails_as_the_single_filter_and_the_others_go_on(model):
    s = model.initial_state(soc=0.2)
    singles = [EKF(model, initial_state=s) for _ in range(3)]
    batch = BatchEKF(model, 3, initial_state=s)
    before = batch.estimates
    # cell 0: 5000 A/m^2 (75C) leaves the domain; cell 2: a -20000 A/m^2 charge defeats Newton
    meas = [Measurement(3.5, 5000.0, 298.15), Measurement(3.6, 67.0, 298.15),
            Measurement(3.5, -20000.0, 298.15)]  # fmt: skip
    with pytest.raises(ModelDomainError):
        singles[0].step(meas[0])
    with pytest.raises(SolverError):
        singles[2].step(meas[2])
    want = singles[1].step(meas[1])
    got = batch.step(meas)
    assert got[0] is None and got[2] is None
    assert isinstance(batch.errors[0], ModelDomainError)
    assert isinstance(batch.errors[2], SolverError)
    assert str(batch.errors[0]) == str(
        pytest.raises(ModelDomainError, singles[0].step, meas[0]).value
    )
    assert batch.failed.tolist() == [True, False, True]
    assert_same_estimate(got[1], want, "the cell that stepped")
    for c in (0, 2):  # the failed cells keep their estimate, as the single filter does
        assert batch.estimates[c] is before[c]
        np.testing.assert_array_equal(batch.filters[c]._state.x, singles[c]._state.x)
    with pytest.raises(ModelDomainError):
        batch.raise_first()
    # they go on from the estimate they kept
    ok = [Measurement(3.6, 67.0, 298.15)] * 3
    got = batch.step(ok)
    want = [f.step(m) for f, m in zip(singles, ok, strict=True)]
    assert not batch.failed.any()
    for c in range(3):
        assert_same_estimate(got[c], want[c], f"after the failure, cell {c}")


def test_batch_ekf_bad_input(model):
    s = model.initial_state(soc=0.5)
    with pytest.raises(ValueError, match="n_cells"):
        BatchEKF(model, 0)
    with pytest.raises(TypeError, match="model"):
        BatchEKF("paper", 2)
    with pytest.raises(ValueError, match="initial_state"):
        BatchEKF(model, 2, initial_state=[s])
    with pytest.raises(ValueError, match="sensor"):
        BatchEKF(model, 2, sensor=[Sensor()])
    with pytest.raises(ValueError, match="max_iterations"):
        BatchEKF(model, 2, max_iterations=0)
    b = BatchEKF(model, 2)
    m = Measurement(3.9, 67.0, 298.15)
    with pytest.raises(ValueError, match="measurements"):
        b.step([m])
    with pytest.raises(TypeError, match="measurements"):
        b.step(m)
    with pytest.raises(ValueError, match=r"measurements\[1\].current"):
        b.step([m, Measurement(3.9, float("nan"), 298.15)])
    with pytest.raises(ValueError, match="cells"):
        b.step([m, m], cells=[0, 0])
    with pytest.raises(ValueError, match="predict before"):
        b.predict(67.0)
    with pytest.raises(ValueError, match="no estimate yet"):
        _ = b.soc
    with pytest.raises(ValueError, match="dt"):
        b.step([m, m], dt=0.0)
    assert not b.started.any()  # nothing was started by the refused calls


def test_batch_mrg_with_per_cell_backoff_equals_single_mrgs(model):
    """Each cell's governor backed off by its own standard deviations: the batched trials
    compare each cell's tightened limits, as the single MRGs do."""
    states = [model.initial_state(soc=0.5)] * 4  # 10C asked: the plating margin limits it
    refs = [-670.0] * 4
    batch = BatchMRG(model, 4, min_batch=1)
    # a standard deviation per constrained output, in its unit
    unit = {"ce": 5.0, "temperature": 0.2}
    std = {o: unit.get(o[:2], unit.get(o, 2e-3)) for o in batch.constraints.outputs}
    singles = [MRG(model) for _ in range(4)]
    for call in range(2):
        for i, k in enumerate([0.0, 1.0, 2.326, 4.0]):  # a different back-off per cell
            sd = {n: v * (1 + call + i) for n, v in std.items()}
            for g in (batch.governors[i], singles[i]):
                if k > 0.0:
                    g.back_off(sd, k)
                else:
                    g.tighten(None)
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        for a, b in zip(got, want, strict=True):
            assert (a.beta, a.current, a.limiting, a.n_forward_sims, a.feasible) == (
                b.beta, b.current, b.limiting, b.n_forward_sims, b.feasible)  # fmt: skip
        betas = [r.beta for r in got]
        assert betas == sorted(betas, reverse=True) and len(set(betas)) == 4  # more: less
        states = [r.steps[0][0] for r in got]


# ---------------------------------------------------------------- the governed vector env
FAST = {"initial_soc": (0.5, 0.52), "target_soc": 0.53, "max_c_rate": 10.0}
ENV_ID = "battery_env/FastCharge-v0"


def compare_governed(batch, single, estimator, n: int, steps: int, backoff: float) -> list:
    """Step the native governed env with ``estimator`` and a SyncVectorEnv of wrapped single
    envs on the same seeds and actions; everything equal. Returns the betas."""
    kw = {**FAST, "sensor": Sensor()}
    nat = GovernedVectorEnv(gym.make_vec(ENV_ID, num_envs=n, **kw), batch,
                            estimator=estimator, backoff=backoff)  # fmt: skip

    def make():
        return GovernorWrapper(gym.make(ENV_ID, **kw), single, estimator=EKF, backoff=backoff)

    syn = gym.vector.SyncVectorEnv([make] * n)
    o1, i1 = nat.reset(seed=3)
    o2, i2 = syn.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "reset info")
    assert i1["_soc_std"].all()
    rng = np.random.default_rng(1)
    ends, betas = 0, []
    for t in range(steps):
        a = rng.uniform(0.6, 1.0, (n, 1)).astype(np.float32)
        r1, r2 = nat.step(a), syn.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}")
        assert_same(r1[4], r2[4], f"step {t} info")
        ends += int(r1[2].sum())
        if "beta" in r1[4]:
            betas += r1[4]["beta"][r1[4]["_beta"]].tolist()
        # the governor saw the estimates, not the cells
        for i in range(n):
            est = nat.estimator.estimates[i]
            assert r1[4]["soc_estimate"][i] == est.soc
    assert ends >= 1  # an autoreset (fresh filter from the reset reading) was compared
    # a masked reset restarts only those filters; the others go on
    mask = np.zeros(n, dtype=bool)
    mask[0] = True
    o1, i1 = nat.reset(seed=11, options={"reset_mask": mask})
    o2, i2 = syn.reset(seed=11, options={"reset_mask": mask})
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "masked reset info")
    a = np.full((n, 1), 0.9, dtype=np.float32)
    r1, r2 = nat.step(a), syn.step(a)
    for x, y in zip(r1[:4], r2[:4], strict=True):
        np.testing.assert_array_equal(x, y, err_msg="after the masked reset")
    assert_same(r1[4], r2[4], "after the masked reset")
    return betas


def test_governed_vector_env_with_ekf_equals_sync_of_wrapped_envs():
    betas = compare_governed(BatchMRG, MRG, EKF, n=2, steps=14, backoff=1.645)
    assert min(betas) < 1.0  # the backed-off governor was active


@pytest.mark.slow
@pytest.mark.parametrize(
    ("batch", "single", "estimator", "backoff"),
    [
        (BatchMRG, MRG, functools.partial(EKF, soc_std0=0.05), 0.0),
        (BatchMRG, MRG, BatchEKF, 2.326),
        (functools.partial(BatchLMRG), LMRG, EKF, 1.645),
    ],
    ids=["mrg-k0", "mrg-batchekf", "lmrg"],
)
def test_governed_vector_env_with_ekf_equals_sync_long(batch, single, estimator, backoff):
    if isinstance(estimator, functools.partial):  # the single wrapper gets the same options
        single_est = estimator
    else:
        single_est = EKF
    kw = {**FAST, "sensor": Sensor()}

    def make():
        return GovernorWrapper(gym.make(ENV_ID, **kw), single, estimator=single_est,
                               backoff=backoff)  # fmt: skip

    n = 3
    nat = GovernedVectorEnv(gym.make_vec(ENV_ID, num_envs=n, **kw), batch,
                            estimator=estimator, backoff=backoff)  # fmt: skip
    syn = gym.vector.SyncVectorEnv([make] * n)
    o1, i1 = nat.reset(seed=7)
    o2, i2 = syn.reset(seed=7)
    assert_same(i1, i2, "reset")
    rng = np.random.default_rng(2)
    ends = 0
    for t in range(40):
        a = rng.uniform(0.3, 1.0, (n, 1)).astype(np.float32)
        r1, r2 = nat.step(a), syn.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}")
        assert_same(r1[4], r2[4], f"step {t} info")
        ends += int(r1[2].sum())
    assert ends >= 2


def test_governed_vector_env_estimator_arguments():
    kw = {**FAST, "sensor": Sensor()}
    venv = gym.make_vec(ENV_ID, num_envs=2, **kw)
    with pytest.raises(TypeError, match="batched EKFs and UKFs"):
        GovernedVectorEnv(venv, BatchMRG, estimator=GaussianSum)  # no batched form
    with pytest.raises(ValueError, match="backoff"):
        GovernedVectorEnv(venv, BatchMRG, backoff=1.0)
    with pytest.raises(ValueError, match="backoff"):
        GovernedVectorEnv(venv, BatchMRG, estimator=EKF, backoff=-1.0)
    with pytest.raises(ValueError, match="cells"):
        GovernedVectorEnv(venv, BatchMRG, estimator=BatchEKF(DFN("paper"), 3))
    with pytest.raises(ValueError, match="sensor"):
        GovernedVectorEnv(gym.make_vec(ENV_ID, num_envs=2, **FAST), BatchMRG, estimator=EKF)
    other = DFN("paper", mesh=(8, 5, 8))
    with pytest.raises(ValueError, match="model"):
        GovernedVectorEnv(venv, BatchMRG, estimator=BatchEKF(other, 2))
    tmpl = BatchEKF(DFN("paper"), 2, soc_std0=0.05, sensor=[Sensor(), Sensor(sigma_v=1e-3)])
    env = GovernedVectorEnv(venv, BatchMRG, estimator=tmpl)
    assert env.estimator is not tmpl and env.estimator.sensors == tmpl.sensors
    assert env.estimator.options == tmpl.options and env.estimator.model is tmpl.model
    env = GovernedVectorEnv(venv, BatchMRG, estimator=functools.partial(EKF, soc_std0=0.1))
    assert env.estimator.options["soc_std0"] == 0.1 and not env._reuse
    assert env.estimator.sensors[0] is venv.unwrapped.envs[0].sensor


# ---------------------------------------------------------------- training (--vec native)
#: Short episodes, a 10 s period in two sub-steps (the filters predict in sub-steps).
SENSOR_ENV = {"dt": 10.0, "substeps": 2, "initial_soc": [0.74, 0.76], "target_soc": 0.77,
              "observation": "sensors"}  # fmt: skip


def test_native_sb3_vec_env_with_ekf_equals_dummy_vec_env():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents import hyperparams as H
    from agents.envs import env_factory
    from agents.train import GovernedSB3VecEnv, native_vec_env

    gk = H.GOVERNOR_DEFAULTS["mrg"]
    kw = dict(env_id=ENV_ID, env_kwargs=SENSOR_ENV, governor="mrg", estimator="ekf",
              backoff=2.0)  # fmt: skip
    native = native_vec_env(n_envs=2, governor_kwargs=gk, **kw)
    assert isinstance(native, GovernedSB3VecEnv) and native.feedback is not None
    dummy = DummyVecEnv([env_factory(rank=i, governor_kwargs=gk, **kw) for i in range(2)])
    native.seed(5)
    dummy.seed(5)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    for x, y in zip(native.reset_infos, dummy.reset_infos, strict=True):
        assert x["soc_estimate"] == y["soc_estimate"] and x["soc_std"] == y["soc_std"]
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(12):
        a = rng.uniform(0.2, 1.0, (2, 1)).astype(np.float32)
        o1, r1, d1, i1 = native.step(a)
        o2, r2, d2, i2 = dummy.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for x, y in zip(i1, i2, strict=True):
            for key in ("beta", "i_applied", "n_forward_sims", "limiting", "soc_estimate",
                        "soc_std"):  # fmt: skip
                assert x[key] == y[key], key
            ends += "terminal_observation" in y
    assert ends >= 1


def test_training_native_with_ekf(tmp_path):
    """``--vec native --estimator ekf`` trains (a tiny run); an unknown estimator is refused
    (the UKF's run: tests/test_batch_ukf.py)."""
    from agents.train import main as train_main
    from agents.train import train

    cfg = train_main(
        [
            "--algo", "ppo", "--governor", "mrg", "--estimator", "ekf", "--backoff", "1.645",
            "--vec", "native", "--n-envs", "2", "--timesteps", "16", "--seed", "0", "--smoke",
            "--hyperparams", json.dumps({"n_steps": 8, "batch_size": 8, "n_epochs": 1}),
            "--env-kwargs", json.dumps(SENSOR_ENV), "--eval-freq", "0",
            "--checkpoint-freq", "0", "--no-progress-bar", "--no-tensorboard",
            "--out", str(tmp_path / "run"),
        ]
    )  # fmt: skip
    assert cfg["vec"] == "native" and cfg["estimator"] == "ekf"
    assert cfg["timesteps_done"] >= 16 and (tmp_path / "run" / "model.zip").exists()
    assert "--estimator ekf" in cfg["command"]
    with pytest.raises(ValueError, match="estimator: expected one of"):
        train("ppo", governor="mrg", estimator="pf", vec="native", out=tmp_path / "u")
