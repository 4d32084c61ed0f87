"""PyBaMM reference runs for parameter sets imported by ``battery_env.params.from_pybamm``.

Run in a PyBaMM venv only, from the repository root::

    python3 -m venv /work/pybamm-venv
    /work/pybamm-venv/bin/pip install pybamm==26.10.1.1 numpy scipy numba threadpoolctl gymnasium
    PYTHONPATH=. /work/pybamm-venv/bin/python scripts/make_pybamm_import_reference.py \\
        Chen2020 Mohtat2020 OKane2022 --mesh 50

For each set: imports it (``from_pybamm`` with the set's keyword arguments in
:data:`DEFAULTS`: its stored DFN defaults and, for OKane2022, the degradation parameters
dropped by name), saves it to ``battery_env/params/data/`` (the file the tests and
``params.get`` use without PyBaMM), and runs PyBaMM's default isothermal DFN
(``pybamm.lithium_ion.DFN()``, ``IDAKLUSolver(rtol=atol=1e-8)``, 30 points per region and
particle by default (``--mesh``; the stored data of Chen2020, Mohtat2020 and OKane2022: 50),
one ``solver.step`` per 1 s of piecewise-constant current, events removed) on

* ``cc_discharge_1C``: 1C from 100 % SOC (the imported set's SOC) until 50 mV above v_min;
* ``dynamic``: the pulse profile of ``scripts/pybamm_common.dynamic_profile`` (seed 0, 600 s,
  levels scaled to the set's 1C) from 80 % SOC.

Writes ``tests/data/pybamm_import/<set>/<case>.csv`` (columns t [s], current [A/m^2],
voltage [V]) and ``meta.json`` (mesh, tolerances, PyBaMM version, initial stoichiometries).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from pybamm_common import dynamic_profile  # noqa: E402 - path set up above

OUT = ROOT / "tests" / "data" / "pybamm_import"
DATA = ROOT / "battery_env" / "params" / "data"
MESH = 30
RTOL = ATOL = 1e-8
CURRENT = "Current function [A]"
#: Degradation parameters of OKane2022 (the LG M50 cell of Chen2020 with lithium plating,
#: loss of active material and particle cracking switched on) dropped knowingly: PyBaMM's
#: default DFN, which the reference runs use, does not use them either. What remains differs
#: from Chen2020 in its Arrhenius electrolyte and particle transport and in the electrodes'
#: Bruggeman exponent for solid conductivity (1.5 instead of 0).
OKANE2022_DEGRADATION = (
    "Dead lithium decay constant [s-1]",
    "Exchange-current density for plating [A.m-2]",
    "Lithium plating kinetic rate constant [m.s-1]",
    "Negative electrode LAM constant proportional term [s-1]",
    "Negative electrode initial crack length [m]",
    "Positive electrode LAM constant proportional term [s-1]",
    "Positive electrode initial crack length [m]",
)
#: ``from_pybamm`` keyword arguments of each set: the DFN defaults stored with it (those of
#: the hand-written ``chen2020`` and ``prada2013``, chosen there against PyBaMM: Chen2020's
#: particles are too slow for Pade-3, and Pade-3 puts Prada2013's plating onset late;
#: OKane2022 is the same LG M50 cell) and the parameters dropped on request.
DEFAULTS = {
    "Chen2020": {"default_mesh": (15, 5, 15), "default_particle": ("fv", 12, 1.3)},
    "Prada2013": {"default_mesh": (5, 3, 5), "default_particle": ("fv", 20, 1.05)},
    "OKane2022": {
        "default_mesh": (15, 5, 15),
        "default_particle": ("fv", 12, 1.3),
        "ignore": OKANE2022_DEGRADATION,
    },
}


def _initial(params, soc: float) -> tuple[float, float]:
    th_n = params.soc_theta_n_0 + soc * (params.soc_theta_n_100 - params.soc_theta_n_0)
    return float(th_n), float(params.theta_p_from_theta_n(th_n))


def run(set_name: str, params, profile, soc0: float, v_stop: float | None, mesh: int = MESH):
    import pybamm

    pv = pybamm.ParameterValues(set_name)
    area = (
        pv["Electrode height [m]"]
        * pv["Electrode width [m]"]
        * pv["Number of electrodes connected in parallel to make a cell"]
    )
    th_n, th_p = _initial(params, soc0)
    pv.update(
        {
            CURRENT: "[input]",
            "Initial concentration in negative electrode [mol.m-3]": th_n * params.c_max_n,
            "Initial concentration in positive electrode [mol.m-3]": th_p * params.c_max_p,
        }
    )
    model = pybamm.lithium_ion.DFN()
    model.events = []
    pts = dict.fromkeys(("x_n", "x_s", "x_p", "r_n", "r_p"), mesh)
    solver = pybamm.IDAKLUSolver(rtol=RTOL, atol=ATOL)
    sim = pybamm.Simulation(model, parameter_values=pv, var_pts=pts, solver=solver)
    sim.build()
    built = sim.built_model
    sol = None
    rows = []
    for k, i in enumerate(profile):
        sol = solver.step(sol, built, 1.0, inputs={CURRENT: float(i) * area}, save=False)
        v = float(sol["Voltage [V]"].entries[-1])
        rows.append((k + 1.0, float(i), v))
        if v_stop is not None and v < v_stop:
            break
    meta = {
        "theta_n0": th_n,
        "theta_p0": th_p,
        "soc0": soc0,
        "mesh": mesh,
        "rtol": RTOL,
        "atol": ATOL,
        "pybamm": pybamm.__version__,
    }
    return np.array(rows), meta


def main(argv=None) -> None:
    from battery_env.params import from_pybamm

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("sets", nargs="+")
    ap.add_argument("--mesh", type=int, default=MESH, help="PyBaMM points per region/particle")
    args = ap.parse_args(argv)
    for set_name in args.sets:
        params = from_pybamm(set_name, **DEFAULTS.get(set_name, {}))
        params.save(DATA / f"{params.name}.json")
        out = OUT / set_name.lower()
        out.mkdir(parents=True, exist_ok=True)
        one_c = params.one_c
        cases = {
            "cc_discharge_1C": (np.full(4000, one_c), 1.0, params.v_min + 0.05),
            "dynamic": (dynamic_profile(0, 600) * one_c / 24.0, 0.8, None),
        }
        meta_all = {"set": set_name, "params": params.name, "cases": {}}
        for case, (profile, soc0, v_stop) in cases.items():
            data, meta = run(set_name, params, profile, soc0, v_stop, args.mesh)
            np.savetxt(
                out / f"{case}.csv",
                data,
                delimiter=",",
                header="t,current,voltage",
                comments="",
                fmt=("%.0f", "%.8g", "%.8f"),
            )
            meta_all["cases"][case] = meta | {"steps": len(data)}
            print(set_name, case, len(data), "steps, final V", data[-1, 2])
        (out / "meta.json").write_text(json.dumps(meta_all, indent=1) + "\n")


if __name__ == "__main__":
    main()
