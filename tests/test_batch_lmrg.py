"""BatchLMRG (governors.batch_lmrg): N LMRGs predicted in one compiled call.

Each cell's result must be the single LMRG's on the same state, reference and memory, bit for
bit (the batched kernel calls the same LAPACK routines and sums in the same order), for every
LMRG option; failures stay with their cell.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from scipy.linalg import lapack
from test_vector_envs import assert_same

import battery_env  # noqa: F401
from battery_env import DFN
from battery_env.constraints import Constraint, paper
from governors import LMRG, GovernorWrapper
from governors import _lmrg_kernel as kern
from governors import batch as gov_batch
from governors.batch import GovernedVectorEnv
from governors.batch_lmrg import BatchLMRG, solve_beta_lps
from governors.lmrg import solve_beta_lp

FIELDS = ("beta", "current", "i_ref", "limiting", "feasible", "current_limit", "power_capacity")


@pytest.fixture(scope="module")
def model():
    return DFN("paper")


def assert_same_results(got, want, where=""):
    """Bit-identical GovernorResults (every field, inf included)."""
    assert len(got) == len(want), where
    for k, (a, b) in enumerate(zip(got, want, strict=True)):
        for f in FIELDS:
            x, y = getattr(a, f), getattr(b, f)
            assert x == y, f"{where} cell {k} {f}: batched {x!r}, single {y!r}"
        assert a.n_forward_sims == b.n_forward_sims == 0
        assert len(a.steps) == len(b.steps) == 0


def run_pair(model, n, steps, seed, threads=1, **options):
    """A seeded trajectory of ``n`` mixed cells under a BatchLMRG and ``n`` single LMRGs.

    Cells start at different SOCs and get different references (charge up to 8C, discharge
    up to 3C, rest); some calls govern a subset of the cells (the others skip a step, so
    their next linearisation point is fresh) and some cells are reset. Every call's results
    are compared. Returns all batched results.
    """
    rng = np.random.default_rng(seed)
    socs = rng.uniform(0.15, 0.9, n)
    states = [model.initial_state(soc=float(s)) for s in socs]
    batch = BatchLMRG(model, n, threads=threads, **options)
    singles = [LMRG(model, **options) for _ in range(n)]
    one_c = model.one_c
    seen = []
    for t in range(steps):
        refs = rng.uniform(-8.0, 3.0, n) * one_c
        refs[rng.random(n) < 0.1] = 0.0
        cells = list(range(n)) if t % 3 else sorted(rng.choice(n, n // 2 + 1, replace=False))
        if t == steps // 2:
            gone = [0, n - 1]
            batch.reset(gone)
            for i in gone:
                singles[i].reset()
        got = batch([states[i] for i in cells], [refs[i] for i in cells], cells=cells)
        want = [singles[i](states[i], refs[i]) for i in cells]
        assert_same_results(got, want, f"{options} step {t}")
        seen += got
        for i, r in zip(cells, got, strict=True):
            states[i] = model.step(states[i], r.current, 1.0)[0]
    return batch, seen


OPTIONS = [
    {},
    {"linearize_at": "current"},
    {"drift": False},
    {"check": "end", "horizon": 10.0},
    {"tol": 1e-8, "dt": 0.5},
    {"expm": "dense"},
]


@pytest.mark.parametrize(
    "options", OPTIONS, ids=lambda o: ",".join(map(str, o.values())) or "default"
)
def test_batch_lmrg_equals_single_lmrgs_over_a_trajectory(model, options):
    batch, seen = run_pair(model, n=6, steps=8, seed=3, **options)
    assert batch.batched == (options.get("expm", "action") == "action")
    betas = np.array([r.beta for r in seen])
    assert (betas < 1.0).sum() >= 3 and (betas == 1.0).sum() >= 3  # limited and free cells
    assert {r.limiting for r in seen} - {None}  # some constraint limited


def test_batch_lmrg_outputs_linearised_by_the_model_equal_single_lmrgs(model):
    # power, ce_min and ocv have no compiled linearisation: the model linearises them per
    # cell in Python, the rest of the prediction stays batched
    cs = paper() + Constraint("power_min", "power", "lower", -1000.0)
    cs = cs + Constraint("ce_min_min", "ce_min", "lower", 100.0)
    cs = cs + Constraint("ocv_min", "ocv", "lower", 3.0)
    batch, seen = run_pair(model, n=4, steps=5, seed=5, constraints=cs)
    assert batch.batched and batch._given
    assert "power_min" in {r.limiting for r in seen}


def test_batch_lmrg_per_cell_back_off_equals_single_lmrgs_backed_off_alike(model):
    # output feedback tightens each cell's governor by its own estimate's spread
    # (Governor.tighten / back_off, as governors.feedback does for the batched governors)
    rng = np.random.default_rng(9)
    n = 4
    states = [model.initial_state(soc=float(s)) for s in (0.3, 0.5, 0.6, 0.75)]
    batch = BatchLMRG(model, n)
    singles = [LMRG(model) for _ in range(n)]
    nc = len(batch.constraints)
    limited = set()
    for t in range(4):
        for i in range(n):
            offsets = None if i == 0 else rng.uniform(0.0, 0.02, nc) * i
            batch.governors[i].tighten(offsets)
            singles[i].tighten(offsets)
        refs = [-6.0 * model.one_c] * n
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        assert_same_results(got, want, f"step {t}")
        limited |= {r.beta for r in got}
        states = [model.step(s, r.current, 1.0)[0] for s, r in zip(states, got, strict=True)]
    assert len(limited) > 4  # the cells got different betas
    nominal = BatchLMRG(model, n)(states, refs)
    assert any(a.beta != b.beta for a, b in zip(nominal, got, strict=True))


@pytest.mark.slow
@pytest.mark.parametrize("threads", [1, 2])
def test_batch_lmrg_fuzz_equals_single_lmrgs(model, threads):
    rng = np.random.default_rng(11)
    for trial in range(6):
        opts = OPTIONS[trial % len(OPTIONS)]
        run_pair(model, n=int(rng.integers(2, 24)), steps=25, seed=100 + trial, threads=threads,
                 **opts)  # fmt: skip


@pytest.mark.slow  # compiling the threaded kernels costs ~40 s on a fresh machine
def test_batch_lmrg_two_threads_equal_single_lmrgs(model):
    run_pair(model, n=5, steps=3, seed=8, threads=2)


def test_batch_lmrg_failures_stay_per_cell(model):
    s = model.step(model.initial_state(soc=0.5), model.one_c, 1.0)[0]
    x = s.x.copy()
    x[model.i_T] = 1e-3  # 0.001 K: the Arrhenius factors make the Jacobian non-finite
    cold = dataclasses.replace(s, x=x)
    assert not np.isfinite(model.linearize(cold, sparse=False).A22).all()
    surge = dataclasses.replace(s, current=1e7)  # the voltage at the point is negative
    assert model._engine.scalars(s.x, s.z, 1e7, s.time)["voltage"] < 0.0
    s2 = model.step(model.initial_state(soc=0.3), -3 * model.one_c, 1.0)[0]
    states = [s, cold, s2, surge, s]
    refs = [-5 * model.one_c, model.one_c, -4 * model.one_c, model.one_c, 0.0]
    batch = BatchLMRG(model, 5)
    got = batch(states, refs)
    want = [LMRG(model)(st, r) for st, r in zip(states, refs, strict=True)]
    assert_same_results(got, want)
    for k in (1, 3):
        r = got[k]
        assert (r.beta, r.feasible, r.limiting, r.current) == (0.0, False, "model_error", 0.0)
    alone = BatchLMRG(model, 3)([s, s2, s], [refs[0], refs[2], refs[4]])
    assert_same_results([got[0], got[2], got[4]], alone)
    assert got[0].beta < 1.0 and got[0].feasible


def test_a22_rows_reports_a_singular_matrix_and_matches_lapack(model):
    s = model.initial_state(soc=0.6)
    A22 = np.ascontiguousarray(model.linearize(s, sparse=False).A22)
    nz = A22.shape[0]
    sel = np.array([0, 7, nz - 1])
    B = np.empty((sel.size, nz))
    assert kern._a22_rows(A22, sel, B) == 0
    lu, piv, _ = lapack.dgetrf(A22)  # what governors._lmrg_kernel.eliminate does
    E = np.zeros((nz, sel.size))
    E[sel, np.arange(sel.size)] = 1.0
    W, _ = lapack.dgetrs(lu, piv, E, trans=1)
    np.testing.assert_array_equal(B, W.T)  # the same LAPACK, bit for bit
    np.testing.assert_allclose(B @ A22, np.eye(nz)[sel], atol=1e-9)
    sing = A22.copy()
    sing[:, 5] = 0.0  # a zero column: LAPACK's info is its (1-based) position
    assert kern._a22_rows(sing, sel, B) == 6


def test_solve_beta_lps_equals_solve_beta_lp():
    rng = np.random.default_rng(2)
    n, m = 400, 12
    F = rng.normal(size=(n, m)) * (rng.random((n, m)) < 0.97)  # some F = 0 rows
    G = rng.normal(0.8, 0.6, size=(n, m))
    F[5:10] = np.abs(F[5:10])  # upper bounds only
    F[10:15] = -np.abs(F[10:15]) - 0.1  # lower bounds only
    F[15] = 0.0
    G[15] = 1.0  # nothing bounds beta
    F[16, 3], G[16, 3] = np.nan, 1.0  # a NaN row: violated
    F[17, :] = 1.0
    G[17, :] = 0.25  # a tie: the first row is the limiting one
    beta, feas, up, low, lim = solve_beta_lps(F, G)
    for i in range(n):
        one = solve_beta_lp(F[i], G[i])
        assert (beta[i], feas[i], up[i], low[i]) == (one.beta, one.feasible, one.upper, one.lower)
        assert lim[i] == (-1 if one.limiting is None else one.limiting), i
    assert feas.sum() > 50 and (~feas).sum() > 50 and (beta == 1.0).sum() > 5
    with pytest.raises(ValueError, match="F and G"):
        solve_beta_lps(F, G[:, :3])


def test_batch_lmrg_bad_arguments(model):
    s = model.initial_state(soc=0.5)
    with pytest.raises(ValueError, match="n_cells"):
        BatchLMRG(model, 0)
    with pytest.raises(ValueError, match="threads"):
        BatchLMRG(model, 2, threads=0)
    with pytest.raises(TypeError, match="model"):
        BatchLMRG("paper", 2)
    with pytest.raises(ValueError, match="expm"):
        BatchLMRG(model, 2, expm="taylor")
    gov = BatchLMRG(model, 2)
    with pytest.raises(ValueError, match="cells"):
        gov([s], [-67.0], cells=[2])
    with pytest.raises(ValueError, match="cells"):
        gov([s, s], [-67.0, -67.0], cells=[1, 1])
    with pytest.raises(ValueError, match="states"):
        gov([s], [-67.0])
    with pytest.raises(ValueError, match="i_refs"):
        gov([s, s], [-67.0])
    with pytest.raises(ValueError, match="i_ref"):
        gov([s, s], [-67.0, np.nan])
    other = DFN("paper", mesh=(8, 5, 8)).initial_state(soc=0.5)
    with pytest.raises(ValueError, match="state"):
        gov([s, other], [-67.0, -67.0])
    with pytest.raises(TypeError, match="state"):
        gov([s, "state"], [-67.0, -67.0])
    assert all(g._prev is None for g in gov.governors)  # nothing was governed
    with pytest.raises(ValueError, match="cells"):
        gov.reset([5])


def test_batch_lmrg_numpy_backend_runs_the_loop():
    model = DFN("paper", backend="numpy")
    gov = BatchLMRG(model, 2)
    assert not gov.batched
    s = model.initial_state(soc=0.5)
    got = gov([s, s], [-670.0, 0.0])
    assert_same_results(got, [LMRG(model)(s, -670.0), LMRG(model)(s, 0.0)])


def test_governed_vector_env_with_batch_lmrg_equals_sync_of_governor_wrappers():
    assert gov_batch.BatchLMRG is BatchLMRG
    n = 3
    # 10C asked from SOC 0.5: the plating margin limits it; short episodes (autoresets)
    kw = {"initial_soc": (0.5, 0.52), "target_soc": 0.53, "max_c_rate": 10.0}
    env_id = "battery_env/FastCharge-v0"
    nat = GovernedVectorEnv(gym.make_vec(env_id, num_envs=n, **kw), BatchLMRG)
    assert isinstance(nat.governor, BatchLMRG) and nat.governor.batched
    syn = gym.vector.SyncVectorEnv([lambda: GovernorWrapper(gym.make(env_id, **kw), LMRG)] * n)
    o1, _ = nat.reset(seed=4)
    o2, _ = syn.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    ends = 0
    betas = []
    for t in range(20):
        a = rng.uniform(0.6, 1.0, (n, 1)).astype(np.float32)
        r1, r2 = nat.step(a), syn.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}")
        assert_same(r1[4], r2[4], f"step {t} info")
        ends += int(r1[2].sum())
        if "beta" in r1[4]:
            betas += r1[4]["beta"][r1[4]["_beta"]].tolist()
    assert ends >= n
    assert min(betas) < 1.0  # the governor was active


def test_compile_notice_of_the_batch_kernels_is_their_own(monkeypatch, capsys):
    from types import SimpleNamespace

    from governors import _lmrg_kernel as kern

    cold = SimpleNamespace(
        signatures=[], _cache=SimpleNamespace(_cache_file=SimpleNamespace(_load_index=dict))
    )
    monkeypatch.setattr(kern, "_KERNELS", ())
    monkeypatch.setattr(kern, "_BATCH_KERNELS", {False: (), True: (cold,)})
    monkeypatch.setattr(kern, "_announced", False)
    monkeypatch.setattr(kern, "_announced_batch", {False: False, True: False})
    kern.announce_compilation()  # a single LMRG: its kernels are ready
    kern.announce_compilation(batch=False)
    assert "compiling" not in capsys.readouterr().err
    kern.announce_compilation(batch=True)
    kern.announce_compilation(batch=True)  # once per process
    assert capsys.readouterr().err.count("compiling the LMRG kernel") == 1


def spread_batch(n: int, seed: int = 4):
    """A BatchDFN of ``n`` cells with a spread of capacity, film resistance, contact
    resistance and solid diffusivity (cells 1 and 3, if any, share their values: one model)."""
    from battery_env.envs.pack import parameter_spread
    from battery_env.model import BatchDFN

    spread = {"c_max_n": 0.05, "R_f_n": 0.2, "R_c": 0.2, "D_s_n": 0.2, "D_s_p": 0.1}
    cp = parameter_spread("paper", n, spread, seed=seed)
    if n > 3:
        for v in cp.values():
            v[3] = v[1]
    return BatchDFN("paper", n, cell_params=cp)


@pytest.mark.parametrize("options", [{}, {"check": "end"}, {"linearize_at": "current"}])
def test_batch_lmrg_with_per_cell_parameters_equals_single_lmrgs_on_each_cells_model(options):
    n = 4
    bm = spread_batch(n)
    assert len(bm.models) == 3
    models = [bm.model_of(i) for i in range(n)]
    batch = BatchLMRG(bm, **options)
    assert batch.batched and batch.n_cells == n and batch.batch_model is bm
    singles = [LMRG(m, **options) for m in models]
    rng = np.random.default_rng(2)
    states = [m.initial_state(soc=s) for m, s in zip(models, (0.3, 0.5, 0.4, 0.7), strict=True)]
    seen = []
    for t in range(8):
        refs = rng.uniform(-8.0, 3.0, n) * models[0].one_c
        if t == 2:
            refs[1] = 0.0
        got = batch(states, refs)
        want = [g(s, r) for g, s, r in zip(singles, states, refs, strict=True)]
        assert_same_results(got, want, f"step {t}")
        seen += got
        states = [m.step(s, r.current, 1.0)[0] for m, s, r in zip(models, states, got, strict=True)]
    betas = np.array([r.beta for r in seen])
    assert (betas < 1.0).sum() >= 3 and (betas == 1.0).sum() >= 3
    # the spread matters: the same state and reference give other limits on other models
    s = models[0].initial_state(soc=0.5)
    lim = [-LMRG(m)(m.initial_state(soc=0.5), -8 * m.one_c).current_limit for m in models[:3]]
    assert len(set(lim)) == 3 and max(lim) / min(lim) > 1.05  # 293-315 A/m^2 of charge
    with pytest.raises(ValueError, match="state"):  # cell 0's model is not cell 2's
        batch([s, s, s, s], [-67.0] * 4)
    with pytest.raises(ValueError, match="n_cells"):
        BatchLMRG(bm, 3)
    with pytest.raises(TypeError, match="n_cells"):
        BatchLMRG(models[0])


def test_batch_lmrg_predict_equals_single_predictions():
    bm = spread_batch(3)
    models = [bm.model_of(i) for i in range(3)]
    batch = BatchLMRG(bm)
    states = [m.initial_state(soc=0.5) for m in models]
    P, Q, v_now, ok = batch.predict(states)
    assert ok.all() and P.shape == (3, batch.n_steps, len(batch.governors[0].output_names))
    for k, (m, s) in enumerate(zip(models, states, strict=True)):
        p, q, v = LMRG(m).predict(s)
        assert np.array_equal(P[k], p) and np.array_equal(Q[k], q) and v_now[k] == v
    assert all(g._prev is states[k] for k, g in enumerate(batch.governors))
