"""The BMS sensor in the environments: ``sensor=`` and ``observation="sensors"`` (issue 12)."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import battery_env
from battery_env import Measurement, Sensor
from battery_env.envs import ENV_IDS

IDS = sorted(ENV_IDS)
MEASURED = ("measured_voltage", "measured_current", "measured_temperature")
# a sensor with clearly visible errors and no quantisation, for the statistics
LOUD = Sensor(
    sigma_v=3e-3,
    sigma_i_rel=0.0,
    sigma_i_abs=0.5,
    current_offset=2.0,
    current_gain_error=0.02,
    sigma_t=0.5,
    v_step=0.0,
    i_step=0.0,
    t_step=0.0,
)


def rollout(env: gym.Env, actions, seed: int, options: dict | None = None) -> list:
    out = [env.reset(seed=seed, options=options)]
    for a in actions:
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            break
    return out


def actions_for(env: gym.Env, n: int, seed: int = 0) -> list[np.ndarray]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n)]


def infos(run: list) -> list[dict]:
    return [r[1] if len(r) == 2 else r[4] for r in run]


def true_part(info: dict) -> dict:
    """``info`` without the sensor's entries."""
    return {k: v for k, v in info.items() if k not in MEASURED}


# ---------------------------------------------------------------- checkers
@pytest.mark.parametrize("env_id", IDS)
def test_check_env_sensors_observation_no_warning(env_id):
    env = gym.make(env_id, observation="sensors", sensor=Sensor(sigma_v=1e-3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, observation="sensors")  # Sensor() defaults
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env.unwrapped, warn=True)
        env.reset(seed=1)
        for a in actions_for(env, 5):
            obs = env.step(a)[0]
            assert obs in env.observation_space


def test_sensors_observation_layout():
    u = gym.make("battery_env/FastCharge-v0", observation="sensors").unwrapped
    assert u.sensor == Sensor()  # the documented defaults when none is given
    assert u.observation_names == (
        "measured_voltage",
        "measured_current_c_rate",
        "measured_temperature_rise",
        "target_soc",
    )
    d = gym.make("battery_env/DriveCycle-v0", observation="sensors", reference_preview=2)
    assert d.unwrapped.observation_names[3:] == (
        "reference_c_rate",
        "reference_c_rate+1",
        "reference_c_rate+2",
    )
    assert d.observation_space.shape == (6,)
    c = gym.make("battery_env/Cell-v0", observation="sensors")
    assert c.observation_space.shape == (3,)
    for env in (u, d.unwrapped, c.unwrapped):
        assert not any("soc" in n and n != "target_soc" for n in env.observation_names)
    # the current bounds leave room for the sensor's error at full current (6 sigma)
    s = Sensor()
    i = u.max_current
    room = 0.002 * i + 0.1 + 6 * (0.005 * i + 0.05) + 0.01
    assert u.observation_space.low[1] == pytest.approx((-i - room) / u.one_c, rel=1e-6)
    assert u.observation_space.high[1] == pytest.approx(room / u.one_c, rel=1e-6)
    assert s.current_std(i) == pytest.approx(0.005 * i + 0.05)


# ---------------------------------------------------------------- observation = the reading
@pytest.mark.parametrize("env_id", IDS)
def test_observation_is_the_reading_in_info(env_id):
    env = gym.make(env_id, observation="sensors", sensor=LOUD)
    u = env.unwrapped
    steps = [env.reset(seed=4)] + [env.step(a) for a in actions_for(env, 20)]
    m = u.measurement  # the latest reading
    assert (m.voltage, m.current, m.temperature) == tuple(steps[-1][4][k] for k in MEASURED)
    for k, (obs, info) in enumerate((r[0], r[1] if len(r) == 2 else r[4]) for r in steps):
        assert isinstance(m, Measurement)
        assert obs[0] == np.float32(info["measured_voltage"])
        assert obs[1] == np.float32(info["measured_current"] / u.one_c)
        assert obs[2] == np.float32(info["measured_temperature"] - u.model.params.T_amb)
        assert obs[0] != np.float32(info["voltage"])  # the truth is not in the observation
        if env_id.endswith("FastCharge-v0"):
            assert obs[3] == np.float32(u.target_soc)
        if env_id.endswith("DriveCycle-v0"):
            assert obs[3] == np.float32(u.period_references[k] / u.one_c)
        assert obs.shape == (3 + int(not env_id.endswith("Cell-v0")),)


def test_same_readings_at_different_soc_give_the_same_observation():
    """Nothing but the reading (and the constant target) reaches the policy."""
    env = gym.make("battery_env/FastCharge-v0", observation="sensors").unwrapped
    env.reset(seed=0, options={"soc": 0.3})
    m = Measurement(3.8, -67.0, 300.0)
    d_lo = env.last_outputs.as_dict()
    d_hi = env.model.outputs(env.model.initial_state(soc=0.6)).as_dict()
    assert d_hi["soc"] - d_lo["soc"] == pytest.approx(0.3)
    o_lo = env._observation(d_lo, env.state, m)
    o_hi = env._observation(d_hi, env.state, m)
    assert np.array_equal(o_lo, o_hi)
    assert np.allclose(o_lo, [3.8, -1.0, 300.0 - 298.15, 0.8])


# ---------------------------------------------------------------- determinism, independence
@pytest.mark.parametrize("env_id", IDS)
def test_seeded_determinism_with_sensor(env_id):
    a = gym.make(env_id, observation="sensors")
    b = gym.make(env_id, observation="sensors")
    acts = actions_for(a, 30, seed=3)
    ra, rb = rollout(a, acts, seed=7), rollout(b, acts, seed=7)
    assert data_equivalence(ra, rb, exact=True)
    # reset without a seed continues both generators identically
    assert data_equivalence(a.reset(), b.reset(), exact=True)
    # another seed, other noise
    rc = rollout(b, acts[:3], seed=8, options={"soc": 0.3})
    rd = rollout(a, acts[:3], seed=9, options={"soc": 0.3})
    assert infos(rc)[1]["voltage"] == infos(rd)[1]["voltage"]
    assert [i["measured_voltage"] for i in infos(rc)] != [i["measured_voltage"] for i in infos(rd)]


@pytest.mark.parametrize("env_id", IDS)
def test_sensor_changes_neither_physics_nor_other_draws(env_id):
    """Same seed, same actions, with and without a sensor: the same truth, the same starts."""
    kw = {"cycle": ["us06", "udds", "hwfet"], "repeats": 1} if "Drive" in env_id else {}
    plain = gym.make(env_id, **kw)
    sensed = gym.make(env_id, sensor=LOUD, **kw)
    acts = actions_for(plain, 25, seed=1)
    for seed in (11, 12, 13):
        rp, rs = rollout(plain, acts, seed), rollout(sensed, acts, seed)
        assert len(rp) == len(rs)
        for p, s in zip(rp, rs, strict=True):
            # "measured" observation: noise-free, unchanged by the sensor
            assert np.array_equal(p[0], s[0])
            ip, is_ = (p[1], s[1]) if len(p) == 2 else (p[4], s[4])
            assert not set(MEASURED) & set(ip)  # no sensor, no readings
            assert set(MEASURED) <= set(is_)
            assert data_equivalence(ip, true_part(is_), exact=True)
        # the same draw of the env's own generator afterwards
        assert plain.unwrapped.np_random.random() == sensed.unwrapped.np_random.random()
    assert plain.unwrapped.measurement is None


def test_readings_follow_a_replaced_generator():
    a = gym.make("battery_env/Cell-v0", sensor=LOUD).unwrapped
    b = gym.make("battery_env/Cell-v0", sensor=LOUD).unwrapped
    a.reset(seed=5)
    b.reset(seed=6)
    a.np_random = np.random.default_rng(42)
    b.np_random = np.random.default_rng(42)
    ia = a.step(np.zeros(1, np.float32))[4]
    ib = b.step(np.zeros(1, np.float32))[4]
    assert ia["voltage"] != ib["voltage"]  # other starts, the same noise draws
    for k in ("voltage", "current", "temperature"):
        assert ia[f"measured_{k}"] - ia[k] == pytest.approx(ib[f"measured_{k}"] - ib[k], abs=1e-12)
    a.reset(seed=5)
    b.reset(seed=5)  # reseeding derives the sensor's generator again
    assert a.measurement == b.measurement


# ---------------------------------------------------------------- noise statistics
def test_noise_statistics_over_seeded_runs():
    env = gym.make("battery_env/Cell-v0", sensor=LOUD, c_rate_range=(-1.0, 1.0))
    u = env.unwrapped
    dv, di, i_true, dt_ = [], [], [], []
    for seed in range(4):
        run = rollout(env, actions_for(env, 150, seed=seed), seed, options={"soc": 0.5})
        for info in infos(run):
            dv.append(info["measured_voltage"] - info["voltage"])
            di.append(info["measured_current"])
            i_true.append(info["current"])
            dt_.append(info["measured_temperature"] - info["temperature"])
    dv, di, i_true, dt_ = map(np.asarray, (dv, di, i_true, dt_))
    n = dv.size
    assert n == 604
    assert np.std(dv) == pytest.approx(3e-3, rel=0.1)
    assert abs(np.mean(dv)) < 4 * 3e-3 / np.sqrt(n)
    assert np.std(dt_) == pytest.approx(0.5, rel=0.1)
    # offset and gain: I_m = 1.02 I + 2.0 + noise(0.5)
    gain, offset = np.polyfit(i_true, di, 1)
    assert gain == pytest.approx(1.02, abs=2e-3)
    assert offset == pytest.approx(2.0, abs=0.1)
    assert np.std(di - (gain * i_true + offset)) == pytest.approx(0.5, rel=0.1)
    assert np.ptp(i_true) > u.one_c  # the run covers charge and discharge


def test_quantisation_of_the_readings():
    s = Sensor(v_step=0.01, i_step=0.5, t_step=1.0)
    env = gym.make("battery_env/FastCharge-v0", observation="sensors", sensor=s)
    for info in infos(rollout(env, actions_for(env, 10), seed=0)):
        for key, step in zip(MEASURED, (0.01, 0.5, 1.0), strict=True):
            q = info[key] / step
            assert q == pytest.approx(round(q), abs=1e-6)


# ---------------------------------------------------------------- pickling, bad arguments
@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip_with_sensor(env_id):
    env = gym.make(env_id, observation="sensors", sensor=LOUD)
    env.reset(seed=2)
    for a in actions_for(env, 5, seed=1):
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.sensor == LOUD
    for a in actions_for(env, 10, seed=5):
        assert data_equivalence(env.step(a), clone.step(a), exact=True)
    assert data_equivalence(env.reset(), clone.reset(), exact=True)


@pytest.mark.parametrize("bad", ["noisy", {"sigma_v": 0.001}, 0.002, True, Sensor])
def test_bad_sensor_argument_names_sensor(bad):
    with pytest.raises(TypeError, match="sensor"):
        battery_env.FastChargeEnv(sensor=bad)
    with pytest.raises(ValueError, match="sensor"):  # ArgumentTypeError is both
        gym.make("battery_env/DriveCycle-v0", observation="sensors", sensor=bad)


def test_bad_observation_mode_lists_sensors():
    with pytest.raises(ValueError, match="observation.*sensors"):
        battery_env.CellEnv(observation="sensor")


def test_observe_in_sensors_mode_is_noise_free_and_draws_nothing():
    env = gym.make("battery_env/FastCharge-v0", observation="sensors").unwrapped
    env.reset(seed=3)
    s, out = env.model.step(env.state, -67.0, 1.0)
    state_before = env._sensor_rng.bit_generator.state
    obs = env.observe(s, out)
    assert env._sensor_rng.bit_generator.state == state_before
    assert obs[0] == np.float32(out.voltage)
    assert obs[1] == np.float32(-1.0)
