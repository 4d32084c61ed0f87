"""Many cells per call: :class:`BatchDFN` steps N cells of one layout together.

Every cell has its own state, current and (optionally) its own parameter values; one call
advances all of them. Each cell's transition is exactly :meth:`DFN.step` of a single model
built with that cell's parameters (the reference; the tests hold the two equal to 1e-12):
the batched path runs the same compiled Newton kernel for every cell in one numba call with
threads over cells, and a cell whose first attempt fails falls back to the single model's
Python rescue (current ramp, sub-steps, mid-point retry). Failures are per cell: a cell's
:class:`~battery_env.model.ModelDomainError` or :class:`~battery_env.model.SolverError` is
reported in its status and message, its state is left as it was, and the other cells step on.

States of a batch are a :class:`BatchState`: stacked arrays, immutable like :class:`State`.
"""

from __future__ import annotations

import dataclasses
import enum
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numba as _numba
import numpy as np

from .._checks import ArgumentTypeError, integer, real, single_threaded_blas
from ..params import ParameterSet
from ..params import get as get_params
from .dfn import DFN
from .errors import ModelDomainError, SolverError
from .longstep import (
    DEFAULT_EVENT_TOL,
    DEFAULT_LONG_STEP_ABOVE,
    DEFAULT_RTOL,
    DEFAULT_VTOL,
    Segment,
    _Stop,
)
from .outputs import SCALAR_OUTPUTS
from .state import ModelSignature, State

__all__ = ["BatchDFN", "BatchOutputs", "BatchSegments", "BatchState", "CELL_PARAMS", "CellStatus"]

_NAMES = tuple(SCALAR_OUTPUTS)
_ROW = {n: i for i, n in enumerate(_NAMES)}

#: Parameter-set fields that may vary per cell (``BatchDFN(cell_params={name: (N,) array})``):
#: capacity and active material, resistances and film, transport, kinetics, particle size
#: and thermal values. Every one is a scalar that leaves the mesh and unknown layout alone.
CELL_PARAMS: tuple[str, ...] = (
    # capacity / active material / lithium inventory
    "c_max_n", "c_max_p", "eps_s_n", "eps_s_p", "n_li", "one_c",
    # resistances and films
    "R_f_n", "R_f_p", "R_c", "sigma_n", "sigma_p",
    # solid diffusion and particle size
    "D_s_n", "D_s_p", "R_n", "R_p",
    # reaction rates and activation energies
    "k_n", "k_p", "E_k_n", "E_k_p", "E_Ds_n", "E_Ds_p",
    # thermal
    "heat_capacity", "h", "T_amb",
)  # fmt: skip

#: Environment variable with the default number of threads of :class:`BatchDFN`.
THREADS_ENV = "BATTERY_ENV_THREADS"


class CellStatus(enum.IntEnum):
    """Per-cell result of :meth:`BatchDFN.step` (``BatchOutputs.status``)."""

    #: stepped: by the batched kernel in one attempt, or (``dt`` above
    #: ``long_step_above``) by the cell's model's error-controlled long step
    OK = 0
    #: stepped, after the single model's rescue (current ramp, sub-steps, mid-point)
    RESCUED = 1
    #: not stepped: ``active`` was False for this cell (state and outputs unchanged)
    SKIPPED = 2
    #: failed with :class:`ModelDomainError`; state unchanged
    DOMAIN_ERROR = 3
    #: failed with :class:`SolverError`; state unchanged
    SOLVER_ERROR = 4


_SKIPPED = int(CellStatus.SKIPPED)


@dataclass(frozen=True, eq=False)
class BatchState:
    """The states of N cells, stacked (read-only arrays; :meth:`BatchDFN.step` returns a new one).

    Attributes
    ----------
    time, current : ndarray, shape (N,)
        As :class:`State` per cell.
    x, z : ndarray, shape (N, nx), (N, nz)
    x_prev, z_prev : ndarray, shape (N, nx), (N, nz)
        BDF history; rows of cells without history are zeros (see ``dt_prev``).
    dt_prev : ndarray, shape (N,)
        Length of the last step, NaN where a cell has no history (a fresh state).
    current_prev : ndarray, shape (N,)
        Current of the last step, NaN where unknown.
    sens : ndarray, shape (N, nx + nz)
        ``d[x; z]/dI`` of the last step; rows with ``has_sens`` False are zeros.
    has_sens : ndarray of bool, shape (N,)
    owner : tuple of ModelSignature
        The signature of the :class:`BatchDFN` that made it: each cell's model signature.
        A batch with an equal signature (the same cells' models in the same order, as a
        copy or an unpickled batch has) advances it; any other refuses it.

    Use :meth:`BatchDFN.cell_state` for one cell as a :class:`State` and
    :meth:`BatchDFN.stack` for the reverse.
    """

    time: np.ndarray
    current: np.ndarray
    x: np.ndarray
    z: np.ndarray
    x_prev: np.ndarray
    z_prev: np.ndarray
    dt_prev: np.ndarray
    current_prev: np.ndarray
    sens: np.ndarray
    has_sens: np.ndarray
    owner: Any = field(default=None, repr=False)

    @property
    def n_cells(self) -> int:
        """Number of cells N."""
        return int(self.time.shape[0])

    @property
    def has_history(self) -> np.ndarray:
        """Boolean (N,): cells with a BDF history (stepped at least once since their reset)."""
        return ~np.isnan(self.dt_prev)

    def __len__(self) -> int:
        return self.n_cells

    def __reduce__(self):
        # pickles and copies come back read-only and unverified (checked on first use)
        return (
            _restore_batch_state,
            tuple(getattr(self, f.name) for f in dataclasses.fields(self)),
        )


def _restore_batch_state(*values) -> BatchState:
    """Unpickling / deep-copy hook: batch states come back with read-only arrays."""
    _freeze(*(v for v in values if isinstance(v, np.ndarray)))
    return BatchState(*values)


_STATE_FIELDS = tuple(f.name for f in dataclasses.fields(BatchState) if f.name != "owner")


def _freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


class BatchOutputs(Mapping):
    """Scalar outputs of N cells as arrays, plus each cell's status.

    Every name of :data:`SCALAR_OUTPUTS` is an attribute and a key giving a read-only (N,)
    array. For failed or skipped cells the outputs are those of their unchanged state.

    Attributes
    ----------
    matrix : ndarray, shape (len(SCALAR_OUTPUTS), N)
        All scalar outputs, rows in :data:`SCALAR_OUTPUTS` order (read-only).
    status : ndarray of int8, shape (N,)
        :class:`CellStatus` codes.
    errors : tuple
        Per cell: the :class:`ModelError` it failed with, or None.
    """

    __slots__ = ("matrix", "status", "errors")

    def __init__(self, matrix: np.ndarray, status: np.ndarray, errors: tuple):
        _freeze(matrix, status)
        object.__setattr__(self, "matrix", matrix)
        object.__setattr__(self, "status", status)
        object.__setattr__(self, "errors", errors)

    def __setattr__(self, name, value):
        raise AttributeError("BatchOutputs is read-only")

    def __reduce__(self):
        # pickles and copies (the read-only __setattr__ defeats the default protocol)
        return (BatchOutputs, (np.array(self.matrix), np.array(self.status), self.errors))

    def __getattr__(self, name: str) -> np.ndarray:
        row = _ROW.get(name)
        if row is None:
            raise AttributeError(f"BatchOutputs has no field {name!r}")
        return self.matrix[row]

    def __getitem__(self, name: str) -> np.ndarray:
        row = _ROW.get(name)
        if row is None:
            raise KeyError(name)
        return self.matrix[row]

    def __iter__(self):
        return iter(_NAMES)

    def __len__(self) -> int:
        return len(_NAMES)

    @property
    def n_cells(self) -> int:
        """Number of cells N."""
        return int(self.matrix.shape[1])

    @property
    def ok(self) -> np.ndarray:
        """Boolean (N,): cells stepped (``OK`` or ``RESCUED``)."""
        return self.status <= CellStatus.RESCUED

    @property
    def failed(self) -> np.ndarray:
        """Boolean (N,): cells that failed (``DOMAIN_ERROR`` or ``SOLVER_ERROR``)."""
        return self.status >= CellStatus.DOMAIN_ERROR

    @property
    def messages(self) -> tuple[str, ...]:
        """Per cell: the error message, ``""`` when it did not fail."""
        return tuple("" if e is None else str(e) for e in self.errors)

    def as_dict(self) -> dict[str, np.ndarray]:
        """``{name: (N,) array}`` for every scalar output."""
        return {n: self.matrix[i] for i, n in enumerate(_NAMES)}

    def cell(self, i: int) -> dict[str, float]:
        """Cell ``i``'s scalar outputs as ``{name: float}`` (like ``Outputs.as_dict()``)."""
        col = self.matrix[:, int(i)]
        return dict(zip(_NAMES, col.tolist(), strict=True))

    def raise_first(self) -> None:
        """Raise the first failed cell's error (if any), for callers that want single semantics."""
        for e in self.errors:
            if e is not None:
                raise e

    def __repr__(self) -> str:
        n_fail = int(self.failed.sum())
        return f"BatchOutputs(n_cells={self.n_cells}, failed={n_fail})"


@dataclass(frozen=True, eq=False)
class BatchSegments:
    """The result of :meth:`BatchDFN.simulate_until`: one segment per cell.

    Attributes
    ----------
    state : BatchState
        Every cell's state at the end of its segment (failed and skipped cells: unchanged).
    segments : tuple of Segment or None
        Cell ``i``'s :class:`~battery_env.model.longstep.Segment` (its event, trajectory and
        step counts), None where the cell failed or was skipped.
    status : ndarray of int8, shape (N,)
        :class:`CellStatus` per cell: OK, SKIPPED, DOMAIN_ERROR or SOLVER_ERROR.
    errors : tuple
        The model error of each failed cell, else None.
    """

    state: BatchState
    segments: tuple
    status: np.ndarray
    errors: tuple

    @property
    def events(self) -> list[str | None]:
        """Each cell's event (the constraint that stopped it; None: duration, failed or
        skipped)."""
        return [None if g is None else g.event for g in self.segments]

    @property
    def ok(self) -> np.ndarray:
        """True where the cell ran its segment."""
        return self.status == CellStatus.OK


def _run_cell(fn, *args, **kwargs) -> tuple[CellStatus, Any, ModelDomainError | SolverError | None]:
    """``fn(*args, **kwargs)`` for one cell: ``(OK, result, None)``, or a model failure as the
    cell's status, ``(DOMAIN_ERROR | SOLVER_ERROR, None, error)``; other errors propagate."""
    try:
        return CellStatus.OK, fn(*args, **kwargs), None
    except ModelDomainError as err:
        return CellStatus.DOMAIN_ERROR, None, err
    except SolverError as err:
        return CellStatus.SOLVER_ERROR, None, err


def _scalars_into(mat: np.ndarray, i: int, m: DFN, s: State) -> dict[str, float]:
    """Cell ``i``'s scalar outputs (``m``'s engine at state ``s``) into column ``i`` of
    ``mat``; returns them as a dict."""
    sc = m._engine.scalars(s.x, s.z, s.current, s.time)
    mat[:, i] = list(sc.values())
    return sc


def _is_batch_signature(owner) -> bool:
    """``owner`` is a tuple of model signatures (what batch states carry)."""
    return isinstance(owner, tuple) and all(type(o) is ModelSignature for o in owner)


def _threads_default() -> int | None:
    v = os.environ.get(THREADS_ENV)
    if v is None or v == "":
        return None
    try:
        return int(v)
    except ValueError:
        raise ValueError(f"{THREADS_ENV} must be an integer, got {v!r}") from None


class BatchDFN:
    """N DFN cells of one layout, stepped together.

    Parameters
    ----------
    params : str or ParameterSet
        The base parameter set (as for :class:`DFN`).
    n_cells : int
        Number of cells N (>= 1).
    cell_params : Mapping[str, array_like], optional
        Per-cell values, ``{name: (N,) array}`` for names in :data:`CELL_PARAMS`; the other
        fields come from ``params``. Cell ``i`` then behaves exactly as
        ``DFN(dataclasses.replace(params, **{name: values[i]}), ...)`` (its :attr:`models`
        entry). Cells with equal values share one model.
    thermal, mesh, particle, newton_tol, max_newton, max_substeps
        As for :class:`DFN`, common to all cells.
    long_step_above, long_step_rtol, long_step_vtol
        As for :class:`DFN`, common to all cells: a cell's step longer than
        ``long_step_above`` (60 s) is its model's error-controlled long step (run per cell
        by the single model, outside the threaded kernel, which takes one BDF step).
    threads : int, optional
        Threads over cells of the compiled step (``numba.prange``; set per call with
        ``numba.set_num_threads``), at most ``numba.config.NUMBA_NUM_THREADS``. Default:
        the environment variable ``BATTERY_ENV_THREADS``, else 1. Threads are opt-in
        because they only pay on an otherwise idle machine: on a shared one the worker
        threads of numba's OpenMP layer spin while waiting for each other (set
        ``OMP_WAIT_POLICY=passive`` before numba starts its threads, or use
        ``NUMBA_THREADING_LAYER=workqueue``). With one thread or one cell the same kernel
        runs compiled without threads. The compiled path calls no BLAS; the single models
        pin BLAS to one thread where their engine uses it.
    backend : {"compiled", "loop"}
        ``"compiled"`` (default): one numba call for all cells; ``"loop"``: a Python loop over
        the cells' single models (the reference, same results and interface).

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message.

    Examples
    --------
    >>> import numpy as np
    >>> bm = BatchDFN("paper", n_cells=4, cell_params={"k_n": np.full(4, 1e-5)})
    >>> bs = bm.initial_state(soc=0.5)
    >>> bs2, out = bm.step(bs, current=np.full(4, bm.one_c[0]), dt=1.0)
    >>> out.voltage.shape
    (4,)
    """

    def __init__(
        self,
        params: str | ParameterSet = "paper",
        n_cells: int = 1,
        *,
        cell_params: Mapping[str, Any] | None = None,
        thermal: bool | None = None,
        mesh=None,
        particle=None,
        newton_tol: float = 1e-9,
        max_newton: int = 12,
        max_substeps: int = 32,
        long_step_above: float = DEFAULT_LONG_STEP_ABOVE,
        long_step_rtol: float = DEFAULT_RTOL,
        long_step_vtol: float = DEFAULT_VTOL,
        threads: int | None = None,
        backend: str = "compiled",
    ):
        base = get_params(params)
        self.n_cells = N = integer("n_cells", n_cells, lo=1, hi=1 << 22)
        if backend not in ("compiled", "loop"):
            raise ValueError(f"backend must be one of ['compiled', 'loop'], got {backend!r}")
        self.backend = backend
        name = "threads"
        if threads is None:
            threads, name = _threads_default(), f"{THREADS_ENV} (the default of threads)"
        if threads is None:
            threads = 1  # threads are opt-in: on a shared machine they cost (see docstring)
        threads = integer(name, threads, lo=1, hi=int(_numba.config.NUMBA_NUM_THREADS))
        self.threads = threads
        values = self._cell_values(cell_params, N)
        # one model per distinct set of per-cell values
        cols = [a.tolist() for a in values.values()]  # Python floats: reprs as in DFN(...)
        keys = list(zip(*cols, strict=True)) if values else [()] * N
        distinct: dict[tuple, int] = {}
        self.param_index = np.empty(N, dtype=np.int64)
        for i, key in enumerate(keys):
            self.param_index[i] = distinct.setdefault(key, len(distinct))
        _freeze(self.param_index)
        names = tuple(values)
        self.cell_param_names = names
        kw = dict(
            thermal=thermal,
            mesh=mesh,
            particle=particle,
            newton_tol=newton_tol,
            max_newton=max_newton,
            max_substeps=max_substeps,
            long_step_above=long_step_above,
            long_step_rtol=long_step_rtol,
            long_step_vtol=long_step_vtol,
        )
        models = []
        for key in distinct:
            p = dataclasses.replace(base, **dict(zip(names, key, strict=True))) if names else base
            try:
                models.append(DFN(p, **kw))
            except (TypeError, ValueError) as err:
                if names:
                    raise ValueError(
                        f"cell_params: {dict(zip(names, key, strict=True))}: {err}"
                    ) from None
                raise
        #: the distinct single-cell models; cell ``i`` uses ``models[param_index[i]]``
        self.models: tuple[DFN, ...] = tuple(models)
        m0 = models[0]
        self.params = base
        self.thermal = m0.thermal
        self.nx, self.nz, self.n = m0.nx, m0.nz, m0.n
        #: steps longer than this [s] are error-controlled long steps (as :meth:`DFN.step`)
        self.long_step_above = m0.long_step_above
        self.one_c = np.array([models[k].one_c for k in self.param_index])
        _freeze(self.one_c)
        self._soc_window = np.array([m.soc_window for m in models])[self.param_index]
        _freeze(self._soc_window)
        #: what this batch's states carry as ``owner``: each cell's model signature
        self._signature = tuple(models[k].signature for k in self.param_index)
        self._fast = None
        if backend == "compiled":
            from .kernel_batch import BatchKernel

            self._fast = BatchKernel(self)
        self._needs_blas = any(m._engine.needs_blas for m in models)
        self._all_active = np.ones(N, dtype=bool)
        _freeze(self._all_active)

    @classmethod
    def from_model(
        cls, model: DFN, n_cells: int, params: ParameterSet | None = None, **kwargs: Any
    ) -> BatchDFN:
        """N cells of ``model``: its parameter set (or ``params``) and every option of the
        model (thermal, mesh, particle, Newton and long-step settings), so that each row
        steps as ``model.step``; ``kwargs``: ``cell_params``, ``threads``, ``backend``."""
        if not isinstance(model, DFN):
            raise ArgumentTypeError(f"model: must be a DFN, got {type(model).__name__}")
        return cls(
            model.params if params is None else params,
            n_cells,
            thermal=model.thermal,
            mesh=model.mesh,
            particle=model.particle,
            newton_tol=model.newton_tol,
            max_newton=model.max_newton,
            max_substeps=model.max_substeps,
            long_step_above=model.long_step_above,
            long_step_rtol=model.long_step_rtol,
            long_step_vtol=model.long_step_vtol,
            **kwargs,
        )

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _cell_values(cell_params, N: int) -> dict[str, np.ndarray]:
        if cell_params is None:
            return {}
        if not isinstance(cell_params, Mapping):
            raise ArgumentTypeError(
                f"cell_params must be a mapping {{name: (n_cells,) array}}, got "
                f"{type(cell_params).__name__}"
            )
        out = {}
        for name, v in cell_params.items():
            if name not in CELL_PARAMS:
                raise ValueError(
                    f"cell_params: {name!r} cannot vary per cell; allowed: {list(CELL_PARAMS)}"
                )
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise ArgumentTypeError(f"cell_params[{name!r}] must be real numbers") from None
            if a.ndim == 0:
                a = np.full(N, float(a))
            if a.shape != (N,):
                raise ValueError(
                    f"cell_params[{name!r}] must have shape ({N},) (n_cells), got {a.shape}"
                )
            if not np.isfinite(a).all():
                raise ValueError(f"cell_params[{name!r}] has a non-finite entry")
            out[name] = a
        return out

    def model_of(self, i: int) -> DFN:
        """The single-cell :class:`DFN` of cell ``i`` (its reference and rescue path)."""
        i = integer("i", i, lo=0, hi=self.n_cells - 1)
        return self.models[self.param_index[i]]

    @property
    def signature(self) -> tuple[ModelSignature, ...]:
        """Each cell's :attr:`DFN.signature`: what this batch's states carry as ``owner``
        (a batch with an equal signature advances them; see :meth:`check_state`)."""
        return self._signature

    @property
    def soc_window(self) -> np.ndarray:
        """Read-only (N, 2): each cell's :attr:`DFN.soc_window`, the SOC range
        :meth:`initial_state` accepts for it (cells' windows differ with their parameters)."""
        return self._soc_window

    def outputs(self, state: BatchState) -> BatchOutputs:
        """The scalar outputs of every cell of ``state``, without a step.

        Each cell's values are its model's :meth:`DFN.outputs` scalars; status ``OK``, or
        ``DOMAIN_ERROR`` with the error for a cell whose terminal voltage is not above 0
        (which :meth:`DFN.outputs` raises).
        """
        state = self.check_state(state)
        N = self.n_cells
        mat = np.empty((len(_NAMES), N))
        status = np.zeros(N, dtype=np.int8)
        errors: list = [None] * N
        for i in range(N):
            m = self.models[self.param_index[i]]
            sc = _scalars_into(mat, i, m, self._cell_state(state, i))
            status[i], _, errors[i] = _run_cell(m._check_faces, sc)
        return BatchOutputs(mat, status, tuple(errors))

    def lithium_inventory(self, state: BatchState) -> dict[str, np.ndarray]:
        """Moles of lithium per m^2 in every cell (:meth:`DFN.lithium_inventory`):
        ``solid``, ``electrolyte`` and ``total``, each an (N,) array."""
        state = self.check_state(state)
        rows = [
            self.models[self.param_index[i]].lithium_inventory(self._cell_state(state, i))
            for i in range(self.n_cells)
        ]
        return {k: np.array([r[k] for r in rows]) for k in ("solid", "electrolyte", "total")}

    # ------------------------------------------------------------------ states
    def _check_cells(self, cells, name: str = "cells") -> np.ndarray:
        """Cell indices from ``None`` (all), an int, a sequence of ints or a boolean (N,) mask."""
        N = self.n_cells
        if cells is None:
            return np.arange(N)
        if isinstance(cells, int | np.integer) and not isinstance(cells, bool | np.bool_):
            cells = [int(cells)]
        a = np.asarray(cells)
        if a.dtype == bool:
            if a.shape != (N,):
                raise ValueError(f"{name}: a boolean mask must have shape ({N},), got {a.shape}")
            return np.flatnonzero(a)
        if a.size == 0:
            return np.zeros(0, dtype=np.int64)
        if a.ndim != 1 or a.dtype.kind not in "iu":
            raise ArgumentTypeError(
                f"{name} must be None, an int, a sequence of ints or a boolean mask"
            )
        if a.min() < 0 or a.max() >= N:
            raise ValueError(f"{name}: indices must be in [0, {N - 1}], got {a.tolist()}")
        if np.unique(a).size != a.size:
            raise ValueError(f"{name}: duplicate indices {a.tolist()}")
        return a.astype(np.int64)

    def _empty(self) -> dict[str, np.ndarray]:
        N, nx, nz, n = self.n_cells, self.nx, self.nz, self.n
        return dict(
            time=np.zeros(N),
            current=np.zeros(N),
            x=np.zeros((N, nx)),
            z=np.zeros((N, nz)),
            x_prev=np.zeros((N, nx)),
            z_prev=np.zeros((N, nz)),
            dt_prev=np.full(N, np.nan),
            current_prev=np.full(N, np.nan),
            sens=np.zeros((N, n)),
            has_sens=np.zeros(N, dtype=bool),
        )

    def _make(self, arrays: dict[str, np.ndarray]) -> BatchState:
        _freeze(*arrays.values())
        bs = BatchState(**arrays, owner=self._signature)
        bs.__dict__["_verified"] = self._signature  # made here (frozen: not setattr)
        return bs

    def _copy(self, bs: BatchState) -> dict[str, np.ndarray]:
        return {f: getattr(bs, f).copy() for f in _STATE_FIELDS}

    @staticmethod
    def _put(arrays: dict[str, np.ndarray], i: int, s: State) -> None:
        """Write single state ``s`` into row ``i``."""
        arrays["time"][i] = s.time
        arrays["current"][i] = s.current
        arrays["x"][i] = s.x
        arrays["z"][i] = s.z
        if s.x_prev is None:
            arrays["x_prev"][i] = 0.0
            arrays["z_prev"][i] = 0.0
            arrays["dt_prev"][i] = np.nan
        else:
            arrays["x_prev"][i] = s.x_prev
            arrays["z_prev"][i] = s.z_prev
            arrays["dt_prev"][i] = s.dt_prev
        arrays["current_prev"][i] = np.nan if s.current_prev is None else s.current_prev
        if s.sens is None:
            arrays["sens"][i] = 0.0
            arrays["has_sens"][i] = False
        else:
            arrays["sens"][i] = s.sens
            arrays["has_sens"][i] = True

    def check_state(self, state, name: str = "state") -> BatchState:
        """``state`` if this batch can advance it, else a ``ValueError`` naming ``name``.

        Refused: anything but a :class:`BatchState`; one made by another batch (other cell
        count, or a cell whose model differs: parameter values, mesh, particle model,
        thermal flag); malformed fields (:meth:`_verify_state`). States this batch made pass
        by two identity compares; any other with an equal signature (``dataclasses.replace``
        of one, an unpickled one, one made by an identical batch) is checked field by field
        and cell by cell, as :meth:`DFN.check_state` checks a single State.
        """
        if not isinstance(state, BatchState):
            what = type(state).__name__
            hint = " (use stack() for single States)" if isinstance(state, State) else ""
            raise ValueError(f"{name} must be a BatchState, got {what}{hint}")
        owner = state.owner
        if owner is not self._signature and not self._same_signature(owner):
            raise ValueError(
                f"{name} was made by another BatchDFN: {self._owner_difference(owner)} (use "
                "this batch's initial_state, stack or step)"
            )
        if state.__dict__.get("_verified") is not self._signature:
            self._verify_state(state, name)
            state.__dict__["_verified"] = self._signature
        return state

    def _same_signature(self, owner) -> bool:
        """``owner`` (any object) is a batch signature equal to this batch's."""
        return _is_batch_signature(owner) and owner == self._signature

    def _owner_difference(self, owner) -> str:
        """What differs between this batch's signature and a state's ``owner``."""
        if not _is_batch_signature(owner):
            return "it carries no batch signature"
        if len(owner) != self.n_cells:
            return f"{len(owner)} cells instead of {self.n_cells}"
        for i, (mine, theirs) in enumerate(zip(self._signature, owner, strict=True)):
            if mine != theirs:
                return f"cell {i}: " + ("; ".join(mine.differences(theirs)) or "another model")
        return "another signature"  # pragma: no cover - equal signatures pass

    def _verify_state(self, bs: BatchState, name: str) -> None:
        """The array checks behind :meth:`check_state` for a batch state not made here (such
        as ``dataclasses.replace`` of one): every field a C-contiguous array of its dtype and
        shape, and every cell's :class:`State` passing its model's checks (finite values,
        ``dt_prev > 0`` where it has a history, inside the domain)."""
        N, nx, nz = self.n_cells, self.nx, self.nz
        shapes = dict(
            time=(N,), current=(N,), x=(N, nx), z=(N, nz), x_prev=(N, nx), z_prev=(N, nz),
            dt_prev=(N,), current_prev=(N,), sens=(N, self.n), has_sens=(N,),
        )  # fmt: skip
        for fld, shape in shapes.items():
            a = getattr(bs, fld)
            dtype = np.dtype(bool) if fld == "has_sens" else np.dtype(np.float64)
            if not isinstance(a, np.ndarray) or a.dtype != dtype:
                what = type(a).__name__ if not isinstance(a, np.ndarray) else f"dtype {a.dtype}"
                raise ValueError(f"{name}.{fld} must be a {dtype} array, got {what}")
            if a.shape != shape:
                raise ValueError(f"{name}.{fld} must have shape {shape}, got {a.shape}")
            if not a.flags.c_contiguous:
                raise ValueError(f"{name}.{fld} must be a contiguous array")
        for i in range(N):
            m = self.models[self.param_index[i]]
            m._verify_state(self._cell_state(bs, i, trust=False), f"{name} (cell {i})")

    def initial_state(self, soc=None, **kwargs) -> BatchState:
        """Every cell at rest, as :meth:`DFN.initial_state` of its model.

        ``soc`` (and any other keyword of :meth:`DFN.initial_state`: ``theta_n``,
        ``theta_p``, ``ocv``, ``c_e0``, ``T0``) is a scalar or an (N,) array of per-cell
        values.
        """
        arrays = self._empty()
        self._fill_rest(arrays, np.arange(self.n_cells), soc, kwargs)
        return self._make(arrays)

    def _fill_rest(self, arrays, idx: np.ndarray, soc, kwargs) -> None:
        kw = dict(kwargs)
        if soc is not None:
            kw["soc"] = soc
        per_cell = {}
        for k, v in kw.items():
            if v is None:
                continue
            a = np.asarray(v) if not isinstance(v, int | float) else None
            if a is not None and a.ndim == 1:
                if a.shape != (idx.size,):
                    raise ValueError(
                        f"{k} must be a scalar or have one value per cell ({idx.size}), "
                        f"got shape {a.shape}"
                    )
                per_cell[k] = a
            elif a is not None and a.ndim > 1:
                raise ValueError(f"{k} must be a scalar or a 1-D array, got shape {a.shape}")
            else:
                per_cell[k] = None
        for j, i in enumerate(idx):
            kwi = {k: (kw[k] if a is None else a[j]) for k, a in per_cell.items()}
            if "soc" not in kwi and not any(k in kwi for k in ("theta_n", "ocv")):
                raise ValueError("initial_state: give exactly one of soc, theta_n or ocv")
            try:
                s = self.models[self.param_index[i]].initial_state(**kwi)
            except ValueError as err:
                raise ValueError(f"cell {int(i)}: {err}") from None
            self._put(arrays, int(i), s)

    def reset(self, state: BatchState, cells=None, soc=None, **kwargs) -> BatchState:
        """A new batch state with ``cells`` (indices or a boolean (N,) mask) at rest.

        ``soc`` and the other :meth:`DFN.initial_state` keywords: a scalar or one value per
        reset cell. The other cells keep their state (the input is never modified).
        """
        state = self.check_state(state)
        idx = self._check_cells(cells)
        arrays = self._copy(state)
        self._fill_rest(arrays, idx, soc, kwargs)
        return self._make(arrays)

    def replace_cells(self, state: BatchState, cells, states: Sequence[State]) -> BatchState:
        """A new batch state with cell ``cells[k]`` set to single state ``states[k]``."""
        state = self.check_state(state)
        idx = self._check_cells(cells)
        states = list(states)
        if len(states) != idx.size:
            raise ValueError(f"states: {len(states)} states for {idx.size} cells")
        arrays = self._copy(state)
        for j, i in enumerate(idx):
            s = self.models[self.param_index[i]].check_state(states[j], f"states[{j}]")
            self._put(arrays, int(i), s)
        return self._make(arrays)

    def stack(self, states: Sequence[State]) -> BatchState:
        """A batch state from N single states (``states[i]`` checked against cell i's model)."""
        states = list(states)
        if len(states) != self.n_cells:
            raise ValueError(f"states: need {self.n_cells} states (n_cells), got {len(states)}")
        arrays = self._empty()
        for i, s in enumerate(states):
            s = self.models[self.param_index[i]].check_state(s, f"states[{i}]")
            self._put(arrays, i, s)
        return self._make(arrays)

    def concatenate(self, parts: Sequence[tuple[BatchDFN, BatchState]]) -> BatchState:
        """A batch state of this batch from the rows of other batches' states, in order.

        Parameters
        ----------
        parts : sequence of (BatchDFN, BatchState)
            Each state with the batch that made it; their cells together must number
            :attr:`n_cells`, and row ``i`` of the result must be a state of a model with the
            same :attr:`DFN.signature` as this batch's cell ``i``.

        Raises
        ------
        ValueError
            A state was not made by its batch, the rows do not add up to ``n_cells``, or a
            row's model is not interchangeable with this batch's cell.
        """
        parts = list(parts)
        for k, (src, st) in enumerate(parts):
            if not isinstance(src, BatchDFN):
                raise ArgumentTypeError(f"parts[{k}]: must be (BatchDFN, BatchState) pairs")
            src.check_state(st, f"parts[{k}]")
        total = sum(src.n_cells for src, _ in parts)
        if total != self.n_cells:
            raise ValueError(f"parts: {total} cells in all, this batch has {self.n_cells}")
        start = 0
        for k, (src, _) in enumerate(parts):
            self._check_rows_fit(src, np.arange(src.n_cells), start, f"parts[{k}]")
            start += src.n_cells
        arrays = {f: np.concatenate([getattr(st, f) for _, st in parts]) for f in _STATE_FIELDS}
        return self._make(arrays)

    def take(self, source: BatchDFN, state: BatchState, rows) -> BatchState:
        """A batch state of this batch from rows ``rows`` of another batch's state.

        Parameters
        ----------
        source : BatchDFN
            The batch that made ``state``.
        state : BatchState
        rows : slice or sequence of int
            :attr:`n_cells` rows of ``state``; row ``rows[i]`` becomes cell ``i`` (its
            model must have the same :attr:`DFN.signature` as this batch's cell ``i``).
        """
        if not isinstance(source, BatchDFN):
            raise ArgumentTypeError(f"source: must be a BatchDFN, got {type(source).__name__}")
        source.check_state(state)
        idx = np.arange(source.n_cells)[rows] if isinstance(rows, slice) else None
        if idx is None:
            idx = source._check_cells(rows, "rows")
        if idx.size != self.n_cells:
            raise ValueError(f"rows: {idx.size} rows for {self.n_cells} cells")
        self._check_rows_fit(source, idx, 0, "rows")
        return self._make({f: getattr(state, f)[idx] for f in _STATE_FIELDS})

    def _check_rows_fit(self, source: BatchDFN, idx: np.ndarray, start: int, name: str) -> None:
        """Source cells ``idx`` may become this batch's cells ``start, start + 1, ...``."""
        mine = self.param_index[start : start + idx.size]
        theirs = source.param_index[idx]
        checked: set[tuple[int, int]] = set()
        for k, (a, b) in enumerate(zip(mine.tolist(), theirs.tolist(), strict=True)):
            if (a, b) in checked:
                continue
            if self.models[a].signature != source.models[b].signature:
                raise ValueError(
                    f"{name}: a row's model is not interchangeable with this batch's cell: "
                    f"source cell {int(idx[k])} and cell {start + k} differ (parameters, mesh "
                    "or particle model)"
                )
            checked.add((a, b))

    def cell_state(self, state: BatchState, i: int) -> State:
        """Cell ``i`` of a batch state as a single :class:`State` of its model."""
        state = self.check_state(state)
        i = integer("i", i, lo=0, hi=self.n_cells - 1)
        return self._cell_state(state, i)

    def _cell_state(self, bs: BatchState, i: int, trust: bool = True) -> State:
        m = self.models[self.param_index[i]]

        def ro(a):
            a = a.copy()
            a.setflags(write=False)
            return a

        hist = not np.isnan(bs.dt_prev[i])
        cp = bs.current_prev[i]
        s = State(
            float(bs.time[i]),
            float(bs.current[i]),
            ro(bs.x[i]),
            ro(bs.z[i]),
            ro(bs.x_prev[i]) if hist else None,
            float(bs.dt_prev[i]) if hist else None,
            ro(bs.z_prev[i]) if hist else None,
            None if np.isnan(cp) else float(cp),
            ro(bs.sens[i]) if bs.has_sens[i] else None,
            m.signature,
        )
        return m._trusted(s) if trust else s

    def _row_states(self, bs: BatchState, idx) -> list[State]:
        """Trusted single States of the rows ``idx`` of ``bs`` as read-only row views (no
        copies: the rows of a batch state never change), equal to :meth:`_cell_state`'s."""
        x, z, xp, zp, sens = bs.x, bs.z, bs.x_prev, bs.z_prev, bs.sens
        time = bs.time.tolist()
        cur = bs.current.tolist()
        dtp = bs.dt_prev.tolist()
        cp = bs.current_prev.tolist()
        hs = bs.has_sens.tolist()
        pidx = self.param_index
        models = self.models
        out = []
        for i in idx:
            m = models[pidx[i]]
            hist = dtp[i] == dtp[i]  # not NaN
            c = cp[i]
            s = State(
                time[i],
                cur[i],
                x[i],
                z[i],
                xp[i] if hist else None,
                dtp[i] if hist else None,
                zp[i] if hist else None,
                None if c != c else c,
                sens[i] if hs[i] else None,
                m.signature,
            )
            s.__dict__["_verified"] = m.signature  # made here: trusted (DFN._trusted)
            out.append(s)
        return out

    def unstack(self, state: BatchState) -> list[State]:
        """Every cell as a single :class:`State` (the inverse of :meth:`stack`)."""
        state = self.check_state(state)
        return [self._cell_state(state, i) for i in range(self.n_cells)]

    # ------------------------------------------------------------------ stepping
    def _check_per_cell(self, name: str, v, positive: bool = False) -> np.ndarray:
        """``v`` as a finite float (N,) array (a scalar broadcasts), else an error naming it."""
        N = self.n_cells
        if isinstance(v, np.ndarray) and v.dtype == np.float64 and v.shape == (N,):
            a = v  # the common case: no conversion
        elif isinstance(v, bool | np.bool_):
            raise ArgumentTypeError(f"{name} must be a real number or an ({N},) array, got {v!r}")
        elif isinstance(v, int | float | np.number):
            return np.full(N, real(name, v, lo=0.0 if positive else None, lo_open=positive))
        else:
            try:
                a = np.asarray(v)
            except Exception:  # pragma: no cover - exotic objects
                raise ArgumentTypeError(f"{name} must be real numbers") from None
            if a.dtype.kind not in "iuf":
                raise ArgumentTypeError(f"{name} must be real numbers, got dtype {a.dtype}")
            if a.ndim == 0:
                lo = 0.0 if positive else None
                return np.full(N, real(name, float(a), lo=lo, lo_open=positive))
            if a.shape != (N,):
                raise ValueError(
                    f"{name} must be a scalar or have shape ({N},) (n_cells), got {a.shape}"
                )
            a = a.astype(np.float64)
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a))
            raise ValueError(f"{name} is non-finite at cells {bad[:10].tolist()}")
        if positive and not (a > 0).all():
            k = int(np.flatnonzero(~(a > 0))[0])
            raise ValueError(f"{name} must be > 0, got {a[k]!r} at cell {k}")
        return np.ascontiguousarray(a)

    def step(
        self, state: BatchState, current, dt=1.0, active=None
    ) -> tuple[BatchState, BatchOutputs]:
        """Advance every (active) cell by ``dt`` at its own constant current.

        Parameters
        ----------
        state : BatchState
            Made by this batch (:meth:`initial_state`, :meth:`stack`, :meth:`reset`, ``step``).
        current : float or array_like, shape (N,)
            Per-cell current [A/m^2, + = discharge]; a scalar applies to every cell.
        dt : float or array_like, shape (N,)
            Step length [s] (> 0), common or per cell.
        active : array_like of bool, shape (N,), optional
            Cells to step (default all); the others keep state and report ``SKIPPED``.

        Returns
        -------
        (BatchState, BatchOutputs)
            The new states (failed and skipped cells unchanged) and the outputs with per-cell
            :class:`CellStatus` and errors. Never raises for a cell's model failure.

        Raises
        ------
        ValueError, TypeError
            Bad arguments (named): shapes, non-finite currents, dt <= 0, a foreign state.
        """
        state = self.check_state(state)
        I = self._check_per_cell("current", current)
        h = self._check_per_cell("dt", dt, positive=True)
        act = self._check_active(active)
        if self._fast is not None:
            return self._step_fast(state, I, h, act)
        if self._needs_blas:  # pragma: no cover - compiled engines use no BLAS
            with single_threaded_blas():
                return self._step_loop(state, I, h, act)
        return self._step_loop(state, I, h, act)

    def _check_active(self, active) -> np.ndarray:
        """``active`` as a boolean (N,) array (None: every cell), else an error naming it."""
        if active is None:
            return self._all_active
        act = np.asarray(active)
        if act.dtype != bool or act.shape != (self.n_cells,):
            raise ValueError(
                f"active must be a boolean array of shape ({self.n_cells},), got "
                f"{act.dtype} {act.shape}"
            )
        return act

    def _map_cells(self, fn, cells: list[int], threaded: bool) -> list:
        """``[fn(i) for i in cells]``, in :attr:`threads` Python threads when ``threaded``
        (for work whose compiled loops release the GIL: long steps, segments)."""
        if threaded and self.threads > 1 and len(cells) > 1:
            with ThreadPoolExecutor(min(self.threads, len(cells))) as pool:
                return list(pool.map(fn, cells))
        return [fn(i) for i in cells]

    def simulate_until(
        self,
        state: BatchState,
        current,
        duration,
        stop=None,
        *,
        rtol: float | None = None,
        vtol: float | None = None,
        max_step: float | None = None,
        event_tol: float = DEFAULT_EVENT_TOL,
        active=None,
    ) -> BatchSegments:
        """:meth:`DFN.simulate_until` for every (active) cell: a constant-current segment
        per cell, each stopping at its own event.

        Parameters
        ----------
        state : BatchState
        current, duration : float or array_like, shape (N,)
            Per-cell current [A/m^2, + = discharge] and longest duration [s] (> 0).
        stop, rtol, vtol, max_step, event_tol
            As for :meth:`DFN.simulate_until`, common to all cells.
        active : array_like of bool, shape (N,), optional
            Cells to run (default all); the others keep their state and report SKIPPED.

        Returns
        -------
        BatchSegments
            Each cell's :class:`~battery_env.model.longstep.Segment`, exactly its model's
            ``simulate_until``; a cell's model error is its status (the others run on).
            With ``threads`` > 1 the cells run in that many Python threads (the segments'
            compiled loops release the GIL), with the same results.

        Raises
        ------
        ValueError, TypeError
            Bad arguments (named), a foreign or malformed state.
        """
        state = self.check_state(state)
        I = self._check_per_cell("current", current)
        D = self._check_per_cell("duration", duration, positive=True)
        act = self._check_active(active)
        # the options common to all cells, checked once (a bad one raises before any cell runs)
        m0 = self.models[0]
        kw = m0._segment_options(rtol, vtol, max_step, event_tol)
        if stop is not None:
            _Stop(stop, m0)

        def one(i: int):
            m = self.models[self.param_index[i]]
            s = self._cell_state(state, i)
            return _run_cell(m._segment, s, float(I[i]), float(D[i]), stop, kw)

        cells = np.flatnonzero(act).tolist()
        done = self._map_cells(one, cells, threaded=True)
        N = self.n_cells
        arrays = self._copy(state)
        status = np.full(N, CellStatus.SKIPPED, dtype=np.int8)
        errors: list = [None] * N
        segments: list[Segment | None] = [None] * N
        for i, (st, seg, err) in zip(cells, done, strict=True):
            status[i], errors[i], segments[i] = st, err, seg
            if seg is not None:
                self._put(arrays, i, seg.state)
        return BatchSegments(self._make(arrays), tuple(segments), status, tuple(errors))

    def _step_fast(self, state: BatchState, I, h, act) -> tuple[BatchState, BatchOutputs]:
        """Compiled path: one threaded kernel call, then the single model's rescue per failure."""
        threads = self.threads
        parallel = threads > 1 and self.n_cells > 1  # else the kernel without threads
        if parallel and _numba.get_num_threads() != threads:
            _numba.set_num_threads(threads)
        # steps longer than long_step_above are the single models' error-controlled long
        # steps (the kernel takes one BDF step): those cells skip the kernel
        long = act & (h > self.long_step_above)
        kact = act & ~long if long.any() else act
        arrays, mat, kst, n_other = self._fast.step(state, I, h, kact, parallel)
        errors: list = [None] * self.n_cells
        if n_other == 0:  # the common case: every cell stepped by the kernel
            status = np.zeros(self.n_cells, dtype=np.int8)
            return self._make(arrays), BatchOutputs(mat, status, tuple(errors))
        status = (kst == -1).astype(np.int8) * np.int8(_SKIPPED)  # OK = 0 elsewhere

        def single(i: int):
            """Cell ``i`` by its single model: ``(i, status, result, error)``."""
            m = self.models[self.param_index[i]]
            st, out, err = _run_cell(m.step, self._cell_state(state, i), float(I[i]), float(h[i]))
            if st == CellStatus.OK and not long[i]:
                st = CellStatus.RESCUED
            return i, st, out, err

        # the kernel's attempt failed (single path with its rescue), or a long step; long
        # steps run in threads (their compiled loops release the GIL)
        todo = np.flatnonzero((kst > 0) | long).tolist()
        done = self._map_cells(single, todo, threaded=int(np.count_nonzero(long)) > 1)
        for i, st, out, err in done:
            status[i], errors[i] = st, err
            if err is None:
                s = out[0]
                self._put(arrays, i, s)
            else:
                s = self._cell_state(state, i)
            _scalars_into(mat, i, self.models[self.param_index[i]], s)
        return self._make(arrays), BatchOutputs(mat, status, tuple(errors))

    def _step_loop(self, state: BatchState, I, h, act) -> tuple[BatchState, BatchOutputs]:
        """Reference path: each cell through its single model's :meth:`DFN.step`."""
        N = self.n_cells
        arrays = self._copy(state)
        mat = np.empty((len(_NAMES), N))
        status = np.zeros(N, dtype=np.int8)
        errors: list = [None] * N
        for i in range(N):
            m = self.models[self.param_index[i]]
            s = self._cell_state(state, i)
            if not act[i]:
                status[i] = CellStatus.SKIPPED
            else:
                status[i], out, errors[i] = _run_cell(m.step, s, float(I[i]), float(h[i]))
                if out is not None:
                    s = out[0]
                    self._put(arrays, i, s)
            _scalars_into(mat, i, m, s)
        return self._make(arrays), BatchOutputs(mat, status, tuple(errors))

    def __repr__(self) -> str:
        m = self.models[0]
        return (
            f"BatchDFN({self.params.name!r}, n_cells={self.n_cells}, thermal={self.thermal}, "
            f"mesh={m.mesh}, cell_params={list(self.cell_param_names)}, "
            f"models={len(self.models)}, backend={self.backend!r})"
        )
