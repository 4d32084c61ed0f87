"""Where the reproduction's independent runs execute: the local process pool or a Ray cluster.

:func:`governors.paper.runs.run_all` executes the runs it does not find in the cache either in
this process (``jobs=1``), in a local :class:`~concurrent.futures.ProcessPoolExecutor`
(``backend="local"``, the default) or as Ray tasks (``backend="ray"``, :func:`ray_execute`):
one task per run, at most ``jobs`` in flight, on the Ray cluster this process is connected to
(``ray.init(address=...)`` beforehand, or the ``RAY_ADDRESS`` environment variable), else on a
local Ray instance with ``jobs`` CPUs. Each result is the same dictionary as
:func:`~governors.paper.runs.execute` returns in this process: the simulations are
deterministic, so every array is bit-identical to the local pool's (only the measured
timings ``wall_s``, ``cpu_s``, ``cpu_model``, ... differ); ``tests/test_ray.py`` checks it.

Ray is an optional dependency (``pip install "battery_env[ray]"``), imported only here and
only when ``backend="ray"`` is asked for. Cache files are written by the driver, as with the
local pool, so a cluster needs no shared file system; every node needs battery_env installed
(or the driver's ``runtime_env={"working_dir": ...}``, see the README).

This module is not hashed into :func:`~governors.paper.runs.code_version`: where a run
executes does not change its result.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["BACKENDS", "RAY_EXTRA_HINT", "check_backend", "ray_execute"]

#: The execution backends of :func:`governors.paper.runs.run_all`.
BACKENDS: tuple[str, ...] = ("local", "ray")
#: What a Ray backend says when Ray is not installed.
RAY_EXTRA_HINT = (
    '{what} needs the "ray" extra, which is not installed ({err}). Install it with:\n'
    '    pip install "battery_env[ray]"        # or, in a checkout: pip install -e ".[ray]"\n'
)


def check_backend(backend: str) -> str:
    """``backend`` if it is one of :data:`BACKENDS`, else ``ValueError`` naming it."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    return backend


def import_ray(what: str = "backend='ray'") -> Any:
    """``import ray``, or an ``ImportError`` that names the ``ray`` extra."""
    try:
        import ray
    except ImportError as err:
        raise ImportError(RAY_EXTRA_HINT.format(what=what, err=err)) from err
    return ray


def _ensure_ray(num_cpus: int) -> Any:
    """Ray, initialised: the running instance, ``RAY_ADDRESS``'s cluster, or a local one."""
    ray = import_ray()
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init(log_to_driver=False)  # connect to that cluster
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    return ray


def _execute_in_worker(spec: Any) -> dict[str, Any]:
    """One run in a Ray worker: pin BLAS, load the kernel once per worker process, execute."""
    from governors.paper import runs

    if not runs._MODELS:  # first task of this worker process
        runs._worker_init()
    return runs.execute(spec)


def ray_execute(
    specs: Sequence[Any],
    jobs: int,
    done: Callable[[Any, dict[str, Any]], None],
) -> None:
    """Execute ``specs`` as Ray tasks, calling ``done(spec, result)`` as each one finishes.

    Parameters
    ----------
    specs : sequence of RunSpec
        In submission order (the caller sorts them longest first).
    jobs : int
        Tasks in flight at once (and the CPUs of a local Ray instance started here).
    done : callable
        Receives each spec and its result, in order of completion, in this process.
    """
    ray = _ensure_ray(max(1, int(jobs)))
    task = ray.remote(num_cpus=1)(_execute_in_worker)
    queue = list(specs)
    pending: dict[Any, Any] = {}
    while queue or pending:
        while queue and len(pending) < max(1, int(jobs)):
            spec = queue.pop(0)
            pending[task.remote(spec)] = spec
        finished, _ = ray.wait(list(pending), num_returns=1)
        for ref in finished:
            done(pending.pop(ref), ray.get(ref))
