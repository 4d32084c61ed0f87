"""Native vector environment of packs: N packs stepped together on one batched model.

``gym.make_vec("battery_env/Pack-v0", num_envs=16)`` (the id's ``vector_entry_point``)
returns a :class:`PackVectorEnv`: a :class:`gymnasium.vector.VectorEnv` whose sub-environments
are ordinary :class:`~battery_env.envs.PackEnv` packs. Every pack's control period is a
generator of model calls (:meth:`PackEnv.step_requests`: the sub-steps, the Newton
iterations of the parallel current split, the secant iterations of power control, each a
``BatchDFN.step`` of the pack's cells); :class:`PackBatcher` answers the pending calls of all
packs with ONE call of a :class:`~battery_env.model.BatchDFN` holding the cells of the
calling packs (``N * n_series * n_parallel`` rows when all call; a round of fewer packs runs
on a smaller batch), round after round, until every pack's period is done. Each pack then
does everything else exactly as a single pack does (margins, costs, reward, termination,
info, summary), so its trajectory is bit for bit that of
``gym.make("battery_env/Pack-v0")`` with the same seed: a cell's row of a batched call equals
the same cell in a smaller batch. A pack whose cells fail ends its episode with its reason
(``"model_domain"``, ``"solver_failure"``, ``"split_failure"``) while the others go on.

Semantics are those of :mod:`battery_env.envs.vector` (tested against Gymnasium's
``SyncVectorEnv`` of ``gym.make`` packs with the same seeds, bit for bit): autoreset
``AutoresetMode.NEXT_STEP``; ``info`` in the vector convention (arrays with ``_key`` masks,
nested dicts nested; per-cell arrays such as ``cell_current`` become ``(num_envs, n_cells)``);
``max_episode_steps`` truncation as ``TimeLimit``; ``reset(seed=s)`` seeds pack ``i`` with
``s + i``, ``options["reset_mask"]`` resets only the marked packs.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from .._checks import integer
from ..model import BatchDFN, BatchOutputs, BatchState
from .pack import PackEnv, Requests
from .vector import SubEnvVectorEnv

__all__ = ["PackBatcher", "PackVectorEnv", "clone_pack"]


def clone_pack(proto: PackEnv) -> PackEnv:
    """A copy of a (not yet reset) pack that shares ``proto.batch`` (its cells' models).

    Everything else (the :class:`~battery_env.envs.pack.PackModel` with its counter, the
    random generator, the episode state) is deep-copied; the batched model is stateless
    between calls and shared.
    """
    memo = {id(proto.batch): proto.batch}
    new = object.__new__(type(proto))
    for key, value in proto.__dict__.items():
        new.__dict__[key] = copy.deepcopy(value, memo)
    return new


class PackBatcher:
    """One batched model for the cells of N identical packs; drives their model calls.

    Parameters
    ----------
    proto : PackEnv
        The pack every one of the N is a copy of (its cells, parameter spread, mesh, solver
        options).
    n_packs : int
        Number of packs N.
    threads : int, optional
        Threads over cells of the batched model (default :class:`BatchDFN`'s).

    Attributes
    ----------
    batch : BatchDFN
        ``N * proto.n_cells`` cells; rows ``k * n_cells ... (k + 1) * n_cells - 1`` hold a
        pack's cells, with its per-cell parameters.
    n_calls : int
        Batched model calls made.

    Notes
    -----
    A round in which only ``r < N`` packs call the model runs on a batch of the next power
    of two of packs at or above ``r`` (made on first use, the same cells as :attr:`batch`'s
    first rows), the calling packs in its first rows: a round's cost follows the packs
    that call, not N (a row's result does not depend on the batch it is in).
    """

    def __init__(self, proto: PackEnv, n_packs: int, threads: int | None = None) -> None:
        small = proto.batch
        self.n_packs = n = integer("n_packs", n_packs, lo=1)
        self.cells = small.n_cells
        self.small = small
        self._threads = threads
        self.batch = self._make_batch(n)
        self._batches: dict[int, BatchDFN] = {n: self.batch}
        self.n_calls = 0

    def _make_batch(self, n: int) -> BatchDFN:
        """The batched model of the cells of ``n`` packs."""
        small, m = self.small, self.cells
        m0 = small.models[0]
        values = {
            name: np.tile([getattr(small.model_of(i).params, name) for i in range(m)], n)
            for name in small.cell_param_names
        }
        kw: dict[str, Any] = {"backend": small.backend}
        if self._threads is not None:
            kw["threads"] = self._threads
        return BatchDFN.from_model(m0, n * m, params=small.params, cell_params=values or None, **kw)

    def _batch_for(self, r: int) -> BatchDFN:
        """The batch of a round of ``r`` calling packs: ``min(N, 2**ceil(log2 r))`` packs."""
        size = min(self.n_packs, 1 << (r - 1).bit_length())
        bm = self._batches.get(size)
        if bm is None:
            bm = self._batches[size] = self._make_batch(size)
        return bm

    def call(
        self, requests: dict[int, tuple[BatchState, np.ndarray, float]]
    ) -> dict[int, tuple[BatchState, BatchOutputs]]:
        """Answer the model calls ``{pack: (state, currents, dt)}`` in one batched call.

        Returns ``{pack: (BatchState, BatchOutputs)}`` exactly as ``pack.batch.step(state,
        currents, dt)`` of each pack's own batch.
        """
        m, small = self.cells, self.small
        r = len(requests)
        bm = self._batch_for(r)
        size = bm.n_cells // m
        cur = np.zeros(size * m)
        dt = np.ones(size * m)
        parts = []
        for j, (state, i, h) in enumerate(requests.values()):
            small.check_state(state)
            rows = slice(j * m, (j + 1) * m)
            cur[rows] = i
            dt[rows] = h
            parts.append((small, state))
        active = None
        if size > r:  # the rows past the calling packs' hold a copy and are not stepped
            parts += [parts[0]] * (size - r)
            active = np.zeros(size * m, dtype=np.bool_)
            active[: r * m] = True
        bs, out = bm.step(bm.concatenate(parts), cur, dt, active)
        self.n_calls += 1
        res = {}
        for j, k in enumerate(requests):
            rows = slice(j * m, (j + 1) * m)
            st = small.take(bm, bs, rows)
            o = BatchOutputs(out.matrix[:, rows].copy(), out.status[rows].copy(), out.errors[rows])
            res[k] = (st, o)
        return res

    def run(self, gens: dict[int, Requests]) -> dict[int, Any]:
        """Drive generators of model calls (one per pack) together; their return values."""
        results: dict[int, Any] = {}
        pending: dict[int, tuple] = {}
        for k, g in gens.items():
            try:
                pending[k] = next(g)
            except StopIteration as stop:
                results[k] = stop.value
        while pending:
            answers = self.call(pending)
            pending = {}
            for k, ans in answers.items():
                try:
                    pending[k] = gens[k].send(ans)
                except StopIteration as stop:
                    results[k] = stop.value
        return results


class PackVectorEnv(SubEnvVectorEnv):
    """N packs (``battery_env/Pack-v0``) stepped together: the id's ``vector_entry_point``.

    Parameters
    ----------
    num_envs : int
        Number of packs (>= 1).
    max_episode_steps : int, optional
        Truncate a pack after this many steps (``gym.make_vec`` passes the id's
        ``spec.max_episode_steps``); ``None`` or ``-1``: only the pack's own limits.
    batch_threads : int, optional
        Threads over cells of the batched model.
    **kwargs
        :class:`~battery_env.envs.PackEnv` arguments, the same for every pack (a parameter
        ``spread`` is drawn once, with ``spread_seed``, as each ``gym.make`` pack draws it).

    Attributes
    ----------
    envs : list of PackEnv
        The packs (``envs[i].state``, ``.last_outputs``, ... as for single packs).
    batcher : PackBatcher
        The batched model of all their cells.

    Notes
    -----
    See the module docstring. :meth:`step_currents` steps with pack currents (the vector
    form of :meth:`PackEnv.step_current`).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}
    unit = "pack"

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int | None = None,
        batch_threads: int | None = None,
        **kwargs: Any,
    ) -> None:
        n = integer("num_envs", num_envs, lo=1)
        proto = PackEnv(**kwargs)
        self._setup([proto] + [clone_pack(proto) for _ in range(n - 1)], max_episode_steps, None)
        self.envs: list[PackEnv]
        self.batcher = PackBatcher(proto, n, threads=batch_threads)

    # ------------------------------------------------------------------ step
    def step(self, actions: Any):
        """Step every pack with its action (rows of ``actions``, as :meth:`PackEnv.step`).

        Raises
        ------
        ValueError
            ``actions`` is not an array of shape ``(num_envs, 1)``, or an action is not
            finite (nothing is stepped then).
        """
        a = self._checked_actions(actions)
        envs = self.envs
        gens = {}
        for i in range(self.num_envs):
            if not self._autoreset[i]:
                env = envs[i]
                value = env.action_to_current(a[i])
                gens[i] = (value, None) if env.control == "current" else (None, value)
        return self._step({i: envs[i].step_requests(*cp) for i, cp in gens.items()})

    def step_currents(self, currents: Any):
        """Step with pack currents [A/m^2, + = discharge], one per pack (clipped to each
        pack's ``current_range``, as :meth:`PackEnv.step_current`; autoresetting packs ignore
        theirs).

        Raises
        ------
        ValueError
            ``currents`` is not ``num_envs`` finite numbers (nothing is stepped then).
        """
        c = self._checked_currents(currents)
        gens = {}
        for i in range(self.num_envs):
            if not self._autoreset[i]:
                lo, hi = self.envs[i].current_range
                ci = float(c[i])
                gens[i] = self.envs[i].step_requests(min(max(ci, lo), hi), None)
        return self._step(gens)

    def _step(self, gens: dict[int, Requests]):
        results = self.batcher.run(gens)
        for i, (obs, r, te, tr, info) in results.items():
            results[i] = (obs, r, te, self._count_step(i, tr), info)
        return self._finish_step(results)
