"""CPU cost of the EKF on the DFN: milliseconds per filter cycle (predict + update, 1 s step).

Runs the test scenario of tests/test_estimation.py (true SOC 0.6, initial guess 0.4, 1C/0.3C
30 s pulses, default ``Sensor()`` noise) on each parameter set and prints, side by side, the
cost of one plant step (``model.step``), of one filter cycle (``EKF.predict`` + ``EKF.update``,
median) and of its prediction alone, with the
SOC error after 60 s and 300 s. Goal of issue 12: EKF <= 1 ms per 1 s step.

Usage: ``python scripts/bench_estimation.py [--steps 300] [--sets paper marquis2019]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from battery_env.estimation import EKF, Sensor
from battery_env.model import DFN


def bench(name: str, steps: int, seed: int = 0) -> dict:
    model = DFN(name)
    sensor = Sensor()
    rng = np.random.default_rng(seed)
    truth = model.initial_state(soc=0.6)
    ekf = EKF(model, initial_state=model.initial_state(soc=0.4), sensor=sensor)
    t_plant, t_pred, t_ekf, err = [], [], [], []
    for k in range(steps):
        current = model.one_c if (k // 30) % 2 == 0 else 0.3 * model.one_c
        t0 = time.perf_counter()
        truth, out = model.step(truth, current, 1.0)
        t1 = time.perf_counter()
        meas = sensor.measure(out, rng)
        t2 = time.perf_counter()
        ekf.predict(meas.current, 1.0)
        t3 = time.perf_counter()
        est = ekf.update(meas)
        t4 = time.perf_counter()
        t_plant.append(t1 - t0)
        t_pred.append(t3 - t2)
        t_ekf.append(t4 - t2)
        err.append(est.soc - out.soc)
    t_plant, t_ekf = np.array(t_plant[5:]) * 1e3, np.array(t_ekf[5:]) * 1e3  # warm
    t_pred = np.array(t_pred[5:]) * 1e3
    return {
        "set": name,
        "nx": model.nx,
        "nz": model.nz,
        "plant_ms": float(np.median(t_plant)),
        "ekf_ms": float(np.median(t_ekf)),
        "predict_ms": float(np.median(t_pred)),
        "ekf_mean_ms": float(np.mean(t_ekf)),
        "err60": err[min(59, steps - 1)],
        "err300": err[min(299, steps - 1)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--sets", nargs="+", default=["paper", "marquis2019"])
    args = ap.parse_args()
    print(f"{'set':<12} {'nx':>3} {'nz':>3} {'plant ms':>9} {'EKF ms':>7} {'predict':>8} "
          f"{'EKF mean':>9} {'ratio':>6} {'SOC err 60 s':>13} {'300 s':>9}")  # fmt: skip
    for name in args.sets:
        r = bench(name, args.steps)
        print(f"{r['set']:<12} {r['nx']:>3} {r['nz']:>3} {r['plant_ms']:>9.3f} {r['ekf_ms']:>7.3f} "
              f"{r['predict_ms']:>8.3f} "
              f"{r['ekf_mean_ms']:>9.3f} {r['ekf_ms'] / r['plant_ms']:>6.1f} "
              f"{r['err60']:>13.2e} {r['err300']:>9.2e}")  # fmt: skip


if __name__ == "__main__":
    main()
