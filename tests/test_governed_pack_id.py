"""The governed pack as a registered id (battery_env/GovernedPack-v0, governors.pack_env).

``gym.make`` of the id must be ``GovernedPackEnv`` of the pack with the named governor (bit
for bit), ``gym.make_vec`` its native vector env (bit for bit a SyncVectorEnv of the id),
with ``governor_kwargs`` passed on and bad governors named in the error.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from test_pack_governors import SPREAD

import battery_env  # noqa: F401  (registers the ids)
from battery_env.envs import (
    GOVERNED_PACK_ENV_IDS,
    GOVERNED_PACK_VECTOR_ENTRY_POINTS,
    PACK_ENV_IDS,
    PackEnv,
)
from governors import BatchPackLMRG, GovernedPackVectorEnv, PackLMRG
from governors.batch import GovernedPackEnv, PackMRG
from governors.batch_pack import BatchPackMRG

ID = "battery_env/GovernedPack-v0"
KW = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "c_rate_range": (-10.0, 10.0)}


def _wrapper(env: gym.Env, cls: type) -> gym.Env:
    while not isinstance(env, cls):
        env = env.env
    return env


def test_governed_pack_id_is_registered_with_a_vector_entry_point():
    for env_id, entry in GOVERNED_PACK_ENV_IDS.items():
        spec = gym.spec(env_id)
        assert spec.entry_point == entry and spec.max_episode_steps == 3600
        assert spec.vector_entry_point == GOVERNED_PACK_VECTOR_ENTRY_POINTS[env_id]
        assert env_id not in PACK_ENV_IDS  # the Ray recipes govern those ids themselves


@pytest.mark.parametrize("governor", ["mrg", "lmrg"])
def test_make_is_the_governed_pack_bit_for_bit(governor):
    env = gym.make(ID, governor=governor, **KW)
    assert isinstance(env.unwrapped, PackEnv)
    gov = _wrapper(env, GovernedPackEnv).governor
    assert isinstance(gov, PackMRG if governor == "mrg" else PackLMRG)
    assert env.spec.kwargs["governor"] == governor
    ref = GovernedPackEnv(gym.make("battery_env/Pack-v0", **KW), governor)
    o1, _ = env.reset(seed=2)
    o2, _ = ref.reset(seed=2)
    np.testing.assert_array_equal(o1, o2)
    betas = []
    for a in (-1.0, -0.6, 0.3):
        r1 = env.step(np.array([a], np.float32))
        r2 = ref.step(np.array([a], np.float32))
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1:4] == r2[1:4]
        for key in ("beta", "i_applied", "limiting", "limiting_cell", "n_forward_sims"):
            assert r1[4][key] == r2[4][key], key
        betas.append(r1[4]["beta"])
    assert betas[0] < 1.0 and betas[-1] == 1.0  # the 10C charge is cut, 3C discharge not


def test_governor_kwargs_and_the_time_limit_reach_the_governed_env():
    env = gym.make(ID, governor="lmrg", governor_kwargs={"horizon": 2.0, "relinearize": None},
                   max_episode_steps=2, n_parallel=2)  # fmt: skip
    gov = _wrapper(env, GovernedPackEnv).governor
    assert gov.horizon == 2.0 and gov.relinearize is None
    env.reset(seed=0)
    a = np.array([-0.5], np.float32)
    assert not env.step(a)[3]
    assert env.step(a)[3]  # gym.make's TimeLimit counts the governed steps


def test_make_vec_is_the_native_governed_vector_env_and_equals_sync():
    n = 2
    nat = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point",
                       governor="lmrg", **KW)  # fmt: skip
    assert isinstance(nat, GovernedPackVectorEnv) and isinstance(nat.governor, BatchPackLMRG)
    syn = SyncVectorEnv([lambda: gym.make(ID, governor="lmrg", **KW)] * n,
                        autoreset_mode=AutoresetMode.NEXT_STEP)  # fmt: skip
    o1, _ = nat.reset(seed=5)
    o2, _ = syn.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-1, 0.5, (n, 1)).astype(np.float32)
        r1, r2 = nat.step(a), syn.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(r1[4]["beta"], r2[4]["beta"])
        np.testing.assert_array_equal(r1[4]["limiting_cell"], r2[4]["limiting_cell"])
    mrg = gym.make_vec(ID, num_envs=1, vectorization_mode="vector_entry_point", n_parallel=2)
    assert isinstance(mrg.governor, BatchPackMRG)  # the default governor, as gym.make's


def test_bad_governor_arguments_are_named():
    with pytest.raises(ValueError, match="governor"):
        gym.make(ID, governor="pid")
    with pytest.raises(TypeError, match="governor"):
        gym.make(ID, governor=PackMRG)
    with pytest.raises(TypeError, match="governor_kwargs"):
        gym.make(ID, governor="mrg", governor_kwargs=[("tol", 0.01)])
    with pytest.raises(ValueError, match="governor"):
        gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", governor="pid")
    with pytest.raises(TypeError, match="relinearize"):
        gym.make(ID, governor="lmrg", governor_kwargs={"relinearize": "often"})
