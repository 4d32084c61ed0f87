"""BatchDFN: N cells per call equal N single DFN steps, per-cell failures, resets, bad input."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numba
import numpy as np
import pytest

from battery_env import DFN, BatchDFN, constraints
from battery_env.model import SCALAR_OUTPUTS, BatchState, CellStatus, ModelDomainError
from battery_env.params import get as get_params

NAMES = tuple(SCALAR_OUTPUTS)


def _single_models(name: str, thermal: bool, cell_params: dict, n: int) -> list[DFN]:
    """Independent single models with each cell's parameter values (the reference)."""
    base = get_params(name)
    return [
        DFN(dataclasses.replace(base, **{k: float(v[i]) for k, v in cell_params.items()}),
            thermal=thermal)
        for i in range(n)
    ]  # fmt: skip


def _assert_cell_equal(bm, bs, i, s_ref, out_ref, out_b, tol=1e-12):
    """Row i of the batch state and outputs equal the single state and outputs."""
    s = bm.cell_state(bs, i)
    for fld in ("x", "z", "x_prev", "z_prev", "sens"):
        a, b = getattr(s, fld), getattr(s_ref, fld)
        assert (a is None) == (b is None), fld
        if a is not None:
            scale = np.maximum(np.abs(b), 1.0)
            assert np.max(np.abs(a - b) / scale) <= tol, fld
    assert s.time == pytest.approx(s_ref.time, abs=1e-12)
    assert s.current == s_ref.current
    assert s.dt_prev == s_ref.dt_prev
    ref = np.array([out_ref[n] for n in NAMES])
    got = out_b.matrix[:, i]
    assert np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1.0)) <= tol


CASES = [
    ("paper", True, 240),
    ("paper", False, 200),
    ("chen2020", True, 100),
    ("chen2020", False, 80),
    ("prada2013", False, 80),  # finite-volume particles: the condensed Newton in both
]


@pytest.mark.parametrize(("name", "thermal", "n_steps"), CASES)
def test_batch_equals_single_steps_with_per_cell_params(name, thermal, n_steps):
    """Mixed per-cell currents (jumps every few steps, two step lengths) and per-cell rate
    constants, solid diffusivities and contact resistances: every row equals its own single
    DFN to 1e-12 over hundreds of steps."""
    N = 4
    base = get_params(name)
    cp = {
        "k_n": base.k_n * np.array([0.7, 1.0, 1.4, 1.0]),
        "D_s_p": base.D_s_p * np.array([1.0, 0.8, 1.25, 1.0]),
        "R_c": base.R_c + np.array([0.0, 1e-3, 0.0, 2e-3]),
    }
    bm = BatchDFN(name, N, cell_params=cp, thermal=thermal)
    assert len(bm.models) == N and bm.thermal == thermal
    refs = _single_models(name, thermal, cp, N)
    socs = np.array([0.4, 0.5, 0.6, 0.55])
    bs = bm.initial_state(soc=socs)
    states = [refs[i].initial_state(soc=float(socs[i])) for i in range(N)]
    rng = np.random.default_rng(7)
    one_c = bm.one_c
    current = np.zeros(N)
    n_ok = 0
    for k in range(n_steps):
        if k % 9 == 0:  # per-cell current jumps
            current = rng.uniform(-1.5, 1.5, N) * one_c
        dt = 2.0 if (k // 25) % 2 else 1.0
        bs, out = bm.step(bs, current, dt)
        for i in range(N):
            s_new, o_new = refs[i].step(states[i], float(current[i]), dt)
            states[i] = s_new
            assert out.status[i] in (CellStatus.OK, CellStatus.RESCUED)
            _assert_cell_equal(bm, bs, i, s_new, o_new.as_dict(), out)
        n_ok += int((out.status == CellStatus.OK).sum())
    assert n_ok >= 0.95 * N * n_steps  # the compiled path did the work


def test_rescue_and_domain_errors_per_cell():
    """60 s steps from 1C at currents -8C..8C: some cells need the single model's rescue
    (sub-steps), some leave the domain; each row matches its single step or its error, and
    failed rows keep their old state and old outputs."""
    N = 16
    bm = BatchDFN("paper", N)
    m = bm.models[0]
    bs = bm.initial_state(soc=0.5)
    for _ in range(5):
        bs, _ = bm.step(bs, bm.one_c, 1.0)
    old = bm.unstack(bs)
    I = np.linspace(-8, 8, N) * m.one_c
    bs2, out = bm.step(bs, I, 60.0)
    st = out.status
    assert (st == CellStatus.RESCUED).sum() >= 1
    assert (st == CellStatus.DOMAIN_ERROR).sum() >= 1
    assert (st == CellStatus.OK).sum() >= 4
    for i in range(N):
        try:
            s_ref, o_ref = m.step(old[i], float(I[i]), 60.0)
        except ModelDomainError as err:
            assert st[i] == CellStatus.DOMAIN_ERROR
            assert out.failed[i] and not out.ok[i]
            assert out.messages[i] == str(err)
            assert isinstance(out.errors[i], ModelDomainError)
            np.testing.assert_array_equal(bs2.x[i], bs.x[i])
            np.testing.assert_array_equal(bs2.z[i], bs.z[i])
            assert bs2.time[i] == bs.time[i]
            ref = m.outputs(old[i]).as_dict()
            np.testing.assert_array_equal(out.matrix[:, i], [ref[n] for n in NAMES])
        else:
            assert st[i] in (CellStatus.OK, CellStatus.RESCUED)
            assert out.messages[i] == ""
            _assert_cell_equal(bm, bs2, i, s_ref, o_ref.as_dict(), out)
    with pytest.raises(ModelDomainError):
        out.raise_first()


def test_one_cell_out_of_domain_does_not_stop_the_others():
    """Cell 1 driven at 100C leaves the domain every step; cells 0 and 2 step on exactly as
    single models, cell 1 stays where it was and steps again once its current is sane."""
    bm = BatchDFN("paper", 3)
    m = bm.models[0]
    bs = bm.initial_state(soc=0.6)
    singles = [m.initial_state(soc=0.6) for _ in range(3)]
    one = m.one_c
    x1 = bs.x[1].copy()
    for _ in range(8):
        I = np.array([one, 100 * one, -one])
        bs, out = bm.step(bs, I, 1.0)
        assert out.status.tolist() == [0, CellStatus.DOMAIN_ERROR, 0]
        assert "left the model domain" in out.messages[1]
        for i in (0, 2):
            singles[i], o = m.step(singles[i], float(I[i]), 1.0)
            _assert_cell_equal(bm, bs, i, singles[i], o.as_dict(), out)
        np.testing.assert_array_equal(bs.x[1], x1)
        assert bs.time[1] == 0.0
    bs, out = bm.step(bs, np.array([one, one, -one]), 1.0)
    assert out.status.tolist() == [0, 0, 0]
    s1, o1 = m.step(singles[1], one, 1.0)
    _assert_cell_equal(bm, bs, 1, s1, o1.as_dict(), out)


def test_per_cell_reset_active_mask_and_per_cell_dt():
    bm = BatchDFN("paper", 4)
    m = bm.models[0]
    bs = bm.initial_state(soc=0.5)
    for _ in range(10):
        bs, _ = bm.step(bs, -bm.one_c, 1.0)
    # reset cells 1 and 3 (index list, per-cell soc); the others are untouched bit for bit
    r = bm.reset(bs, [1, 3], soc=np.array([0.9, 0.3]))
    for i in (0, 2):
        np.testing.assert_array_equal(r.x[i], bs.x[i])
        np.testing.assert_array_equal(r.x_prev[i], bs.x_prev[i])
        assert r.time[i] == bs.time[i] == 10.0
    for i, soc in ((1, 0.9), (3, 0.3)):
        s0 = m.initial_state(soc=soc)
        np.testing.assert_array_equal(r.x[i], s0.x)
        np.testing.assert_array_equal(r.z[i], s0.z)
        assert r.time[i] == 0.0 and not r.has_history[i] and not r.has_sens[i]
    assert r.has_history.tolist() == [True, False, True, False]
    # a boolean mask and a scalar soc
    r2 = bm.reset(bs, np.array([True, False, False, False]), soc=0.7)
    np.testing.assert_array_equal(r2.x[0], m.initial_state(soc=0.7).x)
    np.testing.assert_array_equal(r2.x[1:], bs.x[1:])
    # after a reset the cell steps like a fresh single state; inactive cells are skipped
    active = np.array([True, True, False, True])
    dt = np.array([1.0, 2.0, 1.0, 0.5])
    r3, out = bm.step(r, m.one_c, dt, active=active)
    assert out.status.tolist() == [0, 0, CellStatus.SKIPPED, 0]
    np.testing.assert_array_equal(r3.x[2], r.x[2])
    s_ref, o_ref = m.step(m.initial_state(soc=0.9), m.one_c, 2.0)
    _assert_cell_equal(bm, r3, 1, s_ref, o_ref.as_dict(), out)
    ref2 = m.outputs(bm.cell_state(r, 2)).as_dict()
    np.testing.assert_array_equal(out.matrix[:, 2], [ref2[n] for n in NAMES])
    # the input batch state is never modified
    assert r.time.tolist() == [10.0, 0.0, 10.0, 0.0]


@pytest.mark.parametrize("name", ["paper", "chen2020"])
def test_long_steps_per_cell_equal_the_single_models_long_steps(name):
    """A cell's ``dt`` above ``long_step_above`` is its model's error-controlled long step,
    as :meth:`DFN.step` (the kernel alone takes one BDF step: on chen2020 a 600 s 1C step
    from SOC 0.8 landed 15 mV off), next to closed-loop cells in the same call, in both
    backends, with per-cell parameters, and with ``long_step_above`` passed through."""
    N = 4
    k_n = get_params(name).k_n * np.array([1.0, 1.3, 0.8, 1.1])
    dt = np.array([1.0, 600.0, 60.0, 900.0])  # 60 s is still one BDF step
    refs = _single_models(name, True, {"k_n": k_n}, N)
    two = ["threads"] if numba.config.NUMBA_NUM_THREADS >= 2 else []
    for backend in ["compiled", "loop", *two]:
        if backend == "threads":  # long steps of two cells or more run in threads
            bm = BatchDFN(name, N, cell_params={"k_n": k_n}, threads=2)
        else:
            bm = BatchDFN(name, N, cell_params={"k_n": k_n}, backend=backend)
        bs = bm.initial_state(soc=0.8)
        bs, out = bm.step(bs, bm.one_c, dt)
        assert out.status.tolist() == [CellStatus.OK] * N
        for i, m in enumerate(refs):
            s_ref, o_ref = m.step(m.initial_state(soc=0.8), m.one_c, float(dt[i]))
            _assert_cell_equal(bm, bs, i, s_ref, o_ref.as_dict(), out)
    # the switch is the models' own: with long steps off every cell is one BDF step
    bm = BatchDFN(name, N, cell_params={"k_n": k_n}, long_step_above=np.inf)
    assert bm.long_step_above == np.inf and all(m.long_step_above == np.inf for m in bm.models)
    bs, out = bm.step(bm.initial_state(soc=0.8), bm.one_c, dt)
    for i, m in enumerate(_single_models(name, True, {"k_n": k_n}, N)):
        m.long_step_above = np.inf
        s_ref, o_ref = m.step(m.initial_state(soc=0.8), m.one_c, float(dt[i]))
        _assert_cell_equal(bm, bs, i, s_ref, o_ref.as_dict(), out)


def test_simulate_until_per_cell_equals_the_single_models():
    """Each cell's segment is exactly its model's ``simulate_until`` (event, step counts,
    trajectory, end state), in one thread or two; a cell's domain error is its status while
    the others run; skipped cells keep their state; bad arguments are named."""
    N = 3
    k_n = get_params("chen2020").k_n * np.array([0.8, 1.0, 1.25])
    refs = _single_models("chen2020", False, {"k_n": k_n}, N)
    current = np.array([1.0, -1.0, 2.0]) * refs[0].one_c
    soc = np.array([1.0, 0.1, 0.9])
    two = [2] if numba.config.NUMBA_NUM_THREADS >= 2 else []
    for threads in [1, *two]:
        bm = BatchDFN("chen2020", N, cell_params={"k_n": k_n}, thermal=False, threads=threads)
        res = bm.simulate_until(bm.initial_state(soc=soc), current, 20000.0, stop="voltage")
        assert res.ok.all() and res.events == ["voltage_min", "voltage_max", "voltage_min"]
        for i, m in enumerate(refs):
            seg = m.simulate_until(m.initial_state(soc=soc[i]), current[i], 20000.0, "voltage")
            got = res.segments[i]
            assert (got.event, got.n_steps, got.n_rejected) == (
                seg.event,
                seg.n_steps,
                seg.n_rejected,
            )
            np.testing.assert_array_equal(got.trajectory["voltage"], seg.trajectory["voltage"])
            np.testing.assert_array_equal(got.state.x, seg.state.x)
            np.testing.assert_array_equal(res.state.x[i], seg.state.x)
            assert res.state.time[i] == seg.state.time
    # the paper cell's 1C discharge from 100 % leaves the domain before v_min
    bm = BatchDFN("paper", 3)
    bs = bm.initial_state(soc=np.array([1.0, 0.5, 0.5]))
    res = bm.simulate_until(bs, bm.one_c, np.array([4000.0, 300.0, 4000.0]), stop="voltage",
                            active=np.array([True, True, False]))  # fmt: skip
    assert res.status.tolist() == [CellStatus.DOMAIN_ERROR, CellStatus.OK, CellStatus.SKIPPED]
    assert isinstance(res.errors[0], ModelDomainError) and res.segments[0] is None
    assert res.events == [None, None, None] and res.segments[1].time == pytest.approx(300.0)
    np.testing.assert_array_equal(res.state.x[0], bs.x[0])
    np.testing.assert_array_equal(res.state.x[2], bs.x[2])
    with pytest.raises(ValueError, match="duration must be > 0"):
        bm.simulate_until(bs, bm.one_c, np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="current must be a scalar or have shape"):
        bm.simulate_until(bs, np.ones(2), 10.0)
    with pytest.raises(ValueError, match="rtol"):
        bm.simulate_until(bs, bm.one_c, 10.0, rtol=1.0)
    with pytest.raises((TypeError, ValueError), match="stop"):
        bm.simulate_until(bs, bm.one_c, 10.0, stop=3.0)


def test_from_model_takes_every_option_of_the_model():
    opts = dict(long_step_above=120.0, long_step_rtol=1e-3, long_step_vtol=2e-4)
    m = DFN("paper", thermal=False, mesh=(8, 5, 8), newton_tol=1e-10, max_newton=9,
            max_substeps=7, **opts)  # fmt: skip
    bm = BatchDFN.from_model(m, 2, cell_params={"k_n": [1e-5, 2e-5]}, backend="loop")
    opts = ("thermal", "mesh", "particle", "newton_tol", "max_newton", "max_substeps",
            "long_step_above", "long_step_rtol", "long_step_vtol")  # fmt: skip
    for cell in bm.models:
        assert all(getattr(cell, o) == getattr(m, o) for o in opts)
    assert bm.backend == "loop" and bm.params is m.params
    with pytest.raises(TypeError, match="model: must be a DFN"):
        BatchDFN.from_model("paper", 2)


def test_stack_unstack_loop_backend_and_threads_agree():
    bm = BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 2e-5, 3e-5]})
    loop = BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 2e-5, 3e-5]}, backend="loop")
    one_thread = BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 2e-5, 3e-5]}, threads=1)
    singles = [bm.model_of(i).initial_state(soc=s) for i, s in enumerate((0.3, 0.5, 0.7))]
    a = bm.stack(singles)
    b = loop.stack(singles)
    c = one_thread.stack(singles)
    I = np.array([1.0, -1.0, 2.0]) * bm.one_c
    for _ in range(15):
        a, oa = bm.step(a, I, 1.0)
        b, ob = loop.step(b, I, 1.0)
        c, oc = one_thread.step(c, I, 1.0)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.x, c.x)
    np.testing.assert_array_equal(oa.matrix, ob.matrix)
    back = bm.unstack(a)
    assert [s.time for s in back] == [15.0] * 3
    assert all(s.signature is bm.model_of(i).signature for i, s in enumerate(back))
    # a single model continues a cell of the batch exactly
    s_next, o_next = bm.model_of(2).step(back[2], float(I[2]), 1.0)
    a2, oa2 = bm.step(a, I, 1.0)
    _assert_cell_equal(bm, a2, 2, s_next, o_next.as_dict(), oa2)
    assert oa2.cell(2) == pytest.approx(o_next.as_dict(), rel=1e-12)
    fresh = bm.model_of(0).initial_state(soc=0.9)
    np.testing.assert_array_equal(bm.replace_cells(a, [0], [fresh]).x[0], fresh.x)
    with pytest.raises(ValueError, match=r"states\[0\] was made by another model"):
        bm.replace_cells(a, [0], [back[1]])  # cell 1's parameters, not cell 0's
    # equal per-cell values give the same signature as a DFN built directly
    direct = DFN(dataclasses.replace(get_params("paper"), k_n=2e-5))
    assert bm.model_of(1).signature is direct.signature
    # cells with equal values share one model
    shared = BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 2e-5, 1e-5]}, backend="loop")
    assert len(shared.models) == 2 and shared.param_index.tolist() == [0, 1, 0]
    assert shared.model_of(2) is shared.model_of(0)
    if numba.config.NUMBA_NUM_THREADS >= 2:
        two = BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 2e-5, 3e-5]}, threads=2)
        d = two.stack(singles)
        for _ in range(15):
            d, _ = two.step(d, I, 1.0)
        np.testing.assert_array_equal(a.x, d.x)


def test_margins_batch_equal_single_margins():
    bm = BatchDFN("paper", 3)
    bs = bm.initial_state(soc=np.array([0.3, 0.6, 0.85]))
    bs, out = bm.step(bs, np.array([-2.0, 1.0, -1.0]) * bm.one_c, 1.0)
    cs = constraints.default_for(bm.params)
    M = cs.margins_batch(out)
    assert M.shape == (3, len(cs))
    D = cs.margins_batch(out, as_dict=True)
    for i in range(3):
        ref = cs.margins(bm.models[0].outputs(bm.cell_state(bs, i)))
        np.testing.assert_array_equal(M[i], list(ref.values()))
        assert {k: float(v[i]) for k, v in D.items()} == ref
    np.testing.assert_array_equal(cs.margins_batch(out.as_dict()), M)
    with pytest.raises(TypeError, match="outputs"):
        cs.margins_batch([1.0, 2.0])


def test_bad_inputs_are_named():
    bm = BatchDFN("paper", 3)
    bs = bm.initial_state(soc=0.5)
    with pytest.raises(ValueError, match=r"current must be a scalar or have shape \(3,\)"):
        bm.step(bs, np.ones(4))
    with pytest.raises(ValueError, match=r"current is non-finite at cells \[1\]"):
        bm.step(bs, np.array([1.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="current"):
        bm.step(bs, np.inf)
    with pytest.raises(TypeError, match="current"):
        bm.step(bs, np.array(["a", "b", "c"]))
    with pytest.raises(ValueError, match="dt must be > 0"):
        bm.step(bs, 1.0, np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="dt"):
        bm.step(bs, 1.0, -1.0)
    with pytest.raises(ValueError, match="active"):
        bm.step(bs, 1.0, active=np.array([1, 0, 1]))
    for other, why in (
        (BatchDFN("paper", 4), "3 cells instead of 4"),
        (BatchDFN("paper", 3, thermal=False), "cell 0: thermal=True instead of thermal=False"),
        (BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 1e-5, 2e-5]}), "cell 2: .*'k_n'"),
    ):
        with pytest.raises(ValueError, match=f"made by another BatchDFN: {why}"):
            other.step(bs, 1.0)
    for owner in (None, np.zeros(3), (np.zeros(3),) * 3, ("sig",) * 3):
        with pytest.raises(ValueError, match="no batch signature"):
            bm.step(dataclasses.replace(bs, owner=owner), 1.0)
    with pytest.raises(ValueError, match="must be a BatchState.*stack"):
        bm.step(bm.models[0].initial_state(soc=0.5), 1.0)
    with pytest.raises(ValueError, match=r"states\[1\] was made by another model"):
        bm.stack([bm.models[0].initial_state(soc=0.5), DFN("marquis2019").initial_state(soc=0.5),
                  bm.models[0].initial_state(soc=0.5)])  # fmt: skip
    with pytest.raises(ValueError, match="cell_params: 'brug' cannot vary"):
        BatchDFN("paper", 2, cell_params={"brug": [1.5, 1.6]})
    with pytest.raises(ValueError, match=r"cell_params\['k_n'\] must have shape \(2,\)"):
        BatchDFN("paper", 2, cell_params={"k_n": [1e-5, 2e-5, 3e-5]})
    with pytest.raises(ValueError, match=r"cell_params\['k_n'\] has a non-finite"):
        BatchDFN("paper", 2, cell_params={"k_n": [1e-5, np.nan]})
    with pytest.raises(ValueError, match="n_cells must be >= 1"):
        BatchDFN("paper", 0)
    with pytest.raises(ValueError, match="threads must be >= 1"):
        BatchDFN("paper", 2, threads=0)
    with pytest.raises(ValueError, match="backend"):
        BatchDFN("paper", 2, backend="gpu")
    with pytest.raises(ValueError, match=r"soc must be a scalar or have one value per cell"):
        bm.initial_state(soc=[0.5, 0.5])
    with pytest.raises(ValueError, match="cell 2: soc must be in"):
        bm.initial_state(soc=[0.5, 0.5, 1.5])
    with pytest.raises(ValueError, match=r"cells: indices must be in \[0, 2\]"):
        bm.reset(bs, [3], soc=0.5)
    with pytest.raises(ValueError, match="cells: duplicate"):
        bm.reset(bs, [1, 1], soc=0.5)
    # batch states are read-only and untouched by refused calls
    assert isinstance(bs, BatchState)
    with pytest.raises(ValueError):
        bs.x[0, 0] = 1.0
    assert bs.time.tolist() == [0.0, 0.0, 0.0]


def test_malformed_batch_states_are_refused_and_named():
    """A batch state not made by the batch (``dataclasses.replace`` keeps the owner token) is
    checked like a foreign single State: dtype, shape and layout of every field, then each
    cell's State against its model (finite, ``dt_prev > 0``, inside the domain). Before,
    NaN rows stepped into NaN outputs, and too few rows were read out of bounds."""
    bm = BatchDFN("paper", 3)
    bs, _ = bm.step(bm.initial_state(soc=0.5), bm.one_c, 1.0)
    row1 = np.arange(3)[:, None] == 1
    x_out = bs.x.copy()
    x_out[1, 0] = -1.0  # c_e <= 0 in the first electrolyte cell
    cases = [
        (dict(x=np.where(row1, np.nan, bs.x)), r"state \(cell 1\)\.x has a non-finite"),
        (dict(x=x_out), r"state \(cell 1\): c_e = -1 <= 0"),
        (dict(x=bs.x[:, :-1].copy()), r"state\.x must have shape \(3, 86\), got \(3, 85\)"),
        (dict(x=bs.x[:2].copy()), r"state\.x must have shape \(3, 86\), got \(2, 86\)"),
        (dict(time=[0.0, 0.0, 0.0]), "state.time must be a float64 array, got list"),
        (dict(x=bs.x.astype(np.float32)), "state.x must be a float64 array, got dtype float32"),
        (dict(z=np.where(row1, np.inf, bs.z)), r"state \(cell 1\)\.z has a non-finite"),
        (dict(dt_prev=np.array([1.0, -1.0, 1.0])), r"state \(cell 1\)\.dt_prev must be > 0"),
        (dict(sens=np.full_like(bs.sens, np.nan)), r"state \(cell 0\)\.sens has a non-finite"),
        (dict(has_sens=np.ones(3, dtype=np.int64)), "state.has_sens must be a bool array"),
        (dict(x=np.asfortranarray(bs.x)), "state.x must be a contiguous array"),
        (dict(time=np.array([1.0, np.nan, 1.0])), r"state \(cell 1\)\.time is non-finite"),
    ]
    for change, match in cases:
        bad = dataclasses.replace(bs, **change)
        with pytest.raises(ValueError, match=match):
            bm.step(bad, bm.one_c, 1.0)
        with pytest.raises(ValueError, match=match):
            bm.reset(bad, [0], soc=0.5)
        with pytest.raises(ValueError, match=match):
            bm.cell_state(bad, 0)
    # a well-formed copy passes (and steps exactly as the original); NaN marks a cell
    # without history (dt_prev) or an unknown previous current
    same = dataclasses.replace(bs, x=bs.x.copy(), dt_prev=np.array([np.nan, 1.0, 1.0]))
    a, out_a = bm.step(same, bm.one_c, 1.0)
    assert out_a.ok.all()
    b, _ = bm.step(dataclasses.replace(bs), bm.one_c, 1.0)
    c, _ = bm.step(bs, bm.one_c, 1.0)
    np.testing.assert_array_equal(b.x, c.x)


def test_threads_from_the_environment(monkeypatch):
    monkeypatch.delenv("BATTERY_ENV_THREADS", raising=False)
    assert BatchDFN("paper", 2, backend="loop").threads == 1  # threads are opt-in
    monkeypatch.setenv("BATTERY_ENV_THREADS", "1")
    assert BatchDFN("paper", 2, backend="loop").threads == 1
    assert BatchDFN("paper", 2, threads=1, backend="loop").threads == 1
    monkeypatch.setenv("BATTERY_ENV_THREADS", "many")
    with pytest.raises(ValueError, match="BATTERY_ENV_THREADS must be an integer"):
        BatchDFN("paper", 2, backend="loop")
    monkeypatch.setenv("BATTERY_ENV_THREADS", "0")
    with pytest.raises(ValueError, match=r"^BATTERY_ENV_THREADS \(the default of threads\) must"):
        BatchDFN("paper", 2, backend="loop")
    monkeypatch.setenv("BATTERY_ENV_THREADS", "9999")
    with pytest.raises(ValueError, match=r"^BATTERY_ENV_THREADS .* must be <= "):
        BatchDFN("paper", 2, backend="loop")
    with pytest.raises(ValueError, match=r"^threads must be <= "):
        BatchDFN("paper", 2, threads=9999, backend="loop")


def test_threaded_and_serial_kernels_have_their_own_cache_entries():
    """numba's on-disk cache is keyed by function name and line, not by ``parallel``: one
    name would let the serial build be loaded for the threaded kernel (it was, once)."""
    from battery_env.model import kernel_batch

    par, ser = kernel_batch.batch_step, kernel_batch.batch_step_serial
    assert par.targetoptions.get("parallel") is True
    assert not ser.targetoptions.get("parallel", False)
    assert par.py_func.__qualname__ != ser.py_func.__qualname__
    assert par.py_func.__code__.co_code == ser.py_func.__code__.co_code


def test_row_states_are_read_only_views_equal_to_cell_states():
    """BatchDFN._row_states (the vector env's per-cell States): the same fields as
    cell_state, as read-only views of the batch arrays, trusted by the cell's model (with and
    without history)."""
    bm = BatchDFN("paper", 3, cell_params={"k_n": [1e-5, 2e-5, 1e-5]})
    bs0 = bm.initial_state(soc=0.5)
    bs1, _ = bm.step(bs0, np.array([10.0, -20.0, 5.0]), 1.0)
    for bs in (bs0, bs1):
        views = bm._row_states(bs, [2, 0, 1])
        for i, s in zip([2, 0, 1], views, strict=True):
            ref = bm.cell_state(bs, i)
            for fld in ("time", "current", "dt_prev", "current_prev"):
                assert getattr(s, fld) == getattr(ref, fld), fld
            for fld in ("x", "z", "x_prev", "z_prev", "sens"):
                a, b = getattr(s, fld), getattr(ref, fld)
                assert (a is None) == (b is None), fld
                if a is not None:
                    assert np.array_equal(a, b) and not a.flags.writeable, fld
            m = bm.model_of(i)
            assert m.check_state(s) is s and s.signature is m.signature
            s2, _ = m.step(s, 1.0, 1.0)  # steps as a single State
            assert s2.time == s.time + 1.0


def test_concatenate_and_take_move_rows_between_batches():
    k = [1e-5, 2e-5]
    small = BatchDFN("paper", 2, cell_params={"k_n": k})
    big = BatchDFN("paper", 4, cell_params={"k_n": k + k})
    s1 = small.initial_state(soc=[0.3, 0.6])
    s2 = small.initial_state(soc=[0.4, 0.8])
    joined = big.concatenate([(small, s1), (small, s2)])
    np.testing.assert_array_equal(joined.x, np.concatenate([s1.x, s2.x]))
    I = np.array([1.0, -2.0, 0.5, -1.0]) * big.one_c
    stepped, out = big.step(joined, I, 1.0)
    back = small.take(big, stepped, slice(2, 4))
    ref, ref_out = small.step(s2, I[2:], 1.0)
    # the same rows through the same kernel: equal to the bit
    np.testing.assert_array_equal(back.x, ref.x)
    np.testing.assert_array_equal(out.matrix[:, 2:], ref_out.matrix)
    small.step(back, I[2:], 1.0)  # a state of `small` now
    np.testing.assert_array_equal(small.take(big, stepped, [2, 1]).x, stepped.x[[2, 1]])
    # rows of another model, wrong counts and foreign states are refused by name
    swapped = BatchDFN("paper", 2, cell_params={"k_n": k[::-1]})
    with pytest.raises(ValueError, match=r"parts\[0\]: a row's model is not interchangeable"):
        big.concatenate([(swapped, swapped.initial_state(soc=0.5)), (small, s2)])
    with pytest.raises(ValueError, match="parts: 2 cells in all"):
        big.concatenate([(small, s1)])
    with pytest.raises(ValueError, match=r"parts\[1\]"):
        big.concatenate([(small, s1), (small, joined)])
    with pytest.raises(ValueError, match="rows: 3 rows for 2 cells"):
        small.take(big, stepped, [0, 1, 2])
    with pytest.raises(ValueError, match="rows: a row's model is not interchangeable"):
        small.take(big, stepped, [1, 0])


@pytest.mark.parametrize("n_cells", [1, 11])
def test_threaded_chunks_cover_every_cell_once(n_cells):
    """The threaded kernel cuts the cells into chunks (a few per thread, uneven here): every
    cell is stepped once per call, bit for bit as the serial kernel and its single model,
    and an inactive cell keeps its state."""
    cp = {"k_n": np.resize([1e-5, 2e-5, 3e-5], n_cells)}  # three distinct models
    serial = BatchDFN("paper", n_cells, cell_params=cp, threads=1)
    threaded = BatchDFN("paper", n_cells, cell_params=cp, threads=2)
    socs = np.linspace(0.3, 0.7, n_cells)
    a = serial.initial_state(soc=socs)
    b = threaded.initial_state(soc=socs)
    singles = [serial.model_of(i).initial_state(soc=float(socs[i])) for i in range(n_cells)]
    rng = np.random.default_rng(3)
    act = np.ones(n_cells, dtype=bool)
    act[n_cells // 2] = n_cells == 1  # one cell held (unless it is the only one)
    for _ in range(8):
        I = rng.uniform(-1.5, 1.5, n_cells) * serial.one_c
        a, oa = serial.step(a, I, 1.0, active=act)
        b, ob = threaded.step(b, I, 1.0, active=act)
        np.testing.assert_array_equal(oa.matrix, ob.matrix)
        np.testing.assert_array_equal(oa.status, ob.status)
        for f in ("x", "z", "sens", "time"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        for i in np.flatnonzero(act).tolist():
            singles[i], out = serial.model_of(i).step(singles[i], float(I[i]), 1.0)
            _assert_cell_equal(threaded, b, i, singles[i], out.as_dict(), ob)
    assert (b.time[act] == 8.0).all() and (b.time[~act] == 0.0).all()


def test_pickled_and_identical_batches_share_states():
    """A batch state survives pickling and deep copies (read-only, checked again on first
    use) and is advanced, to the same bits, by its batch, an unpickled copy of the batch and
    an identical batch built anew, as a single State is by an identical DFN; a corrupted
    copy of an unpickled state is refused by cell."""
    k_n = [1e-5, 2e-5, 3e-5]
    bm = BatchDFN("paper", 3, cell_params={"k_n": k_n})
    bs, _ = bm.step(bm.initial_state(soc=0.5), bm.one_c)
    ref, _ = bm.step(bs, 2.0 * bm.one_c)
    bs2 = pickle.loads(pickle.dumps(bs))
    assert not bs2.x.flags.writeable and not copy.deepcopy(bs).x.flags.writeable
    for batch, state in (
        (bm, bs2),
        (bm, copy.deepcopy(bs)),
        (pickle.loads(pickle.dumps(bm)), bs),
        (BatchDFN("paper", 3, cell_params={"k_n": k_n}), bs2),
    ):
        new, _ = batch.step(state, 2.0 * batch.one_c)
        for f in ("x", "z", "x_prev", "z_prev", "sens", "time"):
            np.testing.assert_array_equal(getattr(new, f), getattr(ref, f))
    x = np.array(bs2.x)
    x[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"cell 1"):
        bm.step(dataclasses.replace(bs2, x=x), bm.one_c)


def test_batch_outputs_pickle_and_copy():
    """Outputs (with a cell's model error) survive pickling and copies, read-only."""
    bm = BatchDFN("paper", 2)
    bs = bm.initial_state(soc=np.array([0.5, 0.999]))
    _, out = bm.step(bs, np.array([1.0, -5.0]) * bm.one_c, 30.0)
    assert out.status.tolist() == [CellStatus.OK, CellStatus.DOMAIN_ERROR]
    for back in (pickle.loads(pickle.dumps(out)), copy.deepcopy(out), copy.copy(out)):
        np.testing.assert_array_equal(back.matrix, out.matrix)
        np.testing.assert_array_equal(back.status, out.status)
        assert isinstance(back.errors[1], ModelDomainError) and back.errors[0] is None
        assert not back.voltage.flags.writeable


def test_outputs_inventory_windows_and_signature_per_cell():
    """``outputs`` without a step equals each cell's ``DFN.outputs`` and the outputs a step
    of no active cell reports; ``lithium_inventory``, ``soc_window`` and ``signature`` are
    each cell's model's."""
    k_n = np.array([1e-5, 3e-5, 1e-5])
    bm = BatchDFN("paper", 3, cell_params={"k_n": k_n, "eps_s_n": [0.5, 0.6, 0.7]})
    bs = bm.initial_state(soc=np.array([0.3, 0.6, 0.9]))
    bs, _ = bm.step(bs, np.array([1.0, -2.0, 0.5]) * bm.one_c, 5.0)
    out = bm.outputs(bs)
    _, held = bm.step(bs, 0.0, active=np.zeros(3, dtype=bool))
    np.testing.assert_array_equal(out.matrix, held.matrix)
    assert out.status.tolist() == [0, 0, 0] and out.errors == (None,) * 3
    inv = bm.lithium_inventory(bs)
    for i in range(3):
        m = bm.model_of(i)
        s = bm.cell_state(bs, i)
        assert out.cell(i) == m.outputs(s).as_dict()
        assert {k: float(v[i]) for k, v in inv.items()} == m.lithium_inventory(s)
        assert tuple(bm.soc_window[i]) == m.soc_window
        assert bm.signature[i] is m.signature
    assert len({tuple(w) for w in bm.soc_window}) == 3  # eps_s_n moves the window
    assert not bm.soc_window.flags.writeable and bs.owner is bm.signature
    with pytest.raises(ValueError, match="BatchState"):
        bm.outputs(bm.cell_state(bs, 0))


@pytest.mark.parametrize("name", ["paper", "chen2020", "prada2013"])
def test_lithium_is_conserved_in_every_cell(name):
    """Eight cells with spread kinetics and solid diffusion, 200 1 s steps of currents
    changing every 10 s (+-1.5C, two threads) and one 600 s long step: every cell's total
    lithium (solid + electrolyte) stays within 1e-12 of its start (measured: 1.1e-14 to
    7.7e-14)."""
    rng = np.random.default_rng(0)
    base = get_params(name)
    spread = {
        "k_n": base.k_n * rng.uniform(0.7, 1.4, 8),
        "D_s_p": base.D_s_p * rng.uniform(0.7, 1.4, 8),
    }
    bm = BatchDFN(name, 8, cell_params=spread, thermal=False, threads=2)
    bs = bm.initial_state(soc=rng.uniform(0.3, 0.7, 8))
    inv0 = bm.lithium_inventory(bs)["total"]
    I = np.zeros(8)
    for k in range(200):
        if k % 10 == 0:
            I = rng.uniform(-1.5, 1.5, 8) * bm.one_c
        bs, out = bm.step(bs, I, 1.0)
        assert out.ok.all()
    bs, out = bm.step(bs, 0.3 * bm.one_c, 600.0)
    assert out.ok.all()
    drift = np.abs(bm.lithium_inventory(bs)["total"] / inv0 - 1.0)
    assert drift.max() < 1e-12, drift
