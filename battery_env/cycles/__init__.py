"""Drive cycles: public speed schedules, a road-load vehicle model and current profiles.

Speed schedule (1 Hz) -> :class:`VehicleModel` (road load, drivetrain efficiency, regenerative
share) -> battery power -> C-rate at nominal voltage -> current density ``C-rate * one_c``,
then scaled (:func:`build_profile`). :func:`paper_profiles` gives the six profiles of Perez et
al. (2015), rebuilt from public schedules with HWFETx2 and WLTC class 3b standing in for the
unpublished DC1 and DC2.

The schedules (US EPA UDDS, US06, LA92, SC03, HWFET, FTP-75; UN GTR No. 15 WLTC class 3b) are
shipped as package data; ``data/PROVENANCE.md`` gives their sources, checks and licence status.

Examples
--------
>>> from battery_env.cycles import load_cycle, paper_profiles, profile_stats
>>> t, v = load_cycle("us06")
>>> profiles = paper_profiles(k=1.4, one_c=67.0)
>>> round(profile_stats(profiles["US06x3"]).net_discharge_Ah_m2, 6)
19.6
"""

from .profiles import (
    PAPER_K,
    PAPER_NET_DISCHARGE_AH_M2,
    PAPER_SCALING_ONE_C_A_M2,
    CurrentProfile,
    ProfileStats,
    build_profile,
    paper_profiles,
    profile_stats,
    profile_table,
)
from .schedules import available_cycles, canonical_cycle_name, load_cycle, repeat_cycle
from .vehicle import VehicleModel

__all__ = [
    "PAPER_K",
    "PAPER_NET_DISCHARGE_AH_M2",
    "PAPER_SCALING_ONE_C_A_M2",
    "CurrentProfile",
    "ProfileStats",
    "VehicleModel",
    "available_cycles",
    "build_profile",
    "canonical_cycle_name",
    "load_cycle",
    "paper_profiles",
    "profile_stats",
    "profile_table",
    "repeat_cycle",
]
