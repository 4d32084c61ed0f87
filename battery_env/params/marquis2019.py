"""PyBaMM's ``Marquis2019`` set (the DUALFOIL LiCoO2/graphite cell), the validation target.

Numbers from ``reference/marquis2019.md`` (read from PyBaMM 26.10). Relative to fastDFN:
U_p is evaluated at 1.062 theta, kinetics twice as fast (m = 2e-5 / 6e-7), no film resistance,
entropic coefficients are PyBaMM's "Moura2016" functions (U'(theta)/c_max). Lumped thermal
model: areal heat capacity sum(rho c_p L) over the five layers = 498.2 J/(m^2 K) and
h = 10 W/(m^2 K) x 0.0569 m^2 cooling area / 0.028359 m^2 plate = 20.06 W/(m^2 K); the
reaction heat takes the OCP at the particle surface, as PyBaMM's lumped model does.
1C = 24.0 A/m^2 (0.680616 A h over the plate). SOC is PyBaMM's: linear in cyclable lithium
between the stoichiometries at OCV 3.105 V (0 %) and 4.1 V (100 %).
"""

from __future__ import annotations

from .base import ParameterSet
from .materials import (
    GRAPHITE_WINDOW,
    GRAPHITE_WINDOW_SOURCE,
    LCO_WINDOW_SOURCE,
    electrolyte_conductivity_capiglia,
    electrolyte_diffusivity_capiglia,
    graphite_entropic_moura2016,
    graphite_ocp,
    lco_entropic_moura2016,
    lco_ocp,
    lco_window,
)

C_MAX_N = 24983.2619938437
C_MAX_P = 51217.9257309275
STRETCH = 1.062


def make() -> ParameterSet:
    heat_capacity = (
        8954 * 385 * 25e-6
        + 1657 * 700 * 100e-6
        + 397 * 700 * 25e-6
        + 3262 * 700 * 100e-6
        + 2707 * 897 * 25e-6
    )
    return ParameterSet(
        name="marquis2019",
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
        solid_frac_n=0.7,  # 1 - porosity
        solid_frac_p=0.7,
        brug=1.5,
        sigma_n=100.0,
        sigma_p=10.0,
        t_plus=0.4,
        F=96485.33212,
        R_gas=8.314462618,
        alpha=0.5,
        R_f_n=0.0,
        R_f_p=0.0,
        R_c=0.0,
        k_n=2e-5,
        k_p=6e-7,
        c_max_n=C_MAX_N,
        c_max_p=C_MAX_P,
        D_s_n=3.9e-14,
        D_s_p=1e-13,
        E_k_n=37480.0,
        E_k_p=39570.0,
        E_Ds_n=42770.0,
        E_Ds_p=18550.0,
        E_De=37040.0,
        E_kappa=34700.0,
        T_ref=298.15,
        c_e0=1000.0,
        T_amb=298.15,
        heat_capacity=heat_capacity,
        h=10.0 * 0.0569 / (0.137 * 0.207),
        n_li=0.6 * 100e-6 * C_MAX_N * 0.8 + 0.5 * 100e-6 * C_MAX_P * 0.6,
        v_min=3.105,
        v_max=4.1,
        one_c=0.680616 / (0.137 * 0.207),
        soc_theta_n_0=0.18322252,
        soc_theta_n_100=0.94932099,
        ocp_n=graphite_ocp(),
        ocp_p=lco_ocp(STRETCH),
        dUdT_n=graphite_entropic_moura2016(C_MAX_N),
        dUdT_p=lco_entropic_moura2016(C_MAX_P, STRETCH),
        D_e=electrolyte_diffusivity_capiglia(),
        kappa=electrolyte_conductivity_capiglia(),
        heat_source="surface",
        theta_n_window=GRAPHITE_WINDOW,
        theta_p_window=lco_window(STRETCH),
        window_source=GRAPHITE_WINDOW_SOURCE + " " + LCO_WINDOW_SOURCE,
        notes=__doc__,
    )
