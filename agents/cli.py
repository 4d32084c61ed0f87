"""The ``battery-env`` command line: ``battery-env demo``, ``battery-env train ...`` (the
arguments of ``python -m agents.train``), ``battery-env evaluate ...`` (``python -m
agents.evaluate``) and ``battery-env reproduce [--quick] [--out DIR] [--jobs N]`` (the paper
reproduction, :mod:`governors.paper`, as ``scripts/reproduce_paper.py``).

``demo`` runs the paper's two motivating scenarios on the paper cell without a governor
(10 s / 10 s 3C charge pulses from OCV 3.88 V and 7C discharge pulses from OCV 3.765 V),
prints a table and writes a plot of current, voltage, temperature, the plating overpotential
and the electrolyte concentration at the positive collector.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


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


def demo(out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from battery_env import DFN

    model = DFN("paper")
    one_c = model.one_c
    cases = {
        "3C charge pulses from 3.88 V": _pulses(model, 3.88, -3 * one_c),
        "7C discharge pulses from 3.765 V": _pulses(model, 3.765, 7 * one_c),
    }
    print(f"Paper cell ({model}), no governor, 10 s on / 10 s off\n")
    print(
        "| scenario | simulated [s] | min eta_sr [V] | first eta_sr < 0 [s] "
        "| min c_e(L) [mol/m^3] | end |"
    )
    print("|---|---:|---:|---:|---:|---|")
    for name, (rows, reason) in cases.items():
        eta = [r["eta_sr"] for r in rows]
        ce = [r["ce_xL"] for r in rows]
        first = next((r["time"] for r in rows if r["eta_sr"] < 0), None)
        print(
            f"| {name} | {rows[-1]['time']:.0f} | {min(eta):.4f} | "
            f"{'-' if first is None else f'{first:.0f}'} | {min(ce):.1f} | {reason[:60]} |"
        )
    fig, axes = plt.subplots(5, 2, figsize=(11, 11), sharex="col")
    for col, (name, (rows, _)) in enumerate(cases.items()):
        t = [r["time"] for r in rows]
        series = [
            ("current", "I [A/m$^2$]"),
            ("voltage", "V [V]"),
            ("temperature", "T [K]"),
            ("eta_sr", r"$\eta_{sr}(L_n)$ [V]"),
            ("ce_xL", "$c_e(L)$ [mol/m$^3$]"),
        ]
        for ax, (key, label) in zip(axes[:, col], series, strict=False):
            ax.plot(t, [r[key] for r in rows])
            ax.set_ylabel(label)
            if key == "eta_sr":
                ax.axhline(0.0, color="r", lw=0.8, ls="--")
            if key == "ce_xL":
                ax.axhline(150.0, color="r", lw=0.8, ls="--")
        axes[0, col].set_title(name)
        axes[-1, col].set_xlabel("time [s]")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo_hazards.png"
    fig.savefig(path, dpi=110)
    print(f"\nplot: {path}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="battery-env", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd")
    d = sub.add_parser("demo", help="the paper's two hazards without a governor")
    d.add_argument("--out", type=Path, default=Path("results"))
    for name, text in (
        ("train", "train an RL agent (python -m agents.train --help)"),
        ("evaluate", "compare policies (python -m agents.evaluate --help)"),
        ("reproduce", "reproduce the paper's figures and tables (battery-env reproduce --help)"),
    ):
        sub.add_parser(name, help=text, add_help=False)
    args, rest = ap.parse_known_args(argv)
    if rest and args.cmd not in ("train", "evaluate", "reproduce"):
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    t0 = time.perf_counter()
    if args.cmd == "reproduce":
        from governors.paper import main as reproduce_main

        reproduce_main(rest, prog="battery-env reproduce")
    elif args.cmd == "train":
        from .train import main as train_main

        train_main(rest)
    elif args.cmd == "evaluate":
        from .evaluate import main as evaluate_main

        evaluate_main(rest)
    elif args.cmd in (None, "demo"):
        demo(getattr(args, "out", Path("results")))
    print(f"done in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
