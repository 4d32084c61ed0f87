"""The linearised pack governor (governors.pack_lmrg) and power-controlled governed packs.

A ``1s1p`` pack's PackLMRG must be the single LMRG of its cell bit for bit; the predicted
parallel split must be the pack model's; governed packs (LMRG and MRG, current and power
control) must keep every cell's constraints; the vector forms must equal a SyncVectorEnv of
single governed packs bit for bit.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from test_pack_governors import SPREAD, run_governed

import battery_env  # noqa: F401  (registers the ids)
from governors import LMRG, BatchPackLMRG, PackLMRG
from governors.batch import GovernedPackEnv, PackMRG
from governors.batch_pack import BatchPackMRG
from governors.pack_lmrg import parallel_split

ID = "battery_env/Pack-v0"
LMRG_FIELDS = ("beta", "current", "i_ref", "limiting", "feasible", "current_limit",
               "power_capacity")  # fmt: skip


@pytest.mark.parametrize("options", [{}, {"check": "end"}, {"expm": "dense"}])
def test_pack_lmrg_of_a_1s1p_pack_is_the_single_lmrg_of_its_cell(options):
    env = gym.make(ID, n_series=1, n_parallel=1, spread={"R_f_n": 0.1}).unwrapped
    env.reset(seed=0, options={"soc": 0.45})
    gov = PackLMRG(env, relinearize=None, **options)
    assert gov.cells.batched == ("expm" not in options)  # dense: the loop of single LMRGs
    single = LMRG(env.batch.model_of(0), constraints=env.constraints, **options)
    one_c = env.one_c
    refs = [-10 * one_c, -10 * one_c, -4 * one_c, 0.0, 3 * one_c, -12 * one_c, -12 * one_c]
    limited = 0
    for t, ref in enumerate(refs):  # the previous-state linearisation point carried along
        a = gov(env.state, ref)
        b = single(env.batch.cell_state(env.state, 0), ref)
        for f in LMRG_FIELDS:
            assert getattr(a, f) == getattr(b, f), f"step {t} {f}"
        assert a.n_forward_sims == 0 and a.limiting_cell == (None if a.limiting is None else 0)
        limited += a.beta < 1.0
        env.step_current(a.current)
    assert limited >= 3


def test_relinearizing_pack_lmrg_of_a_1s1p_pack_is_the_relinearizing_single_lmrg():
    """With ``relinearize=0.25`` on both, a 1s1p pack's governor and its cell's LMRG take the
    same second linearisation point and give the same answers bit for bit, and they do
    re-linearise (steps from rest to -10C and -12C)."""
    env = gym.make(ID, n_series=1, n_parallel=1, spread={"R_f_n": 0.1}).unwrapped
    env.reset(seed=0, options={"soc": 0.45})
    gov = PackLMRG(env, relinearize=0.25)
    single = LMRG(env.batch.model_of(0), constraints=env.constraints, relinearize=0.25)
    one_c = env.one_c
    for t, ref in enumerate([-10 * one_c, -10 * one_c, 0.0, -12 * one_c, 3 * one_c]):
        a = gov(env.state, ref)
        b = single(env.batch.cell_state(env.state, 0), ref)
        for f in LMRG_FIELDS:
            assert getattr(a, f) == getattr(b, f), f"step {t} {f}"
        env.step_current(a.current)
    assert single.n_relinearized == gov.n_relinearized >= 2


@pytest.mark.parametrize("soc", [0.3, 0.45])
def test_single_lmrg_relinearization_after_rest_is_less_conservative(soc):
    """From rest, asked for -12C on the paper cell, governed in closed loop for 30 s: the
    re-linearised LMRG's first answer is at least 0.1 above the paper LMRG's (linearised at
    rest: 0.46 / 0.45 against 0.80 / 0.60; the MRG's 0.70 / 0.61), and neither violates a
    constraint (every margin >= 0 at every step)."""
    from battery_env import DFN, constraints

    m = DFN("paper")
    cs = constraints.paper()
    first, worst = {}, {}
    for relin in (None, 0.25):
        g = LMRG(m, cs, relinearize=relin)
        s = m.initial_state(soc=soc)
        for _ in range(3):
            s, _ = m.step(s, 0.0, 1.0)
        worst[relin] = np.inf
        for _ in range(30):
            r = g(s, -12 * m.one_c)
            first.setdefault(relin, r.beta)
            s, out = m.step(s, r.current, 1.0)
            worst[relin] = min(worst[relin], min(cs.margins(out).values()))
        assert (g.n_relinearized > 0) == (relin is not None)
    assert first[0.25] >= first[None] + 0.1
    assert worst[None] >= 0.0 and worst[0.25] >= 0.0
    with pytest.raises(ValueError, match="relinearize"):
        LMRG(m, cs, relinearize=-1.0)


def test_predicted_parallel_split_is_the_pack_models_split():
    """1s3p with a spread of 30 % in film resistance, 10 % in capacity, 40 % in the
    negative rate constant, linearised under current (after 2 s at the pack current): the
    split the governor predicts for the next step is the pack model's to 1 % of the cells'
    mean current, while the cells' currents differ by more than 2 %."""
    from battery_env.params import get

    p = get("paper")
    f = np.array([0.7, 1.0, 1.3])
    cp = {"R_f_n": f * p.R_f_n, "c_max_n": f[::-1] ** 0.33 * p.c_max_n, "k_n": f**1.3 * p.k_n}
    for c in (-4.0, 2.0):
        env = gym.make(ID, n_series=1, n_parallel=3, cell_params=cp).unwrapped
        env.reset(seed=0, options={"soc": 0.5})
        current = c * env.one_c
        for _ in range(2):
            env.step_current(current)
        gov = PackLMRG(env, linearize_at="current")
        iv = gov.cells.governors[0]._iv
        P, Q, _, ok = gov.cells.predict(env.batch._row_states(env.state, range(3)))
        a, b, bad = parallel_split(P[:, :, iv], Q[:, :, iv], 1, 3)
        assert ok.all() and bad == -1
        np.testing.assert_allclose(b.sum(axis=0), 1.0, rtol=1e-12)
        np.testing.assert_allclose(a.sum(axis=0), 0.0, atol=1e-9 * abs(current))
        _, _, split = env.pack.step(env.state, current, 1.0, env._split)
        pred = a[:, 0] + b[:, 0] * current
        err = np.abs(pred - split).max() / abs(current / 3)
        assert err <= 0.01, (c, pred, split)
        assert np.ptp(split) > 0.02 * abs(current) / 3, split  # the spread splits unevenly


def test_relinearized_first_step_after_rest():
    """2s2p with a spread at rest (SOC 0.3), a 12C charge reference: linearised at zero
    current the first step got beta 0.371; re-linearised at the state one sub-step into the
    first answer's current it gets 0.689 (the warm LMRG two steps later: 0.685; the pack
    MRG, 5 s of nonlinear trials: 0.631), in the same kind of call, and the governed
    charge keeps every margin (the 40 s test below)."""
    kw = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "soc_spread": 0.01,
          "c_rate_range": (-12.0, 3.0)}  # fmt: skip
    env = gym.make(ID, **kw).unwrapped
    env.reset(seed=1, options={"soc": 0.3})
    ref = -12.0 * env.one_c
    cold = PackLMRG(env, relinearize=None)(env.state, ref)
    gov = PackLMRG(env)
    warm = gov(env.state, ref)
    assert gov.n_relinearized == 1 and warm.feasible and warm.n_forward_sims == 0
    assert cold.beta == pytest.approx(0.371, abs=0.005)
    assert warm.beta == pytest.approx(0.689, abs=0.005)
    assert warm.limiting == "eta_sr_min" and warm.current == warm.beta * ref
    # rest after rest, or a jump below the threshold: the first program's answer
    rest = PackLMRG(env)
    assert rest(env.state, 0.0).beta == 1.0 and rest.n_relinearized == 0
    loose = PackLMRG(env, relinearize=10.0)  # 12C * 0.371 = 4.5C < 10C
    assert loose(env.state, ref) == cold and loose.n_relinearized == 0


def worst_margins(env, steps, action):
    """Govern ``steps`` periods of ``action``; the smallest margin of each constraint over
    every cell and step, the betas and the final info."""
    worst: dict[str, float] = {}
    betas = []
    for _ in range(steps):
        info = env.step(np.array([action], np.float32))[4]
        betas.append(info["beta"])
        for name, v in info["cell_margins"].items():
            worst[name] = min(worst.get(name, np.inf), float(v.min()))
    return worst, np.array(betas), info


@pytest.mark.parametrize("control", ["current", "power"])
def test_governed_pack_lmrg_keeps_every_cell_within_its_limits(control):
    """2s2p with a spread, charged at 12C (or its power) from SOC 0.3 for 40 s: the LMRG
    (re-linearising after the jumps, 16 and 9 of the 40 calls) cuts every period and no
    cell's margin of any constraint falls below zero (the smallest, theta_n_xLn_max, is
    0.0011 with current and 0.0064 with power control; eta_sr_min's 4.8 mV and 15.8 mV;
    without re-linearisation 0.0011, 0.0065, 1.2 mV, 9.8 mV)."""
    kw = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "soc_spread": 0.01,
          "c_rate_range": (-12.0, 3.0), "control": control}  # fmt: skip
    env = GovernedPackEnv(gym.make(ID, **kw), "lmrg")
    env.reset(seed=1, options={"soc": 0.3})
    worst, betas, info = worst_margins(env, 40, -1.0)
    assert min(worst.values()) >= 0.0, worst
    assert (betas < 1.0).mean() > 0.9 and betas.min() > 0.2
    assert info["soc"] > 0.37  # charged at ~5C on average
    assert info["limiting"] in ("theta_n_xLn_max", "eta_sr_min")
    assert 0 <= info["limiting_cell"] < 4
    key = "p_applied" if control == "power" else "i_applied"
    assert info[key] == info["beta"] * info[key.replace("applied", "ref")]
    if control == "power":  # the pack delivered the governed power
        assert info["power"] == pytest.approx(info["p_applied"], rel=1e-8)
    assert np.isfinite(info["current_limit"]) and info["power_capacity"] != 0.0


def test_governed_power_discharge_keeps_the_voltage_limit():
    """1s2p discharged at a power beyond what the cells deliver above their voltage limit
    (3.3 V per cell here) from SOC 0.2: the MRG and the LMRG cut the power, the voltage
    stays above the limit, the pack delivers exactly the governed power."""
    from battery_env.constraints import voltage_only

    cs = voltage_only(3.3, 4.3)
    kw = {"n_series": 1, "n_parallel": 2, "spread": SPREAD, "control": "power",
          "power_range": (-6000.0, 6000.0), "constraints": cs}  # fmt: skip
    for gov in (PackMRG, PackLMRG):
        env = GovernedPackEnv(gym.make(ID, **kw), gov)
        env.reset(seed=0, options={"soc": 0.2})
        worst, betas, info = worst_margins(env, 8, 1.0)
        assert min(worst.values()) >= 0.0, (gov.__name__, worst)
        assert betas.min() < 0.9, gov.__name__
        assert info["cell_voltage"].min() >= 3.3
        assert info["power"] == pytest.approx(info["p_applied"], rel=1e-8)


def test_governed_power_mrg_keeps_every_cell_feasible():
    """The pack MRG with control='power': 2s2p charged at the power of 12C; every simulated
    feasible period keeps every cell's margins >= 0 exactly (horizon = period = 1 s), and
    the applied power is beta times the reference."""
    kw = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "control": "power",
          "c_rate_range": (-12.0, 3.0)}  # fmt: skip
    env = GovernedPackEnv(gym.make(ID, **kw), lambda e: PackMRG(e, horizon=1.0))
    env.reset(seed=1, options={"soc": 0.3})
    worst, betas, info = worst_margins(env, 6, -1.0)
    assert min(worst.values()) >= 0.0
    assert (betas < 1.0).all()
    assert info["power"] == pytest.approx(info["p_applied"], rel=1e-8)


@pytest.mark.parametrize("control", ["current", "power"])
def test_governed_pack_vector_env_with_the_lmrg_equals_sync(control):
    """Three governed 2s2p packs (LMRG), random references, autoresets after 6 s: the
    native env with BatchPackLMRG (all cells of all packs predicted in one call) equals the
    SyncVectorEnv of GovernedPackEnv(..., PackLMRG) bit for bit."""
    n = 3
    kw = {"n_series": 2, "n_parallel": 2, "spread": SPREAD, "c_rate_range": (-10.0, 10.0),
          "time_limit_s": 6.0, "control": control}  # fmt: skip
    rng = np.random.default_rng(3)
    acts = [rng.uniform(-1, 0.5, (n, 1)).astype(np.float32) for _ in range(9)]
    nat, _, out = run_governed(n, acts, seed=4, kinds=(BatchPackLMRG, PackLMRG), **kw)
    betas = np.concatenate([r[4]["beta"][r[4]["_beta"]] for r, _ in out if "beta" in r[4]])
    assert betas.min() < 1.0 and (betas == 1.0).any()
    assert sum(r[3].sum() for r, _ in out) >= n  # every pack truncated: autoreset
    assert isinstance(nat.governor, BatchPackLMRG)


def test_governed_power_pack_vector_env_with_the_mrg_equals_sync():
    """Two governed 1s2p packs under power control and the pack MRG: bit for bit the sync
    env, the period's model calls answered from the governor's trials."""
    n = 2
    kw = {"n_series": 1, "n_parallel": 2, "spread": SPREAD, "control": "power",
          "c_rate_range": (-10.0, 10.0)}  # fmt: skip
    acts = [np.array([[-1.0], [0.4]], np.float32)] * 3
    nat, _, out = run_governed(n, acts, seed=2, governor_kw={"horizon": 2.0}, **kw)
    betas = np.array([r[4]["beta"] for r, _ in out])
    assert betas[:, 0].min() < 0.95 and (betas[:, 1] == 1.0).all()
    assert (nat.n_reused > 0).all()
    for r, _ in out:
        assert min(float(np.min(v)) for v in r[4]["cell_margins"].values()) >= 0.0


def test_pack_governor_selection_and_bad_arguments():
    env = gym.make(ID, n_parallel=2)
    assert isinstance(GovernedPackEnv(env, "lmrg").governor, PackLMRG)
    assert isinstance(GovernedPackEnv(env, "mrg").governor, PackMRG)
    with pytest.raises(ValueError, match="governor"):
        GovernedPackEnv(env, "pid")
    with pytest.raises(ValueError, match="governor"):
        GovernedPackEnv(env, PackLMRG(gym.make(ID, n_parallel=2)))
    with pytest.raises(TypeError, match="dt"):
        PackLMRG(env, dt=0.5)
    with pytest.raises(ValueError, match="horizon"):
        PackLMRG(env, horizon=0.5)
    with pytest.raises(TypeError, match="env"):
        PackLMRG(gym.make("battery_env/Cell-v0"))
    base = env.unwrapped
    base.reset(seed=0)
    with pytest.raises(ValueError, match="i_ref"):
        PackLMRG(base)(base.state, np.nan)
    power = gym.make(ID, n_parallel=2, control="power").unwrapped
    power.reset(seed=0)
    with pytest.raises(ValueError, match="v_now"):
        PackMRG(power)(power.state, -1000.0)  # the trials need the present pack voltage
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", n_parallel=1)
    gov = BatchPackLMRG(venv)
    venv.reset(seed=0)
    s = [e.state for e in venv.unwrapped.envs]
    with pytest.raises(ValueError, match="packs"):
        gov(s, [1.0, 1.0], packs=[1, 1])
    with pytest.raises(ValueError, match="refs"):
        gov(s, [1.0])
    assert isinstance(BatchPackMRG(venv), BatchPackMRG)


def test_make_vector_env_governs_packs_with_the_lmrg():
    from agents.ray_recipes import make_vector_env
    from governors import GovernedPackVectorEnv

    kw = {"n_series": 1, "n_parallel": 2, "c_rate_range": (-12.0, 3.0)}
    env = make_vector_env(ID, 2, env_kwargs=kw, governor="lmrg")
    assert isinstance(env, GovernedPackVectorEnv) and isinstance(env.governor, BatchPackLMRG)
    assert env.governor.horizon == 1.0  # the packs' control period
    env.reset(seed=0)
    info = env.step(np.full((2, 1), -1.0, np.float32))[4]
    assert (info["beta"] < 1.0).all() and info["_current_limit"].all()
