"""The 2016 fastDFN HEAD set (``param/params_LCO.m``), fastdfn_model_spec.md section 2.

Differences from the paper set: c_max,p from 274 mAh/g, n_li = 2.5 mol/m^2, film resistance
1e-3 Ohm m^2 on the negative only, c_e0 = 1000 mol/m^3. HEAD's own ``p.OneC`` (52.9 A/m^2)
is an artefact of an unreachable 4.7 V bracket end, so ``one_c`` here is the capacity between
OCV 3.105 V and 4.1 V (34.0 A h/m^2, theta_n 0.0095 -> 0.856), and SOC is linear in the bulk
negative stoichiometry over that window. Lumped mass corrected as in the paper set.
"""

from __future__ import annotations

from . import paper


def make():
    return paper.make().replace(
        name="fastdfn",
        R_f_n=1e-3,
        R_f_p=0.0,
        c_max_p=3.6e3 * 274 * 5010 / paper.F_FASTDFN,
        n_li=2.5,
        c_e0=1000.0,
        v_min=3.105,
        v_max=4.1,
        one_c=34.0,
        soc_theta_n_0=0.0095,
        soc_theta_n_100=0.856,
        notes=__doc__,
    )
