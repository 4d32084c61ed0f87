"""Replay the stored PyBaMM reference cases (tests/data/pybamm, made by
scripts/make_pybamm_reference.py) through our model."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from battery_env import DFN, ModelError

DATA = Path(__file__).parent / "data" / "pybamm"
FULL = dict(theta_n=0.9493209875, theta_p=0.5125964131)  # 100 % SOC
EMPTY = dict(theta_n=0.18322252, theta_p=0.96102469)  # 0 % SOC
DEFAULT = dict(theta_n=0.8, theta_p=0.6)  # PyBaMM's default state

#: case -> (initial stoichiometries, lumped thermal model?)
CASES = {
    "cc_discharge_1C": (FULL, False),
    "cc_charge_1C": (EMPTY, False),
    "cc_charge_3C": (EMPTY, False),
    "cc_discharge_7C": (DEFAULT, False),
    "dynamic": (DEFAULT, False),
    "thermal_discharge_2C": (FULL, True),
    "thermal_dynamic": (DEFAULT, True),
}


def load(case: str) -> dict[str, np.ndarray]:
    path = DATA / f"{case}.csv"
    rows = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    header = rows[0].split(",")
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(header)}


@dataclass
class Comparison:
    t: np.ndarray
    ref: dict[str, np.ndarray]
    ours: dict[str, np.ndarray]

    def rmse_mV(self) -> float:
        return float(np.sqrt(np.mean((self.ours["voltage"] - self.ref["voltage"]) ** 2)) * 1e3)


def crossing_time(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time ``y`` falls below ``level``, linearly interpolated (nan if never)."""
    below = np.flatnonzero(y < level)
    if below.size == 0:
        return float("nan")
    k = below[0]
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def replay(case: str, model: DFN | None = None) -> Comparison:
    """Run the case's current (1 s steps) from its initial state; compare at its rows."""
    init, thermal = CASES[case]
    ref = load(case)
    model = model or DFN("marquis2019", thermal=thermal)
    state = model.initial_state(**init)
    t_rows = ref["t"]
    seconds = np.arange(1, int(round(t_rows[-1])) + 1)
    row_of = np.searchsorted(t_rows, seconds - 1e-9)  # the row whose interval holds second k
    results = {}
    try:
        for k, r in zip(seconds, row_of, strict=False):
            state, out = model.step(state, float(ref["current"][r]), 1.0)
            results[int(k)] = out.as_dict()
    except ModelError:
        pass  # compare up to where the model is valid
    keep = np.array([int(round(t)) in results for t in t_rows])
    names = ("voltage", "temperature", "ce_xL", "ce_x0", "eta_sr")
    ours = {n: np.array([results[int(round(t))][n] for t in t_rows[keep]]) for n in names}
    return Comparison(t_rows[keep], {n: ref[n][keep] for n in names}, ours)
