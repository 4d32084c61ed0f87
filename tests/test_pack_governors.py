"""The batched pack governor and the governed native pack vector env, against single packs.

:class:`~governors.batch_pack.BatchPackMRG` must return, for every pack, what a single
:class:`~governors.batch.PackMRG` returns on the same state and reference (every field, bit
for bit), with one batched model call per round across packs; a pack whose trial fails is
infeasible alone. :class:`~governors.batch_pack.GovernedPackVectorEnv` must reproduce
Gymnasium's ``SyncVectorEnv`` of ``GovernedPackEnv(gym.make("battery_env/Pack-v0"))`` bit
for bit (observations, rewards, flags, info with the governor's entries), through
autoresets and failing packs.
"""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from test_vector_envs import assert_same

import battery_env  # noqa: F401  (registers the ids)
from battery_env import BatchDFN
from battery_env import constraints as C
from battery_env.envs.pack import PackEnv, run_requests
from governors import BatchPackMRG, GovernedPackVectorEnv
from governors.batch import GovernedPackEnv, PackMRG
from governors.batch_pack import pack_mrg_requests

ID = "battery_env/Pack-v0"
SPREAD = {"R_f_n": 0.1, "c_max_n": 0.03, "k_n": 0.2}
FIELDS = ("beta", "current", "i_ref", "limiting", "limiting_cell", "n_forward_sims", "feasible")


def _same_result(a, b, what: str) -> None:
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert type(x) is type(y) and x == y, f"{what} {f}: {x!r} != {y!r}"
        if isinstance(x, float):  # -0.0 (rest while charging) is not 0.0
            assert np.signbit(x) == np.signbit(y), f"{what} {f}: sign"


def make_pair(
    n: int,
    governor_kw: dict | None = None,
    reuse: bool = True,
    kinds: tuple = (BatchPackMRG, PackMRG),
    **kwargs,
):
    """A governed native pack vector env and a SyncVectorEnv of governed single packs
    (``kinds``: the batched and the single governor class)."""
    gkw = dict(governor_kw or {})
    batch, single = kinds
    venv = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    nat = GovernedPackVectorEnv(venv, partial(batch, **gkw), reuse=reuse)
    syn = SyncVectorEnv(
        [lambda: GovernedPackEnv(gym.make(ID, **kwargs), partial(single, **gkw))] * n,
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )
    return nat, syn


def run_governed(n, actions, seed=0, governor_kw=None, reuse=True, kinds=None, **kwargs):
    """Step both envs alike, compare every step bit for bit; the native env, the sync env
    and per step the native step's return and each pack's model calls."""
    linear = kinds is not None and kinds[0] is not BatchPackMRG
    nat, syn = make_pair(n, governor_kw, reuse, kinds or (BatchPackMRG, PackMRG), **kwargs)
    o1, i1 = nat.reset(seed=seed)
    o2, i2 = syn.reset(seed=seed)
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2, "reset info")
    out = []
    relin0 = 0
    for t, a in enumerate(actions):
        calls0 = [e.pack.n_model_calls for e in nat.unwrapped.envs]
        r1, r2 = nat.step(a), syn.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), r1, r2, strict=False):
            assert x.dtype == y.dtype, f"step {t} {name}"
            np.testing.assert_array_equal(x, y, err_msg=f"step {t} {name}")
        assert_same(r1[4], r2[4], f"step {t} info")
        # one batched call per round: as many as the busiest pack's model calls (those of
        # its period answered from its governor's trials are not made)
        asked = [e.pack.n_model_calls - c for e, c in zip(nat.unwrapped.envs, calls0, strict=True)]
        per_pack = (np.array(asked) - nat.n_reused).tolist()
        if linear:  # no trial horizons: one compiled prediction, and for the packs that
            # re-linearise one batched trial sub-step and a second prediction
            relin = int(nat.governor.n_relinearized.sum())
            assert not nat.n_reused.any()
            assert nat.governor.n_calls <= (3 if relin > relin0 else 1)
            relin0 = relin
        else:
            assert nat.governor.n_calls == max(per_pack)
        assert reuse or not nat.n_reused.any()
        out.append((r1, per_pack))
    return nat, syn, out


def test_batch_pack_mrg_equals_single_pack_mrgs():
    """Four packs in different states, one whose trials fail: every field as PackMRG's."""
    n = 4
    kw = {"n_series": 1, "n_parallel": 2, "spread": SPREAD, "c_rate_range": (-15.0, 15.0)}
    venv = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    venv.reset(seed=1)
    envs = venv.unwrapped.envs
    for k, soc in enumerate((0.5, 0.8, 0.97, 0.3)):
        envs[k].reset(seed=k, options={"soc": soc})
    gov = BatchPackMRG(venv, horizon=3.0)
    one_c = envs[0].one_c
    refs = [-4.0 * one_c, -8.0 * one_c, -15.0 * one_c, 2.0 * one_c]
    states = [e.state for e in envs]
    guesses = [e._split for e in envs]
    calls0 = [e.pack.n_model_calls for e in envs]
    res = gov(states, refs, guesses)
    per_pack = [e.pack.n_model_calls - c for e, c in zip(envs, calls0, strict=True)]
    assert gov.n_calls == max(per_pack) < sum(per_pack)  # one batched call per round
    for k in range(n):
        single = PackMRG(envs[k], horizon=3.0)(states[k], refs[k], guesses[k])
        _same_result(res[k], single, f"pack {k}")
    assert res[0].beta == 1.0 and res[3].beta == 1.0
    assert 0.0 < res[1].beta < 1.0 and res[1].limiting and 0 <= res[1].limiting_cell < 2
    # pack 2 at 97 % SOC and 15C charge: its first trial fails (a cell leaves the model
    # domain), infeasible for that pack alone; it starts beyond a limit, so nothing, not
    # even rest, is feasible: beta = 0 and the rest trial infeasible
    first = run_requests(gov.requests(2, states[2], refs[2], guesses[2]), envs[2].batch)
    _same_result(first, res[2], "pack 2 driven alone")
    from governors.batch_pack import _trial_requests

    ok, lim, _ = run_requests(
        _trial_requests(gov.governors[2], states[2], refs[2], guesses[2]), envs[2].batch
    )
    assert not ok and lim == "model_error"
    assert res[2].beta == 0.0 and not res[2].feasible and np.signbit(res[2].current)
    assert res[2].n_forward_sims == gov.governors[2].max_iter // 3 + 2  # bisection + rest
    # a subset, in another order
    sub = gov([states[3], states[1]], [refs[3], refs[1]], [guesses[3], guesses[1]], packs=[3, 1])
    _same_result(sub[0], res[3], "subset pack 3")
    _same_result(sub[1], res[1], "subset pack 1")


def test_pack_mrg_requests_is_pack_mrg():
    """The generator form of one pack's search, driven by its own batch, is PackMRG."""
    env = PackEnv(n_series=2, n_parallel=2, spread=SPREAD, c_rate_range=(-10.0, 10.0))
    env.reset(seed=0, options={"soc": 0.7})
    gov = PackMRG(env, horizon=2.0)
    for c in (-10.0, -3.0, 0.0, 5.0):
        i_ref = c * env.one_c
        a = run_requests(pack_mrg_requests(gov, env.state, i_ref, env._split), env.batch)
        _same_result(a, gov(env.state, i_ref, env._split), f"{c}C")


def test_governed_pack_vector_env_equals_sync_with_failures_and_autoreset():
    """Three governed 1s2p packs: one charged hard fails, the others run to their time limit
    and autoreset; every step equals the SyncVectorEnv of GovernedPackEnv."""
    n = 3
    kw = {
        "n_series": 1,
        "n_parallel": 2,
        "spread": SPREAD,
        "c_rate_range": (-15.0, 15.0),
        "initial_soc": (0.5, 0.9),
        "dt": 3.0,
        "time_limit_s": 9.0,
    }
    # a 1 s horizon over 3 s periods with voltage limits only: the period can fail
    gkw = {"horizon": 1.0, "constraints": C.voltage_only(0.5, 10.0)}
    acts = [np.array([[-1.0], [0.2], [-0.3]], np.float32)] * 6
    _, _, out = run_governed(n, acts, seed=0, governor_kw=gkw, **kw)
    infos = [r[4] for r, _ in out]
    terms = np.array([r[2] for r, _ in out])
    truncs = np.array([r[3] for r, _ in out])
    # pack 0 (15C charge) fails, twice: the second episode after its autoreset
    fails = [t for t in range(len(out)) if terms[t, 0]]
    assert len(fails) >= 2 and not terms[:, 1:].any()
    for t in fails:
        reason = infos[t]["termination_reason"][0]
        assert reason in ("model_domain", "solver_failure", "split_failure")
        err = infos[t]["model_error"]
        assert err["_type"].tolist() == [True, False, False] and err["type"][0] == reason
        cell = int(err["cell"][0])
        assert cell == -1 if reason == "split_failure" else cell in (0, 1)
        assert not infos[t + 1]["_beta"][0]  # the next step resets it, ungoverned
        assert infos[t + 1]["_beta"][1:].all()
    # packs 1 and 2 truncate after 9 s = 3 periods, then autoreset
    assert truncs[2, 1:].all() and not truncs[:2].any()
    assert infos[2]["termination_reason"][1:].tolist() == ["time_limit"] * 2
    assert not infos[3]["_beta"][1:].any() and infos[4]["_beta"][1:].all()
    for info in infos:
        b = info["beta"][info["_beta"]]
        assert ((b >= 0.0) & (b <= 1.0)).all()


@pytest.mark.parametrize("reuse", [True, False])
def test_governed_packs_keep_every_cell_feasible(reuse):
    """2s2p packs charged at up to 10C: the governed periods keep every cell's margins
    >= 0 (horizon = period), the references are cut, bit for bit as the sync env, with and
    without the period's model calls answered from the governor's trials."""
    n = 2
    kw = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "c_rate_range": (-10.0, 10.0)}
    kw["initial_soc"] = 0.6
    acts = [np.array([[-1.0], [-0.6]], np.float32)] * 3
    nat, _, out = run_governed(n, acts, 2, {"horizon": 2.0}, reuse, **kw)
    if reuse:  # horizon 2 s over 1 s periods: every period's calls were the trial's
        assert (nat.n_reused >= 2).all()  # at least the split's first call and its slope
    betas = np.array([r[4]["beta"] for r, _ in out])
    assert betas.min() < 1.0  # 10C charging is limited
    for r, _ in out:
        worst = min(float(np.min(v)) for v in r[4]["cell_margins"].values())
        assert worst >= 0.0
        assert not r[2].any()


def test_governed_pack_vector_env_truncates_at_max_episode_steps():
    venv = gym.make_vec(
        ID, num_envs=2, vectorization_mode="vector_entry_point", n_parallel=1,
        max_episode_steps=2,
    )  # fmt: skip
    env = GovernedPackVectorEnv(venv)
    env.reset(seed=0)
    a = np.full((2, 1), 0.1, np.float32)
    truncs = [env.step(a)[3].tolist() for _ in range(3)]
    assert truncs == [[False, False], [True, True], [False, False]]  # then autoreset
    # the single governed pack steps through gym.make's TimeLimit too
    single = GovernedPackEnv(gym.make(ID, n_parallel=1, max_episode_steps=2))
    single.reset(seed=0)
    assert [single.step(a[0])[3] for _ in range(2)] == [False, True]


def test_governed_pack_env_applies_the_governed_current_through_wrappers():
    inner = gym.make(ID, n_parallel=1, c_rate_range=(-10.0, 10.0))
    env = GovernedPackEnv(gym.wrappers.RecordEpisodeStatistics(inner))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.0], np.float32))  # 10C charge: cut
    assert info["beta"] < 1.0
    assert info["i_applied"] == info["beta"] * info["i_ref"]
    np.testing.assert_allclose(info["cell_current"], info["i_applied"], rtol=1e-9)  # in series
    assert env.unwrapped._pending_current is None
    # with power control the next step delivers the given pack power (clipped to the range)
    pw = gym.make(ID, n_parallel=2, control="power").unwrapped
    pw.reset(seed=0)
    pw.apply_next(-2000.0)
    info = pw.step(np.array([1.0], np.float32))[4]  # the action (full discharge) is ignored
    assert info["power"] == pytest.approx(-2000.0, rel=1e-9)
    with pytest.raises(ValueError, match="value"):
        pw.apply_next(np.nan)


def test_bad_governed_pack_vector_env_arguments():
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", n_parallel=1)
    with pytest.raises(TypeError, match="env"):
        GovernedPackVectorEnv(gym.make_vec("battery_env/Cell-v0", num_envs=2))
    with pytest.raises(TypeError, match="env"):
        BatchPackMRG(gym.make(ID, n_parallel=1))
    with pytest.raises(ValueError, match="wrapped"):
        GovernedPackVectorEnv(gym.wrappers.vector.RecordEpisodeStatistics(venv))
    other = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", n_parallel=1)
    with pytest.raises(ValueError, match="governor"):
        GovernedPackVectorEnv(venv, BatchPackMRG(other))
    with pytest.raises(ValueError, match="governor"):
        GovernedPackVectorEnv(venv, "pid")
    with pytest.raises(TypeError, match="governor"):
        GovernedPackVectorEnv(venv, 3)
    with pytest.raises(TypeError, match="governor"):
        GovernedPackVectorEnv(venv, lambda env: PackMRG(env.envs[0]))
    with pytest.raises(ValueError, match="horizon"):
        BatchPackMRG(venv, horizon=0.5)
    env = GovernedPackVectorEnv(venv)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 1), np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([[0.0], [np.nan]], np.float32))
    gov = env.governor
    s = [e.state for e in venv.unwrapped.envs]
    with pytest.raises(ValueError, match="packs"):
        gov(s, [1.0, 1.0], packs=[0, 0])
    with pytest.raises(ValueError, match="i_refs"):
        gov(s, [1.0])
    with pytest.raises(ValueError, match="i_ref"):
        gov(s, [1.0, np.inf])
    # a state of another pack's batch (an identical pack's states are interchangeable)
    foreign = BatchDFN("marquis2019", s[0].n_cells).initial_state(soc=0.5)
    with pytest.raises(ValueError, match="states"):
        gov([s[0], foreign], [1.0, 1.0])


@pytest.mark.slow
def test_governed_pack_vector_env_equals_sync_long():
    """Six 2s3p packs, the default governor (5 s horizon), random references for 40
    periods with a 20 s time limit: autoresets, bit for bit as the sync env."""
    n = 6
    kw = {
        "n_series": 2,
        "n_parallel": 3,
        "spread": SPREAD,
        "soc_spread": 0.01,
        "c_rate_range": (-6.0, 6.0),
        "time_limit_s": 20.0,
    }
    rng = np.random.default_rng(5)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(40)]
    _, _, out = run_governed(n, acts, seed=11, **kw)
    betas = np.concatenate([r[4]["beta"][r[4]["_beta"]] for r, _ in out if "beta" in r[4]])
    assert "beta" not in out[20][0][4]  # every pack resets after 20 periods, none governed
    assert betas.min() < 1.0 and (betas == 1.0).any()
    assert sum(r[3].sum() for r, _ in out) >= n  # every pack truncated at least once
