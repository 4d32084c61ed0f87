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
Sensitivity appendix      :data:`APPENDIX_VARIANTS`: Fig. 5 (charger  not run
                          stops at 99 %), ungoverned 7C pulses, six
                          cycles x {MRG, VO} at the scales of
                          :data:`APPENDIX_DRIVE_SCALES`; diagnostic MRG
                          without theta_p <= 0.99 at 1.2I and 1.4I
========================  ==========================================  ========================
"""

from __future__ import annotations

from dataclasses import dataclass

from .paper_numbers import CYCLES, SCALES
from .runs import PULSE_SCENARIOS, RunSpec, charge_spec, drive_spec, limits_spec, pulse_spec
from .variants import VARIANTS, Variant

__all__ = ["PULSE_GOVERNORS", "Plan", "make_plan"]

PULSE_GOVERNORS: tuple[str, ...] = ("none", "mrg", "lmrg", "lmrg_paper")
#: SOC at which the appendix's Fig. 5 MRG charger stops (its t95 does not depend on it).
APPENDIX_STOP_SOC = 0.99
#: The variants the full plan runs, in priority order (:data:`VARIANTS` defines two more,
#: ``regen_0.3`` and ``ce_loss_x4``, left out to keep the full run within its time budget).
APPENDIX_VARIANTS: tuple[str, ...] = (
    "n_li_dfn_rg",
    "c_e0_2000",
    "ce_loss",
    "regen_1.0",
    "peaks_1.5",
    "mass_2200",
    "c_max_p_274",
    "films_head",
    "no_arrhenius",
    "c_e0_2000+no_arrhenius",
)
#: Combinations (the union of the parts' changes), named "a+b": chosen after the single
#: variants' results, so they show only whether a gap lies within the uncertain choices; they
#: are never adopted (that would fit the set to the paper's results).
APPENDIX_COMBINATIONS: dict[str, tuple[str, ...]] = {
    "c_e0_2000+no_arrhenius": ("c_e0_2000", "no_arrhenius"),
}
for _name, _parts in APPENDIX_COMBINATIONS.items():
    if _name not in VARIANTS:  # a combination is fully defined by its parts' (hashed) changes
        VARIANTS[_name] = Variant(
            _name,
            "cell",
            " and ".join(VARIANTS[p].label for p in _parts) + " (combined)",
            "chosen after the single runs: each part moved one Fig. 5 number towards the "
            "paper; not adopted, it would fit the set to the paper's results",
            params={k: v for p in _parts for k, v in VARIANTS[p].params.items()},
        )
#: Variants whose drive cycles run at 1.4I only (the scale where the paper's claim and ours
#: differ in sign) or not at all (only Fig. 5 and the 7C pulses), to keep the full run within
#: its time budget; the others run all three scales.
APPENDIX_DRIVE_SCALES: dict[str, tuple[float, ...]] = {
    "ce_loss": (1.4,),
    "regen_1.0": (1.4,),
    "peaks_1.5": (1.4,),
    "mass_2200": (1.4,),
    "c_max_p_274": (),
    "films_head": (),
    "no_arrhenius": (),
    "c_e0_2000+no_arrhenius": (),
}
#: Scales of the diagnostic MRG runs without the theta_p <= 0.99 limits.
DIAGNOSTIC_SCALES: tuple[float, ...] = (1.2, 1.4)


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
    variants : tuple of str
        Sensitivity variants run (:data:`governors.paper.variants.VARIANTS`; quick: none).
    """

    quick: bool
    cycles: tuple[str, ...]
    scales: tuple[float, ...]
    stop_soc: float
    limits_every_s: int
    variants: tuple[str, ...] = ()

    def pulse(
        self, scenario: str, governor: str, constraints: str = "scenario", variant: str = "base"
    ) -> RunSpec:
        return pulse_spec(scenario, governor, constraints, variant)

    def charge(self, governor: str, variant: str = "base") -> RunSpec:
        stop = self.stop_soc if variant == "base" else APPENDIX_STOP_SOC
        return charge_spec(governor, stop, variant)

    def drive(self, cycle: str, k: float, controller: str, variant: str = "base") -> RunSpec:
        return drive_spec(cycle, k, controller, variant)

    def diagnostic_scales(self) -> tuple[float, ...]:
        """Scales of the MRG-without-theta_p runs (none in the quick plan)."""
        return tuple(k for k in DIAGNOSTIC_SCALES if k in self.scales) if self.variants else ()

    def variant_scales(self, variant: str) -> tuple[float, ...]:
        """The scales at which ``variant``'s drive cycles run."""
        only = APPENDIX_DRIVE_SCALES.get(variant)
        return self.scales if only is None else tuple(k for k in self.scales if k in only)

    def appendix_specs(self) -> list[RunSpec]:
        """The sensitivity appendix's runs (and the base set's diagnostic runs)."""
        out = []
        for name in self.variants:
            v = VARIANTS[name]
            if v.runs_cell:
                out += [self.charge("cccv", name), self.charge("mrg", name)]
            if v.runs_pulse:
                out.append(self.pulse("depletion", "none", variant=name))
            out += [
                self.drive(c, k, g, name)
                for k in self.variant_scales(name)
                for c in self.cycles
                for g in ("mrg", "vo")
            ]
        out += [
            self.drive(c, k, "mrg_no_thetap") for k in self.diagnostic_scales() for c in self.cycles
        ]
        return out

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
        return out + self.appendix_specs()


def make_plan(quick: bool = False) -> Plan:
    """The full plan (with the sensitivity appendix), or the quick one (US06x3 at 1.0I and 1.4I
    only, no appendix)."""
    if quick:
        return Plan(True, ("US06x3",), (1.0, 1.4), 0.99, 30)
    assert set(APPENDIX_VARIANTS) <= set(VARIANTS)
    return Plan(False, CYCLES, SCALES, 0.999, 10, APPENDIX_VARIANTS)
