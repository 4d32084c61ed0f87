"""Cell current profiles built from drive cycles, and the paper's six scaled profiles.

Pipeline: speed schedule (1 Hz, :mod:`.schedules`) -> :class:`~.vehicle.VehicleModel` ->
battery C-rate per 1 s interval -> current density ``C-rate * one_c`` [A/m^2] -> scaling.

Scalings (``build_profile(..., scale=...)``), each finally multiplied by ``k``:

``"paper"``
    The whole concatenated profile is rescaled so that its net discharge
    ``integral(I dt) / 3600`` equals ``k * net_discharge_Ah_m2``, by default
    ``k * 0.4 * 35 = 14 k`` A h/m^2. This is the scaling of the authors' scripts
    (``I_model = k * I_data * (0.4 * 35 Ah/m^2) / (integral(I_data dt) / 3600)``, with
    k = 1.0, 1.2, 1.4 for the paper's 1.0I, 1.2I, 1.4I). The 35 A/m^2 there is a left-over
    LiFePO4 "1C" although the scripts load the LiCoO2 cell whose 1C is 67 A/m^2; we keep 35 to
    reproduce the scripts (whether the published runs used 35 or 67 is not known; pass
    ``net_discharge_Ah_m2=0.4 * 67`` to try the other reading). The result does not depend on
    ``one_c``.
``"peak"``
    Rescaled so that ``max |I| = k * peak_c_rate * one_c``.
``"none"``
    The vehicle model's C-rate as is: ``I = k * c_rate * one_c``.

A profile holds one current per 1 s interval ``[t_k, t_k + 1)`` (zero-order hold), positive =
discharge, so its net discharge is exactly ``sum(I) * dt / 3600``.

The paper's measured profiles are not public; :func:`paper_profiles` builds them from the
public schedules (see ``data/PROVENANCE.md``): US06x3, UDDSx2, SC03x4 (the paper's "SC04x4"),
LA92x2, and HWFETx2 and WLTC class 3b as stand-ins for the unpublished DC1 and DC2.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Literal

import numpy as np

from .schedules import CYCLE_LABELS, canonical_cycle_name, repeat_cycle
from .vehicle import VehicleModel

__all__ = [
    "PAPER_K",
    "PAPER_NET_DISCHARGE_AH_M2",
    "PAPER_SCALING_ONE_C_A_M2",
    "CurrentProfile",
    "ProfileStats",
    "build_profile",
    "paper_profiles",
    "profile_stats",
    "profile_table",
]

#: The "1C" [A/m^2] in the authors' drive-cycle scaling: a left-over LiFePO4 value.
PAPER_SCALING_ONE_C_A_M2: float = 35.0
#: Net discharge [A h/m^2] of a paper profile at k = 1: 0.4 * 35.
PAPER_NET_DISCHARGE_AH_M2: float = 0.4 * PAPER_SCALING_ONE_C_A_M2
#: The paper's current multipliers (1.0I, 1.2I, 1.4I).
PAPER_K: tuple[float, ...] = (1.0, 1.2, 1.4)

#: The paper's six profiles: paper name -> (cycle, repeats, label).
_PAPER_SET: dict[str, tuple[str, int, str]] = {
    "US06x3": ("us06", 3, "US06x3"),
    "UDDSx2": ("udds", 2, "UDDSx2"),
    "SC04x4": ("sc03", 4, "SC03x4 (paper: SC04x4)"),
    "LA92x2": ("la92", 2, "LA92x2"),
    "DC1": ("hwfet", 2, "HWFETx2 (stand-in for DC1)"),
    "DC2": ("wltc3b", 1, "WLTC3b (stand-in for DC2)"),
}

Scale = Literal["paper", "peak", "none"]


def _positive(value, argname: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{argname}: must be a real number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{argname}: must be finite and > 0, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True, eq=False)
class CurrentProfile:
    """A current-density profile on a uniform grid, one value per interval.

    Attributes
    ----------
    name : str
        Label for tables and figures, e.g. ``"US06x3"`` or ``"HWFETx2 (stand-in for DC1)"``.
    t_s : numpy.ndarray, shape (N,)
        Start time [s] of each interval: ``0, dt, ..., (N - 1) dt``.
    current_A_m2 : numpy.ndarray, shape (N,)
        Current density [A/m^2] over ``[t_s[k], t_s[k] + dt)``, positive = discharge.
    speed_mps : numpy.ndarray, shape (N,)
        Mean vehicle speed [m/s] over each interval (0 during appended rest).
    one_c : float
        The cell's 1C [A/m^2] the profile was built with.
    cycle : str
        Canonical name of the speed schedule (e.g. ``"sc03"``).
    repeats : int
        Number of back-to-back repeats of the schedule.
    scale : {"paper", "peak", "none"}
        The scaling used (see the module notes).
    k : float
        Current multiplier applied after scaling.
    scale_factor : float
        Overall factor from the vehicle model's ``c_rate * one_c`` to ``current_A_m2``
        (``k`` included).
    rest_s : int
        Seconds of zero current appended after the cycles.
    dt_s : float
        Interval length [s] (1.0).

    Arrays are read-only.
    """

    name: str
    t_s: np.ndarray
    current_A_m2: np.ndarray
    speed_mps: np.ndarray
    one_c: float
    cycle: str
    repeats: int
    scale: str
    k: float
    scale_factor: float
    rest_s: int = 0
    dt_s: float = 1.0

    def __post_init__(self) -> None:
        for field in ("t_s", "current_A_m2", "speed_mps"):
            arr = np.array(getattr(self, field), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, field, arr)
        n = self.t_s.size
        if self.current_A_m2.shape != (n,) or self.speed_mps.shape != (n,):
            raise ValueError("current_A_m2: t_s, current_A_m2 and speed_mps need one shape (N,)")

    def __len__(self) -> int:
        return self.t_s.size

    @property
    def duration_s(self) -> float:
        """Total duration [s], ``N * dt``."""
        return self.t_s.size * self.dt_s

    @property
    def c_rate(self) -> np.ndarray:
        """Current as C-rate, ``current_A_m2 / one_c`` [1/h]."""
        return self.current_A_m2 / self.one_c

    @property
    def net_discharge_Ah_m2(self) -> float:
        """Net charge drawn [A h/m^2], ``sum(I) * dt / 3600`` (negative for net charging)."""
        return float(np.sum(self.current_A_m2) * self.dt_s / 3600.0)

    @property
    def distance_km(self) -> float:
        """Distance driven [km] (equal to the trapezoidal integral of the schedule)."""
        return float(np.sum(self.speed_mps) * self.dt_s / 1000.0)

    def current_at(self, t_s) -> np.ndarray | float:
        """The current [A/m^2] applied at time(s) ``t_s``, zero-order hold; 0 after the end.

        Parameters
        ----------
        t_s : float or array_like
            Time [s] from the start of the profile, ``>= 0``.

        Returns
        -------
        float or numpy.ndarray
            ``current_A_m2[floor(t / dt)]``, or 0.0 for ``t >= duration_s`` (the cell rests).
        """
        t = np.asarray(t_s, dtype=float)
        if np.any(~np.isfinite(t)) or np.any(t < 0):
            raise ValueError(f"t_s: must be finite and >= 0, got {t_s!r}")
        idx = np.floor(t / self.dt_s).astype(np.intp)
        inside = idx < self.t_s.size
        out = np.where(inside, self.current_A_m2[np.minimum(idx, self.t_s.size - 1)], 0.0)
        return float(out) if out.ndim == 0 else out


def build_profile(
    cycle: str,
    repeats: int = 1,
    *,
    one_c: float,
    scale: Scale = "paper",
    k: float = 1.0,
    net_discharge_Ah_m2: float | None = None,
    peak_c_rate: float | None = None,
    vehicle: VehicleModel | None = None,
    rest_s: int = 0,
    name: str | None = None,
) -> CurrentProfile:
    """Build a cell current-density profile from a drive cycle.

    Parameters
    ----------
    cycle : str
        Schedule name (see :func:`~battery_env.cycles.available_cycles`; case-insensitive,
        ``"sc04"`` = ``"sc03"``).
    repeats : int, default 1
        Back-to-back repeats (the duplicated t = 0 row of each repeat is dropped).
    one_c : float
        The cell's 1C current density [A/m^2] (paper set: 67; marquis2019: 24).
    scale : {"paper", "peak", "none"}, default "paper"
        How to scale the vehicle-model current (see the module notes).
    k : float, default 1.0
        Multiplier applied after scaling: the paper's 1.0I/1.2I/1.4I.
    net_discharge_Ah_m2 : float, optional
        ``scale="paper"`` only: net discharge at ``k = 1`` [A h/m^2], default
        ``0.4 * 35 = 14``.
    peak_c_rate : float
        ``scale="peak"`` only (required there): ``max |I| / one_c`` at ``k = 1``.
    vehicle : VehicleModel, optional
        Road-load model; default ``VehicleModel()``.
    rest_s : int, default 0
        Seconds of zero current appended at the end.
    name : str, optional
        Label; default e.g. ``"US06x3"`` (``"US06"`` for one repeat).

    Returns
    -------
    CurrentProfile
        On a 1 s grid, ``repeats * T + rest_s`` intervals.

    Raises
    ------
    ValueError
        For an unknown ``cycle``, a non-positive ``one_c``, ``k``, ``repeats``,
        ``net_discharge_Ah_m2`` or ``peak_c_rate``, an unknown ``scale``, an option that does
        not belong to the chosen ``scale``, or a profile with no net discharge to scale
        (``scale="paper"``); the message names the argument.

    Examples
    --------
    >>> p = build_profile("us06", 3, one_c=67.0, k=1.4)
    >>> len(p), round(p.net_discharge_Ah_m2, 9)
    (1800, 19.6)
    """
    key = canonical_cycle_name(cycle, "cycle")
    one_c = _positive(one_c, "one_c")
    k = _positive(k, "k")
    if isinstance(repeats, bool) or not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise ValueError(f"repeats: must be an integer >= 1, got {repeats!r}")
    if isinstance(rest_s, bool) or not isinstance(rest_s, (int, np.integer)) or rest_s < 0:
        raise ValueError(f"rest_s: must be an integer >= 0, got {rest_s!r}")
    if scale not in ("paper", "peak", "none"):
        raise ValueError(f"scale: must be 'paper', 'peak' or 'none', got {scale!r}")
    if net_discharge_Ah_m2 is not None and scale != "paper":
        raise ValueError("net_discharge_Ah_m2: only used with scale='paper'")
    if peak_c_rate is not None and scale != "peak":
        raise ValueError("peak_c_rate: only used with scale='peak'")
    if vehicle is None:
        vehicle = VehicleModel()
    elif not isinstance(vehicle, VehicleModel):
        raise ValueError(f"vehicle: must be a VehicleModel, got {type(vehicle).__name__}")

    _, speed = repeat_cycle(key, int(repeats))
    dt = 1.0
    base = vehicle.c_rate(speed, dt) * one_c  # A/m^2, unscaled
    if scale == "paper":
        target = PAPER_NET_DISCHARGE_AH_M2
        if net_discharge_Ah_m2 is not None:
            target = _positive(net_discharge_Ah_m2, "net_discharge_Ah_m2")
        net = float(np.sum(base) * dt / 3600.0)
        if not net > 0:
            raise ValueError(
                f"cycle: {key} x {repeats} has net discharge {net:.3g} A h/m^2 <= 0 with this "
                "vehicle, so it cannot be scaled to a net discharge (scale='paper')"
            )
        factor = target / net
    elif scale == "peak":
        if peak_c_rate is None:
            raise ValueError("peak_c_rate: required with scale='peak'")
        peak = float(np.max(np.abs(base)))
        if not peak > 0:
            raise ValueError(f"cycle: {key} has zero current with this vehicle")
        factor = _positive(peak_c_rate, "peak_c_rate") * one_c / peak
    else:
        factor = 1.0
    factor *= k
    current = factor * base
    vbar = 0.5 * (speed[1:] + speed[:-1])
    if rest_s:
        current = np.concatenate([current, np.zeros(int(rest_s))])
        vbar = np.concatenate([vbar, np.zeros(int(rest_s))])
    if name is None:
        name = CYCLE_LABELS[key] + (f"x{int(repeats)}" if repeats > 1 else "")
    return CurrentProfile(
        name=name,
        t_s=np.arange(current.size, dtype=float) * dt,
        current_A_m2=current,
        speed_mps=vbar,
        one_c=one_c,
        cycle=key,
        repeats=int(repeats),
        scale=scale,
        k=k,
        scale_factor=factor,
        rest_s=int(rest_s),
        dt_s=dt,
    )


def paper_profiles(
    k: float, one_c: float, *, vehicle: VehicleModel | None = None
) -> dict[str, CurrentProfile]:
    """The paper's six drive-cycle profiles, rebuilt from public schedules, paper-scaled.

    Parameters
    ----------
    k : float
        Current multiplier: 1.0, 1.2 or 1.4 in the paper. Net discharge is ``0.4 * k * 35``
        A h/m^2 for every profile.
    one_c : float
        The cell's 1C [A/m^2] (67 for the paper's cell); it does not change the currents under
        paper scaling, only the C-rates the profiles report.
    vehicle : VehicleModel, optional
        Road-load model; default ``VehicleModel()``.

    Returns
    -------
    dict[str, CurrentProfile]
        Keyed by the paper's names, in the paper's order; the labels (``profile.name``) say what
        each profile really is:

        ==========  =================================
        key         label
        ==========  =================================
        US06x3      US06x3
        UDDSx2      UDDSx2
        SC04x4      SC03x4 (paper: SC04x4)
        LA92x2      LA92x2
        DC1         HWFETx2 (stand-in for DC1)
        DC2         WLTC3b (stand-in for DC2)
        ==========  =================================
    """
    return {
        key: build_profile(cyc, n, one_c=one_c, scale="paper", k=k, vehicle=vehicle, name=label)
        for key, (cyc, n, label) in _PAPER_SET.items()
    }


@dataclasses.dataclass(frozen=True)
class ProfileStats:
    """Summary numbers of a :class:`CurrentProfile`.

    Attributes
    ----------
    name : str
        The profile's label.
    duration_s : float
        Duration [s].
    distance_km : float
        Distance driven [km].
    peak_discharge_c : float
        Largest discharge C-rate, ``max(I) / one_c`` (0 if it never discharges).
    peak_charge_c : float
        Largest charge C-rate as a magnitude, ``max(-I) / one_c`` (0 if it never charges).
    rms_c : float
        Root-mean-square C-rate over the whole duration.
    net_discharge_Ah_m2 : float
        Net charge drawn, ``integral(I dt) / 3600`` [A h/m^2].
    discharge_Ah_m2 : float
        Charge drawn while discharging [A h/m^2].
    charge_Ah_m2 : float
        Charge returned while charging (regeneration) [A h/m^2], >= 0.
    """

    name: str
    duration_s: float
    distance_km: float
    peak_discharge_c: float
    peak_charge_c: float
    rms_c: float
    net_discharge_Ah_m2: float
    discharge_Ah_m2: float
    charge_Ah_m2: float

    def as_dict(self) -> dict[str, float | str]:
        """The fields as a dict."""
        return dataclasses.asdict(self)


def profile_stats(profile: CurrentProfile, one_c: float | None = None) -> ProfileStats:
    """Peak/RMS C-rates, charge throughput, duration and distance of a profile.

    Parameters
    ----------
    profile : CurrentProfile
        The profile.
    one_c : float, optional
        1C [A/m^2] for the C-rates; default ``profile.one_c``.

    Returns
    -------
    ProfileStats
    """
    one_c = profile.one_c if one_c is None else _positive(one_c, "one_c")
    i = profile.current_A_m2
    dt = profile.dt_s
    return ProfileStats(
        name=profile.name,
        duration_s=profile.duration_s,
        distance_km=profile.distance_km,
        peak_discharge_c=float(max(np.max(i), 0.0) / one_c),
        peak_charge_c=float(max(np.max(-i), 0.0) / one_c),
        rms_c=float(np.sqrt(np.mean(i**2)) / one_c),
        net_discharge_Ah_m2=float(np.sum(i) * dt / 3600.0),
        discharge_Ah_m2=float(np.sum(np.clip(i, 0.0, None)) * dt / 3600.0),
        charge_Ah_m2=float(-np.sum(np.clip(i, None, 0.0)) * dt / 3600.0),
    )


def profile_table(
    profiles: Iterable[CurrentProfile] | Mapping[str, CurrentProfile], one_c: float | None = None
) -> str:
    """A Markdown table of :func:`profile_stats` for several profiles.

    Parameters
    ----------
    profiles : iterable of CurrentProfile, or a mapping whose values are profiles
        E.g. the result of :func:`paper_profiles`.
    one_c : float, optional
        1C [A/m^2] for the C-rates; default each profile's own.

    Returns
    -------
    str
    """
    if isinstance(profiles, Mapping):
        profiles = profiles.values()
    rows = [
        "| profile | duration [s] | distance [km] | peak discharge [C] | peak charge [C] "
        "| RMS [C] | net discharge [A h/m^2] | discharged [A h/m^2] | regenerated [A h/m^2] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in profiles:
        s = profile_stats(p, one_c)
        rows.append(
            f"| {s.name} | {s.duration_s:.0f} | {s.distance_km:.3f} | {s.peak_discharge_c:.3f} "
            f"| {s.peak_charge_c:.3f} | {s.rms_c:.3f} | {s.net_discharge_Ah_m2:.3f} "
            f"| {s.discharge_Ah_m2:.3f} | {s.charge_Ah_m2:.3f} |"
        )
    return "\n".join(rows)
