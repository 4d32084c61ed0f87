"""The linearised modified reference governor over N cells at once.

:class:`BatchLMRG` is N :class:`~governors.LMRG` (each cell its own linearisation point, its
own ``beta``) whose per-cell work is done together:

* the linearisation (the model's dense Jacobian blocks and ``df/dI``), the output
  linearisation, the elimination of ``z`` and the spectral bound of every cell run in
  **one compiled call** (:func:`governors._lmrg_kernel.batch_predict`, ``numba.prange``
  over cells, threads as for :class:`~battery_env.model.BatchDFN`), the Chebyshev actions
  of all cells in a second one (:func:`~governors._lmrg_kernel.batch_action`);
* the 1-D linear programs of all cells are solved in one vectorised NumPy pass
  (:func:`solve_beta_lps`, the array form of :func:`~governors.lmrg.solve_beta_lp`);
* only a few small NumPy operations per cell remain (the face weights' tanh for all cells
  at once, the present voltage's dot product) and the :class:`~governors.GovernorResult`.

Where a single LMRG call's time goes (paper cell, ``scripts/bench_batch_governors.py
--governors lmrg --profile``): about a quarter the Chebyshev action, a quarter the output
linearisation (Python), a fifth the elimination (LAPACK calls and NumPy around them), a
tenth the linear program (NumPy on small arrays), the rest the Jacobian, the spectral bound
and Python. The batched call keeps the action's arithmetic and removes the rest's overhead.

Each cell's result is the single LMRG's on the same state, reference and memory **bit for
bit** (every field; tested over trajectories for every option): the kernel runs the same
compiled model functions, factorises and solves ``A22`` with the very LAPACK routines
(scipy's ``dgetrf``/``dgetrs``, called from compiled code) the LMRG calls through
``scipy.linalg.lapack``, forms ``W^T [A21, B2, g0]`` as the fused multiply-add chains of
BLAS's ``dgemm`` (in ascending order over the right side's nonzeros), leaves to NumPy what
NumPy computes in the LMRG with another summation order or ``tanh`` than compiled code
(the face weights, the voltage's dot product) and calls the same compiled
:func:`~governors._lmrg_kernel.chebyshev_action`.

Per cell failures stay per cell: a cell whose linear model cannot be formed (voltage <= 0 at
the point, a singular ``A22``, a non-finite Jacobian or bound) gets the LMRG's fallback
(``beta = 0``, ``feasible=False``, ``limiting="model_error"``); a cell whose Chebyshev series
does not converge takes the single LMRG's dense path, as the LMRG does.

**Parameter spread:** built on a :class:`~battery_env.model.BatchDFN` whose cells have
their own parameter rows (``cell_params``), governor ``i`` is the single LMRG of cell ``i``'s
own model (``BatchDFN.model_of(i)``): the kernel reads that model's row of the stacked
kernel data, its own static output rows (``dV/dI``, the SOC row hold parameters) and its
own face weights, so each cell's result equals ``LMRG(batch.model_of(i))``'s bit for bit
(tested with a spread of capacity, film resistance and diffusivity).

Options that are not batched run the per-cell loop of single LMRGs (same results, no
speed-up): ``expm="dense"``, and models without the compiled engine (``backend="numpy"``).
Output names whose linearisation has no compiled form here (``power``, ``ocv``, ``ce_min``,
``ce_max``, face stoichiometries of finite-volume particles) are linearised by the model in
Python per cell, the rest stays batched.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numba as _numba
import numpy as np

from battery_env import DFN, ModelError, State
from battery_env._checks import ArgumentTypeError, integer, single_threaded_blas
from battery_env.model.batch import BatchDFN, _threads_default
from battery_env.model.compiled import CompiledEngine
from battery_env.model.kernel import KernelData, OutputData
from battery_env.model.kernel_batch import _stack
from battery_env.model.outputs import SCALAR_OUTPUTS

from . import _lmrg_kernel as _kern
from .base import MODEL_ERROR, GovernorResult, check_reference, check_state
from .lmrg import LMRG

__all__ = ["BatchLMRG", "cell_models", "solve_beta_lps"]

_SCALARS = tuple(SCALAR_OUTPUTS)
#: outputs whose state-dependent linearisation the compiled kernel has (besides static rows)
_COMPILED_KINDS = {"ce_x0": _kern.OL_CE_X0, "ce_xL": _kern.OL_CE_XL, "eta_sr": _kern.OL_ETA_SR}
#: outputs with a state-dependent linearisation the kernel does not have
_PYTHON_ONLY = ("power", "ocv", "ce_min", "ce_max")


def _cells(n_cells: int, cells: Iterable[int] | None, n_given: int) -> list[int]:
    """The governor indices ``cells`` (default: all), checked (as ``governors.batch``)."""
    if cells is None:
        idx = list(range(n_cells))
    else:
        idx = [integer("cells", c, lo=0, hi=n_cells - 1) for c in cells]
        if len(set(idx)) != len(idx):
            raise ValueError(f"cells: indices must be distinct, got {idx}")
    if n_given >= 0 and n_given != len(idx):
        raise ValueError(f"states: {n_given} states for {len(idx)} cells")
    return idx


def cell_models(model: Any, n_cells: Any) -> tuple[tuple[DFN, ...], np.ndarray]:
    """The distinct models of a batched governor's cells and each cell's row among them.

    ``model`` a :class:`DFN`: ``n_cells`` (required) cells of that one model. ``model`` a
    :class:`~battery_env.model.BatchDFN`: its cells, each with its own model
    (``models[param_index[i]]``); ``n_cells`` None or its number of cells.
    """
    if isinstance(model, BatchDFN):
        if n_cells is not None and integer("n_cells", n_cells, lo=1) != model.n_cells:
            raise ValueError(
                f"n_cells: {n_cells} given for a BatchDFN of {model.n_cells} cells (omit it)"
            )
        return tuple(model.models), np.array(model.param_index, dtype=np.int64)
    if not isinstance(model, DFN):
        raise ArgumentTypeError(
            f"model must be a battery_env DFN or BatchDFN, got {type(model).__name__}"
        )
    if n_cells is None:
        raise ArgumentTypeError("n_cells: required with a DFN model (the number of cells)")
    n = integer("n_cells", n_cells, lo=1)
    return (model,), np.zeros(n, dtype=np.int64)


def solve_beta_lps(F: np.ndarray, G: np.ndarray):
    """:func:`~governors.lmrg.solve_beta_lp` for many programs at once, one per row.

    Parameters
    ----------
    F, G : ndarray, shape (n, m)
        Row ``i`` is program ``i``'s ``F beta <= G`` (rows with a NaN are violated).

    Returns
    -------
    beta, upper, lower : ndarray, shape (n,)
    feasible : ndarray of bool, shape (n,)
    limiting : ndarray of int, shape (n,)
        The limiting row, ``-1`` for None; the same choices as ``solve_beta_lp``.
    """
    F = np.asarray(F, dtype=float)
    G = np.asarray(G, dtype=float)
    if F.shape != G.shape or F.ndim != 2:
        raise ValueError(f"F and G must be 2-D of one shape, got {F.shape} and {G.shape}")
    n, m = F.shape
    rows = np.arange(n)
    nan = np.isnan(F) | np.isnan(G)
    pos = (F > 0.0) & ~nan
    neg = (F < 0.0) & ~nan
    zero_bad = ((F == 0.0) & (G < 0.0)) | nan
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = G / F
    has_up = pos.any(axis=1)
    i_up = np.argmin(np.where(pos, ratio, np.inf), axis=1)
    miss = has_up & ~pos[rows, i_up]  # every bound +inf: the first positive row, as argmin
    i_up[miss] = np.argmax(pos[miss], axis=1)
    upper = np.where(has_up, ratio[rows, i_up], np.inf)
    has_low = neg.any(axis=1)
    i_low = np.argmax(np.where(neg, ratio, -np.inf), axis=1)
    miss = has_low & ~neg[rows, i_low]
    i_low[miss] = np.argmax(neg[miss], axis=1)
    lower = np.where(has_low, ratio[rows, i_low], -np.inf)
    i_up = np.where(has_up, i_up, -1)
    i_low = np.where(has_low, i_low, -1)
    lo = np.maximum(lower, 0.0)
    hi = np.minimum(upper, 1.0)
    conflict = lo > hi
    bad = zero_bad.any(axis=1)
    feasible = ~bad & ~conflict
    beta = np.where(feasible, hi, 0.0)
    limiting = np.where(upper < 1.0, i_up, -1)
    limiting = np.where(conflict, np.where(lower > hi, i_low, i_up), limiting)
    limiting = np.where(bad, np.argmax(zero_bad, axis=1), limiting)
    return beta, feasible, upper, lower, limiting


def _face_weights(v0, v1, w: float, lo: float, hi: float):
    """``(d face/d v0, d face/d v1)`` of :func:`battery_env.model.layout.bounded_face` for
    arrays of cells: the same operations in the same order, so the same numbers."""
    d = w * (v0 - v1)
    up = d >= 0.0
    m = np.where(up, hi - v0, v0 - lo)
    dm = np.where(up, -1.0, 1.0)
    with np.errstate(all="ignore"):  # the cases below replace the undefined ones
        r = d / m
        th = np.tanh(r)
        sech2 = 1.0 - th * th
        dF_dm = th - r * sech2
        g0 = 1.0 + w * sech2 + dF_dm * dm
        g1 = -w * sech2
    inf = m == np.inf
    flat = ~inf & (m <= 0.0)
    g0 = np.where(inf, 1.0 + w, np.where(flat, 1.0, g0))
    g1 = np.where(inf, -w, np.where(flat, 0.0, g1))
    return g0, g1


def _stacked_data(models: Sequence[DFN]) -> tuple:
    """The kernel and output data of ``models`` stacked one row per model, as
    :class:`battery_env.model.kernel_batch.BatchKernel` passes them to its prange kernel."""
    engines = [m._engine for m in models]
    kds = [e.kd for e in engines]
    ods = [e.od for e in engines]
    kf = tuple(_stack([kd[f] for kd in kds], name) for f, name in enumerate(KernelData._fields))
    of = []
    for f, name in enumerate(OutputData._fields):
        vals = [od[f] for od in ods]
        if name in ("soc0", "soc100"):
            vals = [np.array(v, dtype=float) for v in vals]
        of.append(_stack(vals, name))
    of[-1] = ods[0].out_pos
    return kf + tuple(of)


class BatchLMRG:
    """N linearised modified reference governors, predicted in one compiled call.

    Parameters
    ----------
    model : DFN or BatchDFN
        The cell model of every cell, or a batched model whose cells have their own
        parameters (governor ``i`` then predicts with ``model.model_of(i)``).
    n_cells : int, optional
        Number of cells; governor ``i`` keeps cell ``i``'s linearisation point. Required
        with a DFN; with a BatchDFN its ``n_cells`` (the default; another number is an
        error).
    threads : int, optional
        Threads over cells of the compiled prediction (``numba.prange``), at most
        ``numba.config.NUMBA_NUM_THREADS``. Default: the environment variable
        ``BATTERY_ENV_THREADS``, else 1 (opt-in, as for :class:`~battery_env.model.BatchDFN`).
    **kwargs
        :class:`~governors.LMRG` arguments (``constraints``, ``horizon``, ``dt``,
        ``linearize_at``, ``check``, ``drift``, ``expm``, ``tol``), common to all cells.

    Attributes
    ----------
    governors : list of LMRG
        The per-cell governors (their settings, linearisation points and dense-path counts),
        each on its cell's model.
    model : DFN
        Cell 0's model (with a DFN: that model).
    batch_model : BatchDFN or None
        The batched model given, if one was.
    batched : bool
        Whether calls take the compiled batched path (False: ``expm="dense"``, a model
        without the compiled engine, or a SciPy whose LAPACK the kernel cannot call as it
        expects (:func:`governors._lmrg_kernel.lapack_matches`); then the per-cell loop of
        single LMRGs runs).

    Notes
    -----
    Results equal N single LMRGs (see the module docstring). ``reset`` forgets the
    linearisation points only, as :meth:`LMRG.reset` does (the spectral balancing kept between
    calls is a cost saving that holds for any state).

    Examples
    --------
    >>> from battery_env import DFN
    >>> model = DFN("paper")
    >>> gov = BatchLMRG(model, 2)
    >>> s = model.initial_state(soc=0.5)
    >>> [r.feasible for r in gov([s, s], [-67.0, -1000.0])]
    [True, True]
    """

    def __init__(
        self,
        model: DFN | BatchDFN,
        n_cells: int | None = None,
        *,
        threads: int | None = None,
        **kwargs: Any,
    ) -> None:
        models, pidx = cell_models(model, n_cells)
        self.n_cells = len(pidx)
        if threads is None:
            threads = _threads_default()
        if threads is None:
            threads = 1
        self.threads = integer("threads", threads, lo=1, hi=int(_numba.config.NUMBA_NUM_THREADS))
        self.governors = [LMRG(models[p], **kwargs) for p in pidx.tolist()]
        g0 = self.governors[0]
        self.batch_model = model if isinstance(model, BatchDFN) else None
        self.model = models[pidx[0]]
        self._models = models  # the distinct models (rows of the kernel data)
        self._pidx = pidx  # governor i -> its model's row
        self.constraints = g0.constraints
        self.dt, self.n_steps, self.horizon = g0.dt, g0.n_steps, g0.horizon
        self.batched = (
            g0.expm == "action"
            and all(isinstance(m._engine, CompiledEngine) for m in models)
            and _kern.lapack_matches()
        )
        if self.batched:
            self._setup_kernel()

    # ----------------------------------------------------------------- compiled path set-up
    def _setup_kernel(self) -> None:
        m, g0 = self.model, self.governors[0]
        names = g0.output_names
        faces = m.layout.theta_faces
        pade = bool(m.pm_n.diagonal)
        r = len(names)
        self._given = any(n in _PYTHON_ONLY or (n in faces and not pade) for n in names)
        kinds = np.zeros(r, dtype=np.int64)
        fe0 = np.zeros(r, dtype=np.int64)
        fe1 = np.zeros(r, dtype=np.int64)
        flo = np.zeros(r)
        fhi = np.zeros(r)
        for k, n in enumerate(names):
            if n in faces:
                kinds[k] = _kern.OL_FACE
                fe0[k], fe1[k] = faces[n]
                flo[k], fhi[k] = m.layout.face_window[n]
            else:
                kinds[k] = _COMPILED_KINDS.get(n, _kern.OL_STATIC)
        rows = [m._out_row[n] for n in names]
        self._ol_head = (
            kinds,
            np.array([_SCALARS.index(n) for n in names], dtype=np.int64),
            fe0,
            fe1,
        )
        # the static rows of every model (they hold parameters: dV/dI, the SOC row's c_max)
        self._ol_tail = tuple(
            np.ascontiguousarray(np.stack([mm._ol_static[f][rows] for mm in self._models]))
            for f in range(3)
        )
        self._face_window = (flo, fhi)
        rows_map, cols_map, flat_map, _ = m.layout.dense_map
        self._map = (rows_map, cols_map, flat_map)
        self._idx = np.array([m.i_ps[0], m.i_ps[-1]], dtype=np.int64)
        self._data = _stacked_data(self._models)
        ks = np.arange(1, self.n_steps + 1, dtype=float)
        self._times = ks if g0.check == "all" else ks[-1:]
        self._bal = np.ones((self.n_cells, m.nx))
        self._brho = np.full(self.n_cells, np.inf)
        self._has_bal = np.zeros(self.n_cells, dtype=np.bool_)
        self._signs = g0._signs
        self._sel = g0._sel

    def _face_weights(self, XL: np.ndarray, pidx: np.ndarray) -> np.ndarray:
        """``(n, r, 2)``: the weights of the bounded faces of the face rows at the points
        ``XL`` of cells of models ``pidx`` (``DFN.output_linearization``'s, in NumPy as
        there: the same einsum and tanh, each cell with its model's ``C0_e``, ``cmax_e``)."""
        m = self.model
        kinds, _, fe0, fe1 = self._ol_head
        flo, fhi = self._face_window
        FW = np.zeros((XL.shape[0], kinds.size, 2))
        N, Ne, nr = m.N, m.Ne, m.nr
        th = None
        for r, kind in enumerate(kinds.tolist()):
            if kind == _kern.OL_FACE:
                if th is None:  # the surface stoichiometries (Pade: no flux term)
                    P = XL[:, N : N + Ne * nr].reshape(-1, Ne, nr)
                    th = np.empty((XL.shape[0], Ne))
                    for p in np.unique(pidx).tolist():
                        lay = self._models[p].layout
                        on = pidx == p
                        th[on] = np.einsum("ei,nei->ne", lay.C0_e, P[on]) / lay.cmax_e
                g = _face_weights(th[:, fe0[r]], th[:, fe1[r]], 0.5, flo[r], fhi[r])
            elif kind == _kern.OL_CE_X0:
                g = _face_weights(XL[:, 0], XL[:, 1], 0.125, 0.0, np.inf)
            elif kind == _kern.OL_CE_XL:
                g = _face_weights(XL[:, N - 1], XL[:, N - 2], 0.125, 0.0, np.inf)
            else:
                continue
            FW[:, r, 0], FW[:, r, 1] = g
        return FW

    def reset(self, cells: Iterable[int] | None = None) -> None:
        """Forget the linearisation points of ``cells`` (default all)."""
        for i in _cells(self.n_cells, cells, -1):
            self.governors[i].reset()

    @property
    def n_dense_fallbacks(self) -> int:
        """Predictions, over all cells so far, that took the dense path (no convergence)."""
        return sum(g.n_dense_fallbacks for g in self.governors)

    def __call__(
        self,
        states: Sequence[State],
        i_refs: Sequence[float],
        cells: Iterable[int] | None = None,
    ) -> list[GovernorResult]:
        """Govern reference ``i_refs[k]`` from ``states[k]`` for cell ``cells[k]``.

        Parameters
        ----------
        states : sequence of State
            One state per governed cell (of :attr:`model`).
        i_refs : sequence of float
            Their reference currents [A/m^2].
        cells : iterable of int, optional
            Which cells (governors) these are; default all, in order.

        Returns
        -------
        list of GovernorResult
            Per cell, what :class:`~governors.LMRG` returns for it.

        Raises
        ------
        TypeError, ValueError
            A state of another model, a non-finite reference, bad ``cells`` (nothing is
            governed then, and no memory changes).
        """
        states = list(states)
        idx = _cells(self.n_cells, cells, len(states))
        refs = list(i_refs)
        if len(refs) != len(idx):
            raise ValueError(f"i_refs: {len(refs)} references for {len(idx)} cells")
        states = [check_state(self.governors[i].model, s) for i, s in zip(idx, states, strict=True)]
        refs = [check_reference(r) for r in refs]
        if not idx:
            return []
        if not self.batched:
            return [self.governors[i](s, r) for i, s, r in zip(idx, states, refs, strict=True)]
        govs = [self.governors[i] for i in idx]
        P, Q, v_now, ok = self._predict_batched(idx, states)
        return self._results(govs, refs, P, Q, v_now, ok)

    def predict(
        self,
        states: Sequence[State],
        cells: Iterable[int] | None = None,
        lin_states: Sequence[State] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The affine predictions of ``cells`` (default all) from ``states``, batched.

        Each cell's :meth:`LMRG.predict` at its governor's linearisation point
        (:meth:`LMRG._lin_point`), which then becomes the cell's previous state, as a call
        does (a pack governor combines the cells' predictions into its own program).
        ``lin_states`` (one per state): linearise at these instead, as
        ``LMRG.predict(state, lin_state)`` does; the memory is left as it is.

        Returns
        -------
        P, Q : ndarray, shape (n, n_checks, n_outputs)
            ``y ~ P + Q I`` per cell for the outputs ``governors[i].output_names``.
        v_now : ndarray, shape (n,)
            The linearised present voltages.
        ok : ndarray of bool, shape (n,)
            False where no linear model could be formed (the LMRG's model-error fallback;
            that cell's rows are not to be used).
        """
        states = list(states)
        idx = _cells(self.n_cells, cells, len(states))
        states = [check_state(self.governors[i].model, s) for i, s in zip(idx, states, strict=True)]
        if lin_states is not None:
            lin_states = list(lin_states)
            if len(lin_states) != len(idx):
                raise ValueError(f"lin_states: {len(lin_states)} states for {len(idx)} cells")
            lin_states = [
                check_state(self.governors[i].model, s)
                for i, s in zip(idx, lin_states, strict=True)
            ]
        if self.batched and idx:
            return self._predict_batched(idx, states, lin_states)
        nt = self.n_steps if self.governors[0].check == "all" else 1
        r = len(self.governors[0].output_names)
        n = len(idx)
        P, Q = np.zeros((n, nt, r)), np.zeros((n, nt, r))
        v_now, ok = np.full(n, np.nan), np.zeros(n, dtype=np.bool_)
        for k, (i, s) in enumerate(zip(idx, states, strict=True)):
            g = self.governors[i]
            if lin_states is None:
                lin = g._lin_point(s)
                g._prev = s
            else:
                lin = lin_states[k]
            try:
                with single_threaded_blas():
                    P[k], Q[k], v_now[k] = g._predict(s, lin)
            except (ModelError, np.linalg.LinAlgError, ValueError, ArithmeticError):
                continue
            ok[k] = np.isfinite(P[k]).all() and np.isfinite(Q[k]).all() and np.isfinite(v_now[k])
        return P, Q, v_now, ok

    # ----------------------------------------------------------------------- batched call
    def _predict_batched(
        self, idx: list[int], states: list[State], lin: list[State] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        m = self.model
        govs = [self.governors[i] for i in idx]
        if lin is None:  # the governors' points, then their memory moves on (as a call)
            lin = [g._lin_point(s) for g, s in zip(govs, states, strict=True)]
            for g, s in zip(govs, states, strict=True):
                g._prev = s
        n = len(idx)
        nx, nz = m.nx, m.nz
        todo = np.ones(n, dtype=np.bool_)
        r = len(self._ol_head[0])
        if self._given:  # outputs without a compiled linearisation: the model's, per cell
            names = govs[0].output_names
            CXg, CZg = np.zeros((n, r, nx)), np.zeros((n, r, nz))
            Dg, Y0g = np.zeros((n, r)), np.zeros((n, r))
            for k, ls in enumerate(lin):
                try:
                    ol = govs[k].model.output_linearization(ls, names=names)
                except (ModelError, ValueError, ArithmeticError):
                    todo[k] = False
                    continue
                CXg[k], CZg[k], Dg[k], Y0g[k] = ol.Cx, ol.Cz, ol.D, ol.y0
        else:
            CXg, CZg = np.zeros((1, r, nx)), np.zeros((1, r, nz))
            Dg, Y0g = np.zeros((1, r)), np.zeros((1, r))
        XL = np.array([s.x for s in lin])
        ZL = np.array([s.z for s in lin])
        IL = np.array([s.current for s in lin], dtype=float)
        TL = np.array([s.time for s in lin], dtype=float)
        XS = np.array([s.x for s in states])
        cells = np.asarray(idx, dtype=np.intp)
        pidx = self._pidx[cells]
        bal, brho, has_bal = self._bal[cells], self._brho[cells], self._has_bal[cells]
        nt = self._times.size
        w = nx + 2
        MM, CE, VV = np.empty((n, w, w)), np.empty((n, r, nx)), np.empty((n, w, 2))
        RK, KM = np.zeros(n), np.zeros(n, dtype=np.int64)
        Y = np.zeros((n, nt, r, 2))
        E = np.zeros((n, r))
        DEFF = np.zeros((n, r))
        CIV = np.zeros((n, nx))
        status = np.empty(n, dtype=np.int64)
        g0 = govs[0]
        iv = g0._iv
        parallel = self.threads > 1 and n > 1
        _kern.announce_compilation(batch=parallel)
        if parallel and _numba.get_num_threads() != self.threads:
            _numba.set_num_threads(self.threads)
        kernel = _kern.batch_predict if parallel else _kern.batch_predict_serial
        action = _kern.batch_action if parallel else _kern.batch_action_serial
        with single_threaded_blas():  # the kernel's LAPACK calls, as the LMRG's
            kernel(
                XL, ZL, IL, TL, XS, todo, m.thermal, bool(g0.drift), float(g0.dt),
                float(g0.tol), self._times, *self._map, self._idx, *self._ol_head,
                self._face_weights(XL, pidx), *self._ol_tail, self._given,
                CXg, CZg, Dg, Y0g, bal, brho, has_bal, iv, pidx, MM, CE, VV, RK, KM, E,
                DEFF, CIV, status, *self._data,
            )  # fmt: skip
        action(MM, VV, CE, self._times, RK, KM, float(g0.tol), status, Y)
        self._bal[cells], self._brho[cells], self._has_bal[cells] = bal, brho, has_bal
        # P, Q of every cell (the LMRG's _predict), the dense path where the series failed
        P = E[:, None, :] + Y[..., 0] - DEFF[:, None, :] * IL[:, None, None]
        Q = Y[..., 1] + DEFF[:, None, :]
        ok = status == _kern.BP_OK
        VNOW = np.full(n, np.nan)
        for k in np.flatnonzero(ok).tolist():  # as LMRG._predict (a BLAS dot: the same sum)
            a0 = np.asarray(states[k].x, dtype=float) - lin[k].x
            v = E[k, iv] + CIV[k] @ a0 + DEFF[k, iv] * (states[k].current - IL[k])
            VNOW[k] = float(v)
        for k in np.flatnonzero(status == _kern.BP_NO_CONVERGENCE).tolist():
            g = govs[k]
            g.n_dense_fallbacks += 1
            try:
                with single_threaded_blas():
                    P[k], Q[k], VNOW[k] = g._predict_dense(states[k], lin[k])
                ok[k] = True
            except (ModelError, np.linalg.LinAlgError, ValueError, ArithmeticError):
                pass
        ok &= np.isfinite(P).all(axis=(1, 2)) & np.isfinite(Q).all(axis=(1, 2))
        ok &= np.isfinite(VNOW)
        return P, Q, VNOW, ok

    def _results(self, govs, refs, P, Q, v_now, ok) -> list[GovernorResult]:
        """The LMRG's linear programs of all cells, vectorised, and one result per cell.

        Each cell's rows use its own governor's constraint limits (``LMRG.lp_rows``: a
        back-off tightens them per cell, :meth:`~governors.base.Governor.tighten`)."""
        nc = len(self.constraints)
        i_ref = np.array(refs, dtype=float)
        one_c = np.array([g.model.one_c for g in govs])
        i_dir = np.where(i_ref != 0.0, i_ref, one_c)
        s, sel = self._signs, self._sel
        lim = np.array([g.constraints.limits for g in govs])  # (n, n_constraints)
        n = i_ref.size
        F = (-s * Q[:, :, sel] * i_dir[:, None, None]).reshape(n, -1)
        G = (s * (P[:, :, sel] - lim[:, None, :])).reshape(n, -1)
        beta, feas, upper, _lower, lrow = solve_beta_lps(F, G)
        lim_cur = np.where(feas, i_dir * np.maximum(upper, 0.0), 0.0)
        p_cap = lim_cur * v_now
        rest = i_ref == 0.0
        rest_feas = (G >= 0.0).all(axis=1)
        rest_row = np.argmin(np.nan_to_num(G, nan=-np.inf), axis=1)
        out = []
        for k in range(n):
            names = govs[k].constraints.names
            ir = float(refs[k])
            if not ok[k]:
                out.append(GovernorResult(0.0, 0.0 * ir, ir, MODEL_ERROR, 0, False, 0.0, 0.0))
                continue
            if rest[k]:
                b, f = 1.0, bool(rest_feas[k])
                limiting = None if f else names[int(rest_row[k]) % nc]
            else:
                b, f = float(beta[k]), bool(feas[k])
                row = int(lrow[k])
                limiting = None if row < 0 or (f and b >= 1.0) else names[row % nc]
            out.append(
                GovernorResult(
                    beta=b,
                    current=b * ir,
                    i_ref=ir,
                    limiting=limiting,
                    n_forward_sims=0,
                    feasible=f,
                    current_limit=float(lim_cur[k]),
                    power_capacity=float(p_cap[k]),
                )
            )
        return out

    def __repr__(self) -> str:
        return f"BatchLMRG(n_cells={self.n_cells}, threads={self.threads}, {self.governors[0]!r})"
