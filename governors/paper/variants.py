"""The sensitivity appendix's variants: one uncertain choice changed at a time.

Each :class:`Variant` changes one [UNCERTAIN] choice of the paper set
(:mod:`battery_env.params.paper`) or of the drive-cycle construction
(:func:`battery_env.cycles.paper_profiles`), or switches on the opt-in emulation of the
paper-era electrolyte's lithium loss (:class:`LossyElectrolyteDFN`, used only here, never a
default). Runs of a variant are the base plan's runs with ``variant=<name>`` in their spec
(:mod:`governors.paper.runs`); this module is hashed into the runs' code version.

Groups and the runs each needs:

``cell``
    A parameter of the set: Fig. 5 (CC-CV and MRG), the ungoverned 7C pulses and the six
    drive cycles at the three scales.
``profile``
    The drive-cycle construction: the drive cycles only (the cell is the base set's).
``electrolyte``
    The lithium-losing electrolyte emulation: the ungoverned 7C pulses and the drive cycles.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "CE_LOSS_RATE_PER_S",
    "VARIANTS",
    "LossyElectrolyteDFN",
    "Variant",
    "make_model",
    "make_profiles",
]

#: Loss rate [1/s] of electrolyte lithium in the paper-era model's saved 2013 run: a 2 h
#: (7200 s) charge took n_Li,e from 0.1669 to 0.0702 mol/m^2 (58 % lost), i.e.
#: ln(0.1669 / 0.0702) / 7200 = 1.20e-4 per second if the loss is first order.
CE_LOSS_RATE_PER_S: float = math.log(0.1669 / 0.0702) / 7200.0


@dataclass(frozen=True)
class Variant:
    """One changed choice.

    Attributes
    ----------
    name : str
        Key (file-name safe), e.g. ``"c_e0_2000"``.
    group : {"cell", "profile", "electrolyte"}
    label : str
        What is changed, for the report (e.g. ``"c_e0 = 2000 mol/m^3"``).
    why : str
        Where the alternative comes from.
    params : dict
        Changes to :func:`battery_env.params.paper.make` (``n_li`` is re-derived from the
        96 % equilibrium unless given).
    vehicle : dict
        Changes to :class:`battery_env.cycles.vehicle.VehicleModel`.
    peak_exponent : float or None
        Profiles reshaped as ``sign(I) |I|^p`` (then paper-scaled as before): ``p > 1``
        raises the peaks against the mean.
    ce_loss_per_s : float
        First-order loss rate of electrolyte lithium [1/s] (0: none).
    """

    name: str
    group: str
    label: str
    why: str
    params: dict[str, Any] = field(default_factory=dict)
    vehicle: dict[str, Any] = field(default_factory=dict)
    peak_exponent: float | None = None
    ce_loss_per_s: float = 0.0

    @property
    def runs_cell(self) -> bool:
        """Whether Fig. 5 and the 7C pulse runs are repeated with this variant."""
        return self.group == "cell"

    @property
    def runs_pulse(self) -> bool:
        """Whether the ungoverned 7C pulses are repeated with this variant."""
        return self.group in ("cell", "electrolyte")


_F = 96487.0
_E_ZERO = {k: 0.0 for k in ("E_k_n", "E_k_p", "E_Ds_n", "E_Ds_p", "E_De", "E_kappa")}

#: Every variant of the appendix, in report order.
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            "n_li_dfn_rg",
            "cell",
            "n_Li = 2.5975 mol/m^2 (equilibrium at 4.2 V: 99.0 %)",
            "the dfn_rg.m override the set used before it was derived from the paper's 96 %",
            params={"n_li": 2.5975},
        ),
        Variant(
            "c_max_p_274",
            "cell",
            "c_max_p from 274 mAh/g, n_Li re-derived for 96 % at 4.2 V",
            "the HEAD parameter file's capacity (the paper-era one: 247 mAh/g)",
            params={"c_max_p": 3.6e3 * 274 * 5010 / _F},
        ),
        Variant(
            "c_e0_2000",
            "cell",
            "c_e0 = 2000 mol/m^3",
            "dfn_rg.m and the drive-cycle scripts (the pulse scripts: 1000)",
            params={"c_e0": 2000.0},
        ),
        Variant(
            "films_head",
            "cell",
            "film resistances R_f,n = 1e-3, R_f,p = 0 Ohm m^2",
            "the HEAD parameter file (dfn_rg.m: 1e-5 / 5e-5)",
            params={"R_f_n": 1e-3, "R_f_p": 0.0},
        ),
        Variant(
            "no_arrhenius",
            "cell",
            "no Arrhenius terms (all activation energies 0)",
            "the paper-era code may have had none",
            params=dict(_E_ZERO),
        ),
        Variant(
            "regen_1.0",
            "profile",
            "regenerative share 1.0 (all braking power regenerated; default 0.6)",
            "the paper's measured currents regenerate more than our road-load model",
            vehicle={"regen_share": 1.0},
        ),
        Variant(
            "regen_0.3",
            "profile",
            "regenerative share 0.3",
            "the other side of the default 0.6",
            vehicle={"regen_share": 0.3},
        ),
        Variant(
            "mass_2200",
            "profile",
            "vehicle mass 2200 kg (default 1600)",
            "a heavier vehicle: more inertia, so larger traction and braking peaks",
            vehicle={"mass_kg": 2200.0},
        ),
        Variant(
            "peaks_1.5",
            "profile",
            "peakier profiles: sign(I)|I|^1.5, same net discharge",
            "the measured profiles' peaks are not known; this raises every peak C-rate",
            peak_exponent=1.5,
        ),
        Variant(
            "ce_loss",
            "electrolyte",
            "paper-era electrolyte emulated: c_e loses lithium at 1.2e-4 /s",
            "the saved 2013 run of the authors' electrolyte model lost 58 % of its lithium in 2 h",
            ce_loss_per_s=CE_LOSS_RATE_PER_S,
        ),
        Variant(
            "ce_loss_x4",
            "electrolyte",
            "paper-era electrolyte, stress test: 4x that loss rate (4.8e-4 /s)",
            "an upper bound: 58 % of the electrolyte lithium lost in 30 min instead of 2 h",
            ce_loss_per_s=4.0 * CE_LOSS_RATE_PER_S,
        ),
    )
}


def _variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise ValueError(f"variant: unknown {name!r}; known: {sorted(VARIANTS)}")
    return VARIANTS[name]


def _dfn_class():
    from battery_env import DFN

    class _Lossy(DFN):
        """:class:`~battery_env.DFN` whose electrolyte loses lithium (an emulation)."""

        def __init__(self, params, loss_per_s: float, **kw):
            super().__init__(params, **kw)
            self.loss_per_s = float(loss_per_s)

        def step(self, state, current, dt=1.0):
            state = self.check_state(state)
            f = math.exp(-self.loss_per_s * float(dt))
            x = np.array(state.x)
            x[: self.N] *= f
            x.setflags(write=False)
            xp = state.x_prev
            if xp is not None:
                xp = np.array(xp)
                xp[: self.N] *= f
                xp.setflags(write=False)
            lossy = self._trusted(dataclasses.replace(state, x=x, x_prev=xp))
            return super().step(lossy, current, dt)

    return _Lossy


class LossyElectrolyteDFN:
    """Factory of the opt-in emulation of the paper-era electrolyte (appendix only).

    ``LossyElectrolyteDFN(params, loss_per_s)`` returns a :class:`~battery_env.DFN` whose
    ``step`` first multiplies every electrolyte concentration by ``exp(-loss_per_s dt)``
    (a uniform first-order loss of electrolyte lithium), then takes the ordinary step, so that
    the governors' predictions and the plant lose lithium alike, as in the authors' model,
    which both used. The authors' loss came from a non-conservative discretisation; its
    spatial pattern is not known, so this reproduces only its size (the saved run's rate).
    """

    def __new__(cls, params, loss_per_s: float, **kw):
        return _dfn_class()(params, loss_per_s, **kw)


def make_model(name: str):
    """The model of variant ``name`` (``"base"``: ``DFN("paper")``)."""
    from battery_env import DFN
    from battery_env.params import paper

    if name == "base":
        return DFN("paper")
    v = _variant(name)
    p = paper.make(**v.params)
    if v.ce_loss_per_s > 0.0:
        return LossyElectrolyteDFN(p, v.ce_loss_per_s)
    return DFN(p)


def make_profiles(name: str, k: float, one_c: float) -> dict:
    """The paper's six profiles at scale ``k`` as variant ``name`` builds them."""
    from battery_env.cycles import CurrentProfile, paper_profiles
    from battery_env.cycles.vehicle import VehicleModel

    v = None if name == "base" else _variant(name)
    vehicle = VehicleModel(**v.vehicle) if v is not None and v.vehicle else None
    profs = paper_profiles(k, one_c, vehicle=vehicle)
    if v is None or v.peak_exponent is None:
        return profs
    out = {}
    for key, pr in profs.items():
        i = np.asarray(pr.current_A_m2, dtype=float)
        shaped = np.sign(i) * np.abs(i) ** v.peak_exponent
        shaped *= i.sum() / shaped.sum()  # the same net discharge as the paper scaling
        out[key] = dataclasses.replace(pr, current_A_m2=shaped)
    assert all(isinstance(p, CurrentProfile) for p in out.values())
    return out
