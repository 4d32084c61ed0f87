"""Replay the stored PyBaMM reference cases (tests/data/pybamm, made by
scripts/make_pybamm_reference.py) through our model.

Every helper takes an optional ``param_set``: ``"marquis2019"`` (the default; files directly in
tests/data/pybamm) or ``"chen2020"`` / ``"prada2013"`` (tests/data/pybamm/<set>/, whose cases
carry their initial stoichiometries and thermal option in summary.json).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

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


#: Parameter sets with reference data.
SETS = ("marquis2019", "chen2020", "prada2013")


def data_dir(param_set: str = "marquis2019") -> Path:
    """Folder of a set's reference files."""
    if param_set not in SETS:
        raise ValueError(f"param_set must be one of {SETS}, got {param_set!r}")
    return DATA if param_set == "marquis2019" else DATA / param_set


@cache
def summary(param_set: str = "marquis2019") -> dict[str, Any]:
    """The set's summary.json (stoichiometries, 1C, parameters, per-case metrics)."""
    return json.loads((data_dir(param_set) / "summary.json").read_text())


def cases(param_set: str = "marquis2019") -> dict[str, tuple[dict[str, float], bool]]:
    """case -> (initial stoichiometries, lumped thermal model?) of a set (like CASES)."""
    if param_set == "marquis2019":
        return dict(CASES)
    return {
        name: (dict(theta_n=e["x_n0"], theta_p=e["y_p0"]), e["thermal"] == "lumped")
        for name, e in summary(param_set)["cases"].items()
    }


def material(param_set: str, name: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """PyBaMM's tabulated function parameter ``name`` of a set (from materials.json).

    Returns the grids (in ``grid_order``) and the values reshaped onto them (indexing "ij").
    """
    table = _materials(param_set)["functions"][name]
    grids = {k: np.asarray(table["grids"][k], dtype=float) for k in table["grid_order"]}
    shape = tuple(g.size for g in grids.values())
    return grids, np.asarray(table["values"], dtype=float).reshape(shape)


@cache
def _materials(param_set: str) -> dict[str, Any]:
    return json.loads((data_dir(param_set) / "materials.json").read_text())


def load(case: str, param_set: str = "marquis2019") -> dict[str, np.ndarray]:
    path = data_dir(param_set) / f"{case}.csv"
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


def replay(case: str, model: DFN | None = None, param_set: str = "marquis2019") -> Comparison:
    """Run the case's current (1 s steps) from its initial state; compare at its rows."""
    init, thermal = cases(param_set)[case]
    ref = load(case, param_set)
    model = model or DFN(param_set, thermal=thermal)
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
