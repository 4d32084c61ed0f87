"""Draw an episode's trajectory into an RGB array (matplotlib, Agg backend, no pyplot)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

WIDTH, HEIGHT, DPI = 640, 480, 80

#: The panels, top to bottom: (trajectory key, axis label, colour).
PANELS = (
    ("current", "I [C]", "tab:blue"),
    ("voltage", "V [V]", "tab:orange"),
    ("temperature", "T [\N{DEGREE SIGN}C]", "tab:red"),
    ("eta_sr", r"$\eta_s(L^-)$ [mV]", "tab:green"),
    ("margin", "min margin / s", "tab:purple"),
)


def render_trajectory(
    traj: Mapping[str, Sequence[float]],
    title: str = "",
    limits: Sequence[tuple[str, float, str]] = (),
) -> np.ndarray:
    """An RGB frame of a recorded trajectory.

    Parameters
    ----------
    traj : Mapping[str, Sequence[float]]
        ``time`` [s], ``current`` [C-rate], ``reference`` [C-rate, NaN where none],
        ``voltage`` [V], ``temperature`` [deg C], ``eta_sr`` [mV] (the side-reaction
        overpotential eta_s(L-)) and ``margin`` (smallest normalised constraint margin),
        one value per recorded time.
    title : str
        Figure title.
    limits : sequence of (str, float, str)
        Constraint lines ``(panel key, value in the panel's unit, label)``: drawn dashed
        and labelled in the right margin, off the data. The margin panel always has its
        zero line, labelled ``"limit"``.

    Returns
    -------
    numpy.ndarray
        ``uint8`` array of shape ``(480, 640, 3)``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(len(PANELS), 1, sharex=True)
    t = np.asarray(traj.get("time", ()), dtype=float) / 60.0
    lines = [*limits, ("margin", 0.0, "limit")]
    for ax, (key, label, color) in zip(axes, PANELS, strict=True):
        y = np.asarray(traj.get(key, ()), dtype=float)
        if key == "current":
            ref = np.asarray(traj.get("reference", ()), dtype=float)
            if ref.size == t.size and ref.size and not np.all(np.isnan(ref)):
                ax.plot(t, ref, color="0.6", lw=1.0, label="reference")
                ax.plot([], [], color=color, lw=1.2, label="applied")
                ax.legend(
                    loc="upper left",
                    bbox_to_anchor=(1.005, 1.0),
                    fontsize=6,
                    frameon=False,
                    borderaxespad=0.0,
                )
        if y.size == t.size and y.size:
            ax.plot(t, y, color=color, lw=1.2)
        for panel, value, text in lines:
            if panel != key or not math.isfinite(value):
                continue
            ax.axhline(value, color="k", lw=0.6, ls="--")
            ax.annotate(
                text,
                xy=(1.0, value),
                xycoords=("axes fraction", "data"),
                xytext=(4, 0),
                textcoords="offset points",
                va="center",
                ha="left",
                fontsize=6,
                annotation_clip=False,
            )
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("time [min]", fontsize=8)
    if t.size and math.isfinite(t[-1]) and t[-1] > 0:
        axes[-1].set_xlim(0.0, t[-1])
    if title:
        fig.suptitle(title, fontsize=9)
    # the right margin holds the constraint labels and the legend
    fig.tight_layout(rect=(0, 0, 0.83, 0.96 if title else 1.0), pad=0.4, h_pad=0.2)
    canvas.draw()
    frame = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return frame
