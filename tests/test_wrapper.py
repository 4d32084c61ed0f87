"""GovernorWrapper composes like any Gymnasium wrapper (issue 10, item 2.3).

The stack under test, outermost first: ``GovernorWrapper`` -> ``RecordEpisodeStatistics`` ->
``TransformReward`` -> ``gym.make("battery_env/FastCharge-v0", dt=10)`` (whose own
``TimeLimit``, order enforcing and passive checker sit inside). The env holds each action for
10 s in 10 model steps of 1 s; the governor predicts those 1 s steps over the 10 s period, so
its prediction is the env's transition: no warning, and the period it simulated is handed to
the env instead of being simulated again.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import battery_env  # noqa: F401  (registers the environments)
from governors import LMRG, MRG, GovernorWrapper

pytestmark = pytest.mark.filterwarnings("error")  # any warning fails these tests

DT, SUBSTEPS = 10.0, 10
EPISODE_STEPS = 12  # TimeLimit from gym.make: 12 periods = 120 s per episode


def counted(cls, counts: dict):
    """``cls`` whose calls record their result and the model steps taken inside them."""

    class Counted(cls):
        def __call__(self, state, i_ref):
            before = counts["total"]
            res = super().__call__(state, i_ref)
            counts["in_governor"] += counts["total"] - before
            counts["results"].append(res)
            return res

    return Counted


def make_stack(kind: str, seed: int):
    """The stack of the module docstring, with counters on the reward, the model steps
    (the env and the governor share one model object) and the governor's calls."""
    env = gym.make("battery_env/FastCharge-v0", dt=DT, max_episode_steps=EPISODE_STEPS)
    base = env.unwrapped
    assert base.substeps == SUBSTEPS
    seen_rewards = []

    def reward_fn(r):
        seen_rewards.append(r)
        return 0.5 * r - 1.0

    counts = {"total": 0, "in_governor": 0, "results": []}
    step = base.model.step

    def counted_step(*args, **kwargs):
        counts["total"] += 1
        return step(*args, **kwargs)

    base.model.step = counted_step  # an instance attribute: only this model is counted
    env = gym.wrappers.RecordEpisodeStatistics(gym.wrappers.TransformReward(env, reward_fn))
    cls = counted(MRG if kind == "mrg" else LMRG, counts)
    governor = cls(base.model, base.constraints, horizon=DT, dt=DT / SUBSTEPS)
    wrapped = GovernorWrapper(env, governor)
    wrapped.action_space.seed(seed)
    return wrapped, base, env, seen_rewards, counts


@pytest.mark.parametrize("policy", ["random", "aggressive"])
@pytest.mark.parametrize("kind", ["mrg", "lmrg"])
def test_wrapper_composes_with_user_wrappers(kind, policy):
    env, base, stats, seen_rewards, counts = make_stack(kind, seed=3)
    hard = [c.name for c in base.constraints if c.hard]
    n_episodes, n_steps = 2, 0
    returns, lengths = [], []
    for episode in range(n_episodes):
        env.reset(seed=100 + episode)
        ret, length, done = 0.0, 0, False
        while not done:
            action = (
                env.action_space.sample()
                if policy == "random"
                else np.array([1.0], dtype=np.float32)  # the largest charging current
            )
            before = counts["total"] - counts["in_governor"]
            start = base.state
            obs, reward, terminated, truncated, info = env.step(action)
            n_steps += 1
            length += 1
            ret += reward
            done = terminated or truncated
            res = counts["results"][-1]
            # every step went through the reward wrapper: the policy sees its reward
            assert reward == 0.5 * seen_rewards[-1] - 1.0
            assert len(seen_rewards) == n_steps
            assert info["i_applied"] == res.current
            env_steps = counts["total"] - counts["in_governor"] - before
            if kind == "mrg":
                assert not info["violation"], (episode, length, info["margins"])
                assert min(info["margins"][n] for n in hard) >= 0.0
                # the governor simulated the whole period and the env reused it
                assert len(res.steps) >= SUBSTEPS and env_steps == 0
                assert base.state is res.steps[SUBSTEPS - 1][0]
                assert base.state.time == pytest.approx(start.time + DT)
                assert info["current"] == res.current  # offered: applied exactly
            else:  # the LMRG simulates nothing: the env steps its model once per sub-step
                assert res.steps == () and env_steps == SUBSTEPS
                # the governed action is float32: the current within its round-off
                assert info["current"] == pytest.approx(res.current, rel=1e-6, abs=1e-6)
        returns.append(ret)
        lengths.append(length)
        assert truncated and length == EPISODE_STEPS  # TimeLimit inside the stack truncated
        assert info["episode"]["l"] == length
        assert info["episode"]["r"] == pytest.approx(ret, rel=1e-6)
    # RecordEpisodeStatistics recorded every episode
    assert list(stats.length_queue) == lengths
    np.testing.assert_allclose(list(stats.return_queue), returns, rtol=1e-6)
    if kind == "mrg" and policy == "aggressive":
        assert min(r.beta for r in counts["results"]) < 1.0  # the governor acted


def test_reused_steps_are_the_env_transition():
    """The period the governor simulated, which the env took, is bit for bit what the env's
    model gives from the same state at the same current in the env's own sub-steps."""
    env = gym.make("battery_env/FastCharge-v0", dt=DT)
    base = env.unwrapped
    gov = MRG(base.model, base.constraints, horizon=DT, dt=DT / SUBSTEPS)
    env = GovernorWrapper(env, gov)
    assert env._reuse
    env.reset(seed=7)
    for _ in range(8):
        start = base.state
        _, _, _, _, info = env.step(np.array([1.0], np.float32))
        s = start
        for _ in range(SUBSTEPS):
            s, out = base.model.step(s, info["current"], DT / SUBSTEPS)
        np.testing.assert_array_equal(s.x, base.state.x)
        np.testing.assert_array_equal(s.z, base.state.z)
        assert out.voltage == info["voltage"]
    assert info["beta"] < 1.0  # the governor was active on the way


def test_a_wrapper_that_changes_the_action_is_detected():
    class Halve(gym.Wrapper):
        def step(self, action):
            return self.env.step(0.5 * (np.asarray(action) + 1.0) - 1.0)

    env = gym.make("battery_env/FastCharge-v0", dt=DT)
    base = env.unwrapped
    gov = MRG(base.model, base.constraints, horizon=DT, dt=DT / SUBSTEPS)
    env = GovernorWrapper(Halve(env), gov)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="changed the action"):
        env.step(np.array([1.0], dtype=np.float32))


@pytest.mark.parametrize("kind", ["mrg", "lmrg"])
def test_agents_shield_needs_no_silenced_warning(kind):
    """agents.envs.make_env's shield (1 s sub-steps over the 10 s period) warns nothing."""
    from agents.envs import make_env

    env = make_env("battery_env/FastCharge-v0", {"dt": DT}, governor=kind)
    gov = env.env.governor
    assert (gov.dt, gov.horizon) == (DT / SUBSTEPS, DT)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert 0.0 <= info["beta"] <= 1.0
