"""Compiled batched step: the single-cell kernels of :mod:`~battery_env.model.kernel`, threaded
over cells with ``numba.prange``.

Each cell runs exactly the first attempt of :meth:`DFN._bdf_step` (BDF2, or backward Euler
without history; the Newton predictor with the current-change sensitivity and its level
shift), through the same compiled functions (:func:`~battery_env.model.kernel.bdf_guess`,
:func:`~battery_env.model.kernel.shift_levels`,
:func:`~battery_env.model.kernel.newton_step`, :func:`~battery_env.model.kernel.scalar_outputs`)
on its own :class:`~battery_env.model.kernel.KernelData`. Per-cell parameter values travel as
stacked arrays, one row per distinct model, and ``pidx[i]`` picks cell ``i``'s row. A cell
whose attempt fails (Newton failure, a domain exit, voltage <= 0) is flagged and left to
the caller (:class:`~battery_env.model.batch.BatchDFN`), which falls back to the single
model's Python rescue for that cell only.

Threads: the cells are cut into small contiguous chunks, and each of ``n_workers`` workers
(one per thread) claims the next unclaimed chunk with an atomic counter until none is left,
stepping its cells in work arrays it allocated once
(:func:`~battery_env.model.kernel.newton_step_ws`), so no cell allocates. numba's own
``prange`` schedule is static (the OpenMP layer gives each thread one contiguous block of
the iterations whatever their number), so a thread that the operating system preempts, or
that drew the slow cells, would hold the whole call up; claimed chunks let the other thread
take over its share. Which thread steps a cell does not change its arithmetic: the results
are the same bits for any number of threads.

Threaded calls from several Python threads at once (two envs stepped in two threads) take
turns: numba's ``workqueue`` layer, the fallback where neither TBB nor OpenMP is installed
and the layer the :class:`~battery_env.model.batch.BatchDFN` docs suggest on shared
machines, aborts the process on concurrent parallel launches, and the other layers would
only oversubscribe the cores.
"""

from __future__ import annotations

import contextlib
import threading
import types

import numpy as np
from numba import njit, prange
from numba.core import types as nbt
from numba.extending import intrinsic

from . import condensed as _cd
from . import kernel as _k
from . import kernel_reuse as _kr
from .condensed import Condensation
from .kernel import KernelData, OutputData

#: status codes written by :func:`batch_step` (besides 0: stepped)
K_SKIPPED = -1  # inactive cell, copied
# > 0: the single kernel's Newton status (1-6), or 8: voltage <= 0 after a converged step
K_VOLTAGE = 8

#: held around every threaded :func:`batch_step` call (see the module docstring)
PARALLEL_LOCK = threading.Lock()

#: cells per chunk claimed by a thread of :func:`batch_step` (the claim is one atomic add,
#: nothing next to a cell's ~80 us step; small chunks balance the threads' loads finely)
CHUNK_CELLS = 4


@intrinsic
def claim(typingctx, counter):  # pragma: no cover - compiled
    """``counter[0] += 1`` as one atomic operation; returns the old value (the claimed
    chunk). ``counter``: a 1-D int64 array shared by the threads."""
    if not (isinstance(counter, nbt.Array) and counter.dtype == nbt.int64):
        return None

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        one = context.get_constant(nbt.int64, 1)
        return builder.atomic_rmw("add", ary.data, one, "seq_cst")

    return nbt.int64(counter), codegen


def n_chunks_for(n_cells: int, n_workers: int) -> int:
    """Chunks of :func:`batch_step` for ``n_cells`` cells and ``n_workers`` threads: one
    with one worker, else about :data:`CHUNK_CELLS` cells each (at least one per worker)."""
    if n_workers <= 1 or n_cells <= 1:
        return 1
    return min(n_cells, max(n_workers, -(-n_cells // CHUNK_CELLS)))


# _cell_kd / _cell_od below spell out the fields by position
if len(KernelData._fields) != 30 or len(OutputData._fields) != 16:  # pragma: no cover
    raise RuntimeError("kernel_batch: KernelData/OutputData changed; update _cell_kd/_cell_od")


@njit(cache=True, error_model="numpy")
def _cell_kd(kds, p):  # pragma: no cover - compiled
    """Cell row ``p`` of the stacked :class:`KernelData` fields (scalars are shared)."""
    return KernelData(
        kds[0][p],
        kds[1][p],
        kds[2][p],
        kds[3][p],
        kds[4][p],
        kds[5][p],
        kds[6][p],
        kds[7][p],
        kds[8][p],
        kds[9][p],
        kds[10][p],
        kds[11][p],
        kds[12][p],
        kds[13][p],
        kds[14][p],
        kds[15][p],
        kds[16][p],
        kds[17][p],
        kds[18][p],
        kds[19],
        kds[20][p],
        kds[21][p],
        kds[22][p],
        kds[23][p],
        kds[24][p],
        kds[25][p],
        kds[26],
        kds[27],
        kds[28][p],
        kds[29][p],
    )


@njit(cache=True, error_model="numpy")
def _cell_od(ods, p):  # pragma: no cover - compiled
    """Cell row ``p`` of the stacked :class:`OutputData` fields (after the 30 KernelData ones)."""
    return OutputData(
        ods[30][p],
        ods[31][p],
        ods[32][p],
        ods[33][p],
        ods[34][p],
        ods[35][p],
        ods[36][p],
        ods[37][p],
        ods[38][p],
        ods[39][p],
        ods[40][p],
        ods[41][p],
        ods[42][p],
        ods[43][p],
        ods[44][p],
        ods[45],
    )


@njit(parallel=True, cache=True, error_model="numpy")
def batch_step(
    X, Z, XP, ZP, SENS, TIME, CUR, CURP, DTP, HASS,
    I, H, ACT, pidx, thermal, tol, max_iter, project, v_pos, n_chunks, n_workers,
    use_cond, nfk, nik, c_sizes, c_rfull, c_ry, c_p0, c_py, c_jb, c_jr,
    Xn, Zn, XPn, ZPn, SENSn, TIMEn, CURn, CURPn, DTPn, HASSn, status, OUT,
    *data,
):  # fmt: skip  # pragma: no cover - compiled
    """Step every active cell once (see the module docstring); returns how many were not.

    Rows of cells that are not stepped (inactive or failed) are copied unchanged, their
    outputs are those of the old state. ``OUT`` is ``(n_outputs, N)``; ``v_pos`` the voltage
    row; ``n_chunks`` how many contiguous pieces the cells are cut into and ``n_workers``
    how many workers claim them (:func:`n_chunks_for`; the threads); ``use_cond``: solve
    with the particle unknowns condensed out (``c_*``, the fields of the models'
    :class:`~battery_env.model.condensed.Condensation`, ``nfk``/``nik`` its factorisation's
    sizes), as :meth:`CompiledEngine.newton <battery_env.model.compiled.CompiledEngine.newton>`
    does for models without the flux projection; ``data`` the stacked
    :class:`KernelData` fields then the :class:`OutputData` ones (separate arguments:
    numba's dispatcher types them far faster than nested tuples).
    """
    N = X.shape[0]
    nx = X.shape[1]
    nz = Z.shape[1]
    n = nx + nz
    n_out = OUT.shape[0]
    nf, ni = _k.newton_work_size(_cell_kd(data, pidx[0])) if N > 0 else (0, 0)
    ns = _k.shift_work_size(_cell_kd(data, pidx[0])) if N > 0 else 0
    # ``n_chunks`` contiguous chunks of cells, claimed one at a time by ``n_workers`` workers
    # (the first free worker takes the next chunk), each with its own work arrays allocated
    # once (no allocation per cell)
    n_chunks = max(1, min(N, n_chunks))
    n_workers = max(1, min(n_chunks, n_workers))
    counter = np.zeros(1, dtype=np.int64)
    for _w in prange(n_workers):
        fw = np.empty(nf)
        iw = np.empty(ni, dtype=np.int64)
        o = np.empty(n_out)
        y = np.empty(n)
        hist = np.empty(nx)
        sw = np.empty(ns)
        keep = np.empty(nfk)
        ikeep = np.zeros(nik, dtype=np.int64)
        meta = np.zeros(_kr.KEEP_META)
        guess = np.empty(n)
        cond = Condensation(c_sizes, c_rfull, c_ry, c_p0, c_py, c_jb, c_jr)
        c = claim(counter)
        while c < n_chunks:
            for i in range(c * N // n_chunks, (c + 1) * N // n_chunks):
                _cell_step(
                    i, X, Z, XP, ZP, SENS, TIME, CUR, CURP, DTP, HASS, I, H, ACT, pidx,
                    thermal, tol, max_iter, project, v_pos, Xn, Zn, XPn, ZPn, SENSn, TIMEn,
                    CURn, CURPn, DTPn, HASSn, status, OUT, data, fw, iw, o, y, hist, sw,
                    use_cond, cond, keep, ikeep, meta, guess,
                )  # fmt: skip
            c = claim(counter)
    n_other = 0  # cells not stepped here (skipped or failed)
    for i in range(N):
        if status[i] != 0:
            n_other += 1
    return n_other


@njit(cache=True, error_model="numpy")
def _cell_step(
    i, X, Z, XP, ZP, SENS, TIME, CUR, CURP, DTP, HASS, I, H, ACT, pidx, thermal, tol, max_iter,
    project, v_pos, Xn, Zn, XPn, ZPn, SENSn, TIMEn, CURn, CURPn, DTPn, HASSn, status, OUT,
    data, fw, iw, o, y, hist, sw, use_cond, cond, keep, ikeep, meta, guess,
):  # fmt: skip  # pragma: no cover - compiled
    """Cell ``i`` of :func:`batch_step`, in the work arrays ``fw, iw, o, y, hist, sw`` (and
    ``keep, ikeep, meta, guess`` for the condensed Newton)."""
    nx = X.shape[1]
    nz = Z.shape[1]
    n = nx + nz
    n_out = OUT.shape[0]
    p = pidx[i]
    od = _cell_od(data, p)
    stepped = False
    st = K_SKIPPED
    if ACT[i]:
        kd = _cell_kd(data, p)
        h = H[i]
        Ii = I[i]
        omega = h / DTP[i]  # NaN without history: backward Euler below
        if omega <= 2.4:
            a1 = (1 + omega) ** 2 / (1 + 2 * omega)
            a2 = omega**2 / (1 + 2 * omega)
            gam = h * (1 + omega) / (1 + 2 * omega)
            xp = XP[i]
            zp = ZP[i]
            same = Ii == CUR[i] and CUR[i] == CURP[i]
        else:
            a1, a2, omega, gam = 1.0, 0.0, 0.0, h
            xp = X[i]
            zp = Z[i]
            same = False
        use_sens = HASS[i] and Ii != CUR[i] and DTP[i] == h
        dI = Ii - CUR[i] if use_sens else 0.0  # (SENS[i] unread with dI = 0)
        _k.bdf_guess(X[i], xp, Z[i], zp, SENS[i], a1, a2, omega, same, dI, y, hist)
        if use_sens and project:
            _k.shift_levels(y, kd, sw)  # as DFN._bdf_step (the Pade models project)
        sens = SENSn[i]
        st = 1
        if use_cond:  # as CompiledEngine.newton: condensed, then banded after a failure
            for k in range(n):
                guess[k] = y[k]
            st, _its, _idx, _val = _kr.newton_step_cond(
                y, hist, gam, Ii, thermal, kd, tol, max_iter, project, sens, keep, ikeep, meta,
                cond,
            )  # fmt: skip
            if 1 <= st <= 4:
                for k in range(n):
                    y[k] = guess[k]
        if not use_cond or 1 <= st <= 4:
            st, _its, _idx, _val = _k.newton_step_ws(
                y, hist, gam, Ii, thermal, kd, tol, max_iter, project, sens, fw, iw
            )
        if st == 0:
            t_new = TIME[i] + h
            _k.scalar_outputs(y[:nx], y[nx:], Ii, t_new, od, o)
            if not o[v_pos] > 0.0:
                st = K_VOLTAGE
            else:
                stepped = True
                for k in range(nx):
                    Xn[i, k] = y[k]
                    XPn[i, k] = X[i, k]
                for k in range(nz):
                    Zn[i, k] = y[nx + k]
                    ZPn[i, k] = Z[i, k]
                TIMEn[i] = t_new
                CURn[i] = Ii
                CURPn[i] = CUR[i]
                DTPn[i] = h
                HASSn[i] = True
    status[i] = st
    if not stepped:
        for k in range(nx):
            Xn[i, k] = X[i, k]
            XPn[i, k] = XP[i, k]
        for k in range(nz):
            Zn[i, k] = Z[i, k]
            ZPn[i, k] = ZP[i, k]
        for k in range(n):
            SENSn[i, k] = SENS[i, k]
        TIMEn[i] = TIME[i]
        CURn[i] = CUR[i]
        CURPn[i] = CURP[i]
        DTPn[i] = DTP[i]
        HASSn[i] = HASS[i]
        if st == K_SKIPPED:
            _k.scalar_outputs(X[i], Z[i], CUR[i], TIME[i], od, o)
    if st <= 0:
        for k in range(n_out):
            OUT[k, i] = o[k]


def _renamed(fn, name: str):
    """A copy of ``fn`` under another name: its own numba cache file (the cache is keyed by
    the function's name and line, not by ``parallel``, so one name would share one entry)."""
    code = fn.__code__.replace(co_name=name)
    g = types.FunctionType(code, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    g.__qualname__ = name
    g.__doc__ = fn.__doc__
    return g


#: the same kernel without threads (one thread, or too few cells to share)
batch_step_serial = njit(cache=True, error_model="numpy")(
    _renamed(batch_step.py_func, "batch_step_serial")
)


def _stack(values: list, name: str):
    """One row per model for an array field; a scalar field must agree across models."""
    v0 = values[0]
    if isinstance(v0, np.ndarray):
        shapes = {v.shape for v in values}
        if len(shapes) != 1:
            raise ValueError(f"cell_params: kernel field {name} differs in shape across cells")
        out = np.ascontiguousarray(np.stack(values))
        out.setflags(write=False)
        return out
    if any(v != v0 for v in values[1:]):
        raise ValueError(f"cell_params: kernel field {name} must be common to all cells")
    return v0


class BatchKernel:
    """The stacked kernel data of a :class:`~battery_env.model.batch.BatchDFN` and its call.

    Parameters
    ----------
    batch : BatchDFN
    """

    def __init__(self, batch):
        from .compiled import CompiledEngine

        engines = [m._engine for m in batch.models]
        if not all(isinstance(e, CompiledEngine) for e in engines):  # pragma: no cover
            raise ValueError("backend: the batched kernel needs compiled single models")
        self.batch = batch
        kds = [e.kd for e in engines]
        ods = [e.od for e in engines]
        self.kds = tuple(
            _stack([kd[f] for kd in kds], name) for f, name in enumerate(KernelData._fields)
        )
        od_fields = []
        for f, name in enumerate(OutputData._fields):
            vals = [od[f] for od in ods]
            if name in ("soc0", "soc100"):
                vals = [np.array(v, dtype=float) for v in vals]  # per model: (P,) array
            od_fields.append(_stack(vals, name))
        od_fields[-1] = ods[0].out_pos  # common (checked equal by _stack)
        self.ods = tuple(od_fields)
        self.data = self.kds + self.ods
        self.project = bool(engines[0].project)
        # the condensed Newton of the single models (one layout, so one map for all cells)
        e0 = engines[0]
        if e0.cond is not None:
            self.cond = (True, *e0.keep_sizes, e0.cond)
        else:
            self.cond = (False, 0, 0, _cd.band_only())
        m0 = batch.models[0]
        self.tol, self.max_iter = float(m0.newton_tol), int(m0.max_newton)
        from .outputs import SCALAR_OUTPUTS

        self.n_out = len(SCALAR_OUTPUTS)
        self.v_pos = list(SCALAR_OUTPUTS).index("voltage")

    def step(self, bs, I: np.ndarray, H: np.ndarray, act: np.ndarray, parallel: bool = True):
        """Raw batched step: new state arrays, outputs ``(n_out, N)``, kernel status (N,) and
        the number of cells it did not step."""
        N = bs.time.shape[0]
        new = {
            "time": np.empty(N),
            "current": np.empty(N),
            "x": np.empty_like(bs.x),
            "z": np.empty_like(bs.z),
            "x_prev": np.empty_like(bs.x_prev),
            "z_prev": np.empty_like(bs.z_prev),
            "dt_prev": np.empty(N),
            "current_prev": np.empty(N),
            "sens": np.empty_like(bs.sens),
            "has_sens": np.empty(N, dtype=bool),
        }
        status = np.empty(N, dtype=np.int64)
        out = np.empty((self.n_out, N))
        kernel = batch_step if parallel else batch_step_serial
        n_workers = self.batch.threads if parallel else 1
        n_chunks = n_chunks_for(N, n_workers)
        use_cond, nfk, nik, cond = self.cond
        with PARALLEL_LOCK if parallel else contextlib.nullcontext():
            n_other = kernel(
                bs.x, bs.z, bs.x_prev, bs.z_prev, bs.sens, bs.time, bs.current,
                bs.current_prev, bs.dt_prev, bs.has_sens,
                I, H, act, self.batch.param_index, self.batch.thermal, self.tol,
                self.max_iter, self.project, self.v_pos, n_chunks, n_workers, use_cond, nfk,
                nik, *cond,
                new["x"], new["z"], new["x_prev"], new["z_prev"], new["sens"], new["time"],
                new["current"], new["current_prev"], new["dt_prev"], new["has_sens"], status,
                out, *self.data,
            )  # fmt: skip
        return new, out, status, int(n_other)
