"""PyBaMM's ``Prada2013`` set: the A123 LFP / graphite cell (2.3 A h).

Source: E. Prada, D. Di Domenico, Y. Creff, J. Bernard, V. Sauvant-Moynot, F. Huet, "A
Simplified Electrochemical and Thermal Aging Model of LiFePO4-Graphite Li-ion Batteries:
Power and Capacity Fade Simulations", J. Electrochem. Soc. 160 (2013) A616, as PyBaMM
26.10.1.1 encodes it in ``pybamm/input/parameters/lithium_ion/Prada2013.py`` (every number
below is copied from there). Prada et al. give no graphite OCP, so PyBaMM reuses the LG M50
graphite of Chen et al. (2020) (``graphite_LGM50_ocp_Chen2020``) and its exchange current
(k_n = 6.48e-7, E_k_n = 35000 J/mol); the LFP OCP is Afshar et al. (2017)
(``LFP_ocp_Afshar2017``), the LFP exchange current Kashkooli et al. (2017) (k_p = 6e-7,
E_k_p = 39570 J/mol); D_e = 2e-10 m^2/s constant and PyBaMM's
``electrolyte_conductivity_Prada2013`` (no temperature dependence); constant particle
diffusivities; entropic coefficients 0.

Details that bite: the cell runs at 298 K (PyBaMM's ambient, initial and "reference"
temperature) with 1200 mol/m^3 electrolyte, but the Arrhenius factors of both exchange-current
functions are written with 1/298.15 in PyBaMM, so T_ref = 298.15 here (T_ref enters nothing
else: every other activation energy and both entropic coefficients are 0). Bruggeman 1.5 for
the electrolyte and the solid; PyBaMM corrects sigma by (1 - porosity)^1.5 (0.64 and 0.574,
not the active fractions 0.58 and 0.374).

Geometry: plate 0.6 m x 0.3 m = 0.18 m^2; 1C = 2.3 A h / 0.18 m^2 = 12.778 A/m^2.

SOC (PyBaMM's ESOH, ``pybamm.lithium_ion.get_min_max_stoichiometries``): linear in the
stoichiometries between x = 0.017618 (0 %, OCV 2.0 V) and x = 0.810043 (100 %, OCV 3.6 V)
with the cyclable lithium of PyBaMM's initial concentrations (0.81 c_max,n and
0.0038 c_max,p): y = 0.703502 at 0 % and 0.003762 at 100 %.

Thermal: PyBaMM's set has no thermal parameters and none are invented here: the set is
isothermal only (heat_capacity and h are NaN, ``has_thermal`` is False; ``DFN("prada2013")``
is isothermal and ``thermal=True`` is refused).
"""

from __future__ import annotations

from .base import ParameterSet, constant_function
from .pybamm_materials import (
    FARADAY,
    R_GAS,
    electrolyte_conductivity_prada2013,
    graphite_lgm50_ocp_chen2020,
    lfp_ocp_afshar2017,
)

C_MAX_N = 30555.0
C_MAX_P = 22806.0
L_N, L_S, L_P = 34e-6, 25e-6, 80e-6
EPS_S_N, EPS_S_P = 0.58, 0.374
PLATE_AREA = 0.6 * 0.3
#: PyBaMM's ESOH stoichiometries (x_0, x_100, y_100, y_0) of this set (PyBaMM 26.10.1.1).
ESOH = (0.017617931791027226, 0.8100434952651947, 0.0037615921079256352, 0.7035020209291313)

#: Default mesh and particle model (tests/test_validation_chemistries.py gives the figures).
#: Pade-3 particles meet every voltage limit but put the dynamic profile's plating onset
#: 9.4 s late (the limit is 3.4 s): the graphite surface after a current step, which the
#: Pade form smooths. Graded shells need a fine inner grid too: at the end of the 1C
#: discharge the graphite surface reaches theta = 0.02, where U_n falls 34 V per unit
#: stoichiometry, so 12 shells graded 1.3 miss by 65 mV there (9.4 mV RMSE) and 16 shells
#: graded 1.05 keep no factor-2 margin (3.3 mV); 20 shells graded 1.05 do (2.2 mV). The x
#: mesh hardly matters (thin electrodes, c_e within 970-1430 mol/m^3): 4/2/4 meets the limits
#: as well as 10/5/10; 5/3/5 keeps five cells per electrode for the face values the
#: constraints read, at 0.15 ms per step.
DEFAULT_MESH = (5, 3, 5)
DEFAULT_PARTICLE = ("fv", 20, 1.05)

WINDOW_SOURCE = (
    "Prada2013 OCP fits (PyBaMM's functions of stoichiometry on [0, 1]): the LG M50 graphite "
    "fit of Chen et al. (2020), smooth and strictly decreasing on [0, 1] (2.384 V at 0, "
    "0.0920 V above x = 0.9), and the Afshar et al. (2017) LFP fit, strictly decreasing from "
    "3.908 V at 0 to 2.487 V at 1 (its exponential terms are the two ends of the LFP "
    "plateau). PyBaMM's ESOH window is x in [0.0176, 0.8100], y in [0.0038, 0.7035]: 100 % "
    "SOC puts the LFP at y = 0.0038, so any window narrower than the model's domain would "
    "exclude full charge. The windows are (0, 1), closed 1e-8 short of the ends where the "
    "exchange current vanishes."
)


def make() -> ParameterSet:
    x0, x100, _, _ = ESOH
    nan = float("nan")
    return ParameterSet(
        name="prada2013",
        L_n=L_N,
        L_s=L_S,
        L_p=L_P,
        R_n=5e-6,
        R_p=5e-8,
        eps_s_n=EPS_S_N,
        eps_s_p=EPS_S_P,
        eps_e_n=0.36,
        eps_e_s=0.45,
        eps_e_p=0.426,
        solid_frac_n=1.0 - 0.36,  # PyBaMM: (1 - porosity)^b_s
        solid_frac_p=1.0 - 0.426,
        brug=1.5,
        sigma_n=215.0,
        sigma_p=0.33795074,
        t_plus=0.36,
        F=FARADAY,
        R_gas=R_GAS,
        alpha=0.5,
        R_f_n=0.0,
        R_f_p=0.0,
        R_c=0.0,
        k_n=6.48e-7,
        k_p=6e-7,
        c_max_n=C_MAX_N,
        c_max_p=C_MAX_P,
        D_s_n=3e-15,
        D_s_p=5.9e-18,
        E_k_n=35000.0,
        E_k_p=39570.0,
        E_Ds_n=0.0,
        E_Ds_p=0.0,
        E_De=0.0,
        E_kappa=0.0,
        T_ref=298.15,
        c_e0=1200.0,
        T_amb=298.0,
        heat_capacity=nan,
        h=nan,
        n_li=EPS_S_N * L_N * 0.81 * C_MAX_N + EPS_S_P * L_P * 0.0038 * C_MAX_P,
        v_min=2.0,
        v_max=3.6,
        one_c=2.3 / PLATE_AREA,
        soc_theta_n_0=x0,
        soc_theta_n_100=x100,
        ocp_n=graphite_lgm50_ocp_chen2020(),
        ocp_p=lfp_ocp_afshar2017(),
        dUdT_n=constant_function("dU_n/dT [V/K]", 0.0),
        dUdT_p=constant_function("dU_p/dT [V/K]", 0.0),
        D_e=constant_function("D_e [m^2/s]", 2e-10),
        kappa=electrolyte_conductivity_prada2013(),
        heat_source="surface",
        theta_n_window=(1e-8, 1.0 - 1e-8),
        theta_p_window=(1e-8, 1.0 - 1e-8),
        window_source=WINDOW_SOURCE,
        notes=__doc__,
        default_mesh=DEFAULT_MESH,
        default_particle=DEFAULT_PARTICLE,
    )
