"""Threads of the batched kernel (chunks claimed by workers, concurrent callers) and per-row
errors of BatchStepper.step_cells (what BatchUKF uses instead of stepping a failed point
again)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from battery_env import DFN, BatchDFN, ModelDomainError, constraints
from battery_env.envs.vector import BatchStepper
from battery_env.estimation import UKF, BatchUKF
from battery_env.model import kernel_batch


@pytest.mark.parametrize(
    ("n_cells", "n_workers", "expected"),
    [(1, 2, 1), (5, 1, 1), (3, 2, 2), (8, 2, 2), (37, 2, 10), (256, 2, 64), (256, 8, 64)],
)
def test_chunk_counts(n_cells, n_workers, expected):
    """One chunk for one worker; else about CHUNK_CELLS cells per chunk, at least one chunk
    per worker and at most one per cell."""
    assert kernel_batch.CHUNK_CELLS == 4
    assert kernel_batch.n_chunks_for(n_cells, n_workers) == expected


@pytest.mark.parametrize(("n_chunks", "n_workers"), [(1, 1), (37, 1), (37, 2), (5, 4), (2, 9)])
def test_claimed_chunks_step_every_cell_once_bit_for_bit(n_chunks, n_workers):
    """Any cut of 37 cells into chunks, claimed by any number of workers (threaded kernel,
    2 threads, and the serial one): every cell stepped exactly once, the same bits as the
    serial kernel in one chunk (a cell stepped twice would have advanced 2 s)."""
    n = 37
    bm = BatchDFN("paper", n, cell_params={"k_n": np.resize([1e-5, 2e-5, 3e-5], n)}, threads=2)
    rng = np.random.default_rng(5)
    bs = bm.initial_state(soc=np.linspace(0.3, 0.7, n))
    bs, _ = bm.step(bs, rng.uniform(-1, 1, n) * bm.one_c, 1.0)  # a history for BDF2
    I = rng.uniform(-2, 2, n) * bm.one_c
    h = np.ones(n)
    act = np.ones(n, dtype=bool)
    act[7] = False  # one held cell: copied, not stepped
    fk = bm._fast

    def run(kernel, chunks, workers):
        saved = kernel_batch.n_chunks_for, kernel_batch.batch_step, bm.threads
        kernel_batch.n_chunks_for = lambda N, w: chunks
        kernel_batch.batch_step = kernel
        bm.threads = workers
        try:
            return fk.step(bs, I, h, act, parallel=True)
        finally:
            kernel_batch.n_chunks_for, kernel_batch.batch_step, bm.threads = saved

    ref_new, ref_out, ref_st, ref_other = run(kernel_batch.batch_step_serial, 1, 1)
    assert ref_other == 1 and ref_st[7] == kernel_batch.K_SKIPPED
    assert (ref_new["time"][act] == 2.0).all() and ref_new["time"][7] == 1.0
    import numba

    numba.set_num_threads(2)
    for kernel in (kernel_batch.batch_step, kernel_batch.batch_step_serial):
        new, out, st, other = run(kernel, n_chunks, n_workers)
        assert other == ref_other
        np.testing.assert_array_equal(st, ref_st)
        np.testing.assert_array_equal(out, ref_out)
        for f, a in ref_new.items():
            np.testing.assert_array_equal(new[f], a, err_msg=f)


def test_threads_one_and_two_give_the_same_bits_over_a_trajectory():
    """N = 64 cells through current jumps every step, 1 and 2 threads: identical outputs,
    states and margins at every step."""
    n = 64
    one = BatchDFN("paper", n, threads=1)
    two = BatchDFN("paper", n, threads=2)
    cs = constraints.default_for(one.params)
    rng = np.random.default_rng(11)
    a = one.initial_state(soc=0.5)
    b = two.initial_state(soc=0.5)
    for _ in range(6):
        I = rng.uniform(-3, 3, n) * one.one_c
        a, oa = one.step(a, I, 1.0)
        b, ob = two.step(b, I, 1.0)
        np.testing.assert_array_equal(oa.matrix, ob.matrix)
        np.testing.assert_array_equal(cs.margins_batch(oa), cs.margins_batch(ob))
        for f in ("x", "z", "x_prev", "z_prev", "sens", "time", "current"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


_CONCURRENT = textwrap.dedent(
    """
    import threading
    import numba
    import numpy as np
    from battery_env import BatchDFN

    bms = [BatchDFN("paper", 8, threads=2) for _ in range(2)]
    currents = [bm.one_c * np.linspace(0.5, 1.5 + k, 8) for k, bm in enumerate(bms)]

    def run(k, out):
        s = bms[k].initial_state(soc=0.5)
        for _ in range(60):
            s, o = bms[k].step(s, currents[k])
        out[k] = s

    seq, par = {}, {}
    for k in range(2):
        run(k, seq)
    ts = [threading.Thread(target=run, args=(k, par)) for k in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    same = all(np.array_equal(seq[k].x, par[k].x) and np.array_equal(seq[k].z, par[k].z)
               for k in range(2))
    print(numba.threading_layer(), same)
    """
)


def test_threaded_batches_stepped_from_two_python_threads_at_once():
    """Two threaded batches stepped in two Python threads at once, on numba's workqueue
    layer (which aborts the process on concurrent parallel launches): the calls take turns
    and give the bits of stepping one batch after the other."""
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue", NUMBA_NUM_THREADS="2")
    run = subprocess.run(
        [sys.executable, "-c", _CONCURRENT], env=env, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["workqueue", "True"], run.stdout


def test_margins_batch_equals_margins_from_a_mapping():
    """The precomputed rows of margins_batch: the same values as through the
    ``{output: array}`` path and as every cell's own margins (a 1C discharge's cells)."""
    bm = BatchDFN("paper", 5)
    cs = constraints.default_for(bm.params)
    bs = bm.initial_state(soc=np.linspace(0.2, 0.9, 5))
    bs, out = bm.step(bs, bm.one_c, 1.0)
    m = cs.margins_batch(out)
    assert m.shape == (5, len(cs)) and np.isfinite(m).all()
    np.testing.assert_array_equal(m, cs.margins_batch(out.as_dict()))
    for i in range(5):
        single = cs.margins(out.cell(i))
        np.testing.assert_array_equal(m[i], [single[c.name] for c in cs])
    d = cs.margins_batch(out, as_dict=True)
    assert list(d) == list(cs.names)


def _failing_rows(model: DFN):
    """Three cells: two stepped fine, one at 8C from SOC 0.16 (its step leaves the domain)."""
    states = [model.initial_state(soc=s) for s in (0.5, 0.16, 0.6)]
    currents = [model.one_c, 8.0 * model.one_c, -model.one_c]
    return states, currents


@pytest.mark.parametrize("min_batch", [2, 10])
def test_step_cells_reports_each_failed_rows_error(min_batch):
    """step_cells(..., errors=True): the rows that step equal model.step; a failed row
    gives the error model.step raises for it (type and message), batched (min_batch 2) or
    through the single loop (min_batch 10); without ``errors`` the row is None."""
    model = DFN("paper")
    stepper = BatchStepper(model, 3, min_batch=min_batch)
    states, currents = _failing_rows(model)
    res = stepper.step_cells([0, 1, 2], states, currents, 1.0, True)
    with pytest.raises(ModelDomainError) as want:
        model.step(states[1], currents[1], 1.0)
    assert type(res[1]) is type(want.value) and str(res[1]) == str(want.value)
    for i in (0, 2):
        s_ref, o_ref = model.step(states[i], currents[i], 1.0)
        np.testing.assert_array_equal(res[i][0].x, s_ref.x)
        assert res[i][1].as_dict() == o_ref.as_dict()
    again = BatchStepper(model, 3, min_batch=min_batch)
    assert again.step_cells([0, 1, 2], states, currents, 1.0)[1] is None


def test_batch_ukf_takes_failed_sigma_points_errors_from_the_batch():
    """Sigma points whose steps leave the domain (8C from SOC 0.3, 3C charge from 0.95):
    the filter gets their errors from the batched call, with no single step of its model
    to learn them, and ends as the single filters do."""
    model = DFN("paper")
    cases = [(0.3, 8.0), (0.95, -3.0), (0.6, 1.0)]
    kw = {"soc_std0": 0.2}
    batch = BatchUKF(model, 3, initial_state=[model.initial_state(soc=g) for g, _ in cases],
                     **kw)  # fmt: skip
    singles = [UKF(DFN("paper"), initial_state=model.initial_state(soc=g), **kw)
               for g, _ in cases]  # fmt: skip
    calls = []
    step = model.step
    model.step = lambda *a, **k: calls.append(1) or step(*a, **k)  # the filter's own model
    try:
        batch.predict([c * model.one_c for _, c in cases])
    finally:
        del model.step
    assert calls == []  # every failed point's error came with the batch
    for f, (_, c) in zip(singles, cases, strict=True):
        f.predict(c * model.one_c)
    for c in range(3):
        assert batch.filters[c].sigma_intervals == singles[c].sigma_intervals
        np.testing.assert_array_equal(batch.filters[c]._P, singles[c]._P)
    assert min(singles[0].sigma_intervals[0]) < 0.6 * singles[0].interval  # points failed
