"""Compare charging policies on the same seeded start states: table, CSV and figures.

::

    python -m agents.evaluate                       # the task's zoo agents + every baseline
    python -m agents.evaluate --agents ppo-fastcharge-mrg runs/sac-mrg --episodes 20 \\
        --seed 12345 --out results/agents

Policies (every one in the same task, ``battery_env/FastCharge-v0`` with the arguments of
:data:`agents.hyperparams.ENV_DEFAULTS`, unless an agent was trained for another one):

- every agent given (zoo names or :mod:`agents.train` output directories), in the
  environment it was trained for (shielded agents inside their shield);
- ``CC-CV 1C`` (and 2C): :class:`agents.baselines.CCCVPolicy` at the set's ``v_max``
  (4.2 V on the paper cell);
- ``CC 1C``, ``CC 2C``, ``CC 3C``: constant current (3C is the task's maximum current);
- ``MRG max`` and ``LMRG max``: the maximum current (action +1) under the MRG / LMRG shield
  of :func:`agents.envs.make_env` (the governed maximum current of the paper's Fig. 5);
- with ``--output-feedback``: ``MRG max, EKF k=<backoff>`` for every ``--backoffs`` value,
  the same maximum current under an output-feedback shield (:func:`output_feedback_specs`:
  the MRG acts on an extended Kalman filter's estimate from the env's ``Sensor()``
  readings, constraints tightened by ``backoff`` estimated standard deviations).

Output-feedback agents (trained with ``--estimator``) run inside their own output-feedback
shield, seeing only their sensor observation. Every time in violation, charge time and
margin is that of the TRUE plant (the environment's summary), never of the estimate, so
output-feedback rows compare directly with the full-state ones.

Episode ``k`` of every policy starts from ``env.reset(seed=seed + k)``: the same start SOC
(drawn from the task's ``initial_soc``) for every policy, checked. Per policy:

==============================  ==============================================================
``success_rate``                target SOC reached without any hard-constraint violation
``reached_rate``                target SOC reached (violations or not)
``charge_time_mean_s``, ``_std``  time to the target SOC over the episodes that reached it
``time_in_violation_mean_s``    time with any hard constraint violated, per episode (and max)
``charge_Ah_m2``                charge put into the cell per episode (throughput) [A h/m^2]
``mean_c_rate``                 mean charging C-rate (throughput rate) over the episode
``worst_margin_<name>``         smallest margin of each constraint over all episodes (unit of
                                its output; negative = violated)
``worst_constraint``, ``_norm``  the constraint with the smallest worst margin / cost scale
                                (0.01 for stoichiometry and V, 100 mol/m^3, 1 K), and that value
``time_ratio_vs_mrg``           mean over start states of t / t(MRG max), both reached
``speedup_vs_cccv``             1 - mean over start states of t / t(CC-CV 1C)
==============================  ==============================================================

Writes ``comparison.md``, ``comparison.csv`` (one row per policy), ``episodes.csv`` (one row
per episode), ``trajectories.csv`` / ``trajectories.png`` (every policy's charge from the
first start state on one figure) and ``time_vs_violation.png`` (charge time against time in
violation, per episode). ``--merge`` adds the policies evaluated now to the results already
in ``--out`` (same seed and episodes; the start states are checked), e.g. to add an agent
without re-running the baselines.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import hyperparams as H
from .envs import make_env

__all__ = [
    "COLUMNS",
    "PolicySpec",
    "baseline_specs",
    "agent_spec",
    "output_feedback_specs",
    "evaluate",
    "run_episode",
    "summarize",
    "main",
]

ENV_ID = "battery_env/FastCharge-v0"

#: Columns of ``comparison.csv`` before the per-constraint worst margins.
COLUMNS = (
    "policy",
    "kind",
    "shield",
    "episodes",
    "success_rate",
    "reached_rate",
    "charge_time_mean_s",
    "charge_time_std_s",
    "time_in_violation_mean_s",
    "time_in_violation_max_s",
    "charge_Ah_m2",
    "mean_c_rate",
    "worst_constraint",
    "worst_margin_norm",
    "time_ratio_vs_mrg",
    "speedup_vs_cccv",
    "eval_wall_s",
)

#: Trajectory signals recorded for the first episode of each policy.
_TRAJ = ("time", "current_c", "voltage", "soc", "eta_sr", "temperature")


@dataclass
class PolicySpec:
    """A policy and the environment it runs in.

    Attributes
    ----------
    name : str
        Label in the table.
    kind : str
        ``"agent"`` or ``"baseline"``.
    env_args : dict
        :func:`agents.envs.make_env` arguments.
    make_policy : callable
        ``f(env) -> policy`` with SB3's ``predict`` (built once the env exists).
    """

    name: str
    kind: str
    env_args: dict[str, Any]
    make_policy: Callable[[Any], Any]
    shield: str = field(default="none")


def _task_env_args(
    governor: str = "none", env_kwargs: dict[str, Any] | None = None
) -> dict[str, Any]:
    return {
        "env_id": ENV_ID,
        "env_kwargs": {**H.ENV_DEFAULTS[ENV_ID], **dict(env_kwargs or {})},
        "governor": governor,
        "governor_kwargs": dict(H.GOVERNOR_DEFAULTS[governor]),
    }


def baseline_specs(
    cccv_c_rates: Sequence[float] = (1.0, 2.0),
    cc_c_rates: Sequence[float] = (1.0, 2.0, 3.0),
    env_kwargs: dict[str, Any] | None = None,
) -> list[PolicySpec]:
    """CC-CV, constant-current and governed-maximum-current baselines (module docstring).

    ``env_kwargs`` are ``gym.make`` arguments on top of :data:`agents.hyperparams.ENV_DEFAULTS`
    (e.g. ``{"params": "chen2020", "initial_soc": 0.1}``): the baselines then run on that
    parameter set, with its default constraints, its 1C and its ``v_max`` for CC-CV.
    """
    from .baselines import CCCVPolicy, ConstantCurrent

    specs = []
    for c in cccv_c_rates:
        specs.append(
            PolicySpec(
                f"CC-CV {c:g}C",
                "baseline",
                _task_env_args(env_kwargs=env_kwargs),
                lambda env, c=c: CCCVPolicy(env, c_rate=c),
            )
        )
    for c in cc_c_rates:
        specs.append(
            PolicySpec(
                f"CC {c:g}C",
                "baseline",
                _task_env_args(env_kwargs=env_kwargs),
                lambda env, c=c: ConstantCurrent(c_rate=-c, env=env),
            )
        )
    for gov in ("mrg", "lmrg"):
        specs.append(
            PolicySpec(
                f"{gov.upper()} max",
                "baseline",
                _task_env_args(gov, env_kwargs),
                lambda env: ConstantCurrent(action=1.0, env=env),
                shield=gov,
            )
        )
    return specs


#: ``gym.make`` arguments that fix an episode's start state: policies compared in one table
#: must agree on them (see :func:`evaluate`).
START_STATE_KWARGS = ("params", "initial_soc")


def same_task_agents(
    names: Sequence[str], env_kwargs: dict[str, Any] | None = None
) -> tuple[list[str], list[str]]:
    """Split zoo agents into those trained on the baselines' task and the others.

    An agent belongs in the same table as the baselines when its environment's
    :data:`START_STATE_KWARGS` equal those of ``ENV_DEFAULTS`` updated by ``env_kwargs``
    (otherwise its episodes start elsewhere and :func:`evaluate` refuses the comparison).

    Returns
    -------
    same, other : list of str
        Agent names in their given order.
    """
    from . import zoo

    task = _task_env_args(env_kwargs=env_kwargs)["env_kwargs"]
    same: list[str] = []
    other: list[str] = []
    for name in names:
        kw = {**H.ENV_DEFAULTS[ENV_ID], **zoo.config(name).get("env_kwargs", {})}
        match = all(kw.get(k) == task.get(k) for k in START_STATE_KWARGS)
        (same if match else other).append(name)
    return same, other


def shield_label(governor: str, estimator: str = "none", backoff: float = 0.0) -> str:
    """The ``shield`` column: ``"mrg"``, or ``"mrg+ekf k=1.645"`` for output feedback."""
    if estimator == "none":
        return governor
    return f"{governor}+{estimator} k={backoff:g}"


def output_feedback_specs(
    backoffs: Sequence[float] = (H.BACKOFF_DEFAULT["ekf"],),
    estimator: str = "ekf",
    governor: str = "mrg",
    env_kwargs: dict[str, Any] | None = None,
) -> list[PolicySpec]:
    """The governed maximum current (action +1) under output-feedback shields.

    One policy per back-off: the env gets ``observation="sensors"`` (so its ``Sensor()``,
    unless ``env_kwargs`` gives a ``sensor``), the shield acts on the ``estimator``'s
    estimate with constraints tightened by ``backoff`` estimated standard deviations.
    Labelled ``"MRG max, EKF k=<backoff>"``.
    """
    from .baselines import ConstantCurrent

    specs = []
    for k in backoffs:
        args = _task_env_args(governor, {"observation": "sensors", **dict(env_kwargs or {})})
        args.update(
            estimator=estimator,
            estimator_kwargs=dict(H.ESTIMATOR_DEFAULTS[estimator]),
            backoff=float(k),
        )
        specs.append(
            PolicySpec(
                f"{governor.upper()} max, {estimator.upper()} k={float(k):g}",
                "baseline",
                args,
                lambda env: ConstantCurrent(action=1.0, env=env),
                shield=shield_label(governor, estimator, float(k)),
            )
        )
    return specs


def agent_spec(name: str | Path, unshielded: bool = False) -> PolicySpec:
    """A zoo agent (or run directory) in the environment of its config.

    An output-feedback agent (its config names an ``estimator``) runs inside its
    output-feedback shield. ``unshielded=True``: the same policy in the same environment
    without its shield (labelled ``"<name> (shield off)"``): what the shield adds.
    """
    from . import zoo

    cfg = zoo.config(name)
    args = {k: cfg[k] for k in ("env_id", "env_kwargs", "governor", "governor_kwargs")}
    if cfg.get("estimator", "none") != "none":
        args["estimator"] = cfg["estimator"]
        args["estimator_kwargs"] = dict(cfg.get("estimator_kwargs") or {})
        args["backoff"] = float(cfg.get("backoff", 0.0))
    label = Path(name).name if Path(name).exists() else str(name)
    if unshielded:
        args["governor"], args["governor_kwargs"] = "none", {}
        for k in ("estimator", "estimator_kwargs", "backoff"):
            args.pop(k, None)
        label += " (shield off)"
    shield = shield_label(args["governor"], args.get("estimator", "none"), args.get("backoff", 0.0))
    return PolicySpec(label, "agent", args, lambda env, n=name: zoo.load(n), shield=shield)


def run_episode(env, policy, seed: int, record: bool = False) -> tuple[dict, dict | None]:
    """One episode from ``env.reset(seed=seed)``; the final summary and (optionally) the
    trajectory of :data:`_TRAJ` (lists, one entry per control period, the reset included)."""
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    base = env.unwrapped
    one_c = base.one_c
    traj = {k: [] for k in _TRAJ} if record else None

    def rec(i):
        if traj is None:
            return
        traj["time"].append(base.time)
        traj["current_c"].append(-i["current"] / one_c)  # charging C-rate, positive
        traj["voltage"].append(i["voltage"])
        traj["soc"].append(i["soc"])
        traj["eta_sr"].append(i["eta_sr"])
        traj["temperature"].append(i["temperature"] - 273.15)

    rec(info)
    ep_start = np.ones(1, dtype=bool)
    while True:
        action, _ = policy.predict(obs, episode_start=ep_start, deterministic=True)
        ep_start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        rec(info)
        if terminated or truncated:
            return info["summary"], traj


def evaluate(
    specs: Sequence[PolicySpec],
    episodes: int = 20,
    seed: int = 12345,
    progress: bool = True,
    start_socs: dict[int, float] | None = None,
) -> tuple[list[dict], list[dict], dict[str, dict]]:
    """Run every policy on ``episodes`` start states ``reset(seed=seed + k)``.

    ``start_socs`` (``{episode: start SOC}``, e.g. from earlier results being merged) are
    checked against as well.

    Returns
    -------
    rows : list of dict
        One summary row per policy (:data:`COLUMNS` + ``worst_margin_<name>``).
    episode_rows : list of dict
        One row per episode.
    trajectories : dict
        ``{policy name: trajectory of the first episode}``.

    Raises
    ------
    RuntimeError
        If two policies saw different start SOCs for the same episode index.
    """
    episode_rows: list[dict] = []
    trajectories: dict[str, dict] = {}
    wall: dict[str, float] = {}
    start_socs: dict[int, float] = dict(start_socs or {})
    names = None
    scales: dict[str, float] = {}
    for spec in specs:
        env = make_env(**spec.env_args)
        policy = spec.make_policy(env)
        names = env.unwrapped.constraints.names
        scales = dict(env.unwrapped.cost_scales)
        t0 = time.perf_counter()
        for k in range(episodes):
            t_ep = time.perf_counter()
            summary, traj = run_episode(env, policy, seed + k, record=(k == 0))
            t_ep = time.perf_counter() - t_ep
            s0 = summary["start_soc"]
            if k in start_socs and abs(start_socs[k] - s0) > 1e-6:  # CSV: 6+ digits
                raise RuntimeError(
                    f"{spec.name}: episode {k} starts at SOC {s0}, another "
                    f"policy at {start_socs[k]}: start states differ"
                )
            start_socs.setdefault(k, s0)
            if traj is not None:
                trajectories[spec.name] = traj
            ct = summary["charge_time_s"]
            row = {
                "policy": spec.name,
                "kind": spec.kind,
                "shield": spec.shield,
                "episode": k,
                "seed": seed + k,
                "start_soc": s0,
                "final_soc": summary["final_soc"],
                "reached": ct is not None,
                "success": bool(summary["success"]),
                "charge_time_s": math.nan if ct is None else float(ct),
                "elapsed_s": summary["elapsed_s"],
                "time_in_violation_s": summary["total_time_in_violation_s"],
                "charge_Ah_m2": -summary["net_discharge_Ah_m2"],
                "mean_c_rate": summary["mean_charge_c_rate"],
                "termination_reason": summary["termination_reason"],
                "wall_s": t_ep,
            }
            for n in names:
                row[f"worst_margin_{n}"] = summary["worst_margins"][n]
            episode_rows.append(row)
        wall[spec.name] = time.perf_counter() - t0
        env.close()
        if progress:
            print(f"  {spec.name}: {episodes} episodes in {wall[spec.name]:.0f} s", flush=True)
    rows = summarize(episode_rows, names or (), scales=scales)
    return rows, episode_rows, trajectories


def _paired_ratio(ep: list[dict], ref: list[dict]) -> float:
    ref_t = {r["episode"]: r["charge_time_s"] for r in ref}
    ratios = [
        r["charge_time_s"] / ref_t[r["episode"]]
        for r in ep
        if r["reached"] and math.isfinite(ref_t.get(r["episode"], math.nan))
    ]
    return float(np.mean(ratios)) if ratios else math.nan


def summarize(
    episode_rows: list[dict],
    constraint_names: Sequence[str],
    mrg_name: str = "MRG max",
    cccv_name: str = "CC-CV 1C",
    scales: dict[str, float] | None = None,
) -> list[dict]:
    """Aggregate per-episode rows into one row per policy (see the module docstring).

    ``worst_constraint`` / ``worst_margin_norm`` name the constraint whose worst margin
    divided by its cost scale ``scales[name]`` (the env's ``cost_scales``: 0.01 for
    stoichiometries and volts, 100 mol/m^3, 1 K) is the smallest, and that ratio.
    """
    by: dict[str, list[dict]] = {}
    for r in episode_rows:
        by.setdefault(r["policy"], []).append(r)
    rows = []
    for name, ep in by.items():
        times = np.array([r["charge_time_s"] for r in ep if r["reached"]], float)
        viol = np.array([r["time_in_violation_s"] for r in ep], float)
        row: dict[str, Any] = {
            "policy": name,
            "kind": ep[0]["kind"],
            "shield": ep[0]["shield"],
            "episodes": len(ep),
            "success_rate": float(np.mean([r["success"] for r in ep])),
            "reached_rate": float(np.mean([r["reached"] for r in ep])),
            "charge_time_mean_s": float(times.mean()) if times.size else math.nan,
            "charge_time_std_s": float(times.std()) if times.size else math.nan,
            "time_in_violation_mean_s": float(viol.mean()),
            "time_in_violation_max_s": float(viol.max()),
            "charge_Ah_m2": float(np.mean([r["charge_Ah_m2"] for r in ep])),
            "mean_c_rate": float(np.mean([r["mean_c_rate"] for r in ep])),
            "worst_constraint": "",
            "worst_margin_norm": math.nan,
            "time_ratio_vs_mrg": _paired_ratio(ep, by[mrg_name]) if mrg_name in by else math.nan,
            "speedup_vs_cccv": (1.0 - _paired_ratio(ep, by[cccv_name]))
            if cccv_name in by
            else math.nan,
            "eval_wall_s": float(sum(r.get("wall_s", math.nan) for r in ep)),
        }
        worst = {n: float(min(r[f"worst_margin_{n}"] for r in ep)) for n in constraint_names}
        if worst:
            norm = {n: m / (scales or {}).get(n, 1.0) for n, m in worst.items()}
            row["worst_constraint"] = min(norm, key=norm.get)
            row["worst_margin_norm"] = norm[row["worst_constraint"]]
        for n in constraint_names:
            row[f"worst_margin_{n}"] = worst[n]
        rows.append(row)
    return rows


# ---------------------------------------------------------------------- output
def write_csv(path: Path, rows: list[dict]) -> None:
    """Rows (dicts with the same keys) as CSV."""
    if not rows:
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})


def markdown_table(
    rows: list[dict], constraint_names: Sequence[str], episodes: int, seed: int
) -> str:
    """The comparison as markdown: the main table and the worst margins per constraint."""
    lines = [
        f"Start states: `env.reset(seed={seed} + k)`, k = 0..{episodes - 1} (the same for "
        "every policy). Charge times over the episodes that reached the target SOC; time in "
        "violation = time with any hard constraint violated.",
        "",
        "| policy | shield | success | reached | charge time [min] (mean +- std) "
        "| t / t(MRG max) | faster than CC-CV 1C | time in violation [s] mean (max) "
        "| worst margin / scale (constraint) | charge [A h/m^2] | mean C-rate |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ct = r["charge_time_mean_s"]
        ct_s = "-" if math.isnan(ct) else f"{ct / 60:.1f} +- {r['charge_time_std_s'] / 60:.1f}"
        ratio = r["time_ratio_vs_mrg"]
        sp = r["speedup_vs_cccv"]
        lines.append(
            f"| {r['policy']} | {r['shield']} | {r['success_rate']:.0%} | {r['reached_rate']:.0%}"
            f" | {ct_s} | {'-' if math.isnan(ratio) else f'{ratio:.3f}'}"
            f" | {'-' if math.isnan(sp) else f'{sp:.0%}'}"
            f" | {r['time_in_violation_mean_s']:.1f} ({r['time_in_violation_max_s']:.0f})"
            f" | {r['worst_margin_norm']:.3g} ({r['worst_constraint']})"
            f" | {r['charge_Ah_m2']:.2f} | {r['mean_c_rate']:.2f} |"
        )
    lines += [
        "",
        "Worst margin per constraint over all episodes (the constraint's output unit: "
        "stoichiometry, mol/m^3, K, V; negative = violated):",
        "",
    ]
    short = [n.replace("theta_", "th_").replace("temperature", "T") for n in constraint_names]
    lines.append("| policy | " + " | ".join(short) + " |")
    lines.append("|---|" + "---:|" * len(short))
    for r in rows:
        lines.append(
            f"| {r['policy']} | "
            + " | ".join(f"{r[f'worst_margin_{n}']:.4g}" for n in constraint_names)
            + " |"
        )
    return "\n".join(lines) + "\n"


def _style(name: str, i: int) -> dict[str, Any]:
    ls = "-" if name.startswith(("ppo", "sac", "td3")) else "--"
    if name.startswith(("MRG", "LMRG")):
        ls = ":"
    import matplotlib

    color = matplotlib.colormaps["tab20"](i % 20)  # more policies than tab10's colours
    return {"ls": ls, "lw": 1.6 if ls == "-" else 1.2, "color": color}


def plot_trajectories(path: Path, trajectories: dict[str, dict]) -> None:
    """Current, SOC, voltage and plating overpotential of every policy, first start state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), sharex=True)
    panels = [
        ("current_c", "charging current [C]"),
        ("soc", "SOC [-]"),
        ("voltage", "voltage [V]"),
        ("eta_sr", r"$\eta_{sr}(L_n)$ [V] (plating < 0)"),
    ]
    for i, (name, tr) in enumerate(trajectories.items()):
        t = np.asarray(tr["time"]) / 60.0
        for ax, (key, _) in zip(axes.flat, panels, strict=True):
            if key == "current_c":  # held over each control period
                ax.step(t, tr[key], where="pre", label=name, **_style(name, i))
            else:
                ax.plot(t, tr[key], label=name, **_style(name, i))
    for ax, (key, label) in zip(axes.flat, panels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if key == "eta_sr":
            ax.axhline(0.0, color="k", lw=0.8)
    for ax in axes[1]:
        ax.set_xlabel("time [min]")
    soc0 = next(iter(trajectories.values()))["soc"][0] if trajectories else math.nan
    fig.suptitle(f"FastCharge from SOC {soc0:.3f}: every policy, same start state")
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_time_vs_violation(path: Path, episode_rows: list[dict]) -> None:
    """Charge time (or elapsed time if the target was missed) vs time in violation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    names = list(dict.fromkeys(r["policy"] for r in episode_rows))
    for i, name in enumerate(names):
        ep = [r for r in episode_rows if r["policy"] == name]
        t = np.array([r["charge_time_s"] if r["reached"] else r["elapsed_s"] for r in ep]) / 60
        v = np.array([r["time_in_violation_s"] for r in ep])
        reached = np.array([r["reached"] for r in ep])
        marker = "o" if name.startswith(("ppo", "sac", "td3")) else "s"
        ax.scatter(
            t[reached], v[reached], s=22, marker=marker, color=f"C{i % 10}", alpha=0.7, label=name
        )
        if (~reached).any():
            ax.scatter(t[~reached], v[~reached], s=30, marker="x", color=f"C{i % 10}")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("charge time to target SOC [min] (x: target missed, elapsed time)")
    ax.set_ylabel("time in hard-constraint violation [s] (symlog)")
    ax.set_title("Charge time vs constraint violation, per episode")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _value(text: str) -> Any:
    if text in ("True", "False"):
        return text == "True"
    if text == "":
        return None
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def read_csv(path: Path) -> list[dict]:
    """Rows written by :func:`write_csv`, with numbers and booleans converted back."""
    with open(path, newline="") as f:
        return [{k: _value(v) for k, v in r.items()} for r in csv.DictReader(f)]


def read_results(out: Path) -> tuple[list[dict], dict[str, dict]]:
    """Episode rows and first-episode trajectories of an earlier run written to ``out``."""
    episode_rows = read_csv(out / "episodes.csv")
    trajectories: dict[str, dict] = {}
    if (out / "trajectories.csv").is_file():
        for r in read_csv(out / "trajectories.csv"):
            tr = trajectories.setdefault(r["policy"], {k: [] for k in _TRAJ})
            for k in _TRAJ:
                tr[k].append(float(r[k]))
    return episode_rows, trajectories


def write_outputs(
    out: Path,
    rows,
    episode_rows,
    trajectories,
    constraint_names,
    episodes,
    seed,
    header: str = "",
    plots: bool = True,
) -> dict[str, Path]:
    """Write the table, CSVs and figures into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "md": out / "comparison.md",
        "csv": out / "comparison.csv",
        "episodes": out / "episodes.csv",
    }
    write_csv(paths["csv"], rows)
    write_csv(paths["episodes"], episode_rows)
    paths["traj_csv"] = out / "trajectories.csv"
    write_csv(
        paths["traj_csv"],
        [
            {"policy": name, "step": k, **{key: tr[key][k] for key in _TRAJ}}
            for name, tr in trajectories.items()
            for k in range(len(tr["time"]))
        ],
    )
    paths["md"].write_text(header + markdown_table(rows, constraint_names, episodes, seed))
    if plots:
        paths["trajectories"] = out / "trajectories.png"
        paths["scatter"] = out / "time_vs_violation.png"
        plot_trajectories(paths["trajectories"], trajectories)
        plot_time_vs_violation(paths["scatter"], episode_rows)
    return paths


def add_output_feedback_args(ap: argparse.ArgumentParser) -> None:
    """``--output-feedback`` and ``--backoffs`` (shared with ``battery-env evaluate``)."""
    ap.add_argument(
        "--output-feedback",
        action="store_true",
        help="add the governed maximum current under output-feedback shields (MRG on an "
        "EKF's estimate from Sensor() readings), one per --backoffs value",
    )
    ap.add_argument(
        "--backoffs",
        type=float,
        nargs="*",
        default=[H.BACKOFF_DEFAULT["ekf"]],
        help="back-offs (estimated standard deviations) of the --output-feedback baselines",
    )


def main(argv: list[str] | None = None) -> list[dict]:
    """Command-line entry point (see the module docstring)."""
    from . import zoo

    ap = argparse.ArgumentParser(
        prog="python -m agents.evaluate", description=__doc__.splitlines()[0]
    )
    ap.add_argument(
        "--agents",
        nargs="*",
        default=None,
        help="zoo names or run directories (default: every zoo agent trained on the "
        "baselines' task: the same parameter set and start SOC as --env-kwargs)",
    )
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--out", type=Path, default=Path("results/agents"))
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument(
        "--env-kwargs",
        type=json.loads,
        default=None,
        help="JSON dict of gym.make arguments for the baselines on top of ENV_DEFAULTS, "
        'e.g. \'{"params": "chen2020", "initial_soc": 0.1}\' (agents use their own config)',
    )
    ap.add_argument(
        "--cccv-c-rates", type=float, nargs="*", default=[1.0, 2.0], help="CC-CV baselines"
    )
    ap.add_argument(
        "--cc-c-rates", type=float, nargs="*", default=[1.0, 2.0, 3.0], help="CC baselines"
    )
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument(
        "--also-unshielded",
        action="store_true",
        help="also run every shielded agent without its shield",
    )
    ap.add_argument(
        "--merge",
        action="store_true",
        help="add to the results already in --out (same --seed and --episodes); "
        "policies evaluated now replace their earlier rows",
    )
    add_output_feedback_args(ap)
    args = ap.parse_args(argv)
    try:
        import torch
    except ModuleNotFoundError as err:  # the base install: say what to install
        from .cli import RL_EXTRA_HINT

        raise SystemExit(RL_EXTRA_HINT.format(cmd="agents.evaluate", missing=err.name)) from None

    torch.set_num_threads(1)
    if args.agents is None:
        agent_names, other = same_task_agents(zoo.list(), args.env_kwargs)
        if other:
            print(
                "agents.evaluate: not in this comparison (trained on another task; pass "
                "--agents and that task's --env-kwargs): " + ", ".join(other)
            )
    else:
        agent_names = args.agents
    specs = (
        []
        if args.no_baselines
        else baseline_specs(args.cccv_c_rates, args.cc_c_rates, env_kwargs=args.env_kwargs)
    )
    if args.output_feedback:
        specs += output_feedback_specs(args.backoffs, env_kwargs=args.env_kwargs)
    specs += [agent_spec(n) for n in agent_names]
    if args.also_unshielded:
        specs += [
            agent_spec(n, unshielded=True)
            for n in agent_names
            if zoo.config(n)["governor"] != "none"
        ]
    prior_rows: list[dict] = []
    prior_traj: dict[str, dict] = {}
    if args.merge and (args.out / "episodes.csv").is_file():
        new = {s.name for s in specs}
        prior_rows, prior_traj = read_results(args.out)
        prior_rows = [r for r in prior_rows if r["policy"] not in new]
        prior_traj = {k: v for k, v in prior_traj.items() if k not in new}
        bad = [r for r in prior_rows if r["seed"] != args.seed + r["episode"]]
        n_prior = {r["episode"] for r in prior_rows}
        if bad or (prior_rows and n_prior != set(range(args.episodes))):
            ap.error("--merge: the results in --out used other --seed / --episodes")
    start = {r["episode"]: r["start_soc"] for r in prior_rows}
    t0 = time.perf_counter()
    _, episode_rows, trajectories = evaluate(specs, args.episodes, args.seed, start_socs=start)
    episode_rows = prior_rows + episode_rows
    trajectories = {**prior_traj, **trajectories}
    task_env = make_env(
        **(specs[0].env_args if specs else _task_env_args(env_kwargs=args.env_kwargs))
    )
    names = task_env.unwrapped.constraints.names
    scales = dict(task_env.unwrapped.cost_scales)
    task_env.close()
    rows = summarize(episode_rows, names, scales=scales)
    import shlex
    import sys

    cmd = "python -m agents.evaluate " + shlex.join(argv if argv is not None else sys.argv[1:])
    wall = sum(r["wall_s"] for r in episode_rows if r.get("wall_s") is not None)
    header = (
        f"# Charging policies on battery_env/FastCharge-v0\n\n"
        f"Made by `{cmd.strip()}` ({wall:.0f} s of episodes in total; this call "
        f"{time.perf_counter() - t0:.0f} s).\n\n"
    )
    paths = write_outputs(
        args.out,
        rows,
        episode_rows,
        trajectories,
        names,
        args.episodes,
        args.seed,
        header=header,
        plots=not args.no_plots,
    )
    print(paths["md"].read_text())
    return rows


if __name__ == "__main__":
    main()
