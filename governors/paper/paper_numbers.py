"""The numbers of Perez, Shahmohammadhamedani & Moura (IEEE/ASME T-Mech 2015), as written.

Everything here is copied from the paper (its text, Table I, Table II and Table III), typed once,
as numbers; the report, the headline table, the figures and ``scripts/bench_governors.py`` format
them from here (:func:`pct` prints a table entry as the paper does: two decimals and ``%``).
Nothing is computed here.
"""

from __future__ import annotations

__all__ = [
    "CYCLES",
    "FIG2_FIG3",
    "FIG5",
    "FIG8_FIG9",
    "SCALES",
    "TABLE_I",
    "TABLE_II",
    "TABLE_II_SUMMARY",
    "TABLE_III",
    "TABLE_III_SUMMARY",
    "TEXT_US06X3_14I",
    "fmt",
    "pct",
]

#: The paper's drive-cycle names in the order of its Tables II-III.
CYCLES: tuple[str, ...] = ("DC1", "DC2", "LA92x2", "SC04x4", "UDDSx2", "US06x3")
#: The paper's current scalings (column headers 1.0I, 1.2I, 1.4I).
SCALES: tuple[float, ...] = (1.0, 1.2, 1.4)

#: Fig. 5 (Section IV-1): CC-CV at 4.2 V vs the MRG on plating, 1C charge from 60 % SOC.
FIG5: dict[str, float] = {
    "t95_cccv_min": 35.5,  # "95% SOC in 14.9min vs 35.5min for CCCV"
    "t95_mrg_min": 14.9,
    "reduction_pct": 58,  # "60%-95% charging time is decreased by 58%"
    "soc_cccv_pct": 96,  # "CCCV reaches an equilibrium SOC of 96%"
    "soc_mrg_pct": 100,  # "whereas the MRG achieves 100% SOC"
    "capacity_gain_pct": 4,  # "charge capacity is increased by 4%"
    "cccv_hits_4p2_min": 7.5,  # "This occurs near the 7.5 min. mark"
}

#: Section II-D: the motivating examples.
FIG2_FIG3: dict[str, float] = {
    "depletion_model_stops_s": 66,  # "The model stops and becomes invalid after 66 sec"
    "plating_soc_pct": 80,  # "3C pulse charging cycle at 80% SOC"
    "depletion_soc_pct": 60,  # "7C pulse discharging cycle at 60% SOC"
}

#: Table I: CPU time per simulated time [sec/sec] (and the LMRG's share of the MRG's [%]).
TABLE_I: dict[str, dict[str, float]] = {
    "10sec 3C charging": {"MRG": 1.48, "LMRG": 0.34, "LMRG_share_pct": 23},
    "10sec 7C discharging": {"MRG": 2.16, "LMRG": 0.39, "LMRG_share_pct": 18},
}

#: Figs. 8-9 text (US06x3 at 1.4I).
FIG8_FIG9: dict[str, float] = {
    "vo_vmax_first_min": 1,  # "upper voltage limit is first regulated before the 1 min mark"
    "vo_ce_violation_min": 10,  # "c_e(0+) falls below its lower limit near 10 min"
    "mrg_thetap_first_min": 9,  # "theta(L+) limit is first regulated around the 9 min mark"
    "mrg_v_over_3p9_before_min": 9,  # Fig. 9: the MRG's voltage passes 3.9 V before that mark
}

#: Table II: mean power benefits of the MRG over VO [%], (cycle, mode) -> (1.0I, 1.2I, 1.4I).
TABLE_II: dict[tuple[str, str], tuple[float, float, float]] = {
    ("DC1", "Discharge"): (0.09, 0.24, 4.02),
    ("DC1", "Charge"): (6.17, 13.23, 21.21),
    ("DC2", "Discharge"): (0.02, -0.21, -0.75),
    ("DC2", "Charge"): (6.50, 22.57, 40.38),
    ("LA92x2", "Discharge"): (0.09, 1.79, 8.91),
    ("LA92x2", "Charge"): (16.66, 36.11, 58.07),
    ("SC04x4", "Discharge"): (0.08, 0.18, 2.97),
    ("SC04x4", "Charge"): (15.71, 26.17, 39.11),
    ("UDDSx2", "Discharge"): (0.04, 0.18, 3.07),
    ("UDDSx2", "Charge"): (6.02, 20.09, 33.49),
    ("US06x3", "Discharge"): (0.23, 5.60, 11.33),
    ("US06x3", "Charge"): (44.56, 100.38, 150.61),
}
#: Table II's Average and Std. Dev. rows, (statistic, mode) -> (1.0I, 1.2I, 1.4I).
TABLE_II_SUMMARY: dict[tuple[str, str], tuple[float, float, float]] = {
    ("Average", "Discharge"): (0.09, 1.29, 4.92),
    ("Average", "Charge"): (15.94, 36.43, 57.15),
    ("Std. Dev.", "Discharge"): (0.07, 2.03, 4.02),
    ("Std. Dev.", "Charge"): (13.56, 29.42, 43.19),
}

#: Table III: energy benefits of the MRG over VO [%], cycle -> (1.0I, 1.2I, 1.4I).
TABLE_III: dict[str, tuple[float, float, float]] = {
    "DC1": (2.77, 5.59, 4.68),
    "DC2": (1.06, 3.56, 7.64),
    "LA92x2": (7.25, 11.95, 10.65),
    "SC04x4": (4.29, 6.69, 7.34),
    "UDDSx2": (1.95, 5.71, 6.94),
    "US06x3": (15.34, 20.64, 22.99),
}
TABLE_III_SUMMARY: dict[str, tuple[float, float, float]] = {
    "Average": (5.45, 9.02, 10.04),
    "Std. Dev.": (4.84, 5.79, 6.05),
}

#: The text's US06x3 1.4I claim; note the text says 11.03 % where Table II says 11.33 %.
TEXT_US06X3_14I: dict[str, float] = {"discharge": 11.03, "charge": 150.61, "energy": 22.99}


def pct(value: float) -> str:
    """A Table II/III entry as the paper prints it: ``4.92`` -> ``"4.92%"``."""
    return f"{value:.2f}%"


def fmt(value: float, unit: str = "") -> str:
    """A number of the paper's text as it prints it (no trailing zeros): ``35.5`` -> ``"35.5"``,
    ``58`` -> ``"58"``; a ``unit`` follows after a space (``fmt(58, "%")`` -> ``"58 %"``)."""
    return f"{value:g}" + (f" {unit}" if unit else "")
