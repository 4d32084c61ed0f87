"""CPU cost of the DFN state estimators: milliseconds per filter cycle (predict + update, 1 s).

Runs the test scenario of tests/test_estimation.py (true SOC 0.6, initial guess 0.4, 1C/0.3C
30 s pulses, default ``Sensor()`` noise) on each parameter set with every filter side by side
in one loop (each 1 s step: the plant step, then one cycle of each filter on the same
measurement, so machine load hits all of them alike) and prints the median cost of a plant
step (``model.step``) and of a filter cycle, their ratio, and the SOC error after 60 s and
300 s. Goals of issue 12: EKF <= 1 ms, sigma-point filter <= 10 ms per 1 s step.

Usage: ``python scripts/bench_estimation.py [--steps 300] [--sets paper marquis2019]
[--filters EKF UKF] [--charge]``

:func:`time_updates` is importable (``from bench_estimation import time_updates`` with
``scripts/`` on the path) for other benchmarks.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from battery_env import estimation
from battery_env.estimation import Sensor
from battery_env.model import DFN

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
        ``{"set", "nx", "nz", "plant_ms", "filters": {name: {"ms", "mean_ms", "p90_ms",
        "ratio", "err60", "err300", "err_final", "eta_err_mV"}}}``; ms are medians over the
        timed steps, ``ratio`` is the filter's median over the plant step's median,
        ``eta_err_mV`` the largest eta_sr error over the last 60 s.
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
    t_plant = []
    t_f = [[] for _ in fs]
    err = [[] for _ in fs]
    eta = [[] for _ in fs]
    for k in range(steps):
        current = sign * (model.one_c if (k // 30) % 2 == 0 else 0.3 * model.one_c)
        t0 = time.perf_counter()
        truth, out = model.step(truth, current, 1.0)
        t_plant.append(time.perf_counter() - t0)
        meas = sensor.measure(out, rng)
        for i, f in enumerate(fs):
            t0 = time.perf_counter()
            est = f.step(meas, 1.0)
            t_f[i].append(time.perf_counter() - t0)
            err[i].append(est.soc - out.soc)
            eta[i].append(est.outputs["eta_sr"] - out.eta_sr)
    plant = float(np.median(t_plant[warmup:])) * 1e3
    res = {"set": model.params.name, "nx": model.nx, "nz": model.nz, "plant_ms": plant,
           "filters": {}}  # fmt: skip
    for i, n in enumerate(names):
        t = np.array(t_f[i][warmup:]) * 1e3
        e = err[i]
        res["filters"][n] = {
            "ms": float(np.median(t)),
            "mean_ms": float(np.mean(t)),
            "p90_ms": float(np.percentile(t, 90)),
            "ratio": float(np.median(t)) / plant,
            "err60": float(e[min(59, steps - 1)]),
            "err300": float(e[min(299, steps - 1)]),
            "err_final": float(e[-1]),
            "eta_err_mV": float(np.max(np.abs(eta[i][-60:]))) * 1e3,
        }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--sets", nargs="+", default=["paper", "marquis2019"])
    ap.add_argument("--filters", nargs="+", default=list(FILTERS))
    ap.add_argument("--charge", action="store_true", help="charge pulses (guess 0.3, true 0.5)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    kw = {"soc_true": 0.5, "soc_guess": 0.3, "charge": True} if args.charge else {}
    print(f"{'set':<12} {'nx':>3} {'plant ms':>9} {'filter':>6} {'ms':>7} {'mean':>7} "
          f"{'p90':>7} {'x plant':>8} {'SOC err 60 s':>13} {'300 s':>9} {'eta mV':>7}")  # fmt: skip
    for name in args.sets:
        r = time_updates(name, args.filters, steps=args.steps, seed=args.seed, **kw)
        for fn, f in r["filters"].items():
            print(f"{r['set']:<12} {r['nx']:>3} {r['plant_ms']:>9.3f} {fn:>6} {f['ms']:>7.3f} "
                  f"{f['mean_ms']:>7.3f} {f['p90_ms']:>7.3f} {f['ratio']:>8.1f} "
                  f"{f['err60']:>13.2e} {f['err300']:>9.2e} {f['eta_err_mV']:>7.2f}")  # fmt: skip
        ratios = [f["ms"] for f in r["filters"].values()]
        if len(ratios) > 1:
            print(f"{'':<12} cost ratio {' / '.join(r['filters'])}: "
                  f"{' : '.join(f'{x / ratios[0]:.2f}' for x in ratios)}")  # fmt: skip


if __name__ == "__main__":
    main()
