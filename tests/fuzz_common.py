"""Shared parts of the fuzz campaigns (``tests/test_fuzz_*.py``): the plausibility window of
outputs, the bad-input counter and the worker subprocess (a crash of compiled code is
counted, not fatal)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

#: plausibility window of outputs that have no hard physical bound (an 18C charge of chen2020
#: with the electrolyte at x ~ L_n starving reaches 6.4 V: its Nyman conductivity vanishes
#: linearly with c_e, so the ohmic drop grows without bound before c_e <= 0 ends the run)
V_RANGE = (0.0, 10.0)
T_RANGE = (150.0, 700.0)


def try_bad_inputs(
    cases: Iterable[tuple[str, Callable[[], object]]],
    counts: dict,
    examples: list[str],
    prefix: str = "",
) -> None:
    """Call every ``(label, call)`` of ``cases``, each of which must raise ``ValueError`` or
    ``TypeError``: counted in ``counts`` (``bad_inputs``, ``bad_inputs_refused``,
    ``bad_inputs_wrong``), with an example for every call that is accepted or raises
    anything else."""
    for label, call in cases:
        counts["bad_inputs"] += 1
        try:
            call()
        except (ValueError, TypeError):
            counts["bad_inputs_refused"] += 1
            continue
        except Exception as err:  # noqa: BLE001 - counted, the point of the fuzz
            examples.append(f"{prefix}bad input {label}: {err!r}"[:300])
        else:
            examples.append(f"{prefix}bad input {label}: accepted")
        counts["bad_inputs_wrong"] = counts.get("bad_inputs_wrong", 0) + 1


def plausibility_problems(params, d: dict[str, float]) -> list[str]:
    """Why the scalar outputs ``d`` of a cell of parameter set ``params`` are not a
    physically meaningful record (empty if they are)."""
    bad = [k for k, v in d.items() if not math.isfinite(v)]
    if bad:
        return [f"non-finite {bad}"]
    problems = []
    if not V_RANGE[0] < d["voltage"] < V_RANGE[1]:
        problems.append(f"voltage {d['voltage']}")
    if not T_RANGE[0] < d["temperature"] < T_RANGE[1]:
        problems.append(f"temperature {d['temperature']}")
    for name in ("theta_n_x0", "theta_n_xLn"):
        if not params.theta_n_window[0] <= d[name] <= params.theta_n_window[1]:
            problems.append(f"{name} {d[name]}")
    for name in ("theta_p_xLnLs", "theta_p_xL"):
        if not params.theta_p_window[0] <= d[name] <= params.theta_p_window[1]:
            problems.append(f"{name} {d[name]}")
    for name in ("ce_x0", "ce_xL", "ce_min"):  # 0 where the electrolyte is exhausted
        if not d[name] >= 0.0:
            problems.append(f"{name} {d[name]}")
    if not d["ce_max"] > 0.0:
        problems.append(f"ce_max {d['ce_max']}")
    if not -1.0 < d["soc"] < 2.0:
        problems.append(f"soc {d['soc']}")
    return problems


def run_worker(script: str | Path, args: list[str], wall: float) -> dict:
    """Run the campaign ``script`` with ``args`` in a subprocess; its counts (the JSON on
    the last line of its output)."""
    cmd = [sys.executable, str(Path(script).resolve()), *args]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=wall + 600)
    assert run.returncode == 0, f"fuzz worker crashed (rc {run.returncode}): {run.stderr[-2000:]}"
    return json.loads(run.stdout.strip().splitlines()[-1])
