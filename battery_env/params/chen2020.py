"""PyBaMM's ``Chen2020`` set: the LG M50 21700 cell (NMC811 / graphite-SiOx modelled as graphite).

Source: C.-H. Chen, F. Brosa Planella, K. O'Regan, D. Gastol, W. D. Widanage, E. Kendrick,
"Development of Experimental Techniques for Parameterization of Multi-scale Lithium-ion
Battery Models", J. Electrochem. Soc. 167 (2020) 080534, as PyBaMM 26.10.1.1 encodes it in
``pybamm/input/parameters/lithium_ion/Chen2020.py`` (every number below is copied from
there; the electrolyte functions are Nyman et al., Electrochim. Acta 53 (2008) 6356).

Material functions (:mod:`battery_env.params.pybamm_materials`): PyBaMM's
``graphite_LGM50_ocp_Chen2020`` and ``nmc_LGM50_ocp_Chen2020`` OCPs, entropic coefficients
0 (PyBaMM's), ``electrolyte_diffusivity_Nyman2008`` and ``electrolyte_conductivity_Nyman2008``
(no temperature dependence: E_De = E_kappa = 0), constant particle diffusivities (no
Arrhenius term: E_Ds = 0). Exchange currents m_ref exp(E_r/R (1/298.15 - 1/T))
sqrt(c_e c_s (c_max - c_s)): k_n = 6.48e-7, E_k_n = 35000 J/mol; k_p = 3.42e-6,
E_k_p = 17800 J/mol. Solid conductivities without a Bruggeman correction (PyBaMM's electrode
Bruggeman coefficient is 0: solid_frac = 1); electrolyte Bruggeman 1.5 in every region.

Geometry: plate 0.065 m x 1.58 m = 0.1027 m^2; 1C = 5 A h / 0.1027 m^2 = 48.685 A/m^2.

SOC (PyBaMM's ESOH, ``pybamm.lithium_ion.get_min_max_stoichiometries``): linear in the
stoichiometries between x = 0.026346 (0 %, OCV 2.5 V) and x = 0.910618 (100 %, OCV 4.2 V) with
the cyclable lithium of PyBaMM's initial concentrations (29866 and 17038 mol/m^3):
y = 0.853975 at 0 % and 0.263845 at 100 %.

Lumped thermal model, PyBaMM's ``{"thermal": "lumped"}`` with this set's values:
rho c_p dT/dt = (Q - h A_cool (T - T_amb)) / V_cell with rho c_p the thickness average of
the five layers (collectors 12 and 16 um included) and the parameter "Cell volume [m3]"
V_cell = 2.42e-5 m^3 (17 % more than plate area x 200.8 um). Per plate area:
heat_capacity = rho c_p V_cell / A = 416.5 J/(m^2 K) and h = 10 W/(m^2 K) x 0.00531 m^2
cooling area / 0.1027 m^2 = 0.517 W/(m^2 K): the small cooling area makes the cell heat by
about 45 K in a 2C discharge. The reaction heat takes the OCP at the particle surface, as
PyBaMM's lumped model does.
"""

from __future__ import annotations

from .base import ParameterSet, constant_function
from .pybamm_materials import (
    FARADAY,
    R_GAS,
    electrolyte_conductivity_nyman2008,
    electrolyte_diffusivity_nyman2008,
    graphite_lgm50_ocp_chen2020,
    nmc_lgm50_ocp_chen2020,
)

C_MAX_N = 33133.0
C_MAX_P = 63104.0
L_N, L_S, L_P = 85.2e-6, 12e-6, 75.6e-6
L_CC_N, L_CC_P = 12e-6, 16e-6
EPS_S_N, EPS_S_P = 0.75, 0.665
PLATE_AREA = 0.065 * 1.58
#: PyBaMM's ESOH stoichiometries (x_0, x_100, y_100, y_0) of this set (PyBaMM 26.10.1.1).
ESOH = (0.02634579027064577, 0.9106180466524094, 0.2638452245913298, 0.853974674630047)

#: Default mesh and particle model: the coarsest tried that meets the PyBaMM validation limits
#: with a factor >= 2 margin (tests/test_validation_chemistries.py gives the figures). Pade-3
#: particles miss the dynamic profile (15.7 mV RMSE at any x mesh: a -2C -> +3C step leaves
#: a surface layer in the NMC particle, sqrt(D t) = 63 nm after 1 s, that the Pade form cannot
#: represent), equal-width shells need ~60 of them; 12 shells graded 1.3 per shell towards
#: the surface (outer shell 70-79 nm, the inner one 17.9x wider) do it at 0.27 ms per step.
DEFAULT_MESH = (15, 5, 15)
DEFAULT_PARTICLE = ("fv", 12, 1.3)

WINDOW_SOURCE = (
    "Chen2020 OCP fits (graphite and NMC811, PyBaMM's functions of stoichiometry on [0, 1]): "
    "Chen et al. fitted them to half-cell pseudo-OCV data covering the cell's operating "
    "range, PyBaMM's ESOH window x in [0.0263, 0.9106], y in [0.2638, 0.8540]; both fits are "
    "smooth, bounded and strictly decreasing on all of [0, 1] (U_n from 2.384 V at 0 to "
    "0.0920 V, flat above x = 0.9; U_p from 4.679 V to 3.487 V), and PyBaMM evaluates them "
    "wherever a DFN run takes the surface stoichiometries (a 3C charge takes the graphite "
    "surface next to the separator far past x_100). So the windows are the model's domain "
    "(0, 1), closed 1e-8 short of the ends where the exchange current vanishes; outside the "
    "ESOH window the fits are extrapolations of the data."
)


def make() -> ParameterSet:
    rho_cp_L = (
        8960.0 * 385.0 * L_CC_N
        + 1657.0 * 700.0 * L_N
        + 397.0 * 700.0 * L_S
        + 3262.0 * 700.0 * L_P
        + 2700.0 * 897.0 * L_CC_P
    )
    L_total = L_CC_N + L_N + L_S + L_P + L_CC_P
    x0, x100, _, _ = ESOH
    return ParameterSet(
        name="chen2020",
        L_n=L_N,
        L_s=L_S,
        L_p=L_P,
        R_n=5.86e-6,
        R_p=5.22e-6,
        eps_s_n=EPS_S_N,
        eps_s_p=EPS_S_P,
        eps_e_n=0.25,
        eps_e_s=0.47,
        eps_e_p=0.335,
        solid_frac_n=1.0,  # PyBaMM's electrode Bruggeman coefficient 0: sigma_eff = sigma
        solid_frac_p=1.0,
        brug=1.5,
        sigma_n=215.0,
        sigma_p=0.18,
        t_plus=0.2594,
        F=FARADAY,
        R_gas=R_GAS,
        alpha=0.5,
        R_f_n=0.0,
        R_f_p=0.0,
        R_c=0.0,
        k_n=6.48e-7,
        k_p=3.42e-6,
        c_max_n=C_MAX_N,
        c_max_p=C_MAX_P,
        D_s_n=3.3e-14,
        D_s_p=4e-15,
        E_k_n=35000.0,
        E_k_p=17800.0,
        E_Ds_n=0.0,
        E_Ds_p=0.0,
        E_De=0.0,
        E_kappa=0.0,
        T_ref=298.15,
        c_e0=1000.0,
        T_amb=298.15,
        heat_capacity=rho_cp_L / L_total * 2.42e-5 / PLATE_AREA,
        h=10.0 * 0.00531 / PLATE_AREA,
        n_li=EPS_S_N * L_N * 29866.0 + EPS_S_P * L_P * 17038.0,
        v_min=2.5,
        v_max=4.2,
        one_c=5.0 / PLATE_AREA,
        soc_theta_n_0=x0,
        soc_theta_n_100=x100,
        ocp_n=graphite_lgm50_ocp_chen2020(),
        ocp_p=nmc_lgm50_ocp_chen2020(),
        dUdT_n=constant_function("dU_n/dT [V/K]", 0.0),
        dUdT_p=constant_function("dU_p/dT [V/K]", 0.0),
        D_e=electrolyte_diffusivity_nyman2008(),
        kappa=electrolyte_conductivity_nyman2008(),
        heat_source="surface",
        theta_n_window=(1e-8, 1.0 - 1e-8),
        theta_p_window=(1e-8, 1.0 - 1e-8),
        window_source=WINDOW_SOURCE,
        notes=__doc__,
        default_mesh=DEFAULT_MESH,
        default_particle=DEFAULT_PARTICLE,
    )
