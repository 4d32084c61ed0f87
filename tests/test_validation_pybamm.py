"""Agreement with PyBaMM's DFN on the Marquis2019 cell (reference data in tests/data/pybamm).

Measured (default mesh 10/5/10, Pade particles, 1 s steps): voltage RMSE 0.32 mV (1C
discharge), 0.53 mV (1C charge), 2.8 mV (3C charge), 3.6 mV (7C discharge), 0.76 mV
(dynamic); plating onset -0.02 %, depletion -0.65 %, 2C temperature rise +0.2 %.
"""

import numpy as np
import pytest
from pybamm_reference import CASES, DATA, crossing_time, replay

pytestmark = pytest.mark.skipif(not DATA.exists(), reason="no PyBaMM reference data")

RMSE_LIMIT_MV = {
    "cc_discharge_1C": 5.0,
    "cc_charge_1C": 5.0,
    "dynamic": 5.0,
    "cc_charge_3C": 10.0,
    "cc_discharge_7C": 10.0,
    "thermal_discharge_2C": 5.0,
    "thermal_dynamic": 5.0,
}


def _available(case):
    return (DATA / f"{case}.csv").exists()


@pytest.mark.parametrize("case", sorted(RMSE_LIMIT_MV))
def test_voltage_rmse(case):
    if not _available(case):
        pytest.skip(f"{case}.csv not generated")
    cmp = replay(case)
    assert len(cmp.t) > 100
    assert cmp.rmse_mV() <= RMSE_LIMIT_MV[case]


def test_plating_onset_within_2_percent():
    cmp = replay("cc_charge_3C")
    ours = crossing_time(cmp.t, cmp.ours["eta_sr"], 0.0)
    ref = crossing_time(cmp.t, cmp.ref["eta_sr"], 0.0)
    assert np.isfinite(ref) and abs(ours / ref - 1.0) < 0.02


def test_electrolyte_depletion_within_2_percent():
    cmp = replay("cc_discharge_7C")
    ours = crossing_time(cmp.t, cmp.ours["ce_xL"], 150.0)
    ref = crossing_time(cmp.t, cmp.ref["ce_xL"], 150.0)
    assert np.isfinite(ref) and abs(ours / ref - 1.0) < 0.02


@pytest.mark.parametrize("case", [c for c in CASES if c.startswith("thermal")])
def test_temperature_rise_within_25_percent(case):
    if not _available(case):
        pytest.skip(f"{case}.csv not generated")
    cmp = replay(case)
    t_amb = 298.15
    ours = cmp.ours["temperature"].max() - t_amb
    ref = cmp.ref["temperature"].max() - t_amb
    assert ref > 0.1 and abs(ours / ref - 1.0) < 0.25
