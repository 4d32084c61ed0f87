"""Benchmark: milliseconds per 1 s DFN step (and per whole trajectory), ours against PyBaMM.

Usage::

    python scripts/bench_model.py            # ours only (PyBaMM not importable)
    /path/to/pybamm-venv/bin/python scripts/bench_model.py   # side by side, with ratios
    python scripts/bench_model.py --compare /path/to/old/checkout   # old code vs this one
    python scripts/bench_model.py --set chen2020 --pybamm-python /path/to/pybamm-venv/bin/python
    python scripts/bench_model.py --trajectory --pybamm-python /work/pybamm-venv/bin/python \
        --pybamm-mesh 20 30 --passes 5      # whole 1C discharge / charge

``--set chen2020`` / ``--set prada2013`` time the set's default model (its ``default_mesh``
and ``default_particle``, isothermal) and Pade-3 at 10/5/10 on the set's own dynamic
reference profile (tests/data/pybamm/<set>/dynamic.csv, pulses between -3C and +3C of that
cell, from its initial state there) against PyBaMM on the same profile and cell. PyBaMM
runs in-process when importable, else in the interpreter ``--pybamm-python`` names (a
PyBaMM virtualenv without battery_env's dependencies), one subprocess per mesh, right after
ours: the ratio is PyBaMM's wall ms per ``solver.step`` over ours per ``model.step``. Each
row also gives its voltage RMSE over the profile against the stored 50-point PyBaMM
reference, so that the ratio can be read at equal accuracy. Measured (2 idle cores,
2026-12-22, default meshes 20 and 40): chen2020 default 0.147 ms (2.04 mV) against PyBaMM
20 pts 5.85 ms (8.76 mV), 40x, and 40 pts 15.0 ms, 102x; prada2013 default 0.087 ms
(0.57 mV) against PyBaMM 20 pts 5.48 ms (2.35 mV), 63x, and 40 pts 13.95 ms, 160x (the
closed-loop condensed Newton, ``scripts/bench_condensed.py``).

``--trajectory`` (``--set marquis2019`` or ``chen2020``) times whole trajectories instead
(:func:`whole_trajectory`, importable by ``scripts/bench_scale.py``): a full 1C discharge
from 100 % SOC and a 1C charge from 10 % to the set's voltage cut-off, isothermal, as our
error-controlled long steps (``DFN.simulate_until(..., stop="voltage")``), as 1 s steps, and
as PyBaMM's ``IDAKLUSolver.solve`` of the same experiment (same stoichiometries, its voltage
events, its default rtol/atol 1e-4/1e-6) at each ``--pybamm-mesh``. Measured (2 cores shared
by about 8 processes, load ~12, 2026-12; CPU ms, which the load distorts less than wall ms;
``--pybamm-mesh 20 30 --passes 5``): marquis2019 (10/5/10 Pade-3) discharge 10.1 ms in 52
internal steps, 0.24 mV from 1 s stepping (511 ms, 51x), PyBaMM 20 pts 32.9 ms (3.3x), 30 pts
63.5 ms (6.3x); charge 8.7 ms, 0.17 mV, PyBaMM 31.0 / 48.4 ms (3.6x / 5.6x). chen2020
(15/5/15, 12 shells) discharge 40.5 ms in 75 solves, 0.26 mV (1 s steps 1161 ms), PyBaMM 20
pts 25.2 ms (0.6x), 30 pts 54.3 ms (1.3x); charge 26.6 ms against 19.1 / 32.8 ms. PyBaMM's
20-point DFN is the less accurate model (see the step benchmark above). With the kept Newton
factorisation and the one-call checked step (``--compare-reuse`` times both, interleaved;
load 5-10, CPU ms): marquis2019 discharge 6.6 ms (before 9.4), PyBaMM 20 pts 43.5 ms (6.6x),
30 pts 67.8 ms; charge 5.6 ms (7.9), PyBaMM 32.6 / 54.7 ms (5.8x / 9.8x); chen2020 discharge
19.1 ms (32.0), PyBaMM 28.6 / 49.9 ms (1.5x / 2.6x); charge 13.0 ms (23.2), PyBaMM 22.2 ms
(1.7x); voltages unchanged to 0.001 mV (``results/scale/trajectory.md``).

``--compare`` times two checkouts of the project in one process, interleaved (old, new, old,
new, ...), on the same profile and reports each one's best CPU time per step and the ratio:
the way to show a change did not make the step slower on a shared, noisy machine.

The profile is the stored dynamic PyBaMM reference profile (tests/data/pybamm/dynamic.csv:
pulses between -3C and +3C on the Marquis2019 cell). Each figure is the best of a few passes
(the machines are shared); ours is timed per ``model.step`` call including its outputs,
PyBaMM's per ``solver.step`` call (its outputs not read), both after warm-up.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from battery_env import DFN  # noqa: E402
from battery_env.model import longstep as _ls  # noqa: E402

PROFILE_CSV = ROOT / "tests" / "data" / "pybamm" / "dynamic.csv"


def load_profile(path: Path = PROFILE_CSV) -> np.ndarray:
    rows = path.read_text().splitlines()
    col = rows[0].split(",").index("current")
    return np.array([float(r.split(",")[col]) for r in rows[1:]])


def load_profile_column(path: Path, column: str) -> np.ndarray:
    rows = path.read_text().splitlines()
    col = rows[0].split(",").index(column)
    return np.array([float(r.split(",")[col]) for r in rows[1:]])


def set_profile(name: str) -> tuple[np.ndarray, tuple[float, float]]:
    """A set's dynamic reference profile [A/m^2] and its initial (theta_n, theta_p)."""
    if name == "marquis2019":
        return load_profile(), (0.8, 0.6)
    folder = PROFILE_CSV.parent / name
    case = json.loads((folder / "summary.json").read_text())["cases"]["dynamic"]
    return load_profile(folder / "dynamic.csv"), (case["x_n0"], case["y_p0"])


def time_ours(
    profile: np.ndarray,
    thermal: bool,
    mesh=None,
    passes: int = 3,
    name: str = "marquis2019",
    particle=None,
    init: tuple[float, float] = (0.8, 0.6),
) -> dict:
    model = DFN(name, thermal=thermal, mesh=mesh, particle=particle)
    s0 = model.initial_state(theta_n=init[0], theta_p=init[1])
    model.step(s0, 1.0, 1.0)  # compile / load the kernel cache
    wall, cpu = [], []
    for _ in range(passes):
        s = s0
        w0, c0 = time.perf_counter(), time.process_time()
        for current in profile:
            s, _ = model.step(s, float(current), 1.0)
        wall.append((time.perf_counter() - w0) / len(profile) * 1e3)
        cpu.append((time.process_time() - c0) / len(profile) * 1e3)
    return {"wall_ms": min(wall), "cpu_ms": min(cpu)}


def compare(old_root: Path, rounds: int) -> None:
    """Old checkout against this one in one process, interleaved; best CPU ms per step.

    The old checkout's package is imported as ``battery_env_old`` (through a symlink in a
    temporary directory), so both run on the same profile alternately, ``rounds`` times each:
    load from other processes hits both alike, and the ratio is what to read.
    """
    import importlib
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="bench_model_"))
    (tmp / "battery_env_old").symlink_to(Path(old_root).resolve() / "battery_env")
    sys.path.insert(0, str(tmp))
    old = importlib.import_module("battery_env_old")
    profile = load_profile()

    def timer(module, thermal: bool):
        model = module.DFN("marquis2019", thermal=thermal)
        s0 = model.initial_state(theta_n=0.8, theta_p=0.6)
        model.step(s0, 1.0, 1.0)  # compile / load the kernel cache

        def once() -> float:
            s = s0
            c0 = time.process_time()
            for current in profile:
                s, _ = model.step(s, float(current), 1.0)
            return (time.process_time() - c0) / len(profile) * 1e3

        return once

    print(f"Old: {Path(old_root).resolve()}\nNew: {ROOT}\n")
    print("| Marquis2019, 10/5/10, Pade-3 | old CPU ms/step | new CPU ms/step | new / old |")
    print("|---|---:|---:|---:|")
    for thermal in (False, True):
        t_old, t_new = timer(old, thermal), timer(sys.modules["battery_env"], thermal)
        a, b = [], []
        for _ in range(rounds):
            a.append(t_old())
            b.append(t_new())
        name = "lumped thermal" if thermal else "isothermal"
        print(f"| {name} | {min(a):.4f} | {min(b):.4f} | {min(b) / min(a):.3f} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--compare", type=Path, help="an old checkout to time against this one")
    ap.add_argument("--rounds", type=int, default=12, help="alternations with --compare")
    ap.add_argument(
        "--pybamm-mesh",
        type=int,
        nargs="*",
        default=[20, 40],
        help="PyBaMM points per region and per particle",
    )
    ap.add_argument(
        "--set",
        default="marquis2019",
        choices=("marquis2019", "chen2020", "prada2013"),
        help="parameter set (the new sets: their default model against PyBaMM)",
    )
    ap.add_argument(
        "--pybamm-python",
        type=Path,
        help="interpreter of a PyBaMM virtualenv, used when PyBaMM is not importable here",
    )
    ap.add_argument(
        "--trajectory",
        action="store_true",
        help="whole trajectories: a full 1C discharge and charge as long steps, 1 s steps and "
        "PyBaMM's solve (--set marquis2019 or chen2020)",
    )
    ap.add_argument("--rtol", type=float, help="long-step tolerance with --trajectory")
    ap.add_argument(
        "--compare-reuse",
        action="store_true",
        help="with --trajectory: also time the long steps without the kept factorisation",
    )
    args = ap.parse_args(argv)
    if args.trajectory:
        print_trajectory_table(
            whole_trajectory(
                args.set,
                passes=args.passes,
                pybamm_mesh=args.pybamm_mesh,
                pybamm_python=args.pybamm_python,
                rtol=args.rtol,
                compare_reuse=args.compare_reuse,
            )
        )
        return
    if args.compare is not None:
        compare(args.compare, args.rounds)
        return
    if args.set != "marquis2019":
        bench_set(args)
        return
    profile = load_profile()
    rows = []
    for thermal in (False, True):
        r = time_ours(profile, thermal, passes=args.passes)
        rows.append(
            (
                f"battery_env DFN 10/5/10, Pade-3, {'lumped thermal' if thermal else 'isothermal'}",
                r["wall_ms"],
                r["cpu_ms"],
            )
        )
    ours_iso = rows[0][1]
    try:
        import pybamm  # noqa: F401
        from pybamm_common import time_steps
    except ImportError:
        print("(PyBaMM not importable: ours only)\n")
        pybamm_rows = []
    else:
        pybamm_rows = []
        for pts in args.pybamm_mesh:
            best = min(
                time_steps(profile, pts, thermal=False)["ms_per_step"] for _ in range(args.passes)
            )
            pybamm_rows.append(
                (
                    f"PyBaMM {pybamm.__version__} DFN IDAKLU solver.step, {pts} pts",
                    best,
                    float("nan"),
                )
            )
    print(f"Profile: {len(profile)} steps of 1 s (tests/data/pybamm/dynamic.csv), Marquis2019\n")
    print("| model | ms per step (wall) | ms per step (CPU) | PyBaMM / ours (isothermal) |")
    print("|---|---:|---:|---:|")
    for name, wall, cpu in rows + pybamm_rows:
        ratio = f"{wall / ours_iso:.1f}x" if name.startswith("PyBaMM") else ""
        cpu_s = "" if np.isnan(cpu) else f"{cpu:.3f}"
        print(f"| {name} | {wall:.3f} | {cpu_s} | {ratio} |")


_PYBAMM_CODE = """
import json, sys
import numpy as np
sys.path.insert(0, {scripts!r})
import pybamm
from pybamm_common import build_dfn, run_profile, time_steps
a = json.loads(sys.stdin.read())
profile, (x_n, y_p) = np.array(a["profile"]), a["init"]
ms = min(
    time_steps(profile, a["pts"], x_n=x_n, y_p=y_p, param_set=a["name"])["ms_per_step"]
    for _ in range(a["passes"])
)
cell = build_dfn(x_n, y_p, mesh_pts=a["pts"], param_set=a["name"])
voltage = run_profile(cell, profile).data["voltage"]
print(json.dumps([pybamm.__version__, ms, list(map(float, voltage))]))
"""


def pybamm_run(
    name: str, profile: np.ndarray, init, pts: int, passes: int, python: Path | None
) -> tuple[str, float, np.ndarray]:
    """PyBaMM's best median wall ms per ``solver.step`` over ``passes`` runs of the profile,
    and its voltage over one more run (PyBaMM in-process if importable, else ``python``)."""
    payload = dict(profile=list(map(float, profile)), pts=pts, init=list(init), name=name)
    payload["passes"] = passes
    code = _PYBAMM_CODE.format(scripts=str(ROOT / "scripts"))
    try:
        import pybamm  # noqa: F401
    except ImportError:
        if python is None:
            raise
        run = subprocess.run(
            [str(python), "-c", code],
            input=json.dumps(payload),
            capture_output=True,
            text=True,
            check=True,
        )
        out = run.stdout.strip().splitlines()[-1]
    else:
        import contextlib
        import io

        buf = io.StringIO()
        stdin = sys.stdin
        try:
            sys.stdin = io.StringIO(json.dumps(payload))
            with contextlib.redirect_stdout(buf):
                exec(code, {"__name__": "bench_pybamm"})  # noqa: S102 - our own code above
        finally:
            sys.stdin = stdin
        out = buf.getvalue().strip().splitlines()[-1]
    version, ms, voltage = json.loads(out)
    return version, float(ms), np.asarray(voltage)


def _rmse_mv(v: np.ndarray, ref: np.ndarray) -> float:
    n = min(v.size, ref.size)
    return float(np.sqrt(np.mean((v[:n] - ref[:n]) ** 2)) * 1e3)


def _our_voltage(model: DFN, profile: np.ndarray, init) -> np.ndarray:
    s = model.initial_state(theta_n=init[0], theta_p=init[1])
    v = []
    for current in profile:
        s, out = model.step(s, float(current), 1.0)
        v.append(out.voltage)
    return np.array(v)


def bench_set(args) -> None:
    """chen2020 / prada2013: our default model and Pade-3 10/5/10 against PyBaMM.

    Besides the step times, each row gives the voltage RMSE over the profile against the
    stored PyBaMM reference (50 points per region and particle, tests/data/pybamm/<set>/), so
    the ratio can be read at equal accuracy.
    """
    name = args.set
    profile, init = set_profile(name)
    ref_v = load_profile_column(PROFILE_CSV.parent / name / "dynamic.csv", "voltage")
    rows = []
    for options in (dict(), dict(mesh=(10, 5, 10), particle="pade3")):
        model = DFN(name, thermal=False, **options)
        m, sig = model.mesh, model.signature
        r = time_ours(profile, False, passes=args.passes, name=name, init=init, **options)
        rmse = _rmse_mv(_our_voltage(model, profile, init), ref_v)
        label = "default " if not options else ""
        text = f"battery_env DFN {label}{m.n_n}/{m.n_s}/{m.n_p}, {sig.particle}, isothermal"
        rows.append((text, r["wall_ms"], r["cpu_ms"], rmse))
    ours_default = rows[0][1]
    for pts in args.pybamm_mesh:
        try:
            version, ms, v = pybamm_run(name, profile, init, pts, args.passes, args.pybamm_python)
        except (ImportError, subprocess.CalledProcessError) as err:
            print(f"(PyBaMM at {pts} pts not run: {type(err).__name__})")
            continue
        text = f"PyBaMM {version} DFN IDAKLU solver.step, {pts} pts"
        rows.append((text, ms, float("nan"), _rmse_mv(v, ref_v)))
    print(f"Profile: {len(profile)} steps of 1 s (tests/data/pybamm/{name}/dynamic.csv), {name}\n")
    print(
        "| model | ms per step (wall) | ms per step (CPU) | V RMSE vs PyBaMM 50 pts [mV] "
        "| PyBaMM / our default |"
    )
    print("|---|---:|---:|---:|---:|")
    for text, wall, cpu, rmse in rows:
        ratio = f"{wall / ours_default:.1f}x" if text.startswith("PyBaMM") else ""
        cpu_s = "" if np.isnan(cpu) else f"{cpu:.3f}"
        print(f"| {text} | {wall:.3f} | {cpu_s} | {rmse:.2f} | {ratio} |")


# ---------------------------------------------------------------- whole trajectories
#: The experiments: (label, start SOC, C-rate); each runs to the set's voltage cut-off.
TRAJECTORY_CASES = (
    ("1C discharge 100 % -> v_min", 1.0, 1.0),
    ("1C charge 10 % -> v_max", 0.1, -1.0),
)

_PYBAMM_TRAJ_CODE = """
import json, sys, time
sys.path.insert(0, {scripts!r})
import pybamm
from pybamm_common import build_dfn
a = json.loads(sys.stdin.readline())
cell = build_dfn(a["x_n"], a["y_p"], mesh_pts=a["pts"], param_set=a["name"], keep_events=True,
                 rtol=a["rtol"], atol=a["atol"])
inputs = {{"Current function [A]": a["current"] * cell.plate_area_m2}}
sol = cell.solver.solve(cell.model, t_eval=[0.0, a["t_max"]], inputs=inputs)  # warm-up
print("ready", flush=True)
for line in sys.stdin:  # "go": one timed solve; anything else: the result, and stop
    if line.strip() != "go":
        break
    w0, c0 = time.perf_counter(), time.process_time()
    sol = cell.solver.solve(cell.model, t_eval=[0.0, a["t_max"]], inputs=inputs)
    print(json.dumps([time.perf_counter() - w0, time.process_time() - c0]), flush=True)
v = float(sol["Voltage [V]"].entries[-1])
print(json.dumps([pybamm.__version__, float(sol.t[-1]), v, str(sol.termination),
                  int(len(sol.t))]), flush=True)
"""


class _PybammWorker:
    """PyBaMM's solve of one experiment in a process of its own (this interpreter when
    PyBaMM is importable, else ``python``), built and warmed up once; :meth:`solve` times
    one more solve there (wall, CPU of that process), so that its passes interleave with
    ours."""

    def __init__(self, payload: dict, python: Path | None):
        try:
            import pybamm  # noqa: F401

            python = Path(sys.executable)
        except ImportError:
            if python is None:
                raise
        code = _PYBAMM_TRAJ_CODE.format(scripts=str(ROOT / "scripts"))
        self.proc = subprocess.Popen(
            [str(python), "-c", code],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.proc.stdin.write(json.dumps(payload) + "\n")
        self.proc.stdin.flush()
        self._read()  # "ready"

    def _read(self) -> str:
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read()
            self.proc.wait()
            raise subprocess.CalledProcessError(self.proc.returncode, "pybamm worker", err)
        return line

    def solve(self) -> tuple[float, float]:
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()
        return tuple(json.loads(self._read()))

    def finish(self) -> list:
        """``[version, t_end, final voltage, termination, number of time points]``."""
        self.proc.stdin.write("end\n")
        self.proc.stdin.flush()
        out = json.loads(self._read())
        self.proc.wait()
        return out


def whole_trajectory(
    name: str = "marquis2019",
    *,
    passes: int = 3,
    pybamm_mesh=(20,),
    pybamm_python: Path | None = None,
    pybamm_tol: tuple[float, float] = (1e-4, 1e-6),
    rtol: float | None = None,
    compare_reuse: bool = False,
) -> list[dict]:
    """Time whole constant-current trajectories to the voltage cut-off, in one run.

    For each case of :data:`TRAJECTORY_CASES` (a full 1C discharge from 100 % SOC and a 1C
    charge from 10 %, isothermal, the set's default model): our long steps
    (``DFN.simulate_until(..., stop="voltage")``, best of ``passes``), our 1 s steps to the
    same cut-off (one pass), and PyBaMM's ``IDAKLUSolver.solve`` of the same experiment
    (same initial stoichiometries and cut-offs, its voltage events on, ``pybamm_tol`` =
    (rtol, atol), PyBaMM's defaults; best of ``passes`` after a warm-up solve) at each
    ``pybamm_mesh`` (points per region and particle). PyBaMM runs in a process of its own
    (this interpreter when PyBaMM is importable, else ``pybamm_python``; skipped when
    neither works), one pass right after each of ours, so that a busy spell of a shared host
    falls on both (row key ``ratio_pass_cpu``: the median over passes of PyBaMM's CPU time
    over ours in the same pass). ``rtol``: our
    long steps' tolerance (default the model's ``long_step_rtol``). ``compare_reuse``: also
    time the long steps without the kept factorisation
    (``longstep.REUSE_FACTORISATION = False``, the code before it), interleaved pass by pass
    with the default (row key ``ratio_old_new_cpu``: median CPU ratio of the pairs).

    Returns
    -------
    list of dict
        One row per (case, method): ``case``, ``method``, ``wall_ms``, ``cpu_ms``,
        ``t_end`` [s] (the cut-off time), ``steps``, and for the long steps ``dv_mv`` (the
        largest voltage difference from 1 s stepping over the internal steps, 1 s stepping
        interpolated linearly) and ``dt_event`` [s] (event time minus the interpolated 1 s
        crossing). This function is what ``scripts/bench_scale.py`` imports.
    """
    model = DFN(name, thermal=False)
    if rtol is not None:
        model = DFN(name, thermal=False, long_step_rtol=rtol)
    p = model.params
    rows = []
    for case, soc, c_rate in TRAJECTORY_CASES:
        s0 = model.initial_state(soc=soc)
        current = c_rate * model.one_c
        model.simulate_until(s0, current, 20000.0, stop="voltage")  # warm-up (kernel cache)
        th_n = float(p.soc_theta_n_0 + soc * (p.soc_theta_n_100 - p.soc_theta_n_0))
        payload = dict(
            name=name,
            x_n=th_n,
            y_p=float(p.theta_p_from_theta_n(th_n)),
            current=current,
            t_max=20000.0,
            rtol=pybamm_tol[0],
            atol=pybamm_tol[1],
        )
        workers = {}
        for pts in pybamm_mesh:
            try:
                workers[pts] = _PybammWorker(dict(payload, pts=int(pts)), pybamm_python)
            except (ImportError, subprocess.CalledProcessError) as err:
                print(f"(PyBaMM at {pts} pts not run: {type(err).__name__})")
        pyb = {pts: ([], []) for pts in workers}  # per pass: walls, CPUs
        # the kept factorisation (now) and a fresh one in every solve (before), interleaved
        variants = {True: ([], [], None), False: ([], [], None)} if compare_reuse else None
        walls, cpus = [], []
        for _ in range(passes):
            for reuse in (True, False) if compare_reuse else (True,):
                # before: a fresh LU in every solve, Newton tolerance 1e-4 rtol, one kernel
                # call per part of the internal step
                ntf = _ls.NEWTON_TOL_FACTOR
                _ls.REUSE_FACTORISATION = reuse
                _ls.NEWTON_TOL_FACTOR = ntf if reuse else 1e-4
                try:
                    w0, c0 = time.perf_counter(), time.process_time()
                    seg_r = model.simulate_until(s0, current, 20000.0, stop="voltage")
                    w, c = time.perf_counter() - w0, time.process_time() - c0
                finally:
                    _ls.REUSE_FACTORISATION = True
                    _ls.NEWTON_TOL_FACTOR = ntf
                if reuse:
                    walls.append(w)
                    cpus.append(c)
                    seg = seg_r
                if variants is not None:
                    variants[reuse][0].append(w)
                    variants[reuse][1].append(c)
                    variants[reuse] = (*variants[reuse][:2], seg_r)
            for pts, wk in workers.items():  # PyBaMM's pass right after ours
                w, c = wk.solve()
                pyb[pts][0].append(w)
                pyb[pts][1].append(c)
        # 1 s steps to the same cut-off, timed, with the interpolated crossing
        lim = p.v_min if current > 0 else p.v_max
        sign = 1.0 if current > 0 else -1.0
        s, v = s0, [model.outputs(s0).voltage]
        w0, c0 = time.perf_counter(), time.process_time()
        while True:
            s, out = model.step(s, current, 1.0)
            v.append(out.voltage)
            if sign * (out.voltage - lim) < 0.0:
                break
        w1, c1 = time.perf_counter() - w0, time.process_time() - c0
        v = np.array(v)
        k = v.size - 1
        t_cross = (k - 1) + (v[k - 1] - lim) / (v[k - 1] - v[k])
        t = seg.trajectory["time"]
        dv = np.max(np.abs(seg.trajectory["voltage"][1:] - np.interp(t[1:], np.arange(v.size), v)))
        rows.append(
            dict(
                case=case,
                method=f"battery_env long steps (simulate_until, rtol {model.long_step_rtol:g})",
                wall_ms=min(walls) * 1e3,
                cpu_ms=min(cpus) * 1e3,
                t_end=seg.time,
                steps=seg.n_steps + seg.n_rejected + seg.n_event_steps,
                dv_mv=dv * 1e3,
                dt_event=seg.time - t_cross,
            )
        )
        if variants is not None:
            w_old, c_old, seg_o = variants[False]
            t_o = seg_o.trajectory["time"]
            v_o = seg_o.trajectory["voltage"][1:]
            dv_o = np.max(np.abs(v_o - np.interp(t_o[1:], np.arange(v.size), v)))
            rows.append(
                dict(
                    case=case,
                    method="battery_env long steps as before (LU in every solve, tol 1e-4 rtol)",
                    wall_ms=min(w_old) * 1e3,
                    cpu_ms=min(c_old) * 1e3,
                    t_end=seg_o.time,
                    steps=seg_o.n_steps + seg_o.n_rejected + seg_o.n_event_steps,
                    dv_mv=dv_o * 1e3,
                    dt_event=seg_o.time - t_cross,
                    ratio_old_new_cpu=float(np.median(np.array(c_old) / np.array(cpus))),
                )
            )
        rows.append(
            dict(
                case=case,
                method="battery_env 1 s steps (model.step)",
                wall_ms=w1 * 1e3,
                cpu_ms=c1 * 1e3,
                t_end=t_cross,
                steps=k,
            )
        )
        for pts, wk in workers.items():
            version, t_end, _v, term, n_t = wk.finish()
            walls_p, cpus_p = pyb[pts]
            rows.append(
                dict(
                    case=case,
                    method=f"PyBaMM {version} IDAKLU solve, {pts} pts, rtol/atol "
                    f"{pybamm_tol[0]:g}/{pybamm_tol[1]:g} ({term})",
                    wall_ms=min(walls_p) * 1e3,
                    cpu_ms=min(cpus_p) * 1e3,
                    t_end=t_end,
                    steps=n_t,
                    ratio_pass_cpu=float(np.median(np.array(cpus_p) / np.array(cpus))),
                )
            )
    return rows


def print_trajectory_table(rows: list[dict]) -> None:
    """The rows of :func:`whole_trajectory` as a Markdown table, with ratios to our long
    steps of the same case (wall)."""
    print(
        "| case | method | wall ms | CPU ms | cut-off at [s] | (internal) steps "
        "| vs 1 s: max dV [mV], event dt [s] | wall / long steps | CPU / long steps "
        "| CPU / long steps, median of passes |"
    )
    print("|---|---|---:|---:|---:|---:|---|---:|---:|---:|")
    base = {}
    for r in rows:
        if r["method"].startswith("battery_env long steps (simulate_until"):
            base[r["case"]] = (r["wall_ms"], r["cpu_ms"])
    for r in rows:
        acc = f"{r['dv_mv']:.3f}, {r['dt_event']:+.3f}" if "dv_mv" in r else ""
        ratio = r["wall_ms"] / base[r["case"]][0]
        cratio = r["cpu_ms"] / base[r["case"]][1]
        print(
            f"| {r['case']} | {r['method']} | {r['wall_ms']:.1f} | {r['cpu_ms']:.1f} "
            f"| {r['t_end']:.1f} | {r['steps']} | {acc} | {ratio:.1f}x | {cratio:.1f}x "
            f"| {pass_ratio(r)} |"
        )


def pass_ratio(row: dict) -> str:
    """The per-pass median CPU ratio of a row that has one (PyBaMM's, the old variant)."""
    for key in ("ratio_pass_cpu", "ratio_old_new_cpu"):
        if key in row:
            return f"{row[key]:.1f}x"
    return ""


if __name__ == "__main__":
    main()
