"""The simulations behind the paper reproduction: run specifications, execution and a cache.

Every simulation the reproduction needs is a :class:`RunSpec` (a kind and its arguments, all
plain JSON values). :func:`execute` turns one into a result dictionary of NumPy arrays and
numbers; :func:`run_all` executes many, in worker processes, behind a progress bar, and caches
each result under ``cache_dir`` by a hash of its spec and of :func:`code_version` (the bytes of
the model, parameters, drive-cycle data, governors and this module), so a rerun with the same
inputs is instant and any code change reruns what it may affect.

Kinds (paper cell ``DFN("paper")``, thermal, 1 s control steps, 5 s horizon):

``pulse``
    The paper's motivating scenarios (Section II-D): ``"plating"``, -3C = -201 A/m^2 pulses
    10 s on / 10 s off from OCV 3.88 V, and ``"depletion"``, +7C = +469 A/m^2 pulses from OCV
    3.765 V, for 120 s, ungoverned or governed by the MRG or the LMRG (Figs. 2, 3, 6, 7,
    Table I). Constraint sets: ``"scenario"`` is the set the authors' pulse scripts enforced
    (c_e >= 150 mol/m^3 at both collectors, eta_s(L-) >= 0), ``"paper"`` the full
    :func:`battery_env.constraints.paper`.
``charge``
    Fig. 5: 1C (-67 A/m^2) charge from 60 % SOC for 45 min (the authors' 2700 s), by CC-CV at
    4.2 V or by the MRG on the plating constraint alone. The charger terminates (the reference
    becomes 0) once the SOC reaches ``stop_soc``.
``drive``
    Figs. 8-12, Tables II-III: a paper drive-cycle profile (:func:`battery_env.cycles.
    paper_profiles`, scaled to a net discharge of 0.4 k 35 A h/m^2) from OCV 3.8 V, governed by
    the MRG on :func:`battery_env.constraints.paper` or by voltage-only 2.8-3.9 V
    (``"mrg_no_thetap"``: the MRG without the two theta_p <= 0.99 limits, a diagnostic).
``limits``
    Remark 2: the same drive cycle under the MRG while the LMRG's explicit program gives, at
    every step, the largest safe discharge and charge current (eq. 38) and the power capacity
    (eq. 39); every ``every_s`` seconds the MRG itself, asked for +-``probe_c`` C, gives the
    simulated limit to compare with.

Every kind but ``limits`` takes an optional ``variant`` (a key of
:data:`governors.paper.variants.VARIANTS`; absent = the base set and profiles): the sensitivity
appendix's runs.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import pickle
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DT_S",
    "HORIZON_S",
    "PULSE_SCENARIOS",
    "REPRO_VERSION",
    "RunSpec",
    "charge_spec",
    "code_version",
    "constraint_set",
    "drive_spec",
    "execute",
    "limits_spec",
    "pulse_spec",
    "run_all",
]

#: Bump when the meaning of a result changes without any hashed source file changing.
REPRO_VERSION = "reproduce-1"
#: Control step [s] and MRG/LMRG horizon T_s [s] (paper: 5 s).
DT_S = 1.0
HORIZON_S = 5.0
#: Pulse scenarios: name -> (initial OCV [V], pulse C-rate, + = discharge).
PULSE_SCENARIOS: dict[str, tuple[float, float]] = {
    "plating": (3.88, -3.0),
    "depletion": (3.765, 7.0),
}
PULSE_DURATION_S = 120
CHARGE_DURATION_S = 2700
DRIVE_OCV_V = 3.8

_ROOT = Path(__file__).resolve().parents[2]
#: Sources whose bytes define the results (relative to the repository root) ...
_HASHED = (
    "battery_env/model",
    "battery_env/params",
    "battery_env/cycles",
    "battery_env/constraints.py",
    "governors",
)
#: ... except this package, of which only this module defines results (the report, figures
#: and plan only read them, so editing them reuses the cached simulations).
_PAPER = Path(__file__).resolve().parent
_PAPER_HASHED = ("runs.py", "variants.py")


@dataclass(frozen=True)
class RunSpec:
    """One simulation: a ``kind`` and its arguments (plain JSON values).

    Attributes
    ----------
    kind : {"pulse", "charge", "drive", "limits"}
    args : tuple of (str, value) pairs
        Sorted by name; use :meth:`get`.
    """

    kind: str
    args: tuple[tuple[str, Any], ...]

    @classmethod
    def make(cls, kind: str, **args: Any) -> RunSpec:
        """A spec from keyword arguments."""
        return cls(kind, tuple(sorted(args.items())))

    def get(self, name: str, default: Any = KeyError) -> Any:
        """The argument ``name`` (``default`` if given and the spec has none)."""
        args = dict(self.args)
        if default is KeyError or name in args:
            return args[name]
        return default

    @property
    def variant(self) -> str:
        """The sensitivity variant of the run (``"base"``: none)."""
        return self.get("variant", "base")

    @property
    def label(self) -> str:
        """A readable file-name-safe label, e.g. ``"drive-US06x3-k1.4-mrg"``."""
        parts = [self.kind]
        for k, v in self.args:
            parts.append(f"k{v:g}" if k == "k" else (f"{v:g}" if isinstance(v, float) else str(v)))
        return "-".join(parts).replace("/", "_").replace(" ", "_")

    def digest(self, version: str) -> str:
        """Hash of the spec and the code version ``version`` (16 hex digits)."""
        blob = json.dumps(
            {"kind": self.kind, "args": self.args, "version": version}, sort_keys=True
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def cost(self) -> float:
        """A rough relative cost, to start the longest runs first."""
        if self.kind == "pulse":
            return 0.5
        if self.kind == "charge":
            return 5.0 + 40.0 * (self.get("governor") == "mrg") * (self.get("stop_soc") > 0.995)
        if self.kind == "limits":
            return 20.0
        return (4.0 if self.get("controller") != "vo" else 6.0) * self.get("k") ** 4


def _variant_args(variant: str) -> dict[str, str]:
    if variant == "base":
        return {}
    from .variants import VARIANTS

    if variant not in VARIANTS:
        raise ValueError(f"variant: unknown {variant!r}; known: base, {sorted(VARIANTS)}")
    return {"variant": variant}


def pulse_spec(
    scenario: str, governor: str, constraints: str = "scenario", variant: str = "base"
) -> RunSpec:
    """A pulse run: ``scenario`` in :data:`PULSE_SCENARIOS`; ``governor`` one of ``"none"``,
    ``"mrg"``, ``"lmrg"`` (library defaults: every horizon step checked, affine drift kept) or
    ``"lmrg_paper"`` (the paper's eq. 29-31: end of horizon only, no drift); ``constraints``
    ``"scenario"`` or ``"paper"``; ``variant`` a sensitivity variant (``"base"``: none)."""
    return RunSpec.make(
        "pulse",
        scenario=scenario,
        governor=governor,
        constraints=constraints,
        **_variant_args(variant),
    )


def charge_spec(governor: str, stop_soc: float = 0.999, variant: str = "base") -> RunSpec:
    """A Fig. 5 run: ``governor`` ``"cccv"`` (4.2 V) or ``"mrg"`` (plating only)."""
    return RunSpec.make(
        "charge",
        governor=governor,
        soc0=0.6,
        c_rate=-1.0,
        duration_s=CHARGE_DURATION_S,
        stop_soc=float(stop_soc),
        **_variant_args(variant),
    )


def drive_spec(cycle: str, k: float, controller: str, variant: str = "base") -> RunSpec:
    """A drive-cycle run: paper cycle key, scale ``k``, ``controller`` ``"mrg"``, ``"vo"`` or
    ``"mrg_no_thetap"``."""
    return RunSpec.make(
        "drive", cycle=cycle, k=float(k), controller=controller, **_variant_args(variant)
    )


def limits_spec(
    cycle: str = "US06x3", k: float = 1.0, every_s: int = 10, probe_c: float = 30.0
) -> RunSpec:
    """A Remark 2 run (LMRG current limits and power capacity along an MRG-governed cycle)."""
    return RunSpec.make(
        "limits", cycle=cycle, k=float(k), every_s=int(every_s), probe_c=float(probe_c)
    )


# ---------------------------------------------------------------------------------- version
_VERSION: str | None = None


def code_version() -> str:
    """:data:`REPRO_VERSION` plus a hash of the sources and data that define the results."""
    global _VERSION
    if _VERSION is None:
        h = hashlib.sha256(REPRO_VERSION.encode())
        for rel in _HASHED:
            p = _ROOT / rel
            files = (
                [p]
                if p.is_file()
                else sorted(
                    f
                    for f in p.rglob("*")
                    if f.suffix in (".py", ".csv")
                    and f.is_file()
                    and (_PAPER not in f.resolve().parents or f.name in _PAPER_HASHED)
                )
            )
            for f in files:
                h.update(str(f.relative_to(_ROOT)).encode())
                h.update(f.read_bytes())
        _VERSION = f"{REPRO_VERSION}+{h.hexdigest()[:12]}"
    return _VERSION


# ---------------------------------------------------------------------------------- workers
_MODELS: dict[str, Any] = {}


def _worker_init() -> None:
    """Pin BLAS to one thread (the LMRG's dense expm is ~100x slower threaded on a busy
    2-core machine) and load the model's compiled kernel once per process."""
    import scipy.linalg  # noqa: F401  (load the BLAS libraries before limiting them)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    _model()


def _model(variant: str = "base"):
    """The paper cell (or a sensitivity variant's), built once per process."""
    if variant not in _MODELS:
        from .variants import make_model

        m = make_model(variant)
        m.step(m.initial_state(ocv=3.8), 1.0, 1.0)  # compile / load the kernel
        _MODELS[variant] = m
    return _MODELS[variant]


def constraint_set(name: str):
    """``"scenario"`` (the paper's pulse-run set), ``"paper"``, ``"plating"``, ``"vo"`` or
    ``"paper_no_thetap"`` (the paper's without theta_p <= 0.99)."""
    from battery_env import constraints

    if name == "scenario":
        return constraints.paper().select("ce_x0_min", "ce_xL_min", "eta_sr_min")
    if name == "paper":
        return constraints.paper()
    if name == "plating":
        return constraints.plating()
    if name == "vo":
        return constraints.voltage_only(2.8, 3.9)
    if name == "paper_no_thetap":
        return constraints.paper().drop("theta_p_xLnLs_max", "theta_p_xL_max")
    raise ValueError(f"constraints: unknown set {name!r}")


def _trajectory_dict(traj) -> dict[str, Any]:
    """The arrays and numbers of a :class:`governors.Trajectory` (picklable, no states)."""
    return {
        "time": traj.time,
        "outputs": traj.outputs,
        "i_ref": traj.i_ref,
        "current": traj.current,
        "beta": traj.beta,
        "n_forward_sims": traj.n_forward_sims,
        "limiting": np.array([x or "" for x in traj.limiting], dtype=object),
        "feasible": traj.feasible,
        "current_limit": traj.current_limit,
        "power_capacity": traj.power_capacity,
        "error": traj.error,
        "cpu_governor": float(traj.cpu_governor),
        "cpu_model": float(traj.cpu_model),
        "cpu_step": traj.cpu_step,
    }


def _run_pulse(spec: RunSpec) -> dict[str, Any]:
    from governors import LMRG, MRG, simulate

    model = _model(spec.variant)
    ocv, c_rate = PULSE_SCENARIOS[spec.get("scenario")]
    amp = c_rate * model.one_c
    cs = constraint_set(spec.get("constraints"))
    gov = {
        "none": lambda: None,
        "mrg": lambda: MRG(model, cs, horizon=HORIZON_S, dt=DT_S),
        "lmrg": lambda: LMRG(model, cs, horizon=HORIZON_S, dt=DT_S),
        "lmrg_paper": lambda: LMRG(model, cs, horizon=HORIZON_S, dt=DT_S, check="end", drift=False),
    }[spec.get("governor")]()

    def ref(t: float, out: Any) -> float:
        return amp if (t % 20.0) < 10.0 else 0.0

    s0 = model.initial_state(ocv=ocv)
    traj = simulate(model, s0, ref, PULSE_DURATION_S, governor=gov)
    res = _trajectory_dict(traj)
    res["soc0"] = float(model.outputs(s0).soc)
    res["amplitude"] = amp
    return res


def _run_charge(spec: RunSpec) -> dict[str, Any]:
    from governors import CCCV, MRG, simulate

    model = _model(spec.variant)
    amp = spec.get("c_rate") * model.one_c
    stop = spec.get("stop_soc")
    if spec.get("governor") == "cccv":
        gov = CCCV(model, v_max=4.2, dt=DT_S)
    else:
        gov = MRG(model, constraint_set("plating"), horizon=HORIZON_S, dt=DT_S)
    stopped: list[float] = []

    def ref(t: float, out: Any) -> float:
        if stopped or out.soc >= stop:  # charge termination: the cell rests from then on
            if not stopped:
                stopped.append(t)
            return 0.0
        return amp

    s0 = model.initial_state(soc=spec.get("soc0"))
    traj = simulate(model, s0, ref, spec.get("duration_s"), governor=gov)
    res = _trajectory_dict(traj)
    res["stopped_at_s"] = stopped[0] if stopped else None
    res["soc_eq_4p2"] = float(model.outputs(model.initial_state(ocv=4.2)).soc)
    return res


def _profile(cycle: str, k: float, variant: str = "base"):
    from .variants import make_profiles

    return make_profiles(variant, k, _model().one_c)[cycle]


def _run_drive(spec: RunSpec) -> dict[str, Any]:
    from governors import MRG, VoltageOnly, simulate

    model = _model(spec.variant)
    prof = _profile(spec.get("cycle"), spec.get("k"), spec.variant)
    ctrl = spec.get("controller")
    if ctrl in ("mrg", "mrg_no_thetap"):
        cs = constraint_set("paper" if ctrl == "mrg" else "paper_no_thetap")
        gov = MRG(model, cs, horizon=HORIZON_S, dt=DT_S)
    else:
        gov = VoltageOnly(model, 2.8, 3.9, horizon=HORIZON_S, dt=DT_S)

    def ref(t: float, out: Any) -> float:
        return float(prof.current_at(t))

    traj = simulate(model, model.initial_state(ocv=DRIVE_OCV_V), ref, len(prof), governor=gov)
    res = _trajectory_dict(traj)
    res["profile_name"] = prof.name
    res["profile_current"] = np.asarray(prof.current_A_m2)
    return res


def _run_limits(spec: RunSpec) -> dict[str, Any]:
    from battery_env import ModelError
    from governors import LMRG, MRG, solve_beta_lp

    model = _model()
    one_c = model.one_c
    prof = _profile(spec.get("cycle"), spec.get("k"))
    cs = constraint_set("paper")
    plant_gov = MRG(model, cs, horizon=HORIZON_S, dt=DT_S)
    lmrg = LMRG(model, cs, horizon=HORIZON_S, dt=DT_S, linearize_at="current")
    probe = spec.get("probe_c") * one_c
    every = spec.get("every_s")
    probes = {
        +1: MRG(model, cs, horizon=HORIZON_S, dt=DT_S),
        -1: MRG(model, cs, horizon=HORIZON_S, dt=DT_S),
    }
    s = model.initial_state(ocv=DRIVE_OCV_V)
    n = len(prof)
    lim = {+1: np.full(n, np.nan), -1: np.full(n, np.nan)}
    cap = {+1: np.full(n, np.nan), -1: np.full(n, np.nan)}
    nl_t: list[float] = []
    nl = {+1: [], -1: []}
    t_rec, v_rec, i_rec, p_rec = [], [], [], []
    cpu_lmrg = 0.0
    error = None
    for k in range(n):
        t0 = time.process_time()
        P, Q, v_now = lmrg.predict(s)
        for sgn in (+1, -1):
            F, G = lmrg.lp_rows(P, Q, sgn * one_c)
            sol = solve_beta_lp(F, G)
            lim[sgn][k] = sgn * one_c * max(sol.upper, 0.0) if sol.feasible else 0.0  # eq. 38
            cap[sgn][k] = lim[sgn][k] * v_now  # eq. 39
        cpu_lmrg += time.process_time() - t0
        if k % every == 0:
            nl_t.append(float(s.time))
            for sgn in (+1, -1):
                probes[sgn].reset()
                r = probes[sgn](s, sgn * probe)
                nl[sgn].append(r.current if r.feasible else 0.0)
        res = plant_gov(s, float(prof.current_at(s.time)))
        try:
            s, out = (
                (res.next_state, res.next_outputs)
                if res.next_state is not None
                else model.step(s, res.current, DT_S)
            )
        except ModelError as err:
            error = f"{type(err).__name__}: {err}"
            break
        t_rec.append(float(s.time))
        v_rec.append(out.voltage)
        i_rec.append(res.current)
        p_rec.append(out.power)
    m = len(t_rec)
    return {
        "time": np.array(t_rec),
        "voltage": np.array(v_rec),
        "current": np.array(i_rec),
        "power": np.array(p_rec),
        "lmrg_time": np.arange(m) * DT_S,
        "lmrg_discharge_limit": lim[+1][:m],
        "lmrg_charge_limit": lim[-1][:m],
        "lmrg_discharge_power": cap[+1][:m],
        "lmrg_charge_power": cap[-1][:m],
        "mrg_time": np.array(nl_t),
        "mrg_discharge_limit": np.array(nl[+1]),
        "mrg_charge_limit": np.array(nl[-1]),
        "probe": probe,
        "cpu_lmrg_per_step": cpu_lmrg / max(m, 1),
        "error": error,
        "profile_name": prof.name,
    }


_RUNNERS: dict[str, Callable[[RunSpec], dict[str, Any]]] = {
    "pulse": _run_pulse,
    "charge": _run_charge,
    "drive": _run_drive,
    "limits": _run_limits,
}


_WARM = False


def _warm_up() -> None:
    """Load (or compile) the model's and the governors' kernels once per process, untimed, so
    that no run's CPU figures (Table I, Remark 2) include numba's first-use compilation."""
    global _WARM
    if _WARM:
        return
    from governors import LMRG, MRG, solve_beta_lp

    model = _model()
    cs = constraint_set("paper")
    s = model.initial_state(ocv=3.8)
    model.step(s, model.one_c, DT_S)
    MRG(model, cs, horizon=HORIZON_S, dt=DT_S)(s, -3.0 * model.one_c)
    LMRG(model, cs, horizon=HORIZON_S, dt=DT_S)(s, -3.0 * model.one_c)
    lmrg = LMRG(model, cs, horizon=HORIZON_S, dt=DT_S, linearize_at="current")
    P, Q, _ = lmrg.predict(s)
    solve_beta_lp(*lmrg.lp_rows(P, Q, model.one_c))
    _WARM = True


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run one spec (in this process) and return its result dictionary.

    The result has ``"spec"``, ``"version"`` and ``"wall_s"`` / ``"cpu_s"`` (this run's own
    wall and process time, after a once-per-process warm-up of the kernels) besides the
    kind's arrays.
    """
    if spec.kind not in _RUNNERS:
        raise ValueError(f"spec: unknown kind {spec.kind!r}")
    _warm_up()
    w0, c0 = time.perf_counter(), time.process_time()
    res = _RUNNERS[spec.kind](spec)
    res["spec"] = spec
    res["version"] = code_version()
    res["wall_s"] = time.perf_counter() - w0
    res["cpu_s"] = time.process_time() - c0
    return res


# ---------------------------------------------------------------------------------- cache
def _cache_path(cache_dir: Path, spec: RunSpec, version: str) -> Path:
    return cache_dir / f"{spec.label}-{spec.digest(version)}.pkl"


def _load(path: Path) -> dict[str, Any] | None:
    try:
        with path.open("rb") as fh:
            return pickle.load(fh)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError):
        return None


def _store(path: Path, res: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    with tmp.open("wb") as fh:
        pickle.dump(res, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


@dataclass
class RunStats:
    """What :func:`run_all` did: runs taken from the cache, runs executed, wall time [s]."""

    cached: int
    executed: int
    wall_s: float


def run_all(
    specs: Iterable[RunSpec],
    cache_dir: Path | None,
    jobs: int = 1,
    progress: bool = True,
    backend: str = "local",
) -> tuple[dict[RunSpec, dict[str, Any]], RunStats]:
    """Execute ``specs`` (deduplicated), reusing and filling the cache.

    Parameters
    ----------
    specs : iterable of RunSpec
    cache_dir : Path or None
        Where results are cached (``None``: no cache).
    jobs : int
        Worker processes; 1 runs everything in this process (``backend="local"``).
    progress : bool
        Show a tqdm progress bar (on stderr).
    backend : {"local", "ray"}
        ``"local"``: a process pool on this machine; ``"ray"``: Ray tasks, at most ``jobs``
        at once (:mod:`governors.paper.pool`; same results, needs the ``ray`` extra).

    Returns
    -------
    results : dict
        Spec -> result (see :func:`execute`).
    stats : RunStats
    """
    from tqdm import tqdm

    from .pool import check_backend, ray_execute

    check_backend(backend)
    tqdm.monitor_interval = 0  # no monitor thread in a process that forks workers
    w0 = time.perf_counter()
    version = code_version()
    specs = list(dict.fromkeys(specs))
    results: dict[RunSpec, dict[str, Any]] = {}
    todo: list[RunSpec] = []
    for spec in specs:
        res = _load(_cache_path(cache_dir, spec, version)) if cache_dir is not None else None
        if res is not None and res.get("version") == version:
            results[spec] = res
        else:
            todo.append(spec)
    todo.sort(key=lambda s: -s.cost())  # longest first: better packing on few workers
    bar = tqdm(
        total=len(todo),
        desc="paper runs",
        unit="run",
        disable=not progress or not todo,
        dynamic_ncols=True,
    )

    def done(spec: RunSpec, res: dict[str, Any]) -> None:
        results[spec] = res
        if cache_dir is not None:
            _store(_cache_path(cache_dir, spec, version), res)
        bar.set_postfix_str(spec.label, refresh=False)
        bar.update(1)

    jobs = max(1, min(int(jobs), len(todo))) if todo else 1
    if backend == "ray" and todo:
        ray_execute(todo, jobs, done)
    elif jobs == 1:
        _worker_init()
        for spec in todo:
            done(spec, execute(spec))
    elif todo:
        ctx = None
        if "fork" in mp.get_all_start_methods():
            ctx = mp.get_context("fork")
            _model()  # load the compiled kernel once; forked workers inherit it
        with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init) as ex:
            pending = {ex.submit(execute, spec): spec for spec in todo}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    done(pending.pop(fut), fut.result())
    bar.close()
    stats = RunStats(len(specs) - len(todo), len(todo), time.perf_counter() - w0)
    return results, stats


def finite_or_none(x: float) -> float | None:
    """``x`` if finite else ``None`` (for JSON-friendly summaries)."""
    return x if math.isfinite(x) else None
