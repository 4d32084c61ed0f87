"""Vehicle speed schedules (1 Hz) shipped as package data.

The CSV files under ``battery_env/cycles/data/`` are the official US EPA dynamometer schedules
(UDDS, US06, LA92, SC03, HWFET, and FTP-75 derived from UDDS) and the UN GTR No. 15 WLTC
class 3b; see ``data/PROVENANCE.md`` for their sources, checks and licence status (public
domain / freely published regulatory data). Each file has the columns ``time_s,speed_mps``,
integer seconds from 0 in 1 s steps, speed in m/s; the road is flat.
"""

from __future__ import annotations

import functools
import io
from importlib import resources

import numpy as np

__all__ = ["available_cycles", "load_cycle", "repeat_cycle", "canonical_cycle_name", "CYCLE_LABELS"]

#: Canonical cycle names with their display labels, in the order of ``data/PROVENANCE.md``.
CYCLE_LABELS: dict[str, str] = {
    "udds": "UDDS",
    "us06": "US06",
    "la92": "LA92",
    "sc03": "SC03",
    "hwfet": "HWFET",
    "ftp75": "FTP75",
    "wltc3b": "WLTC3b",
}

#: Accepted aliases. "sc04" is the paper's name for SC03: no "SC04" schedule exists, and the
#: paper's measured "SC04x4" current is SC03 repeated four times (see data/PROVENANCE.md).
_ALIASES: dict[str, str] = {
    "sc04": "sc03",
    "la4": "udds",
    "ftp72": "udds",
    "wltc": "wltc3b",
    "wltc3": "wltc3b",
    "wltcclass3b": "wltc3b",
}


def available_cycles() -> tuple[str, ...]:
    """The canonical names of the shipped speed schedules.

    Returns
    -------
    tuple of str
        ``("udds", "us06", "la92", "sc03", "hwfet", "ftp75", "wltc3b")``. Names are
        case-insensitive everywhere; ``"sc04"`` is accepted as an alias of ``"sc03"``.
    """
    return tuple(CYCLE_LABELS)


def canonical_cycle_name(name: str, argname: str = "name") -> str:
    """Normalise a cycle name: lower case, without spaces, ``-`` and ``_``, aliases resolved.

    Parameters
    ----------
    name : str
        E.g. ``"US06"``, ``"wltc_3b"``, ``"FTP-75"``, ``"SC04"`` (-> ``"sc03"``).
    argname : str
        Argument name to put in the error message.

    Returns
    -------
    str
        One of :func:`available_cycles`.

    Raises
    ------
    ValueError
        If the name is not a known cycle; the message starts with ``argname``.
    """
    if not isinstance(name, str):
        raise ValueError(f"{argname}: drive-cycle name must be a string, got {name!r}")
    key = name.strip().lower().replace(" ", "").replace("-", "").replace("_", "")
    key = _ALIASES.get(key, key)
    if key not in CYCLE_LABELS:
        raise ValueError(
            f"{argname}: unknown drive cycle {name!r}; available: {', '.join(CYCLE_LABELS)} "
            "(case-insensitive; 'sc04' = 'sc03')"
        )
    return key


@functools.cache
def _read(name: str) -> tuple[np.ndarray, np.ndarray]:
    text = resources.files("battery_env.cycles").joinpath("data", f"{name}.csv").read_text()
    header, _, body = text.partition("\n")
    if header.strip().split(",") != ["time_s", "speed_mps"]:
        raise RuntimeError(f"{name}.csv: unexpected header {header!r}")
    data = np.loadtxt(io.StringIO(body), delimiter=",", dtype=float, ndmin=2)
    t, v = data[:, 0].copy(), data[:, 1].copy()
    if t[0] != 0.0 or not np.all(np.diff(t) == 1.0) or np.any(v < 0) or not np.all(np.isfinite(v)):
        raise RuntimeError(f"{name}.csv: not a 1 Hz schedule from t = 0 with finite speeds >= 0")
    t.setflags(write=False)
    v.setflags(write=False)
    return t, v


def load_cycle(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Load one speed schedule.

    Parameters
    ----------
    name : str
        ``"udds"``, ``"us06"``, ``"la92"``, ``"sc03"``, ``"hwfet"``, ``"ftp75"`` or
        ``"wltc3b"`` (case-insensitive). ``"sc04"``, the paper's name, is an alias of
        ``"sc03"``: no SC04 schedule exists and the paper's "SC04x4" data are SC03 x 4.

    Returns
    -------
    t_s : numpy.ndarray
        Time [s], ``0, 1, ..., T`` (T + 1 samples).
    speed_mps : numpy.ndarray
        Vehicle speed [m/s] at those times.

    Raises
    ------
    ValueError
        If ``name`` is not a known cycle (the message names ``name``).

    Examples
    --------
    >>> t, v = load_cycle("UDDS")
    >>> float(t[-1]), round(float(v.max()) / 0.44704, 1)  # s, mph
    (1369.0, 56.7)
    """
    t, v = _read(canonical_cycle_name(name, "name"))
    return t.copy(), v.copy()


def repeat_cycle(name: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A schedule repeated ``n`` times back to back, as the paper's concatenations.

    The first row (t = 0) of every repeat after the first is dropped, since it duplicates the
    last row of the previous repeat in time (every shipped schedule starts and ends at rest).
    A cycle of ``T + 1`` rows repeated ``n`` times has ``n * T + 1`` rows, e.g. US06x3 has
    1801 rows, t = 0..1800 s.

    Parameters
    ----------
    name : str
        Cycle name, as for :func:`load_cycle`.
    n : int
        Number of repeats, ``>= 1``.

    Returns
    -------
    t_s, speed_mps : numpy.ndarray
        Time [s] from 0 in 1 s steps, and speed [m/s].

    Raises
    ------
    ValueError
        If ``name`` is unknown or ``n`` is not an integer ``>= 1`` (the message names it).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: number of repeats must be an integer >= 1, got {n!r}")
    t, v = _read(canonical_cycle_name(name, "name"))
    n = int(n)
    speed = np.concatenate([v] + [v[1:]] * (n - 1))
    return np.arange(speed.size, dtype=float) * (t[1] - t[0]), speed
