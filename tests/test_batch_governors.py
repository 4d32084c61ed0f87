"""Batched governors equal N single governors; the governed vector env equals a
SyncVectorEnv of GovernorWrapper environments."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from test_vector_envs import assert_same

import battery_env  # noqa: F401
from battery_env import DFN
from governors import LMRG, MRG, GovernorWrapper
from governors.batch import BatchLMRG, BatchMRG, GovernedVectorEnv


@pytest.fixture(scope="module")
def model():
    return DFN("paper")


def same_result(a, b):
    assert (a.beta, a.current, a.i_ref, a.limiting) == (b.beta, b.current, b.i_ref, b.limiting)
    assert (a.n_forward_sims, a.feasible) == (b.n_forward_sims, b.feasible)
    assert (a.current_limit, a.power_capacity) == (b.current_limit, b.power_capacity)
    assert len(a.steps) == len(b.steps)
    for (s1, o1), (s2, o2) in zip(a.steps, b.steps, strict=True):
        np.testing.assert_array_equal(s1.x, s2.x)
        np.testing.assert_array_equal(s1.z, s2.z)
        assert o1.as_dict() == o2.as_dict()


def cases(model):
    """States and references: inactive, active at several depths, zero, a violated start."""
    socs = [0.3, 0.5, 0.6, 0.7, 0.85, 0.5, 0.93]  # 0.93: theta_n above 0.9 at rest
    refs = [-67.0, -670.0, -1000.0, -400.0, -201.0, 0.0, -67.0]
    return [model.initial_state(soc=s) for s in socs], refs


@pytest.mark.parametrize("min_batch", [1, 2, 100], ids=["all-batched", "default", "all-single"])
def test_batch_mrg_equals_single_mrgs_over_calls(model, min_batch):
    states, refs = cases(model)
    n = len(states)
    batch = BatchMRG(model, n, min_batch=min_batch)
    singles = [MRG(model) for _ in range(n)]
    for _call in range(3):  # warm starts from the previous calls' brackets
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        for a, b in zip(got, want, strict=True):
            same_result(a, b)
        # at least one cell is limited by a constraint, one is not
        assert any(r.beta < 1.0 for r in got) and any(r.beta == 1.0 for r in got)
        assert not got[-1].feasible  # the violated start: the recovery path
        assert batch.n_rounds == max(r.n_forward_sims for r in got)
        assert len(batch.round_sizes) == batch.n_rounds and batch.round_sizes[0] == n
        assert batch.round_sizes[-1] == sum(r.n_forward_sims == batch.n_rounds for r in got)
        states = [r.steps[0][0] for r in got]  # apply each governed current for 1 s
    # a subset of cells keeps its own memory
    got = batch(states[1:3], refs[1:3], cells=[1, 2])
    want = [singles[i](states[i], refs[i]) for i in (1, 2)]
    for a, b in zip(got, want, strict=True):
        same_result(a, b)


def test_batch_mrg_failed_trials_equal_single_mrgs(model):
    """Trials on which the model fails (electrolyte depleted by a 30C discharge) are
    infeasible in the batch as in the single MRG; a cell can fall back to zero current."""
    states = [model.initial_state(soc=s) for s in (0.3, 0.16, 0.5)]
    refs = [2000.0, 2000.0, -670.0]
    assert MRG(model)._trial(states[0], refs[0], 1.0).model_error  # the path is exercised
    batch = BatchMRG(model, 3)
    singles = [MRG(model) for _ in range(3)]
    for _call in range(2):
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        for a, b in zip(got, want, strict=True):
            same_result(a, b)
        assert 0.0 < got[0].beta < 0.5 and got[1].beta == 0.0
        states = [r.steps[0][0] if r.steps else s for r, s in zip(got, states, strict=True)]


def test_batch_mrg_numpy_backend_equals_single_mrgs():
    """A model on the NumPy engine has no batched twin: each trial is the single MRG's."""
    model = DFN("paper", backend="numpy")
    states = [model.initial_state(soc=0.5), model.initial_state(soc=0.7)]
    refs = [-67.0, -670.0]
    got = BatchMRG(model, 2)(states, refs)
    want = [MRG(model)(s, r) for s, r in zip(states, refs, strict=True)]
    for a, b in zip(got, want, strict=True):
        same_result(a, b)
    assert got[0].beta == 1.0 and got[1].beta < 1.0


def test_batch_lmrg_equals_single_lmrgs(model):
    states, refs = cases(model)
    n = len(states)
    batch = BatchLMRG(model, n)
    singles = [LMRG(model) for _ in range(n)]
    for _ in range(2):
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        for a, b in zip(got, want, strict=True):
            same_result(a, b)
        assert any(r.beta < 1.0 for r in got)
        states = [model.step(s, r.current, 1.0)[0] for s, r in zip(states, got, strict=True)]


def test_batch_governor_bad_input(model):
    s = model.initial_state(soc=0.5)
    gov = BatchMRG(model, 2)
    with pytest.raises(ValueError, match="cells"):
        gov([s], [-67.0], cells=[2])
    with pytest.raises(ValueError, match="states"):
        gov([s], [-67.0])
    with pytest.raises(ValueError, match="i_ref"):
        gov([s, s], [-67.0, np.nan])
    with pytest.raises(ValueError, match="min_batch"):
        BatchMRG(model, 2, min_batch=0)
    other = DFN("paper", mesh=(8, 5, 8)).initial_state(soc=0.5)
    with pytest.raises(ValueError, match="state"):
        gov([s, other], [-67.0, -67.0])


@pytest.mark.parametrize(
    ("batch", "single"),
    [(BatchMRG, MRG), (functools.partial(BatchLMRG), LMRG)],
    ids=["mrg", "lmrg"],
)
def test_governed_vector_env_equals_sync_of_governor_wrappers(batch, single):
    n = 2
    # 10C asked from SOC 0.5: the plating margin limits it (beta ~ 0.7); short episodes
    kw = {"initial_soc": (0.5, 0.52), "target_soc": 0.53, "max_c_rate": 10.0}
    env_id = "battery_env/FastCharge-v0"
    nat = GovernedVectorEnv(gym.make_vec(env_id, num_envs=n, **kw), batch)
    syn = gym.vector.SyncVectorEnv([lambda: GovernorWrapper(gym.make(env_id, **kw), single)] * n)
    o1, i1 = nat.reset(seed=1)
    o2, i2 = syn.reset(seed=1)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    ends = 0
    steps = []
    for t in range(20):
        a = rng.uniform(0.6, 1.0, (n, 1)).astype(np.float32)
        r1, r2 = nat.step(a), syn.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}")
        assert_same(r1[4], r2[4], f"step {t} info")
        ends += int(r1[2].sum())
        if "beta" in r1[4]:
            steps.append(r1[4]["beta"][r1[4]["_beta"]].tolist())
    assert ends >= n
    betas = [b for r in steps for b in r]
    assert min(betas) < 1.0  # the governor was active
