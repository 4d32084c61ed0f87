"""The batched UKF equals N single UKFs bit for bit; output feedback with it on the native
vector env equals a SyncVectorEnv of GovernorWrapper(env, MRG, estimator=UKF) environments;
``agents.train --vec native --estimator ukf`` trains (issue 13)."""

from __future__ import annotations

import functools
import json

import gymnasium as gym
import numpy as np
import pytest
from test_batch_estimation import ENV_ID, FAST, SENSOR_ENV, pulses
from test_vector_envs import assert_same

import battery_env  # noqa: F401
from battery_env import DFN, ModelDomainError, SolverError
from battery_env.estimation import UKF, BatchEKF, BatchUKF, Measurement, Sensor
from governors import MRG, GovernorWrapper
from governors.batch import BatchLMRG, BatchMRG, GovernedVectorEnv


@pytest.fixture(scope="module")
def model():
    return DFN("paper")


def assert_identical(got, want, f_got: UKF, f_want: UKF, what: str) -> None:
    """Estimate, covariance, outputs and their standard deviations equal bit for bit, and
    the filters' sigma-point intervals too."""
    assert got is not None, what
    np.testing.assert_array_equal(got.state.x, want.state.x, err_msg=what)
    np.testing.assert_array_equal(got.state.z, want.state.z, err_msg=what)
    np.testing.assert_array_equal(got.covariance, want.covariance, err_msg=what)
    assert (got.soc, got.soc_std) == (want.soc, want.soc_std), what
    assert got.outputs == want.outputs and got.output_std == want.output_std, what
    assert getattr(f_got, "sigma_intervals", None) == getattr(f_want, "sigma_intervals", None)


def random_currents(model, steps: int, n: int, seed: int, lo: float, hi: float):
    """Per step, the readings of ``n`` plants at random currents in ``[lo, hi]`` C (a rest
    reading first), own sensor noise, and the true SOCs."""
    sensor = Sensor()
    rng = np.random.default_rng(seed)
    truth = [model.initial_state(soc=s) for s in np.linspace(0.55, 0.65, n)]
    out = []
    for k in range(steps):
        meas, socs = [], []
        for c in range(n):
            amp = 0.0 if k == 0 else rng.uniform(lo, hi)
            truth[c], o = model.step(truth[c], amp * model.one_c, 1.0)
            meas.append(sensor.measure(o, rng))
            socs.append(o.soc)
        out.append((meas, socs))
    return out


def test_batch_ukf_equals_single_ukfs_random_currents(model):
    # a 20 % SOC error, the truth, -10 %, and a BMS start from the first reading
    guesses = [model.initial_state(soc=s) for s in (0.4, 0.6, 0.7)] + [None]
    n = len(guesses)
    data = random_currents(model, 16, n, seed=3, lo=-1.5, hi=2.0)
    singles = [UKF(model, initial_state=g) for g in guesses]
    batch = BatchUKF(model, n, initial_state=guesses)
    assert batch.rows_per_cell == 9 and batch.stepper.n_cells == 9 * n
    calls = []
    step = batch.stepper.step_cells
    batch.stepper.step_cells = lambda *a: calls.append(len(a[0])) or step(*a)
    for k, (meas, _) in enumerate(data):
        want = [f.step(m) for f, m in zip(singles, meas, strict=True)]
        got = batch.step(meas)
        assert not batch.failed.any()
        for c in range(n):
            assert_identical(got[c], want[c], batch.filters[c], singles[c], f"step {k} cell {c}")
    # one batched call per cycle (all 9 points of every started cell), none at the start
    assert calls == [3 * 9] + [4 * 9] * 15
    err = np.abs(batch.soc - np.array(data[-1][1]))
    assert err[0] < 0.1  # the 20 % error is being corrected


def test_batch_ukf_rescued_sigma_points_equal_single(model):
    """Near the empty end the sigma points leave the domain and their sides shrink (per
    cell, per side, in extra batched rounds) exactly as the single filter's do."""
    truth0 = model.initial_state(soc=0.2)
    guesses = [model.initial_state(soc=s) for s in (0.16, 0.19, 0.3)]
    n = len(guesses)
    sensor = Sensor()
    rng = np.random.default_rng(0)
    singles = [UKF(model, initial_state=g) for g in guesses]
    batch = BatchUKF(model, n, initial_state=guesses)
    truth = [truth0] * n
    shrunk = 0
    for k in range(12):
        meas = []
        for c in range(n):
            truth[c], o = model.step(truth[c], (0.5 + 0.5 * c) * model.one_c, 1.0)
            meas.append(sensor.measure(o, rng))
        want = [f.step(m) for f, m in zip(singles, meas, strict=True)]
        got = batch.step(meas)
        for c in range(n):
            assert_identical(got[c], want[c], batch.filters[c], singles[c], f"step {k} cell {c}")
            shrunk += sum(t != singles[c].interval for h in singles[c].sigma_intervals for t in h)
    assert shrunk >= 5  # the rescue was exercised


def test_failed_sigma_point_steps_are_retried_together_in_one_more_batched_call(model):
    """Sigma points that start inside the domain but whose step leaves it (8C from SOC 0.3,
    a 3C charge from 0.95): each shrinks its side and is stepped again, the two cells'
    points in one second batched call, with the single filters' intervals and results."""
    cases = [(0.3, 8.0), (0.95, -3.0), (0.6, 1.0)]
    kw = {"soc_std0": 0.2}
    batch = BatchUKF(model, 3, initial_state=[model.initial_state(soc=g) for g, _ in cases],
                     **kw)  # fmt: skip
    singles = [UKF(model, initial_state=model.initial_state(soc=g), **kw) for g, _ in cases]
    calls = []
    step = batch.stepper.step_cells
    batch.stepper.step_cells = lambda *a: calls.append(len(a[0])) or step(*a)
    currents = [c * model.one_c for _, c in cases]
    batch.predict(currents)
    for f, c in zip(singles, currents, strict=True):
        f.predict(c)
    assert calls == [27, 2]
    for c in range(3):
        assert batch.filters[c].sigma_intervals == singles[c].sigma_intervals
        np.testing.assert_array_equal(batch.filters[c]._P, singles[c]._P)
    h = singles[0].interval
    assert 0.0 < min(singles[0].sigma_intervals[0]) < 0.6 * h  # shrunk twice or more
    assert 0.0 < min(singles[1].sigma_intervals[0]) < 0.6 * h
    meas = [Measurement(float(f._y_pred[0]) + 0.01, c, 298.15)
            for f, c in zip(singles, currents, strict=True)]  # fmt: skip
    got = batch.update(meas)
    want = [f.update(m) for f, m in zip(singles, meas, strict=True)]
    for c in range(3):
        assert_identical(got[c], want[c], batch.filters[c], singles[c], f"cell {c}")


def test_a_failing_ukf_cell_fails_as_the_single_filter_and_the_others_go_on(model):
    s = model.initial_state(soc=0.2)
    singles = [UKF(model, initial_state=s) for _ in range(3)]
    batch = BatchUKF(model, 3, initial_state=s)
    before = batch.estimates
    # cell 0: 5000 A/m^2 (75C) leaves the domain; cell 2: a -20000 A/m^2 charge defeats Newton
    meas = [Measurement(3.5, 5000.0, 298.15), Measurement(3.6, 67.0, 298.15),
            Measurement(3.5, -20000.0, 298.15)]  # fmt: skip
    with pytest.raises(ModelDomainError) as e0:
        singles[0].step(meas[0])
    with pytest.raises(SolverError):
        singles[2].step(meas[2])
    want = singles[1].step(meas[1])
    got = batch.step(meas)
    assert got[0] is None and got[2] is None
    assert isinstance(batch.errors[0], ModelDomainError)
    assert isinstance(batch.errors[2], SolverError)
    assert str(batch.errors[0]) == str(e0.value)
    assert batch.failed.tolist() == [True, False, True]
    assert_identical(got[1], want, batch.filters[1], singles[1], "the cell that stepped")
    for c in (0, 2):  # the failed cells keep their estimate, as the single filter does
        assert batch.estimates[c] is before[c]
        np.testing.assert_array_equal(batch.filters[c]._state.x, singles[c]._state.x)
        np.testing.assert_array_equal(batch.filters[c]._probe, singles[c]._probe)
    with pytest.raises(ModelDomainError):
        batch.raise_first()
    ok = [Measurement(3.6, 67.0, 298.15)] * 3  # they go on from the estimate they kept
    got = batch.step(ok)
    want = [f.step(m) for f, m in zip(singles, ok, strict=True)]
    assert not batch.failed.any()
    for c in range(3):
        assert_identical(got[c], want[c], batch.filters[c], singles[c], f"after, cell {c}")


@pytest.mark.parametrize(
    "options",
    [
        {"n_directions": 0, "interval": 1.0, "soc_std0": 0.1},
        {
            "n_directions": 3,
            "interval": 2.5,
            "model_error_std": {"eta_sr": 2e-3, "soc": 0.01},
            "process_soc_std": 1e-4,
            "process_rel_std": 3e-5,
            "max_iterations": 2,
            "iterate_tol": 0.1,
            "ce_rel_std0": 0.02,
            "particle_rel_std0": 1e-3,
            "temperature_std0": 2.0,
        },  # fmt: skip
    ],
    ids=["n0-h1", "n3-all"],
)
def test_batch_ukf_options_substeps_reset_and_start_equal_single(model, options):
    """Every option of the single UKF; predictions in sub-steps (two in a row), a reset of
    one cell, start() on a guess, per-cell sensors, a long (error-controlled) step."""
    g = model.initial_state(soc=0.45)
    sensors = [Sensor(), Sensor(sigma_v=3e-3), Sensor()]
    batch = BatchUKF(model, 3, initial_state=g, sensor=sensors, **options)
    singles = [UKF(model, initial_state=g, sensor=s, **options) for s in sensors]
    data = pulses(model, 7, 3, seed=4)
    for k, (meas, _) in enumerate(data):
        dt = 70.0 if k == 0 else 0.5  # 70 s at rest: past long_step_above, a long step
        for _ in range(2):
            batch.predict([m.current for m in meas], dt)
            for c, (f, m) in enumerate(zip(singles, meas, strict=True)):
                try:
                    f.predict(m.current, dt)
                except Exception as err:  # noqa: BLE001 - the batch must report the same
                    assert type(batch.errors[c]) is type(err), (k, c)
                    assert str(batch.errors[c]) == str(err)
                else:
                    assert batch.errors[c] is None, (k, c, batch.errors[c])
        got = batch.update(meas)
        want = [f.update(m) for f, m in zip(singles, meas, strict=True)]
        for c in range(3):
            assert_identical(got[c], want[c], batch.filters[c], singles[c], f"step {k} cell {c}")
        if k == 5:  # cells 1 and 2 start afresh: a new guess, and the construction's one
            batch.reset([1])
            batch.reset([2], initial_state=[model.initial_state(soc=0.7)])
            singles[1] = UKF(model, initial_state=g, sensor=sensors[1], **options)
            singles[2] = UKF(model, initial_state=model.initial_state(soc=0.7),
                             sensor=sensors[2], **options)  # fmt: skip
            got = batch.start([data[k][0][1], data[k][0][2]], cells=[1, 2])
            want = [singles[1].update(data[k][0][1]), singles[2].update(data[k][0][2])]
            for a, b, c in zip(got, want, (1, 2), strict=True):
                assert_identical(a, b, batch.filters[c], singles[c], "start")
    assert batch.filters[0].n_directions == options["n_directions"]
    copy = batch.fresh_copy()
    assert type(copy) is BatchUKF and copy.options == batch.options
    assert copy.sensors == batch.sensors and not copy.filters[0]._sig


@pytest.mark.slow
def test_batch_ukf_thermal_equals_single():
    """With the lumped thermal model the filters also measure the temperature."""
    m = DFN("paper", thermal=True)
    sensor = Sensor()
    rng = np.random.default_rng(0)
    guesses = [m.initial_state(soc=0.45), m.initial_state(soc=0.6)]
    batch = BatchUKF(m, 2, initial_state=guesses)
    singles = [UKF(m, initial_state=g) for g in guesses]
    truth = m.initial_state(soc=0.55)
    for k in range(8):
        truth, o = m.step(truth, 1.5 * m.one_c, 1.0)
        meas = [sensor.measure(o, rng) for _ in range(2)]
        got = batch.step(meas)
        want = [f.step(x) for f, x in zip(singles, meas, strict=True)]
        for c in range(2):
            assert_identical(got[c], want[c], batch.filters[c], singles[c], f"step {k} cell {c}")
    assert singles[0]._y_names == ("voltage", "temperature")


def test_batch_ukf_bad_input(model):
    with pytest.raises(ValueError, match="n_directions"):
        BatchUKF(model, 2, n_directions=-1)
    with pytest.raises(ValueError, match="interval"):
        BatchUKF(model, 2, interval=0.0)
    with pytest.raises(ValueError, match="n_cells"):
        BatchUKF(model, 0)
    with pytest.raises(TypeError, match="model"):
        BatchUKF("paper", 2)
    with pytest.raises(ValueError, match="sensor"):
        BatchUKF(model, 2, sensor=[Sensor()])
    b = BatchUKF(model, 2)
    with pytest.raises(ValueError, match="predict before"):
        b.predict(67.0)
    with pytest.raises(ValueError, match="measurements"):
        b.step([Measurement(3.9, 67.0, 298.15)])
    assert "n_directions=2" in repr(b) and isinstance(b, BatchEKF)


# ---------------------------------------------------------------- the governed vector env
def compare_governed_ukf(batch, single, estimator, single_estimator, n, steps, backoff):
    """The native governed env with a UKF-family ``estimator`` against a SyncVectorEnv of
    ``GovernorWrapper(env, single, estimator=single_estimator)``: everything equal."""
    kw = {**FAST, "sensor": Sensor()}
    nat = GovernedVectorEnv(gym.make_vec(ENV_ID, num_envs=n, **kw), batch,
                            estimator=estimator, backoff=backoff)  # fmt: skip
    assert isinstance(nat.estimator, BatchUKF)

    def make():
        return GovernorWrapper(gym.make(ENV_ID, **kw), single, estimator=single_estimator,
                               backoff=backoff)  # fmt: skip

    syn = gym.vector.SyncVectorEnv([make] * n)
    o1, i1 = nat.reset(seed=3)
    o2, i2 = syn.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "reset info")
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
        for i in range(n):  # the governor saw the estimates, each cell its own back-off
            est = nat.estimator.estimates[i]
            assert r1[4]["soc_estimate"][i] == est.soc
            want = syn.envs[i].estimator.estimate
            np.testing.assert_array_equal(est.covariance, want.covariance)
    assert ends >= 1  # an autoreset (a fresh filter from the reset reading) was compared
    mask = np.zeros(n, dtype=bool)
    mask[0] = True
    o1, i1 = nat.reset(seed=11, options={"reset_mask": mask})
    o2, i2 = syn.reset(seed=11, options={"reset_mask": mask})
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "masked reset info")
    return betas


def test_governed_vector_env_with_ukf_equals_sync_of_wrapped_envs():
    betas = compare_governed_ukf(BatchMRG, MRG, UKF, UKF, n=2, steps=12, backoff=1.645)
    assert min(betas) < 1.0  # the backed-off governor was active


@pytest.mark.slow
@pytest.mark.parametrize(
    ("batch", "estimator", "single_estimator", "backoff"),
    [
        (
            BatchMRG,
            functools.partial(UKF, n_directions=1, soc_std0=0.05),
            functools.partial(UKF, n_directions=1, soc_std0=0.05),
            0.0,
        ),
        (
            BatchMRG,
            functools.partial(BatchUKF, interval=1.5),
            functools.partial(UKF, interval=1.5),
            2.326,
        ),
        (BatchLMRG, BatchUKF, UKF, 1.645),
    ],  # fmt: skip
    ids=["partial-ukf-k0", "partial-batchukf", "lmrg"],
)
def test_governed_vector_env_with_ukf_equals_sync_long(batch, estimator, single_estimator,
                                                       backoff):  # fmt: skip
    from governors import LMRG

    single = LMRG if batch is BatchLMRG else MRG
    compare_governed_ukf(batch, single, estimator, single_estimator, n=3, steps=30,
                         backoff=backoff)  # fmt: skip


def test_governed_vector_env_ukf_arguments():
    kw = {**FAST, "sensor": Sensor()}
    venv = gym.make_vec(ENV_ID, num_envs=2, **kw)
    with pytest.raises(ValueError, match="cells"):
        GovernedVectorEnv(venv, BatchMRG, estimator=BatchUKF(DFN("paper"), 3))
    other = DFN("paper", mesh=(8, 5, 8))
    with pytest.raises(ValueError, match="model"):
        GovernedVectorEnv(venv, BatchMRG, estimator=BatchUKF(other, 2))
    with pytest.raises(TypeError, match="keywords only"):
        GovernedVectorEnv(venv, BatchMRG, estimator=functools.partial(UKF, DFN("paper")))
    with pytest.raises(ValueError, match="n_directions"):
        GovernedVectorEnv(venv, BatchMRG, estimator=functools.partial(UKF, n_directions=-2))
    tmpl = BatchUKF(DFN("paper"), 2, n_directions=1, sensor=[Sensor(), Sensor(sigma_v=1e-3)])
    env = GovernedVectorEnv(venv, BatchMRG, estimator=tmpl)
    assert env.estimator is not tmpl and env.estimator.sensors == tmpl.sensors
    assert env.estimator.options == tmpl.options and not env._reuse
    env = GovernedVectorEnv(venv, BatchMRG, estimator=functools.partial(UKF, interval=1.2))
    assert isinstance(env.estimator, BatchUKF) and env.estimator.options["interval"] == 1.2
    assert env.estimator.sensors[0] is venv.unwrapped.envs[0].sensor


# ---------------------------------------------------------------- training (--vec native)
@pytest.mark.slow
def test_native_sb3_vec_env_with_ukf_equals_dummy_vec_env():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents import hyperparams as H
    from agents.envs import env_factory
    from agents.train import GovernedSB3VecEnv, native_vec_env

    gk = H.GOVERNOR_DEFAULTS["mrg"]
    kw = dict(env_id=ENV_ID, env_kwargs=SENSOR_ENV, governor="mrg", estimator="ukf",
              estimator_kwargs={"n_directions": 1}, backoff=2.0)  # fmt: skip
    native = native_vec_env(n_envs=2, governor_kwargs=gk, **kw)
    assert isinstance(native, GovernedSB3VecEnv)
    assert isinstance(native.feedback.estimator, BatchUKF)
    assert native.feedback.estimator.options["n_directions"] == 1
    dummy = DummyVecEnv([env_factory(rank=i, governor_kwargs=gk, **kw) for i in range(2)])
    native.seed(5)
    dummy.seed(5)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(10):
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


def test_training_native_with_ukf(tmp_path):
    """``--vec native --estimator ukf`` trains (a tiny run)."""
    from agents.train import main as train_main

    cfg = train_main(
        [
            "--algo", "ppo", "--governor", "mrg", "--estimator", "ukf", "--backoff", "1.645",
            "--vec", "native", "--n-envs", "2", "--timesteps", "16", "--seed", "0", "--smoke",
            "--hyperparams", json.dumps({"n_steps": 8, "batch_size": 8, "n_epochs": 1}),
            "--env-kwargs", json.dumps(SENSOR_ENV), "--eval-freq", "0",
            "--checkpoint-freq", "0", "--no-progress-bar", "--no-tensorboard",
            "--out", str(tmp_path / "run"),
        ]
    )  # fmt: skip
    assert cfg["vec"] == "native" and cfg["estimator"] == "ukf"
    assert cfg["timesteps_done"] >= 16 and (tmp_path / "run" / "model.zip").exists()
    assert "--estimator ukf" in cfg["command"]
