"""The paper-era LiCoO2/graphite set (Perez, Shahmohammadhamedani & Moura 2015).

Source: fastDFN's root ``params_dualfoil.m`` with the overrides in ``dfn_rg.m``
(fastdfn_model_spec.md sections 2, 8, 10 and 11.4). Choices where the sources are uncertain,
each one field to change with ``params.replace(...)``:

* ``c_max_p`` uses the paper-era 247 mAh/g (46170.9 mol/m^3) [UNCERTAIN: HEAD uses 274],
  and film resistances 1e-5 / 5e-5 Ohm m^2 (``dfn_rg.m``) [UNCERTAIN: HEAD 1e-3 / 0].
* ``n_li`` (the electrode balance) is not a free choice: the paper states a fact about the
  cell that fixes it, :data:`PAPER_EQUILIBRIUM_SENTENCE` (Section IV, on Fig. 5): CC-CV at
  4.2 V converges to the rest state whose OCV is 4.2 V, so that state has SOC 96 %. With the
  paper's SOC (bulk negative stoichiometry) this gives theta_n = 0.96 and, from the OCPs,
  theta_p with U_p(theta_p) = 4.2 V + U_n(0.96); :func:`n_li_for_rest_equilibrium` returns
  the lithium of that state, 2.5354 mol/m^2 (the ``dfn_rg.m`` override 2.5975,
  :data:`N_LI_DFN_RG`, puts the equilibrium at 99.0 %). Only this stated cell fact is used,
  never the paper's results (charge times, benefits).
* ``c_e0 = 1000`` mol/m^3 as in ``dfn_rg_fnew.m`` / ``dfn_linrg.m``, the paper-era governor
  scripts with the plating and depletion constraints [UNCERTAIN: ``dfn_rg.m`` and the drive
  cycle scripts use 2000]. With 2000 the paper's 7C pulses never deplete the electrolyte;
  with 1000 they do (c_e(L) < 150 mol/m^3 in the first pulse, c_e(L) = 0 after ~110 s, the
  paper says 66 s with its non-conservative electrolyte model).
* Arrhenius terms use the HEAD activation energies, evaluated implicitly (not lagged)
  [UNCERTAIN: the paper-era code may have had none].
* ``heat_capacity`` uses the corrected lumped areal mass 0.816565 kg/m^2 (the MATLAB
  separator term used eps_e,n; [BUG] not reproduced) times C_p = 2000 J/(kg K).
* ``one_c = 67`` A/m^2 is the paper's own definition (L_n c_max,n F / 3600, which omits
  eps_s,n); it is about 2.3x the usable capacity. SOC is the bulk negative stoichiometry,
  as in the paper's scripts (V0 = 3.88 V is "80 %", 3.765 V is "60 %").
* Thermodynamic factor 1; no entropic heat (dU/dT = 0), as in fastDFN.
"""

from __future__ import annotations

from scipy.optimize import brentq

from .base import ParameterSet, constant_function
from .materials import (
    GRAPHITE_WINDOW,
    GRAPHITE_WINDOW_SOURCE,
    LCO_WINDOW_SOURCE,
    electrolyte_conductivity_capiglia,
    electrolyte_diffusivity_capiglia,
    graphite_ocp,
    lco_ocp,
    lco_window,
)

F_FASTDFN = 96487.0
#: The paper's sentence that fixes the electrode balance (Section IV, Fig. 5).
PAPER_EQUILIBRIUM_SENTENCE = (
    "Also note that CCCV reaches an equilibrium SOC of 96%, whereas the MRG achieves 100% SOC."
)
#: The equilibrium it states: SOC 0.96 at rest at the CC-CV voltage 4.2 V.
PAPER_EQUILIBRIUM_SOC = 0.96
PAPER_EQUILIBRIUM_V = 4.2
#: The ``dfn_rg.m`` override of ``n_li`` [mol/m^2] the set used before (equilibrium 99.0 %).
N_LI_DFN_RG = 2.5975


def n_li_for_rest_equilibrium(
    params: ParameterSet,
    soc: float = PAPER_EQUILIBRIUM_SOC,
    voltage: float = PAPER_EQUILIBRIUM_V,
) -> float:
    """The cyclable lithium [mol/m^2] that makes ``soc`` the rest state at OCV ``voltage``.

    The set's SOC maps to ``theta_n`` linearly (``soc_theta_n_0`` .. ``soc_theta_n_100``);
    ``theta_p`` solves ``U_p(theta_p) - U_n(theta_n) = voltage`` inside the positive OCP-fit
    window (``U_p`` is monotone there); the result is the lithium of both electrodes,
    ``eps_s_n L_n c_max_n theta_n + eps_s_p L_p c_max_p theta_p``.

    Parameters
    ----------
    params : ParameterSet
        The set (its ``n_li`` is ignored).
    soc : float
        Equilibrium SOC, in (0, 1); default the paper's 96 %.
    voltage : float
        Rest voltage [V]; default the paper's 4.2 V.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        ``soc`` outside (0, 1), or no ``theta_p`` in the window gives ``voltage``.
    """
    if not 0.0 < soc < 1.0:
        raise ValueError(f"soc: must be in (0, 1), got {soc!r}")
    th_n = params.soc_theta_n_0 + soc * (params.soc_theta_n_100 - params.soc_theta_n_0)
    u_p = voltage + float(params.ocp_n(th_n))
    lo, hi = params.theta_p_window

    def resid(t: float) -> float:
        return float(params.ocp_p(t)) - u_p

    if resid(lo) * resid(hi) > 0:
        raise ValueError(
            f"voltage: {voltage} V at SOC {soc} needs U_p = {u_p:.4f} V, outside the positive "
            f"OCP over its window {params.theta_p_window}"
        )
    th_p = brentq(resid, lo, hi, xtol=1e-14)
    q_n = params.eps_s_n * params.L_n * params.c_max_n
    q_p = params.eps_s_p * params.L_p * params.c_max_p
    return float(q_n * th_n + q_p * th_p)


def make(**changes) -> ParameterSet:
    """The paper set; ``changes`` replace fields (e.g. ``c_max_p``) *before* ``n_li`` is derived
    from the paper's 96 % equilibrium at 4.2 V (pass ``n_li`` to set it directly)."""
    n_li = changes.pop("n_li", None)
    base = _make().replace(**changes)
    if n_li is None:
        n_li = n_li_for_rest_equilibrium(base)
    return base.replace(n_li=float(n_li))


def _make() -> ParameterSet:
    return ParameterSet(
        name="paper",
        L_n=100e-6,
        L_s=25e-6,
        L_p=100e-6,
        R_n=10e-6,
        R_p=10e-6,
        eps_s_n=0.6,
        eps_s_p=0.5,
        eps_e_n=0.3,
        eps_e_s=1.0,
        eps_e_p=0.3,
        solid_frac_n=0.7,  # eps_s + eps_filler
        solid_frac_p=0.7,
        brug=1.5,
        sigma_n=100.0,
        sigma_p=10.0,
        t_plus=0.4,
        F=F_FASTDFN,
        R_gas=8.314472,
        alpha=0.5,
        R_f_n=1e-5,
        R_f_p=5e-5,
        R_c=0.0,
        k_n=1e-5,
        k_p=3e-7,
        c_max_n=3.6e3 * 372 * 1800 / F_FASTDFN,
        c_max_p=3.6e3 * 247 * 5010 / F_FASTDFN,
        D_s_n=3.9e-14,
        D_s_p=1e-13,
        E_k_n=37.48e3,
        E_k_p=39.57e3,
        E_Ds_n=42.77e3,
        E_Ds_p=18.55e3,
        E_De=37.04e3,
        E_kappa=34.70e3,
        T_ref=298.15,
        c_e0=1000.0,
        T_amb=298.15,
        heat_capacity=0.816565 * 2000.0,
        h=0.36,
        n_li=N_LI_DFN_RG,  # replaced by the derived value in make()
        v_min=2.8,
        v_max=4.2,
        one_c=67.0,
        soc_theta_n_0=0.0,
        soc_theta_n_100=1.0,
        ocp_n=graphite_ocp(),
        ocp_p=lco_ocp(1.0),
        dUdT_n=constant_function("dU_n/dT = 0 [V/K]", 0.0),
        dUdT_p=constant_function("dU_p/dT = 0 [V/K]", 0.0),
        D_e=electrolyte_diffusivity_capiglia(),
        kappa=electrolyte_conductivity_capiglia(),
        theta_n_window=GRAPHITE_WINDOW,
        theta_p_window=lco_window(1.0),
        window_source=GRAPHITE_WINDOW_SOURCE + " " + LCO_WINDOW_SOURCE,
        notes=__doc__,
    )
