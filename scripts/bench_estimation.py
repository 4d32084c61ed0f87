"""CPU cost of the DFN state estimators: milliseconds per filter cycle (predict + update, 1 s).

Runs the test scenario of tests/test_estimation.py (true SOC 0.6, initial guess 0.4, 1C/0.3C
30 s pulses, default ``Sensor()`` noise) on each parameter set with every filter side by side
in one loop (each 1 s step: the plant step, then one cycle of each filter on the same
measurement, so machine load hits all of them alike) and prints the median cost of a plant
step (``model.step``) and of a filter cycle, their ratio, and the SOC error after 60 s and
300 s. Goals of issue 12: EKF <= 1 ms, sigma-point filter <= 10 ms per 1 s step.

Usage: ``python scripts/bench_estimation.py [--steps 300] [--sets paper marquis2019]
[--filters EKF UKF GaussianSum] [--charge]`` (``GaussianSum`` with EKF members: its median
is the cost after the bank has become one filter; mean and p90 include the start).

``--batch``: issue 13's batched filters (:func:`batch_benchmark`): N single EKFs (UKFs)
against one :class:`~battery_env.estimation.BatchEKF` (:class:`~battery_env.estimation.
BatchUKF`) side by side, and the governed native vector env with the filter against a
``SyncVectorEnv`` of wrapped single envs, at N = 16 and 64 (``--ns``, ``--batch-steps``,
``--env-steps``, ``--batch-filters EKF UKF``).

``--charges``: the closed-loop benchmark of issue 12, item 4 (:func:`charge_benchmark`): on
the paper cell and chen2020, seeded randomized charges of the MRG acting on the estimate of a
filter that runs on the nominal model while the plant is a perturbed copy, for a grid of
back-offs, against the full-state MRG on the plant; writes ``results/estimation/`` (table,
JSON, plots). ``python scripts/bench_estimation.py --charges [--n 100] [--jobs 2]
[--quick]``; finished charges are cached in ``results/estimation/cache/``.

:func:`time_updates` is importable (``from bench_estimation import time_updates`` with
``scripts/`` on the path) for other benchmarks.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import time
from pathlib import Path

import numpy as np

from battery_env import estimation
from battery_env.estimation import Sensor
from battery_env.model import DFN, ModelError

FILTERS = ("EKF", "UKF")


def time_updates(
    model: DFN | str = "paper",
    filters=FILTERS,
    *,
    steps: int = 300,
    seed: int = 0,
    soc_true: float = 0.6,
    soc_guess: float = 0.4,
    charge: bool = False,
    sensor: Sensor | None = None,
    warmup: int = 5,
    options: dict | None = None,
) -> dict:
    """Time ``filters`` side by side on one seeded pulse run.

    Parameters
    ----------
    model : DFN or str
        The plant and the filters' model (a parameter-set name builds ``DFN(name)``).
    filters : sequence of str or class
        Estimator classes (or names in :mod:`battery_env.estimation`), each used as
        ``cls(model, initial_state=model.initial_state(soc=soc_guess), sensor=sensor,
        **options.get(name, {}))``.
    steps : int
        1 s steps of 1C/0.3C pulses (30 s each; negative current with ``charge``).
    seed : int
        Seed of the sensor noise.
    soc_true, soc_guess : float
        True initial SOC and the filters' initial guess.
    charge : bool
        Charge pulses instead of discharge pulses.
    sensor : Sensor, optional
        The sensor of the plant and the filters (default ``Sensor()``).
    warmup : int
        First steps left out of the timing statistics.
    options : dict, optional
        Keyword options per filter name.

    Returns
    -------
    dict
        ``{"set", "nx", "nz", "plant_ms", "plant_cpu_ms", "filters": {name: {"ms",
        "cpu_ms", "mean_ms", "p90_ms", "ratio", "cpu_ratio", "err60", "err300",
        "err_final", "eta_err_mV"}}}``; ``ms`` are wall-clock medians over the timed steps,
        ``cpu_ms`` medians of the thread's CPU time (``time.thread_time``: on a shared
        machine it leaves out the time the process waits for a core, which inflates the
        wall-clock mean and tail), ``ratio``/``cpu_ratio`` the filter's median over the
        plant step's, ``eta_err_mV`` the largest eta_sr error over the last 60 s.
    """
    if isinstance(model, str):
        model = DFN(model)
    sensor = Sensor() if sensor is None else sensor
    options = options or {}
    classes = [getattr(estimation, f) if isinstance(f, str) else f for f in filters]
    names = [c.__name__ for c in classes]
    rng = np.random.default_rng(seed)
    truth = model.initial_state(soc=soc_true)
    guess = model.initial_state(soc=soc_guess)
    fs = [c(model, initial_state=guess, sensor=sensor, **options.get(n, {}))
          for c, n in zip(classes, names, strict=True)]  # fmt: skip
    sign = -1.0 if charge else 1.0
    t_plant, c_plant = [], []
    t_f = [[] for _ in fs]
    c_f = [[] for _ in fs]
    err = [[] for _ in fs]
    eta = [[] for _ in fs]
    for k in range(steps):
        current = sign * (model.one_c if (k // 30) % 2 == 0 else 0.3 * model.one_c)
        t0, c0 = time.perf_counter(), time.thread_time()
        truth, out = model.step(truth, current, 1.0)
        t_plant.append(time.perf_counter() - t0)
        c_plant.append(time.thread_time() - c0)
        meas = sensor.measure(out, rng)
        for i, f in enumerate(fs):
            t0, c0 = time.perf_counter(), time.thread_time()
            est = f.step(meas, 1.0)
            t_f[i].append(time.perf_counter() - t0)
            c_f[i].append(time.thread_time() - c0)
            err[i].append(est.soc - out.soc)
            eta[i].append(est.outputs["eta_sr"] - out.eta_sr)
    plant = float(np.median(t_plant[warmup:])) * 1e3
    plant_cpu = float(np.median(c_plant[warmup:])) * 1e3
    res = {"set": model.params.name, "nx": model.nx, "nz": model.nz, "plant_ms": plant,
           "plant_cpu_ms": plant_cpu, "filters": {}}  # fmt: skip
    for i, n in enumerate(names):
        t = np.array(t_f[i][warmup:]) * 1e3
        c = np.array(c_f[i][warmup:]) * 1e3
        e = err[i]
        res["filters"][n] = {
            "ms": float(np.median(t)),
            "cpu_ms": float(np.median(c)),
            "cpu_ratio": float(np.median(c)) / plant_cpu,
            "mean_ms": float(np.mean(t)),
            "p90_ms": float(np.percentile(t, 90)),
            "ratio": float(np.median(t)) / plant,
            "err60": float(e[min(59, steps - 1)]),
            "err300": float(e[min(299, steps - 1)]),
            "err_final": float(e[-1]),
            "eta_err_mV": float(np.max(np.abs(eta[i][-60:]))) * 1e3,
        }
    return res


# ============================================================ the 100-charge benchmark
ROOT = Path(__file__).resolve().parent.parent
OUT_DIR = ROOT / "results" / "estimation"

#: The two cells: the paper's (its own 10/5/10 mesh, Pade particles) and the LG M50 cell
#: (chen2020) on the same coarse discretisation (its default 15/5/15 mesh with 12-shell
#: particles is nx = 396 and 3x the CPU per filter update; the plant and the filter share
#: the discretisation, so the study isolates estimation and parameter mismatch).
CELLS = {
    "paper": {"kwargs": {}, "soc0": (0.25, 0.5)},
    "chen2020": {"kwargs": {"mesh": (10, 5, 10), "particle": "pade3"}, "soc0": (0.1, 0.5)},
}

#: The randomized conditions of one charge (issue 12, item 4).
CONDITIONS = {
    "soc_error": 0.2,  # initial SOC guess = true + U(-0.2, 0.2)
    "sigma_v": (1e-3, 5e-3),  # V, uniform
    "sigma_i_rel": 5e-3,
    "current_offset_c": 3e-3,  # offset U(-1, 1) * 0.3 % of 1C
    "sigma_t": 0.5,  # K
    "diffusivity": 0.1,  # +-10 % D_s (each electrode)
    "reaction_rate": 0.2,  # +-20 % k (each electrode)
    "capacity_fade": 0.05,  # capacity U(0.95, 1)
    "c_rate": 3.0,  # charge reference, the MRG cuts it
    "window": 300,  # s of charge
}
BACKOFFS = (0.0, 1.0, 1.645, 2.0, 3.0)

#: Calibration of the filter's model-error term (``model_error_std``): governed charges at
#: back-off 0 under the same randomized conditions, on charge indices ``CAL_OFFSET + i``
#: (seeds ``[cell, CAL_OFFSET + i]``, disjoint from the evaluation charges ``0 .. n - 1``);
#: the error statistics skip the first ``CAL_SKIP`` s (the filter's convergence from its
#: wrong initial SOC, which its covariance describes).
CAL_OFFSET = 1000
CAL_SKIP = 60


def _draw(cell: str, index: int, cond: dict) -> dict:
    """The random conditions of charge ``index`` on ``cell`` (seeded by both)."""
    from battery_env import params as _params

    seed = [list(CELLS).index(cell), index]
    rng = np.random.default_rng(seed)
    lo, hi = CELLS[cell]["soc0"]
    soc0 = float(rng.uniform(lo, hi))
    guess = float(np.clip(soc0 + rng.uniform(-1.0, 1.0) * cond["soc_error"], 0.02, 0.98))
    nominal = _params.get(cell)
    sensor = Sensor(
        sigma_v=float(rng.uniform(*cond["sigma_v"])),
        sigma_i_rel=cond["sigma_i_rel"],
        current_offset=float(rng.uniform(-1.0, 1.0) * cond["current_offset_c"] * nominal.one_c),
        sigma_t=cond["sigma_t"],
    )
    _, factors = _params.perturb_random(
        nominal,
        int(rng.integers(2**31)),
        diffusivity=cond["diffusivity"],
        reaction_rate=cond["reaction_rate"],
        capacity_fade=cond["capacity_fade"],
    )
    return {
        "soc0": soc0,
        "guess": guess,
        "sensor": sensor,
        "factors": factors,
        "noise_seed": int(rng.integers(2**31)),
    }


@functools.lru_cache(maxsize=4)
def _models(cell: str, factors_key: tuple) -> tuple[DFN, DFN]:
    from battery_env import params as _params

    kw = CELLS[cell]["kwargs"]
    nominal = _params.get(cell)
    f = dict(factors_key)
    plant = _params.perturb(
        nominal,
        diffusivity=(f["D_s_n"], f["D_s_p"]),
        reaction_rate=(f["k_n"], f["k_p"]),
        capacity=f["capacity"],
    )
    return DFN(nominal, **kw), DFN(plant, **kw)


def run_one(job: tuple) -> dict:
    """One randomized charge: the MRG on the filter's estimate at one back-off, or (level
    ``"full"``) the full-state MRG on the plant itself."""
    from battery_env._checks import single_threaded_blas
    from battery_env.constraints import default_for
    from governors import MRG, simulate

    cell, index, level, filt, cond, mes = job
    d = _draw(cell, index, cond)
    nominal, plant = _models(cell, tuple(sorted(d["factors"].items())))
    lo, hi = nominal.soc_window  # a guess outside the model's window is its edge
    d["guess"] = float(np.clip(d["guess"], lo + 1e-3, hi - 1e-3))
    start = plant.initial_state(soc=d["soc0"])
    i_ref = -cond["c_rate"] * nominal.one_c
    n = int(cond["window"])
    rec = {"cell": cell, "index": index, "level": level}
    with single_threaded_blas():
        if level == "full":  # a little longer: to time the same SOC gain as a faster run
            tr = simulate(plant, start, i_ref, n + n // 10, governor=MRG(plant))
            rec.update(soc=tr.outputs["soc"].tolist(), violation=float(tr.violation_time))
            return rec
        est = functools.partial(
            getattr(estimation, filt),
            initial_state=nominal.initial_state(soc=d["guess"]),
            sensor=d["sensor"],
            model_error_std=None if level == "cal" else mes,
        )
        k = 0.0 if level == "cal" else float(level)
        tr = simulate(plant, start, i_ref, n, governor=MRG(nominal), estimator=est,
                      sensor=d["sensor"], backoff=k, seed=d["noise_seed"])  # fmt: skip
    soc_err = tr.soc_estimate - tr.outputs["soc"]
    eta_err = tr.estimate_outputs["eta_sr"] - tr.outputs["eta_sr"]
    hard = default_for(nominal).hard
    if level == "cal":  # the error and the state std of every hard-constrained output
        rec.update(
            error={o: (tr.outputs[o] - tr.estimate_outputs[o]).tolist() for o in hard.outputs},
            state_std={o: tr.estimate_std[o].tolist() for o in hard.outputs},
            violation=float(tr.violation_time),
            run_error=tr.error,
        )
        return rec
    m = hard.margins_array(tr.outputs)[:, 1:]
    names = hard.names
    rec.update(
        soc0=d["soc0"],
        guess=d["guess"],
        sigma_v=d["sensor"].sigma_v,
        factors=d["factors"],
        steps=tr.n_steps,
        error=tr.error,
        violation=float(tr.violation_time),
        worst_margin={c: float(m[i].min()) for i, c in enumerate(names) if m[i].min() < 0.0},
        dsoc=float(tr.outputs["soc"][-1] - tr.outputs["soc"][0]),
        soc_err=soc_err[::5].tolist(),  # every 5 s from the first reading
        soc_std=tr.soc_std[::5].tolist(),
        eta_err_rms_mV=float(np.sqrt(np.mean(eta_err[60:] ** 2)) * 1e3),
        eta_std_mV=float(np.median(tr.estimate_std["eta_sr"][60:]) * 1e3),
        cpu_update_ms=float(np.median(tr.cpu_estimator) * 1e3),
    )
    return rec


def _time_to_soc(time_s: np.ndarray, soc: np.ndarray, dsoc: float) -> float:
    """Time [s] a SOC record first gains ``dsoc`` (linear interpolation; inf if never)."""
    gain = soc - soc[0]
    k = np.nonzero(gain >= dsoc)[0]
    if k.size == 0:
        return float("inf")
    k = int(k[0])
    if k == 0:
        return 0.0
    return float(time_s[k - 1] + (dsoc - gain[k - 1]) / (gain[k] - gain[k - 1]))


class _Runner:
    """Runs jobs (cached per job as JSON, in parallel with ``jobs`` processes)."""

    def __init__(
        self,
        filt: str,
        cond: dict,
        cache_dir: Path,
        jobs: int,
        progress: bool,
        model_error: dict | None = None,
    ):
        self.filt, self.cond, self.jobs, self.progress = filt, cond, jobs, progress
        self.model_error = model_error or {}
        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.key = hashlib.sha1(
            json.dumps(
                [filt, cond, {c: CELLS[c]["kwargs"] for c in CELLS}, self.model_error],
                sort_keys=True,
                default=str,
            ).encode()  # fmt: skip
        ).hexdigest()[:10]
        self.pool = None
        self.n_computed = 0

    def _path(self, cell: str, index: int, level) -> Path:
        lv = level if level in ("full", "cal") else f"k{float(level):g}"
        return self.cache_dir / f"{cell}-{index:03d}-{lv}-{self.key}.json"

    def run(self, items: list[tuple], desc: str = "charges") -> list[dict]:
        """Records of ``(cell, index, level)`` items, in order."""
        out: dict[tuple, dict] = {}
        todo = []
        for it in dict.fromkeys(items):
            f = self._path(*it)
            if f.exists():
                out[it] = json.loads(f.read_text())
            else:
                todo.append(it)
        if todo:
            bar = None
            if self.progress:
                from tqdm import tqdm

                bar = tqdm(total=len(todo), desc=desc, unit="run", leave=False)
            jobs = [(c, i, lv, self.filt, self.cond, self.model_error.get(c)) for c, i, lv in todo]
            if self.jobs > 1:
                if self.pool is None:
                    import multiprocessing as mp

                    self.pool = mp.get_context("fork").Pool(self.jobs)
                results = self.pool.imap_unordered(run_one, jobs)
            else:
                results = map(run_one, jobs)
            for rec in results:
                it = (rec["cell"], rec["index"], rec["level"])
                self._path(*it).write_text(json.dumps(rec))
                out[it] = rec
                self.n_computed += 1
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
        return [out[it] for it in items]

    def terminate(self) -> None:
        """Stop the workers now (after an error: nothing more is worth computing)."""
        if self.pool is not None:
            self.pool.terminate()
            self.pool = None

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool.join()
            self.pool = None


def calibration(recs: list[dict], skip: int = CAL_SKIP) -> dict[str, float]:
    """``model_error_std`` of one cell from its calibration records (level ``"cal"``): the
    RMS error of every hard-constrained output beyond the filter's state std, pooled over
    the runs' samples after ``skip`` s (:func:`battery_env.estimation.model_error_std`)."""
    names = list(recs[0]["error"])
    return estimation.model_error_std(
        {o: [np.asarray(r["error"][o]) for r in recs] for o in names},
        {o: [np.asarray(r["state_std"][o]) for r in recs] for o in names},
        skip=skip,
    )


def charge_benchmark(
    n: int = 100,
    cells=("paper", "chen2020"),
    filt: str = "EKF",
    backoffs=BACKOFFS,
    cond: dict | None = None,
    jobs: int = 1,
    cache_dir: Path | None = None,
    progress: bool = True,
    sweep: int = 4,
    n_cal: int = 30,
    all_first: bool = True,
) -> dict:
    """The randomized charges of every cell; the smallest back-off with zero violation.

    0. With ``n_cal > 0``: calibrate each cell's filter model-error term on ``n_cal``
       governed charges at back-off 0 with seeds disjoint from the evaluation charges
       (indices ``CAL_OFFSET + i``; :func:`calibration`); every evaluation filter then
       reports ``output_std = sqrt(h P h^T + sigma_model^2)``. ``n_cal = 0``: no model
       error (the state covariance alone).
    1. The first ``sweep`` charges at every back-off and full-state (the back-off
       curves), and with ``all_first`` every charge at the first back-off.
    2. Per cell, back-offs in ascending order: a back-off fails at the first charge (in
       index order) whose TRUE plant spends time in hard violation; the first back-off
       that all ``n`` charges pass is the answer. (Every back-off below it has a violating
       charge, every charge was run at it: no monotonicity is assumed.)
    3. The full-state MRG on every charge at the answer, for the charge-time cost.

    Returns ``{"runs": {cell: {level: {index: record}}}, "best": {cell: backoff or None},
    "n": n, "backoffs": [...], "sweep": sweep, "model_error_std": {cell: {...}}}``. Runs
    are cached per charge and level in ``cache_dir`` (default ``results/estimation/cache``).
    """
    cond = dict(CONDITIONS if cond is None else cond)
    cache_dir = OUT_DIR / "cache" if cache_dir is None else Path(cache_dir)
    base = _Runner(filt, cond, cache_dir, jobs, progress)  # calibration and full-state runs
    runner = None
    runs: dict = {c: {} for c in cells}

    def take(recs):
        for r in recs:
            runs[r["cell"]].setdefault(r["level"], {})[r["index"]] = r

    sweep = min(sweep, n)
    mes: dict = {}
    try:
        if n_cal > 0:
            cal = base.run(
                [(c, CAL_OFFSET + i, "cal") for i in range(n_cal) for c in cells], "calibration"
            )
            for c in cells:
                mes[c] = calibration([r for r in cal if r["cell"] == c])
        runner = _Runner(filt, cond, cache_dir, jobs, progress, model_error=mes)
        first = [(c, i, b) for i in range(sweep) for c in cells for b in backoffs]
        if all_first:  # every charge at the first back-off (its error statistics)
            first += [(c, i, backoffs[0]) for i in range(sweep, n) for c in cells]
        take(runner.run(first, "first back-off + sweep"))
        take(base.run([(c, i, "full") for i in range(sweep) for c in cells], "full-state"))
        best: dict = {}
        for c in cells:
            best[c] = None
            for b in backoffs:
                have = runs[c].get(b, {})
                if any(r["violation"] > 0.0 for r in have.values()):
                    continue  # failed already
                failed = False
                todo = [i for i in range(n) if i not in have]
                step = max(2 * jobs, 4)
                for k in range(0, len(todo), step):
                    recs = runner.run([(c, i, b) for i in todo[k : k + step]], f"{c} k={b:g}")
                    take(recs)
                    if any(r["violation"] > 0.0 for r in recs):
                        failed = True
                        break
                if not failed:
                    best[c] = b
                    break
        full = [(c, i, "full") for c in cells if best[c] is not None for i in range(n)]
        take(base.run(full, "full-state MRG"))
    except BaseException:
        base.terminate()
        if runner is not None:
            runner.terminate()
        raise
    base.close()
    runner.close()
    return {"runs": runs, "best": best, "n": n, "backoffs": list(backoffs), "sweep": sweep,
            "computed": base.n_computed + runner.n_computed, "model_error_std": mes,
            "n_cal": n_cal, "stats_level": _stats_level(runs, backoffs, best, n)}  # fmt: skip


def _stats_level(runs: dict, backoffs, best: dict, n: int) -> dict:
    """Per cell, the back-off whose runs give the SOC and eta_sr error statistics: the
    first back-off if every charge ran there, else the answer (every charge ran there),
    else the back-off with the most charges run (the lowest of a tie)."""
    out = {}
    for c, r in runs.items():
        if len(r.get(backoffs[0], {})) == n:
            out[c] = backoffs[0]
        elif best.get(c) is not None:
            out[c] = best[c]
        else:
            out[c] = max(backoffs, key=lambda b: (len(r.get(b, {})), -b))
    return out


def _cost(rec: dict, full: dict) -> tuple[float, float]:
    """(time of the run, time the full-state MRG needs for the same SOC gain)."""
    soc = np.asarray(full["soc"])
    return float(rec["steps"]), _time_to_soc(np.arange(soc.size, dtype=float), soc, rec["dsoc"])


def summarize(bench: dict) -> dict:
    """Per cell: SOC and eta_sr errors (at the first back-off, every charge), violations
    per back-off (of the charges run there), the answer, its charge-time cost, CPU."""
    res = {}
    n, backoffs, sweep = bench["n"], bench["backoffs"], bench["sweep"]
    for cell, runs in bench["runs"].items():
        stats_level = bench.get("stats_level", {}).get(cell, backoffs[0])
        lv0 = sorted(runs[stats_level].values(), key=lambda r: r["index"])
        e60 = np.array([r["soc_err"][12] for r in lv0])
        e300 = np.array([r["soc_err"][min(60, len(r["soc_err"]) - 1)] for r in lv0])
        eta = np.array([r["eta_err_rms_mV"] for r in lv0])
        per = {}
        for b in backoffs:
            rs = list(runs.get(b, {}).values())
            viol = np.array([r["violation"] for r in rs])
            depth = [r["worst_margin"].get("eta_sr_min", 0.0) for r in rs]
            names = sorted({k for r in rs for k in r["worst_margin"]})
            sw = [r for r in rs if r["index"] < sweep]
            costs = [_cost(r, runs["full"][r["index"]]) for r in sw]
            per[b] = {
                "runs": len(rs),
                "in_violation": int((viol > 0).sum()),
                "violation_s_total": float(viol.sum()),
                "violated": names,
                "eta_margin_min_mV": float(min(depth, default=0.0) * 1e3),
                "sweep_violation_s_mean": float(np.mean([r["violation"] for r in sw])),
                "sweep_cost": float(sum(t for t, _ in costs) / sum(f for _, f in costs) - 1.0),
                "errors": int(sum(r["error"] is not None for r in rs)),
            }
        best = bench["best"][cell]
        cost = cost_med = None
        if best is not None:
            cs = [_cost(runs[best][i], runs["full"][i]) for i in range(n)]
            cost = float(sum(t for t, _ in cs) / sum(f for _, f in cs) - 1.0)
            cost_med = float(np.median([t / f - 1.0 for t, f in cs]))
        res[cell] = {
            "n": n,
            "per_backoff": per,
            "best_backoff": best,
            "cost_total": cost,
            "cost_median": cost_med,
            "soc_err60_rms": float(np.sqrt(np.mean(e60**2))),
            "soc_err60_p95": float(np.percentile(np.abs(e60), 95)),
            "soc_err300_rms": float(np.sqrt(np.mean(e300**2))),
            "soc_err300_p95": float(np.percentile(np.abs(e300), 95)),
            "soc_err300_below_1pct": float(np.mean(np.abs(e300) < 0.01)),
            "eta_err_rms_mV_median": float(np.median(eta)),
            "eta_err_rms_mV_p95": float(np.percentile(eta, 95)),
            "eta_std_mV_median": float(np.median([r["eta_std_mV"] for r in lv0])),
            "guess_err_rms": float(np.sqrt(np.mean([(r["guess"] - r["soc0"]) ** 2 for r in lv0]))),
            "cpu_update_ms": float(np.median([r["cpu_update_ms"] for r in lv0])),
            "full_violation_s": float(sum(r["violation"] for r in runs.get("full", {}).values())),
            "full_runs": len(runs.get("full", {})),
            "model_error_std": bench.get("model_error_std", {}).get(cell, {}),
            "n_cal": bench.get("n_cal", 0),
            "stats_level": stats_level,
            "stats_runs": len(lv0),
        }
    return res


def _fmt_b(b) -> str:
    return "none in grid" if b is None else f"{b:g}"


def results_table(summary: dict, backoffs=BACKOFFS, filt: str = "EKF") -> str:
    """The README tables (markdown) of :func:`summarize`."""
    from math import erf, sqrt

    lines = [
        "| cell | charges (error statistics: charges, at k) | SOC error 60 s (RMS / p95) | "
        "300 s (RMS / p95; share < 1 %) | "
        "eta_sr error RMS [mV] (median / p95; filter's sigma) | calibrated sigma_model of "
        "eta_sr [mV] | smallest back-off with zero "
        f"violation | charge-time cost vs full-state MRG (total / median) | {filt} ms/update |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cell, s in summary.items():
        sm = s.get("model_error_std", {}).get("eta_sr")
        sm = "none" if sm is None else f"{1e3 * sm:.2f} ({s['n_cal']} charges)"
        best = s["best_backoff"]
        cost = "n/a" if best is None else (
            f"{100 * s['cost_total']:+.1f} % / {100 * s['cost_median']:+.1f} %")  # fmt: skip
        lines.append(
            f"| {cell} | {s['n']} ({s.get('stats_runs', s['n'])} at "
            f"{s.get('stats_level', backoffs[0]):g}) | {100 * s['soc_err60_rms']:.2f} % / "
            f"{100 * s['soc_err60_p95']:.2f} % | {100 * s['soc_err300_rms']:.2f} % / "
            f"{100 * s['soc_err300_p95']:.2f} %; {100 * s['soc_err300_below_1pct']:.0f} % | "
            f"{s['eta_err_rms_mV_median']:.2f} / {s['eta_err_rms_mV_p95']:.2f}; "
            f"{s['eta_std_mV_median']:.2f} | {sm} | {_fmt_b(best)} | {cost} | "
            f"{s['cpu_update_ms']:.2f} |"
        )
    lines += [
        "",
        "| cell | back-off k (Phi(k)) | charges run | in violation | time in violation [s] "
        "| violated | deepest eta_sr [mV] | first sweep charges: violation [s/charge], "
        "time cost |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cell, s in summary.items():
        for b in backoffs:
            p = s["per_backoff"][b]
            conf = 0.5 * (1.0 + erf(b / sqrt(2.0)))  # one-sided Gaussian level
            lines.append(
                f"| {cell} | {b:g} ({100 * conf:.5g} %) | {p['runs']} | {p['in_violation']} | "
                f"{p['violation_s_total']:.0f} | {', '.join(p['violated']) or '-'} | "
                f"{p['eta_margin_min_mV']:.2f} | {p['sweep_violation_s_mean']:.1f}, "
                f"{100 * p['sweep_cost']:+.1f} % |"
            )
    return "\n".join(lines)


def plot_results(bench: dict, summary: dict, out_dir: Path) -> list:
    """SOC error against time, and violations and cost against the back-off (PNG files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    backoffs = bench["backoffs"]
    paths = []
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for cell, runs in bench["runs"].items():
        lv = list(runs[bench.get("stats_level", {}).get(cell, backoffs[0])].values())
        m = min(len(r["soc_err"]) for r in lv)
        e = np.abs(np.array([r["soc_err"][:m] for r in lv]))
        t = 5.0 * np.arange(m)
        (line,) = ax.semilogy(t, 100 * np.median(e, axis=0), label=f"{cell}: median")
        ax.fill_between(t, 100 * np.percentile(e, 5, axis=0), 100 * np.percentile(e, 95, axis=0),
                        color=line.get_color(), alpha=0.2, label=f"{cell}: 5-95 %")  # fmt: skip
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="1 % goal")
    ax.set_xlabel("time into the charge [s]")
    ax.set_ylabel("|SOC estimate - true SOC| [%]")
    ax.set_title(f"SOC error, {bench['n']} charges per cell (perturbed plants)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out_dir / "soc_error.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9.0, 3.6))
    for cell, s in summary.items():
        per = s["per_backoff"]
        a1.plot(backoffs, [per[b]["sweep_violation_s_mean"] for b in backoffs], "o-", label=cell)
        a2.plot(backoffs, [100 * per[b]["sweep_cost"] for b in backoffs], "o-", label=cell)
    a1.set_xlabel("back-off k [sigma]")
    a1.set_ylabel("time in violation per charge [s]")
    a1.set_title(f"true plant, hard constraints ({bench['sweep']} charges)")
    a2.set_xlabel("back-off k [sigma]")
    a2.set_ylabel("charge-time cost vs full-state MRG [%]")
    a2.set_title("time to the same SOC gain")
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    p = out_dir / "backoff.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)
    return paths


def charges_main(args) -> None:
    cond = dict(CONDITIONS)
    n, backoffs, out_dir, sweep = args.n, tuple(args.backoffs), Path(args.out), args.sweep
    if args.quick:
        n, sweep, args.n_cal = min(n, 2), min(sweep, 2), min(args.n_cal, 2)
        cond["window"] = 90
        backoffs = tuple(backoffs[:2])
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    bench = charge_benchmark(n, args.cells, args.filter, backoffs, cond, jobs=args.jobs,
                             cache_dir=out_dir / "cache", progress=not args.no_progress,
                             sweep=sweep, n_cal=args.n_cal,
                             all_first=not args.no_all_first)  # fmt: skip
    summary = summarize(bench)
    table = results_table(summary, backoffs, args.filter)
    print(table)
    cpu = {}
    if not args.quick:
        for cell in args.cells:  # the filters' own timing scenario, on the benchmark's mesh
            try:
                r = time_updates(DFN(cell, **CELLS[cell]["kwargs"]), steps=60)
            except Exception as err:  # noqa: BLE001 -- reported, the table stands without it
                cpu[cell] = {"error": f"{type(err).__name__}: {err}"}
                continue
            cpu[cell] = {f: v["ms"] for f, v in r["filters"].items()}
            cpu[cell]["plant"] = r["plant_ms"]
        print("CPU per update (median ms; time_updates: 60 s of 1C/0.3C pulses):", json.dumps(cpu))
    payload = {"conditions": cond, "cells": {c: CELLS[c]["kwargs"] for c in args.cells},
               "filter": args.filter, "backoffs": list(backoffs), "best": bench["best"],
               "model_error_std": bench["model_error_std"], "n_cal": args.n_cal,
               "cal_offset": CAL_OFFSET, "cal_skip_s": CAL_SKIP,
               "summary": summary, "time_updates_ms": cpu, "wall_s": time.time() - t0,
               "runs_computed": bench["computed"]}  # fmt: skip
    (out_dir / "results.json").write_text(json.dumps(payload, indent=1, default=str))
    (out_dir / "table.md").write_text(table + "\n")
    for p in plot_results(bench, summary, out_dir):
        print("wrote", p)


#: extra env arguments of :func:`batch_benchmark`'s governed envs, per filter
BATCH_ENV_KW: dict[str, dict] = {"UKF": {"initial_soc": (0.3, 0.5)}}
#: estimator options of :func:`batch_benchmark`'s governed envs, per filter
BATCH_ESTIMATOR_KW: dict[str, dict] = {"UKF": {"domain": "truncate"}}


def batch_benchmark(
    ns=(16, 64),
    steps: int = 40,
    env_steps: int = 20,
    seed: int = 0,
    backoff: float = 1.645,
    filters=("EKF", "UKF"),
    on_row=None,
    batch_threads: int | None = None,
) -> dict:
    """N single filters against one batched filter (:class:`~battery_env.estimation.
    BatchEKF`, :class:`~battery_env.estimation.BatchUKF`), and the governed native vector env
    with the filter against a ``SyncVectorEnv`` of wrapped envs (issue 13).

    Filters: N paper-cell plants (SOC 0.6, 1 s at rest, then 1C/0.3C 30 s pulses of a
    different amplitude per cell, own sensor noise), N single filters and one batched
    filter started at SOC 0.4, stepped side by side on the same readings (each step: the N
    singles, then the batch, timed with ``time.perf_counter`` and ``time.thread_time``); the
    estimates are checked equal. Envs: ``GovernedVectorEnv(gym.make_vec(
    "battery_env/FastCharge-v0", N, sensor=Sensor()), BatchMRG, estimator=EKF (or UKF),
    backoff=...)`` against ``SyncVectorEnv([GovernorWrapper(gym.make(...), MRG,
    estimator=EKF (or UKF), backoff=...)] * N)``, reset with one seed and stepped side by
    side with the same random actions (their observations checked equal).

    Parameters
    ----------
    filters : sequence of {"EKF", "UKF"}
        The filters to time (each with its batched form). The UKF's envs start from SOC
        in (0.3, 0.5) (:data:`BATCH_ENV_KW`; the envs' default is (0.2, 0.5)), with
        ``UKF(domain="truncate")`` (:data:`BATCH_ESTIMATOR_KW`). With the default
        ``domain="shrink"`` they had to start from (0.45, 0.65): from (0.3, 0.5) some
        cell's UKF diverged (seed 3: estimate 0.12 +- 0.022 at a true SOC of 0.33 after
        10 s of a 3.6C charge, then a prediction outside the model's domain; the cause is
        in :mod:`battery_env.estimation.ukf`, "The domain"). An env run that fails is
        timed up to its failure (``"failed"``).
    on_row : callable, optional
        ``on_row(section, kind, n, row)`` after each row (``section``: "filters", "envs").
    batch_threads : int, optional
        Threads of the batched filters' :class:`~battery_env.model.BatchDFN` (default its
        own: one); the envs' batched governor keeps its default.

    Returns
    -------
    dict
        ``{"filters": {kind: {N: {"single_ms", "batch_ms", "single_cpu_ms",
        "batch_cpu_ms", "ratio", "cpu_ratio", "max_rel_diff"}}}, "envs": {kind: {N:
        {"sync_ms", "native_ms", "sync_cpu_ms", "native_cpu_ms", "ratio", "cpu_ratio",
        "steps", "failed"}}}}``:
        medians per vector step, ``ratio`` = singles / batch (> 1: the batch is faster).
    """
    import gymnasium as gym

    import battery_env  # noqa: F401  (registers the ids)
    from battery_env.estimation import EKF, UKF, BatchEKF, BatchUKF, Measurement
    from governors import MRG, GovernorWrapper
    from governors.batch import BatchMRG, GovernedVectorEnv

    kinds = {"EKF": (EKF, BatchEKF), "UKF": (UKF, BatchUKF)}
    unknown = [f for f in filters if f not in kinds]
    if unknown:
        raise ValueError(f"filters: unknown {unknown}; known: {list(kinds)}")
    model = DFN("paper")
    sensor = Sensor()
    out: dict = {"filters": {f: {} for f in filters}, "envs": {f: {} for f in filters}}
    w = slice(2, None)  # leave out the first steps (warm-up)
    for kind in filters:
        single_cls, batch_cls = kinds[kind]
        for n in ns:
            rngs = [np.random.default_rng(seed + c) for c in range(n)]
            truth = [model.initial_state(soc=0.6)] * n
            guess = model.initial_state(soc=0.4)
            singles = [single_cls(model, initial_state=guess, sensor=sensor) for _ in range(n)]
            batch = batch_cls(model, n, initial_state=guess, sensor=sensor,
                              batch_threads=batch_threads)  # fmt: skip
            ts, tb, cs, cb = [], [], [], []
            diff = 0.0
            for k in range(steps):
                meas: list[Measurement] = []
                for c in range(n):
                    amp = 0.0 if k == 0 else (1.0 + c / n if (k // 30) % 2 == 0 else 0.3)
                    truth[c], o = model.step(truth[c], amp * model.one_c, 1.0)
                    meas.append(sensor.measure(o, rngs[c]))
                t0, c0 = time.perf_counter(), time.thread_time()
                want = [f.step(m) for f, m in zip(singles, meas, strict=True)]
                ts.append(time.perf_counter() - t0)
                cs.append(time.thread_time() - c0)
                t0, c0 = time.perf_counter(), time.thread_time()
                got = batch.step(meas)
                tb.append(time.perf_counter() - t0)
                cb.append(time.thread_time() - c0)
                for a, b in zip(got, want, strict=True):
                    d = np.max(np.abs(a.covariance - b.covariance)) / np.max(np.abs(b.covariance))
                    diff = max(diff, float(d), float(np.max(np.abs(a.state.x - b.state.x)
                                                            / np.abs(b.state.x))))  # fmt: skip
            f = {
                "single_ms": 1e3 * float(np.median(ts[w])),
                "batch_ms": 1e3 * float(np.median(tb[w])),
                "single_cpu_ms": 1e3 * float(np.median(cs[w])),
                "batch_cpu_ms": 1e3 * float(np.median(cb[w])),
                "max_rel_diff": diff,
            }
            f["ratio"] = f["single_ms"] / f["batch_ms"]
            f["cpu_ratio"] = f["single_cpu_ms"] / f["batch_cpu_ms"]
            out["filters"][kind][n] = f
            if on_row is not None:
                on_row("filters", kind, n, f)

            kw = {"sensor": sensor, "max_c_rate": 4.0, **BATCH_ENV_KW.get(kind, {})}
            env_id = "battery_env/FastCharge-v0"
            opts = BATCH_ESTIMATOR_KW.get(kind, {})
            single_est = functools.partial(single_cls, **opts) if opts else single_cls
            est = single_est if batch_threads is None else functools.partial(
                batch_cls, batch_threads=batch_threads, **opts)  # fmt: skip
            nat = GovernedVectorEnv(gym.make_vec(env_id, num_envs=n, **kw), BatchMRG,
                                    estimator=est, backoff=backoff)  # fmt: skip

            def make(kw=kw, env_id=env_id, est=single_est):
                return GovernorWrapper(gym.make(env_id, **kw), MRG, estimator=est,
                                       backoff=backoff)  # fmt: skip

            syn = gym.vector.SyncVectorEnv([make] * n)
            o1, _ = nat.reset(seed=seed)
            o2, _ = syn.reset(seed=seed)
            np.testing.assert_array_equal(o1, o2)
            rng = np.random.default_rng(seed)
            tn, tsy, cn, csy = [], [], [], []
            failed = None
            for _ in range(env_steps):
                a = rng.uniform(0.3, 1.0, (n, 1)).astype(np.float32)
                t0, c0 = time.perf_counter(), time.thread_time()
                try:
                    r2 = syn.step(a)
                except ModelError as err:  # a filter failed: the native env must fail alike
                    failed = f"{type(err).__name__}: {err}"
                    try:
                        nat.step(a)
                    except type(err):
                        break
                    raise AssertionError("the native env did not fail as the Sync env") from err
                tsy.append(time.perf_counter() - t0)
                csy.append(time.thread_time() - c0)
                t0, c0 = time.perf_counter(), time.thread_time()
                r1 = nat.step(a)
                tn.append(time.perf_counter() - t0)
                cn.append(time.thread_time() - c0)
                np.testing.assert_array_equal(r1[0], r2[0])
            e = {
                "sync_ms": 1e3 * float(np.median(tsy[w])),
                "native_ms": 1e3 * float(np.median(tn[w])),
                "sync_cpu_ms": 1e3 * float(np.median(csy[w])),
                "native_cpu_ms": 1e3 * float(np.median(cn[w])),
            }
            e["ratio"] = e["sync_ms"] / e["native_ms"]
            e["cpu_ratio"] = e["sync_cpu_ms"] / e["native_cpu_ms"]
            e["steps"], e["failed"] = len(tn), failed
            out["envs"][kind][n] = e
            if on_row is not None:
                on_row("envs", kind, n, e)
    return out


def batch_main(args) -> None:
    """Print :func:`batch_benchmark`'s rows as they come."""
    last = [None]

    def row(section: str, kind: str, n: int, r: dict) -> None:
        if last[0] != (section, kind):  # the rows of the N come interleaved: a header each
            last[0] = (section, kind)
            if section == "filters":
                print(f"{kind} cycle (1 s predict + update) per vector step, median ms "
                      "(CPU ms), N cells:")  # fmt: skip
                print(f"{'N':>4} {'N x ' + kind:>16} {'Batch' + kind:>16} {'ratio':>6} "
                      f"{'cpu ratio':>9} {'max rel diff':>12}")  # fmt: skip
            else:
                print(f"FastCharge-v0 step, MRG on the {kind} estimate (back-off 1.645), "
                      "median ms (CPU ms):")  # fmt: skip
                print(f"{'N':>4} {'Sync of wrapped':>16} {'native governed':>16} "
                      f"{'ratio':>6} {'cpu ratio':>9} {'steps':>5}")  # fmt: skip
        if section == "filters":
            print(f"{n:>4} {r['single_ms']:>8.1f} ({r['single_cpu_ms']:>5.1f}) "
                  f"{r['batch_ms']:>8.1f} ({r['batch_cpu_ms']:>5.1f}) {r['ratio']:>6.2f} "
                  f"{r['cpu_ratio']:>9.2f} {r['max_rel_diff']:>12.1e}", flush=True)  # fmt: skip
        else:
            tail = f"  (then failed alike: {r['failed']})" if r["failed"] else ""
            print(f"{n:>4} {r['sync_ms']:>8.1f} ({r['sync_cpu_ms']:>5.1f}) "
                  f"{r['native_ms']:>8.1f} ({r['native_cpu_ms']:>5.1f}) {r['ratio']:>6.2f} "
                  f"{r['cpu_ratio']:>9.2f} {r['steps']:>5}{tail}", flush=True)  # fmt: skip

    batch_benchmark(args.ns, args.batch_steps, args.env_steps, args.seed,
                    filters=args.batch_filters, on_row=row,
                    batch_threads=args.batch_threads)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--sets", nargs="+", default=["paper", "marquis2019"])
    ap.add_argument("--filters", nargs="+", default=list(FILTERS))
    ap.add_argument("--charge", action="store_true", help="charge pulses (guess 0.3, true 0.5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--charges", action="store_true", help="the randomized-charge benchmark")
    ap.add_argument("--n", type=int, default=100, help="charges per cell (--charges)")
    ap.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS))
    ap.add_argument("--filter", default="EKF", choices=list(FILTERS))
    ap.add_argument("--backoffs", nargs="+", type=float, default=list(BACKOFFS))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--sweep", type=int, default=4, help="charges run at every back-off")
    ap.add_argument(
        "--no-all-first",
        action="store_true",
        help="error statistics from the answer's runs, not all at the first back-off",
    )
    ap.add_argument("--n-cal", type=int, default=30,
                    help="calibration charges per cell for model_error_std (0: none)")  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="2 charges of 90 s, 2 back-offs")
    ap.add_argument("--out", default=str(OUT_DIR))
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--batch", action="store_true",
                    help="N filters vs the batched one; governed native env vs Sync")  # fmt: skip
    ap.add_argument("--ns", nargs="+", type=int, default=[16, 64], help="cells (--batch)")
    ap.add_argument("--batch-steps", type=int, default=40, help="filter steps (--batch)")
    ap.add_argument("--env-steps", type=int, default=20, help="env steps (--batch)")
    ap.add_argument("--batch-filters", nargs="+", default=["EKF", "UKF"],
                    choices=["EKF", "UKF"], help="filters (--batch)")  # fmt: skip
    ap.add_argument("--batch-threads", type=int, default=None,
                    help="the batched filters' BatchDFN threads (--batch)")  # fmt: skip
    args = ap.parse_args()
    if args.batch:
        batch_main(args)
        return
    if args.charges:
        charges_main(args)
        return
    kw = {"soc_true": 0.5, "soc_guess": 0.3, "charge": True} if args.charge else {}
    print(f"{'set':<12} {'nx':>3} {'plant ms':>9} {'filter':>11} {'ms':>7} {'cpu ms':>7} "
          f"{'mean':>7} {'p90':>7} {'x plant':>8} {'cpu x':>6} {'SOC err 60 s':>13} "
          f"{'300 s':>9} {'eta mV':>7}")  # fmt: skip
    for name in args.sets:
        r = time_updates(name, args.filters, steps=args.steps, seed=args.seed, **kw)
        for fn, f in r["filters"].items():
            print(f"{r['set']:<12} {r['nx']:>3} {r['plant_ms']:>9.3f} {fn:>11} {f['ms']:>7.3f} "
                  f"{f['cpu_ms']:>7.3f} {f['mean_ms']:>7.3f} {f['p90_ms']:>7.3f} "
                  f"{f['ratio']:>8.1f} {f['cpu_ratio']:>6.1f} {f['err60']:>13.2e} "
                  f"{f['err300']:>9.2e} {f['eta_err_mV']:>7.2f}")  # fmt: skip
        cpu = [f["cpu_ms"] for f in r["filters"].values()]
        if len(cpu) > 1:
            print(f"{'':<12} CPU cost ratio {' / '.join(r['filters'])}: "
                  f"{' : '.join(f'{x / cpu[0]:.2f}' for x in cpu)}")  # fmt: skip


if __name__ == "__main__":
    main()
