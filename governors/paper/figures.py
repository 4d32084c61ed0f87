"""The reproduction's figures (matplotlib, Agg backend, small PNGs at 100 dpi).

Every function takes the results it needs (dictionaries of :mod:`governors.paper.runs`) and
writes one PNG into ``out_dir``, returning its path. Time axes are in seconds for the 120 s
pulse scenarios and in minutes otherwise. One notation in every figure (and in ``battery-env
demo``, which uses :data:`LABEL` and :func:`limit_line`): the paper's locations ``L-`` (our
x = L_n, the negative electrode/separator interface; the plating overpotential is
eta_s(L-)), ``0+`` (our x = L, the positive current collector), ``0-`` (x = 0), ``L+``
(x = L_n + L_s); temperatures in deg C. Constraint lines are dotted red and labelled at the
right edge with their limit; legends sit outside the axes, above them, never on the data.

Matplotlib is imported on first use (nothing else in :mod:`governors` needs it).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "COLORS",
    "LABEL",
    "legend_above",
    "limit_line",
    "fig_benefits",
    "fig_charge",
    "fig_drive_traces",
    "fig_histograms",
    "fig_limits",
    "fig_lmrg",
    "fig_power",
    "fig_pulses",
    "fig_temperature_voltage",
]

DPI = 100
COLORS = {
    "none": "0.55",
    "mrg": "C0",
    "lmrg": "C1",
    "lmrg_paper": "C3",
    "vo": "C2",
    "cccv": "k",
    "ref": "k",
}
LABELS = {
    "none": "no governor",
    "mrg": "MRG",
    "lmrg": "LMRG",
    "lmrg_paper": "LMRG, paper form (end of horizon, no drift)",
    "vo": "VO 2.8-3.9 V",
    "cccv": "CC-CV 4.2 V",
}
#: Axis labels of the outputs, in the paper's notation.
LABEL = {
    "eta_sr": r"$\eta_s(L^-)$ [V]",
    "ce_xL": r"$c_e(0^+)$ [mol/m$^3$]",
    "ce_x0": r"$c_e(0^-)$ [mol/m$^3$]",
    "voltage": "$V$ [V]",
    "temperature": "$T$ [°C]",
    "soc": "SOC [%]",
}
#: Short symbols of the outputs, for legends and constraint labels.
SYMBOL = {
    "eta_sr": r"$\eta_s(L^-)$",
    "ce_xL": r"$c_e(0^+)$",
    "ce_x0": r"$c_e(0^-)$",
    "ce": r"$c_e$",
    "voltage": "$V$",
    "theta_n": r"$\theta_n$",
    "theta_p": r"$\theta_p$",
}
PULSE_SIGNAL = {  # scenario -> (output, its limit in the paper's pulse set)
    "plating": ("eta_sr", 0.0),
    "depletion": ("ce_xL", 150.0),
}
_UNIT = {"eta_sr": " V", "ce_xL": "", "ce_x0": "", "ce": "", "voltage": " V"}


def limit_text(output: str, value: float, upper: bool = False) -> str:
    """``"$\\eta_s(L^-)$ >= 0 V"``-style label of a constraint line."""
    return f"{SYMBOL.get(output, output)} {'≤' if upper else '≥'} {value:g}{_UNIT.get(output, '')}"


def limit_line(ax, value: float, text: str, upper: bool | None = None, color: str = "r") -> None:
    """A dotted constraint line at ``value``, labelled ``text`` just outside the right edge
    (above the line for an upper bound, below it for a lower bound, centred if ``None``)."""
    ax.axhline(value, color=color, ls=":", lw=0.9)
    va = "center" if upper is None else ("bottom" if upper else "top")
    ax.annotate(
        text,
        xy=(1.0, value),
        xycoords=("axes fraction", "data"),
        xytext=(3, 0),
        textcoords="offset points",
        ha="left",
        va=va,
        fontsize=7,
        color=color,
        annotation_clip=False,
    )


def legend_above(ax, ncol: int = 4, **kw):
    """A frameless legend in one row above ``ax`` (off the data)."""
    return ax.legend(
        loc="lower left",
        bbox_to_anchor=(0.0, 1.0),
        ncol=ncol,
        frameon=False,
        fontsize=kw.pop("fontsize", 7),
        borderaxespad=0.2,
        handlelength=1.6,
        **kw,
    )


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _subplots(*args, **kw):
    """``plt.subplots`` with the constrained layout (room for the outside legends and labels)."""
    return _plt().subplots(*args, layout="constrained", **kw)


def _save(fig, path: Path) -> Path:
    """Save as a small PNG: rendered at :data:`DPI`, reduced to a 256-colour palette (line
    plots need no more; about 3x smaller files, so the committed figures stay small)."""
    import io

    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=DPI, format="png")
    _plt().close(fig)
    buf.seek(0)
    with Image.open(buf) as im:
        im.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(
            path, format="PNG", optimize=True
        )
    return path


def _steps(ax, res: Mapping[str, Any], key: str, scale: float = 1.0, **kw) -> None:
    """A per-step array (held over each 1 s step) as a staircase."""
    y = np.asarray(res[key], dtype=float) * scale
    if not y.size:
        return
    t = np.asarray(res["time"], dtype=float)[: y.size + 1]
    ax.stairs(y, t, baseline=None, **kw)


def fig_pulses(
    runs: Mapping[str, Mapping[str, Any]], scenario: str, title: str, path: Path
) -> Path:
    """Figs. 2-3: current, reference and the hazard signal, with and without the MRG."""
    key, limit = PULSE_SIGNAL[scenario]
    fig, (a1, a2) = _subplots(2, 1, figsize=(7.8, 5.4), sharex=True)
    mrg, none = runs["mrg"], runs["none"]
    _steps(a1, mrg, "i_ref", color=COLORS["ref"], ls="--", lw=1.0, label=r"reference $I^r$")
    _steps(a1, mrg, "current", color=COLORS["mrg"], lw=1.4, label="applied $I$, with MRG")
    a1.set_ylabel("current [A/m$^2$]")
    legend_above(a1)
    a2.plot(none["time"], none["outputs"][key], color=COLORS["none"], lw=1.2, label="no governor")
    if none.get("error"):
        from .metrics import failure_time

        a2.plot(
            none["time"][-1],
            none["outputs"][key][-1],
            "x",
            color="C3",
            ms=8,
            label=f"model fails, t = {failure_time(none):.1f} s",
        )
    a2.plot(mrg["time"], mrg["outputs"][key], color=COLORS["mrg"], lw=1.4, label="with MRG")
    limit_line(a2, limit, limit_text(key, limit))
    a2.set_ylabel(LABEL[key])
    a2.set_xlabel("time [s]")
    legend_above(a2)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def fig_lmrg(runs: Mapping[str, Mapping[str, Any]], scenario: str, title: str, path: Path) -> Path:
    """Figs. 6-7: MRG vs LMRG (and the LMRG in the paper's form) on a pulse scenario."""
    key, limit = PULSE_SIGNAL[scenario]
    fig, (a1, a2) = _subplots(2, 1, figsize=(7.8, 5.6), sharex=True)
    _steps(a1, runs["mrg"], "i_ref", color=COLORS["ref"], ls="--", lw=1.0, label=r"$I^r$")
    for g in ("mrg", "lmrg", "lmrg_paper"):
        if g in runs:
            _steps(a1, runs[g], "current", color=COLORS[g], lw=1.2, label=LABELS[g])
            a2.plot(runs[g]["time"], runs[g]["outputs"][key], color=COLORS[g], lw=1.2)
    limit_line(a2, limit, limit_text(key, limit))
    a1.set_ylabel("current [A/m$^2$]")
    legend_above(a1, ncol=2)
    a2.set_ylabel(LABEL[key])
    a2.set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def fig_charge(
    cccv: Mapping[str, Any], mrg: Mapping[str, Any], t95: Mapping[str, float | None], path: Path
) -> Path:
    """Fig. 5: CC-CV at 4.2 V vs the MRG on plating, 1C charge from 60 % SOC."""
    fig, axes = _subplots(4, 1, figsize=(7.8, 8.2), sharex=True)
    for name, res in (("cccv", cccv), ("mrg", mrg)):
        t = res["time"] / 60.0
        c = COLORS[name]
        lab = LABELS[name] if name == "cccv" else r"MRG on $\eta_s(L^-) \geq 0$"
        axes[0].stairs(
            -res["current"], t[: res["current"].size + 1], baseline=None, color=c, lw=1.3, label=lab
        )
        axes[1].plot(t, res["outputs"]["voltage"], color=c, lw=1.3)
        axes[2].plot(t, res["outputs"]["eta_sr"], color=c, lw=1.3)
        axes[3].plot(t, 100.0 * res["outputs"]["soc"], color=c, lw=1.3)
        if t95.get(name) is not None:
            axes[3].axvline(t95[name], color=c, ls=":", lw=1.0)
            axes[3].annotate(
                f"95 % at {t95[name]:.1f} min",
                (t95[name], 95.0),
                xytext=(4, -14),
                textcoords="offset points",
                fontsize=8,
                color=c,
            )
    limit_line(axes[1], 4.2, "CC-CV limit 4.2 V", upper=True)
    limit_line(axes[2], 0.0, limit_text("eta_sr", 0.0), upper=False)
    axes[3].axhline(95.0, color="0.5", ls=":", lw=1.0)
    axes[0].set_ylabel("charge current [A/m$^2$]")
    axes[1].set_ylabel(LABEL["voltage"])
    axes[2].set_ylabel(LABEL["eta_sr"])
    axes[3].set_ylabel(LABEL["soc"])
    axes[3].set_xlabel("time [min]")
    legend_above(axes[0], ncol=2, fontsize=8)
    fig.suptitle(
        "Fig. 5: 1C (67 A/m$^2$) charge from 60 % SOC: CC-CV at 4.2 V vs MRG "
        r"on $\eta_s(L^-) \geq 0$",
        fontsize=10,
    )
    return _save(fig, path)


_THETA = (
    ("theta_n_x0", r"$\theta_n(0^-)$"),
    ("theta_n_xLn", r"$\theta_n(L^-)$"),
    ("theta_p_xLnLs", r"$\theta_p(L^+)$"),
    ("theta_p_xL", r"$\theta_p(0^+)$"),
)


def _paper_limits() -> dict[str, tuple[float, float]]:
    """(lower, upper) limit of each output family in :func:`battery_env.constraints.paper`."""
    from battery_env import constraints

    cs = constraints.paper()
    out: dict[str, list[float]] = {}
    for c in cs:
        fam = "theta_n" if c.output.startswith("theta_n") else c.output
        fam = "theta_p" if c.output.startswith("theta_p") else fam
        fam = "ce" if c.output.startswith("ce_") else fam
        lo_hi = out.setdefault(fam, [np.nan, np.nan])
        lo_hi[0 if c.sign > 0 else 1] = float(c.limit)
    return {k: (v[0], v[1]) for k, v in out.items()}


def fig_drive_traces(
    res: Mapping[str, Any], title: str, path: Path, with_beta: bool = False
) -> Path:
    """Figs. 8-9: a drive-cycle run: left I^r, I, V, SOC, T; right (beta,) eta_s, c_e, theta."""
    lim = _paper_limits()
    n_right = 4 if with_beta else 3
    fig, axes = _subplots(4, 2, figsize=(12, 8.6), sharex=True)
    t = res["time"] / 60.0
    o = res["outputs"]
    left, right = axes[:, 0], axes[:, 1]
    left[0].stairs(
        res["i_ref"],
        t[: res["i_ref"].size + 1],
        baseline=None,
        color="k",
        lw=0.7,
        label=r"reference $I^r$",
    )
    left[0].stairs(
        res["current"],
        t[: res["current"].size + 1],
        baseline=None,
        color="C0",
        lw=0.7,
        label="applied $I$",
    )
    left[0].set_ylabel("current [A/m$^2$]")
    legend_above(left[0])
    left[1].plot(t, o["voltage"], lw=0.7)
    limit_line(left[1], 3.9, "VO 3.9 V", upper=True)
    limit_line(left[1], 2.8, "VO 2.8 V", upper=False)
    left[1].set_ylabel(LABEL["voltage"])
    left[2].plot(t, 100 * o["soc"], lw=0.9)
    left[2].set_ylabel(LABEL["soc"])
    left[3].plot(t, o["temperature"] - 273.15, lw=0.9)
    left[3].set_ylabel(LABEL["temperature"])
    left[3].set_xlabel("time [min]")
    r = 0
    if with_beta:
        right[0].stairs(res["beta"], t[: res["beta"].size + 1], baseline=None, lw=0.7)
        right[0].set_ylabel(r"$\beta$")
        r = 1
    right[r].plot(t, o["eta_sr"], lw=0.7)
    limit_line(right[r], 0.0, limit_text("eta_sr", 0.0), upper=False)
    right[r].set_ylabel(LABEL["eta_sr"])
    right[r + 1].plot(t, o["ce_xL"], lw=0.7, label=SYMBOL["ce_xL"])
    right[r + 1].plot(t, o["ce_x0"], lw=0.7, label=SYMBOL["ce_x0"])
    limit_line(right[r + 1], lim["ce"][0], limit_text("ce", lim["ce"][0]), upper=False)
    right[r + 1].set_ylabel("$c_e$ [mol/m$^3$]")
    legend_above(right[r + 1])
    ax = right[r + 2]
    for key, lab in _THETA:
        ax.plot(t, o[key], lw=0.7, label=lab)
    for fam in ("theta_n", "theta_p"):
        lo, hi = lim[fam]
        limit_line(ax, lo, limit_text(fam, lo), upper=False)
        limit_line(ax, hi, limit_text(fam, hi, upper=True), upper=True)
    ax.set_ylabel(r"surface stoichiometry $\theta$")
    legend_above(ax)
    for a in right[n_right:]:
        a.set_visible(False)
    right[n_right - 1].set_xlabel("time [min]")
    right[n_right - 1].xaxis.set_tick_params(labelbottom=True)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def _per_scale(runs: Mapping[float, Mapping[str, Mapping[str, Any]]]):
    ks = sorted(runs)
    fig, axes = _subplots(1, len(ks), figsize=(4.2 * len(ks) + 0.6, 3.9), squeeze=False)
    return fig, ks, axes[0]


def fig_temperature_voltage(
    runs: Mapping[float, Mapping[str, Mapping[str, Any]]], path: Path
) -> Path:
    """Fig. 10: temperature vs voltage operating points, MRG vs VO, per current scale."""
    fig, ks, axes = _per_scale(runs)
    for ax, k in zip(axes, ks, strict=True):
        for g in ("vo", "mrg"):
            o = runs[k][g]["outputs"]
            ax.scatter(
                o["voltage"],
                o["temperature"] - 273.15,
                s=2,
                alpha=0.4,
                color=COLORS[g],
                label=LABELS[g],
                rasterized=True,
            )
        ax.axvline(3.9, color="r", ls=":", lw=0.9)
        ax.annotate(
            "VO 3.9 V",
            xy=(3.9, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(0, 2),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
            color="r",
            annotation_clip=False,
        )
        ax.set_title(f"US06x3 {k:.1f}I", fontsize=10, pad=12)
        ax.set_xlabel(LABEL["voltage"])
    axes[0].set_ylabel(LABEL["temperature"])
    fig.legend(
        *axes[0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=2,
        fontsize=8,
        markerscale=4,
        frameon=False,
    )
    fig.suptitle("Fig. 10: temperature vs voltage operating points", fontsize=10)
    return _save(fig, path)


def fig_power(runs: Mapping[float, Mapping[str, Mapping[str, Any]]], path: Path) -> Path:
    """Fig. 11: power responses, MRG vs VO, per current scale."""
    ks = sorted(runs)
    fig, axes = _subplots(len(ks), 1, figsize=(9, 2.3 * len(ks) + 0.9), sharex=True, squeeze=False)
    for ax, k in zip(axes[:, 0], ks, strict=True):
        for g in ("vo", "mrg"):
            res = runs[k][g]
            ax.plot(
                res["time"] / 60.0,
                res["outputs"]["power"],
                lw=0.6,
                color=COLORS[g],
                label=LABELS[g],
            )
        ax.set_ylabel(f"{k:.1f}I: P [W/m$^2$]")
    legend_above(axes[0, 0], fontsize=8)
    axes[-1, 0].set_xlabel("time [min]")
    fig.suptitle("Fig. 11: US06x3 power (+ discharge, - charge)", fontsize=10)
    return _save(fig, path)


def fig_histograms(runs: Mapping[float, Mapping[str, Mapping[str, Any]]], path: Path) -> Path:
    """Fig. 12: power histograms, MRG vs VO, per current scale."""
    fig, ks, axes = _per_scale(runs)
    allp = np.concatenate([runs[k][g]["outputs"]["power"] for k in ks for g in ("vo", "mrg")])
    bins = np.linspace(np.floor(allp.min() / 50) * 50, np.ceil(allp.max() / 50) * 50, 61)
    for ax, k in zip(axes, ks, strict=True):
        for g in ("vo", "mrg"):
            ax.hist(
                runs[k][g]["outputs"]["power"][1:],
                bins=bins,
                histtype="step",
                lw=1.2,
                color=COLORS[g],
                label=LABELS[g],
            )
        ax.set_yscale("log")
        ax.set_title(f"US06x3 {k:.1f}I", fontsize=10)
        ax.set_xlabel("power [W/m$^2$]")
    axes[0].set_ylabel("seconds")
    fig.legend(
        *axes[0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=2,
        fontsize=8,
        frameon=False,
    )
    fig.suptitle("Fig. 12: distribution of cell power (1 s samples)", fontsize=10)
    return _save(fig, path)


def fig_limits(res: Mapping[str, Any], title: str, path: Path) -> Path:
    """Remark 2: LMRG current limits (eq. 38) and power capacity (eq. 39) along a cycle."""
    fig, (a1, a2) = _subplots(2, 1, figsize=(9, 6.0), sharex=True)
    t = res["lmrg_time"] / 60.0
    tc = res["time"] / 60.0
    probe = abs(res["probe"])

    def clip(y, bound: float = 1.2 * probe):
        """Infinite limits (nothing binds in the linear model) drawn at the frame edge."""
        return np.clip(np.asarray(y, dtype=float), -bound, bound)

    a1.plot(
        t, clip(res["lmrg_discharge_limit"]), color="C0", lw=0.8, label="LMRG max discharge current"
    )
    a1.plot(t, clip(res["lmrg_charge_limit"]), color="C3", lw=0.8, label="LMRG max charge current")
    tn = res["mrg_time"] / 60.0
    a1.plot(
        tn,
        res["mrg_discharge_limit"],
        "o",
        ms=2.5,
        color="C0",
        mfc="none",
        label=f"MRG-simulated limit (probe {probe / 67.0:.0f}C)",
    )
    a1.plot(tn, res["mrg_charge_limit"], "o", ms=2.5, color="C3", mfc="none")
    a1.plot(tc, res["current"], color="0.4", lw=0.5, label="applied current (MRG)")
    a1.set_ylabel("current [A/m$^2$]")
    legend_above(a1, ncol=2)
    a2.plot(
        t,
        clip(res["lmrg_discharge_power"], 5.0 * probe),
        color="C0",
        lw=0.8,
        label="discharge power capacity",
    )
    a2.plot(
        t,
        clip(res["lmrg_charge_power"], 5.0 * probe),
        color="C3",
        lw=0.8,
        label="charge power capacity",
    )
    a2.plot(tc, res["power"], color="0.4", lw=0.5, label="power (MRG)")
    a2.set_ylabel("power [W/m$^2$]")
    a2.set_xlabel("time [min]")
    legend_above(a2, ncol=3)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def fig_benefits(
    ours: Mapping[tuple[str, float], Mapping[str, float]],
    paper: Mapping[tuple[str, float], Mapping[str, float]],
    scales: list[float],
    cycles: list[str],
    path: Path,
) -> Path:
    """Tables II-III as bars: the paper's benefits beside ours, one row per scale run, one
    group of bars per cycle run (cycles and scales not run are left out, not drawn empty)."""
    fig, axes = _subplots(
        len(scales),
        3,
        figsize=(max(9.5, 2.0 * len(cycles)), 2.9 * len(scales) + 0.6),
        squeeze=False,
    )
    x = np.arange(len(cycles))
    for row, k in zip(axes, scales, strict=True):
        for ax, metric, name in zip(
            row,
            ("discharge", "charge", "energy"),
            ("mean discharge power", "mean charge power", "net energy"),
            strict=True,
        ):
            p = [paper.get((c, k), {}).get(metric, np.nan) for c in cycles]
            o = [ours.get((c, k), {}).get(metric, np.nan) for c in cycles]
            ax.bar(x - 0.2, p, 0.4, color="0.6", label="paper")
            ax.bar(x + 0.2, o, 0.4, color="C0", label="ours")
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_xticks(x, cycles, rotation=30 if len(cycles) > 2 else 0, fontsize=8)
            ax.set_xlim(-0.7, len(cycles) - 0.3)
            ax.set_title(f"{name}, {k:.1f}I", fontsize=9)
            ax.set_ylabel("benefit, MRG vs VO [%]", fontsize=8)
    fig.suptitle("Tables II-III: benefits of the MRG over voltage-only", fontsize=10)
    fig.legend(
        *axes[0, 0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=2,
        fontsize=8,
        frameon=False,
    )
    return _save(fig, path)
