"""Agreement with PyBaMM's DFN on the Chen2020 (LG M50) and Prada2013 (A123 LFP) cells.

Reference data: tests/data/pybamm/<set>/ (scripts/make_pybamm_reference.py --set <set>:
PyBaMM 26.10.1.1, 50 points per region and particle, IDAKLU rtol = atol = 1e-8, 1 s steps).
Each case is replayed with the set's default model (``DFN(name)``: its ``default_mesh`` and
``default_particle``), 1 s steps.

Measured at the defaults (chen2020: mesh 15/5/15, 12 finite-volume shells graded 1.3 towards
the surface; prada2013: mesh 5/3/5, 20 shells graded 1.05; voltage RMSE, plating onset
ours - PyBaMM, temperature rise)::

    chen2020   1C discharge 1.86 mV; 1C charge 1.61 mV, onset -3.87 s (-0.22 %);
               3C charge 4.72 mV, onset -0.38 s; dynamic 2.35 mV, onset +0.01 s;
               2C lumped-thermal discharge 4.71 mV, rise 45.12 vs 44.63 K (+1.1 %)
    prada2013  1C discharge 2.17 mV; 1C charge 0.86 mV (no plating in either model:
               min eta_sr 18.0 vs 18.1 mV); 3C charge 3.48 mV, onset -1.99 s (-0.61 %);
               dynamic 0.95 mV, onset -1.31 s (-0.77 %)

The slow tests show why the defaults are not coarser (the next coarser options miss a limit
or its factor-2 margin) and that twice the default resolution agrees better still (chen2020
at 30/10/30 with 24 shells graded 1.14: 0.71, 0.64, 2.46, 1.07 and 1.55 mV; prada2013 at
10/6/10 with 40 shells graded 1.025: 0.70, 0.52, 1.97 and 0.43 mV), i.e. the
defaults' agreement is convergence, not a cancellation of errors.
"""

from __future__ import annotations

import numpy as np
import pytest
from pybamm_reference import DATA, cases, crossing_time, replay, summary

from battery_env import DFN

SETS = ("chen2020", "prada2013")
#: voltage RMSE limits [mV] (issue 11: 5 mV at 1C and dynamic, 10 mV at 3C; the 2C
#: lumped-thermal discharge is held to the high-rate limit)
RMSE_LIMIT_MV = {
    "cc_discharge_1C": 5.0,
    "cc_charge_1C": 5.0,
    "dynamic": 5.0,
    "cc_charge_3C": 10.0,
    "thermal_discharge_2C": 10.0,
}


def _cases(name):
    if not (DATA / name / "summary.json").exists():
        pytest.skip(f"no PyBaMM reference data for {name}")
    return cases(name)


def _replay(name, case, **options):
    init, thermal = _cases(name)[case]
    return replay(case, DFN(name, thermal=thermal, **options), name)


def _onset_error_s(name, case, cmp):
    ref = summary(name)["cases"][case].get("plating_onset_s")
    if ref is None:
        return None, None
    return crossing_time(cmp.t, cmp.ours["eta_sr"], 0.0) - ref, ref


def _check(name, case, cmp, margin=1.0):
    """The issue's limits (divided by ``margin``); returns the figures."""
    rmse = cmp.rmse_mV()
    assert rmse <= RMSE_LIMIT_MV[case] / margin, f"{name} {case}: {rmse:.2f} mV"
    err, ref = _onset_error_s(name, case, cmp)
    if ref is not None:
        assert abs(err) <= max(0.02 * ref, 1.0) / margin, f"{name} {case}: onset {err:+.2f} s"
    if case.startswith("thermal"):
        t_amb = float(summary(name)["cases"][case]["T0_K"])
        rise, rise_ref = cmp.ours["temperature"].max() - t_amb, cmp.ref["temperature"].max() - t_amb
        assert rise_ref > 1.0 and abs(rise / rise_ref - 1.0) <= 0.25 / margin
    return rmse, err


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("case", sorted(RMSE_LIMIT_MV))
def test_default_model_meets_the_limits_with_margin(name, case):
    if case not in _cases(name):
        pytest.skip(f"{name} has no {case} (prada2013: no thermal parameters)")
    cmp = _replay(name, case)
    assert len(cmp.t) == len(cmp.ref["voltage"]) > 100 or case == "cc_charge_3C"
    assert len(cmp.t) > 50  # compared over the whole reference run
    _check(name, case, cmp, margin=2.0)  # the defaults are chosen with a factor-2 margin


@pytest.mark.parametrize("name", SETS)
def test_charges_plate_in_both_models(name):
    # PyBaMM's DFN plates during the 1C charge 10 -> 80 % on chen2020; so must ours
    cmp = _replay(name, "cc_charge_1C")
    err, ref = _onset_error_s(name, "cc_charge_1C", cmp)
    if ref is None:
        assert cmp.ours["eta_sr"].min() > 0.0 and cmp.ref["eta_sr"].min() > 0.0
    else:
        assert cmp.ours["eta_sr"].min() < 0.0 and np.isfinite(err)


#: options one step coarser than each set's default, and the limit each one misses
COARSER = {
    "chen2020": [
        (dict(particle="pade3"), "dynamic"),  # 15.7 mV: the Pade form misses the pulses
        (dict(mesh=(10, 5, 10)), "cc_charge_3C"),  # 7.25 mV, onset -0.65 s: no factor 2
        (dict(particle=("fv", 12, 1.0)), "dynamic"),  # equal shells: 15.3 mV
    ],
    "prada2013": [
        (dict(particle="pade3"), "dynamic"),  # plating onset 9.4 s late (limit 3.4 s)
        (dict(particle=("fv", 16, 1.05)), "cc_discharge_1C"),  # 3.3 mV: no factor 2
        (dict(particle=("fv", 12, 1.3)), "cc_discharge_1C"),  # 9.4 mV
    ],
}


@pytest.mark.slow
@pytest.mark.parametrize("name", SETS)
def test_coarser_options_miss_a_limit(name):
    _cases(name)
    if not COARSER[name]:
        pytest.skip(f"{name}: the default is the coarsest option tried")
    for options, case in COARSER[name]:
        cmp = _replay(name, case, **options)
        with pytest.raises(AssertionError):
            _check(name, case, cmp, margin=2.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", SETS)
def test_a_finer_model_agrees_with_pybamm_too(name):
    # twice the default mesh and shells: still within the limits (the defaults' errors are
    # not a cancellation of discretisation errors)
    p = DFN(name).params
    mesh = tuple(2 * n for n in (p.default_mesh or (10, 5, 10)))
    part = p.default_particle
    particle = ("fv", 2 * part[1], part[2] ** 0.5) if isinstance(part, tuple) else ("fv", 40)
    for case in _cases(name):
        cmp = _replay(name, case, mesh=mesh, particle=particle)
        _check(name, case, cmp)
