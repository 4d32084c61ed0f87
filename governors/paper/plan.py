"""Which runs a reproduction needs: the full plan and the quick one (same code paths, less work).

========================  ==========================================  ========================
result                    full                                        ``--quick``
========================  ==========================================  ========================
Figs. 2-3, 6-7, Table I   both pulse scenarios x {none, MRG, LMRG,    the same
                          LMRG paper form}, plus the MRG on the full
                          paper set
Fig. 5                    CC-CV and MRG, 45 min, MRG charger stops    MRG charger stops at
                          at 99.9 % SOC                               99 % SOC
Figs. 8-12, Tables II-III six cycles x 1.0I, 1.2I, 1.4I x {MRG, VO}  US06x3 x 1.0I, 1.4I
Remark 2                  US06x3 1.0I, MRG probes every 10 s          probes every 30 s
========================  ==========================================  ========================
"""

from __future__ import annotations

from dataclasses import dataclass

from .paper_numbers import CYCLES, SCALES
from .runs import PULSE_SCENARIOS, RunSpec, charge_spec, drive_spec, limits_spec, pulse_spec

__all__ = ["PULSE_GOVERNORS", "Plan", "make_plan"]

PULSE_GOVERNORS: tuple[str, ...] = ("none", "mrg", "lmrg", "lmrg_paper")


@dataclass(frozen=True)
class Plan:
    """The runs of one reproduction.

    Attributes
    ----------
    quick : bool
    cycles : tuple of str
        Paper cycle keys run (Tables II-III order).
    scales : tuple of float
        Current scales k run.
    stop_soc : float
        SOC at which the Fig. 5 MRG charger terminates.
    limits_every_s : int
        Spacing of the MRG probes in the Remark 2 run.
    """

    quick: bool
    cycles: tuple[str, ...]
    scales: tuple[float, ...]
    stop_soc: float
    limits_every_s: int

    def pulse(self, scenario: str, governor: str, constraints: str = "scenario") -> RunSpec:
        return pulse_spec(scenario, governor, constraints)

    def charge(self, governor: str) -> RunSpec:
        return charge_spec(governor, self.stop_soc)

    def drive(self, cycle: str, k: float, controller: str) -> RunSpec:
        return drive_spec(cycle, k, controller)

    def limits(self) -> RunSpec:
        return limits_spec("US06x3", 1.0, self.limits_every_s)

    def specs(self) -> list[RunSpec]:
        """Every run of the plan."""
        out = []
        for sc in PULSE_SCENARIOS:
            out += [self.pulse(sc, g) for g in PULSE_GOVERNORS]
            out.append(self.pulse(sc, "mrg", "paper"))
        out += [self.charge("cccv"), self.charge("mrg")]
        out += [
            self.drive(c, k, g) for k in self.scales for c in self.cycles for g in ("mrg", "vo")
        ]
        out.append(self.limits())
        return out


def make_plan(quick: bool = False) -> Plan:
    """The full plan, or the quick one (US06x3 at 1.0I and 1.4I only)."""
    if quick:
        return Plan(True, ("US06x3",), (1.0, 1.4), 0.99, 30)
    return Plan(False, CYCLES, SCALES, 0.999, 10)
