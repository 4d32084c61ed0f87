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

``appendix="all"`` (``--appendix all``) runs the complete appendix instead: every variant of
:data:`ALL_VARIANTS` (the full plan's and ``regen_0.3``, ``ce_loss_x4``) with the drive cycles
at every scale, except the Fig. 5 diagnostics of :data:`FIG5_ONLY`, which explain Fig. 5
alone. It is about twice the full run's simulation time, which is why the default full run,
kept within its 15-minute budget on 2 cores, runs the drive cycles of some variants at 1.4I
only or not at all (:data:`APPENDIX_DRIVE_SCALES`); the report says which plan made it and,
for every variant, at which scales its drive cycles ran.

Variants defined here rather than in :mod:`governors.paper.variants` (the combinations and
the Fig. 5 diagnostics) are fully defined by their name: a combination by its parts, an
``eq_<soc>`` variant by the equilibrium SOC it derives n_Li from, a ``<param>_x<f>``
diagnostic by the factor on a base value; so the runs' cache keys (spec and hashed sources)
identify them.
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
#: Equilibrium SOCs at 4.2 V that the paper's rounded "96 %" allows (its ends): n_Li derived
#: for each, as the base set derives it for 96 %; they bracket the fact, they do not fit it.
EQUILIBRIUM_ENDS: tuple[float, ...] = (0.955, 0.965)
#: Fig. 5 diagnostics: a transport or kinetic rate of the negative electrode halved (not
#: [UNCERTAIN] choices of the set: they test whether such a change moves the CC-CV and the MRG
#: times of Fig. 5 in the same direction, as every uncertain cell choice does).
FIG5_RATE_FACTORS: dict[str, tuple[str, float, str]] = {
    "k_n_x0.5": ("k_n", 0.5, "negative reaction rate constant k_n"),
    "D_s_n_x0.5": ("D_s_n", 0.5, "negative solid diffusivity D_s,n"),
}


def _register_fig5_variants() -> None:
    from battery_env.params import paper

    base = paper.make()
    for soc in EQUILIBRIUM_ENDS:
        name = f"eq_{100 * soc:g}"
        if name not in VARIANTS:
            n_li = paper.n_li_for_rest_equilibrium(base, soc=soc)
            VARIANTS[name] = Variant(
                name,
                "cell",
                f"n_Li = {n_li:.4f} mol/m^2 (equilibrium at 4.2 V: {100 * soc:g} %)",
                f"an end of the paper's rounded 96 % equilibrium ({100 * min(EQUILIBRIUM_ENDS):g}"
                f" to {100 * max(EQUILIBRIUM_ENDS):g} %); brackets the fact the set is derived "
                "from",
                params={"n_li": n_li},
            )
    for name, (field, factor, what) in FIG5_RATE_FACTORS.items():
        if name not in VARIANTS:
            VARIANTS[name] = Variant(
                name,
                "cell",
                f"{what} x {factor:g}",
                "diagnostic (not an uncertain choice): does a slower negative electrode move "
                "both Fig. 5 times the same way?",
                params={field: factor * getattr(base, field)},
            )


_register_fig5_variants()

#: Combinations (the union of the parts' changes), named "a+b": chosen after the single
#: variants' results, so they show only whether a gap lies within the uncertain choices; they
#: are never adopted (that would fit the set to the paper's results).
APPENDIX_COMBINATIONS: dict[str, tuple[str, ...]] = {
    "c_e0_2000+no_arrhenius": ("c_e0_2000", "no_arrhenius"),
    "eq_96.5+no_arrhenius": ("eq_96.5", "no_arrhenius"),
    "eq_96.5+c_e0_2000+no_arrhenius": ("eq_96.5", "c_e0_2000", "no_arrhenius"),
}
_COMBINATION_WHY = {
    "c_e0_2000+no_arrhenius": "chosen after the single runs: each part moved one Fig. 5 number "
    "towards the paper; not adopted, it would fit the set to the paper's results",
    "eq_96.5+no_arrhenius": "chosen after the single runs: the only uncertain choice that "
    "brings the MRG time within 10 % (no Arrhenius terms) with the end of the paper's "
    "rounded 96 % that shortens CC-CV most; not adopted",
    "eq_96.5+c_e0_2000+no_arrhenius": "chosen after the runs above: Appendix C's taper "
    "estimate (c_e0_2000+no_arrhenius reaches 95 % at 35.5 min with an equilibrium of "
    "96.7 %) says these three uncertain choices, each moving one Fig. 5 number towards the "
    "paper, may bring all four within 10 % together; a test, not adopted",
}
for _name, _parts in APPENDIX_COMBINATIONS.items():
    if _name not in VARIANTS:  # a combination is fully defined by its parts' (hashed) changes
        VARIANTS[_name] = Variant(
            _name,
            "cell",
            " and ".join(VARIANTS[p].label for p in _parts) + " (combined)",
            _COMBINATION_WHY[_name],
            params={k: v for p in _parts for k, v in VARIANTS[p].params.items()},
        )

#: The variants the full plan runs, in report order.
APPENDIX_VARIANTS: tuple[str, ...] = (
    "n_li_dfn_rg",
    "eq_95.5",
    "eq_96.5",
    "c_e0_2000",
    "ce_loss",
    "regen_1.0",
    "peaks_1.5",
    "mass_2200",
    "c_max_p_274",
    "films_head",
    "no_arrhenius",
    "c_e0_2000+no_arrhenius",
    "eq_96.5+no_arrhenius",
    "eq_96.5+c_e0_2000+no_arrhenius",
    "k_n_x0.5",
    "D_s_n_x0.5",
)
#: The complete appendix (``--appendix all``): the full plan's and the two variants it leaves
#: out, ``regen_0.3`` and ``ce_loss_x4``.
ALL_VARIANTS: tuple[str, ...] = (
    *APPENDIX_VARIANTS[:8],
    "regen_0.3",
    "ce_loss_x4",
    *APPENDIX_VARIANTS[8:],
)
#: Variants that explain Fig. 5 alone: Fig. 5 and the 7C pulses, no drive cycles in any plan
#: (n_Li's effect on Tables II-III is measured by ``n_li_dfn_rg``, a larger change).
FIG5_ONLY: tuple[str, ...] = (
    "eq_95.5",
    "eq_96.5",
    "eq_96.5+no_arrhenius",
    "eq_96.5+c_e0_2000+no_arrhenius",
    *FIG5_RATE_FACTORS,
)
#: In the full plan, variants whose drive cycles run at 1.4I only (the scale where the paper's
#: claim and ours differ in sign) or not at all (only Fig. 5 and the 7C pulses), to keep the
#: full run within its time budget; the others run all three scales. ``--appendix all`` runs
#: every variant at every scale but those of :data:`FIG5_ONLY`.
APPENDIX_DRIVE_SCALES: dict[str, tuple[float, ...]] = {
    "ce_loss": (1.4,),
    "regen_1.0": (1.4,),
    "peaks_1.5": (1.4,),
    "mass_2200": (1.4,),
    "c_max_p_274": (),
    "films_head": (),
    "no_arrhenius": (),
    "c_e0_2000+no_arrhenius": (),
    **{name: () for name in FIG5_ONLY},
}
#: The appendix plans: ``"full"`` (the default full run) and ``"all"`` (everything).
APPENDIX_PLANS: tuple[str, ...] = ("full", "all")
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
    appendix : {"full", "all"}
        Which appendix plan: the full run's (:data:`APPENDIX_DRIVE_SCALES`) or the complete
        one (every variant's drive cycles at every scale but :data:`FIG5_ONLY`'s).
    """

    quick: bool
    cycles: tuple[str, ...]
    scales: tuple[float, ...]
    stop_soc: float
    limits_every_s: int
    variants: tuple[str, ...] = ()
    appendix: str = "full"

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
        if self.appendix == "all":
            return () if variant in FIG5_ONLY else self.scales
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


def make_plan(quick: bool = False, appendix: str = "full") -> Plan:
    """The full plan (with the sensitivity appendix), or the quick one (US06x3 at 1.0I and 1.4I
    only, no appendix).

    Parameters
    ----------
    quick : bool
    appendix : {"full", "all"}
        The full run's appendix, or the complete one (``--appendix all``: every variant of
        :data:`ALL_VARIANTS`, drive cycles at every scale; about twice the simulation time).
        Ignored by the quick plan.
    """
    if appendix not in APPENDIX_PLANS:
        raise ValueError(f"appendix: must be one of {APPENDIX_PLANS}, got {appendix!r}")
    if quick:
        return Plan(True, ("US06x3",), (1.0, 1.4), 0.99, 30)
    names = ALL_VARIANTS if appendix == "all" else APPENDIX_VARIANTS
    assert set(names) <= set(VARIANTS)
    return Plan(False, CYCLES, SCALES, 0.999, 10, names, appendix)
