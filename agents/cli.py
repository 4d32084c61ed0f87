"""The ``battery-env`` command line.

::

    battery-env demo [--out DIR]                      # the paper cell's two hazards, ungoverned
    battery-env reproduce [--quick] [--out DIR] [--jobs N]   # the paper, side by side
    battery-env train --algo ppo --governor mrg --out runs/ppo-mrg   # needs the rl extra
    battery-env train --algo td3 --governor mrg --observation sensors --estimator ekf \
        --out runs/td3-of                             # output feedback (rl extra)
    battery-env evaluate [--agents NAME ...]          # needs the rl extra
    battery-env ray-train --governor mrg --iterations 10   # RLlib PPO; needs the ray extra
    battery-env ray-sweep --out results/ray/sweep     # Ray Tune study; needs the ray extra
    battery-env ray-sweep --study training --algos ppo sac --seeds 0 1 --margins-mv 0 20

``demo`` runs the paper's two motivating scenarios on the paper cell without a governor
(10 s / 10 s 3C charge pulses from OCV 3.88 V and 7C discharge pulses from OCV 3.765 V),
prints a table and writes a plot of current, voltage, temperature, the plating overpotential
eta_s(L-) and the electrolyte concentration at the positive collector c_e(0+).
``reproduce`` is :mod:`governors.paper` (also ``scripts/reproduce_paper.py``). ``train`` and
``evaluate`` take the arguments of ``python -m agents.train`` and ``python -m
agents.evaluate``, which they run; both need stable-baselines3 and torch
(``pip install "battery_env[rl]"``) and say so when they are missing. ``ray-train`` and
``ray-sweep`` are :func:`agents.ray_recipes.main_train` / :func:`~agents.ray_recipes.main_sweep`
(``pip install "battery_env[ray]"``; ``--address`` or ``RAY_ADDRESS`` for a cluster).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["RL_EXTRA_HINT", "build_parser", "env_ids", "main"]

DESCRIPTION = (
    "battery_env: a DFN lithium-ion cell as Gymnasium environments, reference governors "
    "(MRG, LMRG) that keep any policy inside the electrochemical constraints, and RL charging "
    "agents. Run 'battery-env COMMAND --help' for a command's options."
)
#: What ``train`` / ``evaluate`` say when stable-baselines3 or torch is missing.
RL_EXTRA_HINT = (
    '{cmd} needs the "rl" extra (stable-baselines3, torch), which is not '
    "installed ({missing} is missing). Install it with:\n"
    "    pip install torch --index-url https://download.pytorch.org/whl/cpu  # CPU build\n"
    '    pip install "battery_env[rl]"        # or, in a checkout: pip install -e ".[rl]"\n'
)
#: The modules ``train`` and ``evaluate`` need beyond the base install.
RL_MODULES = ("stable_baselines3", "torch")


class _Formatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless there is none (None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or default is None
            or default is False
            or default is argparse.SUPPRESS
            or not action.option_strings
        ):
            return text
        return text + " (default: %(default)s)"


def env_ids() -> list[str]:
    """The registered ``battery_env/*`` environment ids (from Gymnasium's registry)."""
    import gymnasium as gym

    import battery_env  # noqa: F401  (registers the environments)

    return sorted(k for k in gym.registry if k.startswith("battery_env/"))


def _missing_rl_module() -> str | None:
    """The first module of :data:`RL_MODULES` that cannot be imported, or ``None``."""
    for name in RL_MODULES:
        if name in sys.modules:
            if sys.modules[name] is None:  # an import of it is known to fail
                return name
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is None:
            return name
    return None


def _json_dict(text: str) -> dict:
    """A JSON object from the command line (argparse type)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not valid JSON ({err}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object {{...}}, got {text!r}")
    return value


# ------------------------------------------------------------------------------ parsers
def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="the paper cell's two hazards (plating, electrolyte depletion) without a governor",
        description=__doc__.split("``demo`` ", 1)[1].split("``reproduce``", 1)[0].strip(),
        formatter_class=_Formatter,
    )
    p.add_argument(
        "--out", type=Path, default=Path("results"), help="directory for demo_hazards.png"
    )


def _add_reproduce(sub) -> None:
    from governors.paper import build_parser as reproduce_parser

    parent = reproduce_parser(add_help=False)
    sub.add_parser(
        "reproduce",
        parents=[parent],
        help="reproduce the paper's figures and tables side by side with its numbers",
        description=parent.description,
        formatter_class=_Formatter,
    )


def _add_train(sub, ids: Sequence[str]) -> None:
    from agents import hyperparams as H

    p = sub.add_parser(
        "train",
        help="train an SB3 charging agent, with or without a governor shield (rl extra)",
        description="Train a stable-baselines3 agent (python -m agents.train; see its module "
        "docstring). Writes DIR/model.zip, DIR/vecnormalize.pkl and DIR/config.json, plus "
        "monitor logs, evaluations, checkpoints and TensorBoard logs under DIR. Needs the rl "
        'extra: pip install "battery_env[rl]".',
        formatter_class=_Formatter,
    )
    p.add_argument("--config", type=Path, help="repeat the run recorded in this config.json")
    p.add_argument("--algo", choices=H.ALGOS, help="algorithm (required unless --config)")
    p.add_argument(
        "--env",
        default="battery_env/FastCharge-v0",
        choices=ids,
        metavar="ID",
        help="environment id, one of: " + ", ".join(ids),
    )
    p.add_argument(
        "--governor",
        choices=tuple(H.GOVERNOR_DEFAULTS),
        default="none",
        help="shield around the policy: none, the MRG or the LMRG",
    )
    p.add_argument("--timesteps", type=int, default=50_000, help="environment steps to train")
    p.add_argument("--seed", type=int, default=0, help="seed of the algorithm and the envs")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument(
        "--n-envs",
        type=int,
        default=None,
        help="parallel training envs (default: agents.hyperparams.N_ENVS, "
        + ", ".join(f"{a} {n}" for a, n in H.N_ENVS.items())
        + ")",
    )
    p.add_argument(
        "--env-kwargs",
        type=_json_dict,
        default=None,
        help="JSON object of gym.make arguments (default: agents.hyperparams.ENV_DEFAULTS)",
    )
    p.add_argument(
        "--governor-kwargs",
        type=_json_dict,
        default=None,
        help="JSON object of governor arguments (default: agents.hyperparams.GOVERNOR_DEFAULTS)",
    )
    p.add_argument(
        "--hyperparams",
        type=_json_dict,
        default=None,
        help="JSON object of overrides of agents.hyperparams.HYPERPARAMS[algo]",
    )
    p.add_argument(
        "--train-governor-kwargs",
        type=_json_dict,
        default=None,
        help="JSON object: the shield's arguments during training only (evaluation and the "
        "saved agent use --governor-kwargs)",
    )
    p.add_argument(
        "--observation",
        choices=H.OBSERVATIONS,
        default=None,
        help="observation mode, merged into the env kwargs ('sensors': only what a BMS "
        "measures, V, I, T through a noisy Sensor, and the target; no SOC)",
    )
    p.add_argument(
        "--sensor",
        type=_json_dict,
        default=None,
        help="JSON object of battery_env.Sensor arguments (default Sensor())",
    )
    p.add_argument(
        "--estimator",
        choices=tuple(H.ESTIMATOR_DEFAULTS),
        default="none",
        help="state estimator in the shield: output feedback, the governor acts on its "
        "estimate (needs --governor and a sensor)",
    )
    p.add_argument(
        "--estimator-kwargs", type=_json_dict, default=None, help="JSON object of its options"
    )
    p.add_argument(
        "--backoff",
        type=float,
        default=None,
        help="constraint back-off in estimated standard deviations (default: "
        + ", ".join(f"{k} {v:g}" for k, v in H.BACKOFF_DEFAULT.items())
        + ")",
    )
    p.add_argument("--smoke", action="store_true", help="tiny networks and batches (tests)")
    p.add_argument(
        "--preset",
        choices=tuple(H.PRESETS),
        default=None,
        help="a training recipe of agents.hyperparams.PRESETS ('fast': PPO + MRG on one native "
        "vector env, 10 min budget); explicit options win",
    )
    p.add_argument(
        "--eval-freq", type=int, default=5000, help="evaluate every N total steps (0: never)"
    )
    p.add_argument("--eval-episodes", type=int, default=3, help="episodes per evaluation")
    p.add_argument(
        "--checkpoint-freq", type=int, default=10_000, help="checkpoint every N steps (0: never)"
    )
    p.add_argument(
        "--time-budget-s", type=float, default=None, help="stop cleanly after this wall time [s]"
    )
    p.add_argument(
        "--wall-minutes",
        type=float,
        default=None,
        help="time budget in minutes (= --time-budget-s 60*M): stop training, save",
    )
    p.add_argument(
        "--stop-at-steps",
        type=int,
        default=None,
        help="stop at this step count as a time budget would (exact repeats)",
    )
    p.add_argument(
        "--vec",
        choices=("dummy", "subproc", "native"),
        default="dummy",
        help="SB3 VecEnv class; 'native': one native vector env of --n-envs cells, batched shield",
    )
    p.add_argument("--no-progress-bar", action="store_true", help="no SB3 progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard logs")
    p.add_argument("-v", "--verbose", type=int, default=0, help="SB3 verbosity (0, 1, 2)")


def _add_evaluate(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        help="compare agents and baselines on the same seeded starts (rl extra)",
        description="Compare charging policies (zoo agents, your runs, CC-CV, CC, governed "
        "maximum current) on the same seeded start states of battery_env/FastCharge-v0 "
        "(python -m agents.evaluate; see its module docstring). Writes comparison.md, "
        "comparison.csv, episodes.csv and figures into --out. Needs the rl extra: "
        'pip install "battery_env[rl]".',
        formatter_class=_Formatter,
    )
    p.add_argument(
        "--agents",
        nargs="*",
        default=None,
        help="zoo names or agents.train output directories (default: every zoo agent)",
    )
    p.add_argument("--episodes", type=int, default=20, help="episodes (start states) per policy")
    p.add_argument(
        "--seed", type=int, default=12345, help="episode k starts from reset(seed=SEED + k)"
    )
    p.add_argument("--out", type=Path, default=Path("results/agents"), help="output directory")
    p.add_argument("--no-baselines", action="store_true", help="only the agents given")
    p.add_argument(
        "--env-kwargs",
        type=json.loads,
        default=None,
        help="JSON dict of gym.make arguments for the baselines on top of the task defaults, "
        'e.g. \'{"params": "chen2020", "initial_soc": 0.1}\' (agents use their own config)',
    )
    p.add_argument(
        "--cccv-c-rates", type=float, nargs="*", default=[1.0, 2.0], help="CC-CV baselines"
    )
    p.add_argument(
        "--cc-c-rates", type=float, nargs="*", default=[1.0, 2.0, 3.0], help="CC baselines"
    )
    p.add_argument("--no-plots", action="store_true", help="no figures")
    p.add_argument(
        "--also-unshielded",
        action="store_true",
        help="also run every shielded agent without its shield",
    )
    p.add_argument(
        "--merge",
        action="store_true",
        help="add to the results already in --out (same --seed and --episodes); "
        "policies evaluated now replace their earlier rows",
    )
    from agents.evaluate import add_output_feedback_args

    add_output_feedback_args(p)


def _add_ray(sub) -> None:
    from agents.ray_recipes import build_sweep_parser, build_train_parser

    for name, make, text in (
        ("ray-train", build_train_parser, "train RLlib PPO/SAC on battery_env on Ray (ray extra)"),
        ("ray-sweep", build_sweep_parser, "Ray Tune sweeps writing one table (ray extra)"),
    ):
        parent = make(add_help=False)
        sub.add_parser(
            name,
            parents=[parent],
            help=text,
            description=parent.description,
            formatter_class=_Formatter,
        )


def build_parser() -> argparse.ArgumentParser:
    """The ``battery-env`` parser with its subcommands."""
    ap = argparse.ArgumentParser(
        prog="battery-env",
        description=DESCRIPTION,
        epilog="Without a command, runs 'demo'.",
        formatter_class=_Formatter,
    )
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND")
    _add_demo(sub)
    _add_reproduce(sub)
    _add_train(sub, env_ids())
    _add_evaluate(sub)
    _add_ray(sub)
    return ap


# ------------------------------------------------------------------------------ demo
def _pulses(model, ocv: float, i_pulse: float, duration: float = 120.0):
    from battery_env import ModelError

    state = model.initial_state(ocv=ocv)
    rows = [model.outputs(state).as_dict()]
    reason = "completed"
    for k in range(int(duration)):
        current = i_pulse if k % 20 < 10 else 0.0
        try:
            state, out = model.step(state, current, 1.0)
        except ModelError as err:
            reason = f"{type(err).__name__}: {err}"
            break
        rows.append(out.as_dict())
    return rows, reason


def demo(out_dir: Path) -> Path:
    """Run the two ungoverned pulse scenarios, print a table, plot them; return the plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from battery_env import DFN, constraints
    from governors.paper import figures as F

    model = DFN("paper")
    one_c = model.one_c
    limits = constraints.paper()
    eta_min = float(limits["eta_sr_min"].limit)
    ce_min = float(limits["ce_xL_min"].limit)
    cases = {
        "3C charge pulses from 3.88 V": _pulses(model, 3.88, -3 * one_c),
        "7C discharge pulses from 3.765 V": _pulses(model, 3.765, 7 * one_c),
    }
    print(f"Paper cell ({model}), no governor, 10 s on / 10 s off\n")
    print(
        "| scenario | simulated [s] | min eta_s(L-) [V] | first eta_s(L-) < 0 [s] "
        "| min c_e(0+) [mol/m^3] | end |"
    )
    print("|---|---:|---:|---:|---:|---|")
    for name, (rows, reason) in cases.items():
        eta = [r["eta_sr"] for r in rows]
        ce = [r["ce_xL"] for r in rows]
        first = next((r["time"] for r in rows if r["eta_sr"] < eta_min), None)
        print(
            f"| {name} | {rows[-1]['time']:.0f} | {min(eta):.4f} | "
            f"{'-' if first is None else f'{first:.0f}'} | {min(ce):.1f} | "
            f"{' '.join(reason.split())} |"
        )
    fig, axes = plt.subplots(5, 2, figsize=(11, 11), sharex="col", layout="constrained")
    series = [
        ("current", "$I$ [A/m$^2$] (+ discharge)", None, ""),
        ("voltage", "$V$ [V]", None, ""),
        ("temperature", "$T$ [°C]", None, ""),
        ("eta_sr", F.LABEL["eta_sr"], eta_min, F.limit_text("eta_sr", eta_min)),
        ("ce_xL", F.LABEL["ce_xL"], ce_min, F.limit_text("ce_xL", ce_min)),
    ]
    for col, (name, (rows, reason)) in enumerate(cases.items()):
        t = [r["time"] for r in rows]
        for ax, (key, label, limit, limit_text) in zip(axes[:, col], series, strict=True):
            y = [r[key] - 273.15 if key == "temperature" else r[key] for r in rows]
            ax.plot(t, y, color=F.COLORS["none"], lw=1.2)
            ax.set_ylabel(label)
            if limit is not None:
                F.limit_line(ax, limit, limit_text)
        if reason != "completed":
            axes[-1, col].annotate(
                "model stops here",
                (t[-1], rows[-1]["ce_xL"]),
                xytext=(-20, 45),
                textcoords="offset points",
                ha="right",
                fontsize=8,
                color="C3",
                arrowprops={"arrowstyle": "->", "color": "C3", "lw": 0.8},
            )
        axes[0, col].set_title(f"{name}, no governor", fontsize=10)
        axes[-1, col].set_xlabel("time [s]")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo_hazards.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"\nplot: {path}")
    return path


# ------------------------------------------------------------------------------ main
def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``battery-env`` (``[project.scripts]`` in pyproject.toml)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    args = ap.parse_args(argv)
    cmd = args.cmd or "demo"
    rest = argv[1:]  # the subcommand's own arguments (the top level has no options but -h)
    t0 = time.perf_counter()
    if cmd in ("train", "evaluate"):
        missing = _missing_rl_module()
        if missing is not None:
            ap.exit(1, RL_EXTRA_HINT.format(cmd=f"battery-env {cmd}", missing=missing))
        if cmd == "train":
            from agents.train import main as train_main

            train_main(rest)
        else:
            from agents.evaluate import main as evaluate_main

            evaluate_main(rest)
    elif cmd in ("ray-train", "ray-sweep"):
        if importlib.util.find_spec("ray") is None:
            from governors.paper.pool import RAY_EXTRA_HINT

            ap.exit(1, RAY_EXTRA_HINT.format(what=f"battery-env {cmd}", err="no module ray"))
        from agents import ray_recipes

        (ray_recipes.main_train if cmd == "ray-train" else ray_recipes.main_sweep)(args)
    elif cmd == "reproduce":
        from governors.paper import run_from_args

        run_from_args(args, prog="battery-env reproduce")
    else:
        demo(getattr(args, "out", Path("results")))
    print(f"done in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
