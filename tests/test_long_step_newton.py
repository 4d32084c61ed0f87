"""Newton of the long steps' checked internal steps: the pore-wall fluxes' looser stopping
test (longstep.FLUX_TOL_FACTOR) and the event location's last step."""

from __future__ import annotations

import numpy as np
import pytest

from battery_env import DFN
from battery_env.model import longstep


def _discharge(m: DFN, monkeypatch, factor: float):
    """A full 1C discharge from 100 % with ``FLUX_TOL_FACTOR = factor``: the segment and the
    kept factorisation's Newton counts."""
    monkeypatch.setattr(longstep, "FLUX_TOL_FACTOR", factor)
    made = []
    new_keep = longstep._new_keep
    monkeypatch.setattr(longstep, "_new_keep", lambda mm: made.append(new_keep(mm)) or made[-1])
    seg = m.simulate_until(m.initial_state(soc=1.0), m.one_c, 20000.0, stop="voltage")
    return seg, made[-1].counts


def test_flux_tolerance_saves_newton_iterations_at_the_same_accuracy(monkeypatch):
    """chen2020, 1C discharge: with the fluxes tested to 10x the tolerance at least 20 % fewer
    Newton iterations and residual assemblies than with every unknown alike (measured 217 ->
    157, 222 -> 163), the same event within 0.05 s, and the voltage within 1 mV of 1 s
    stepping (measured 0.149 mV; 0.181 mV alike)."""
    m = DFN("chen2020", thermal=False)
    alike, c_alike = _discharge(m, monkeypatch, 1.0)
    seg, c = _discharge(m, monkeypatch, 10.0)
    assert c["iterations"] <= 0.8 * c_alike["iterations"]
    assert c["assemblies"] <= 0.8 * c_alike["assemblies"]
    assert seg.event == alike.event == "voltage_min"
    assert abs(seg.time - alike.time) < 0.05
    s = m.initial_state(soc=1.0)
    volts = [m.outputs(s).voltage]
    while len(volts) <= int(seg.time) + 1:
        s, o = m.step(s, m.one_c, 1.0)
        volts.append(o.voltage)
    t = seg.trajectory["time"]
    dev = np.abs(seg.trajectory["voltage"] - np.interp(t, np.arange(len(volts)), volts))
    assert float(np.max(dev)) < 1e-3


def test_flux_tolerance_factor_one_is_the_rule_before(monkeypatch):
    """``meta[KEEP_JTOL]`` 1 and 0 (the meta default) give the same Newton: the same counts and the
    same end state bit for bit (marquis2019, 1C discharge)."""
    m = DFN("marquis2019", thermal=False)
    a, ca = _discharge(m, monkeypatch, 1.0)
    b, cb = _discharge(m, monkeypatch, 0.0)
    assert ca == cb
    assert np.array_equal(a.state.x, b.state.x) and np.array_equal(a.state.z, b.state.z)


def test_thermal_models_test_the_fluxes_alike(monkeypatch):
    """The thermal model's heat source reads the fluxes: its long steps keep every unknown at
    the tolerance whatever FLUX_TOL_FACTOR (fastdfn thermal, 1C discharge: equal counts)."""
    m = DFN("fastdfn", thermal=True)
    _, c1 = _discharge(m, monkeypatch, 1.0)
    _, c10 = _discharge(m, monkeypatch, 10.0)
    assert c1 == c10


@pytest.mark.parametrize("name", ["chen2020", "marquis2019"])
def test_event_lands_on_the_cut_off(name):
    """The located cut-off of a full 1C discharge ends within 10 uV above v_min (the bracket
    of 0.01 s alone allows up to 0.02 mV on chen2020's slope at the cut-off), found in three
    re-steps (four with the former regula falsi)."""
    m = DFN(name, thermal=False)
    seg = m.simulate_until(m.initial_state(soc=1.0), m.one_c, 20000.0, stop="voltage")
    assert seg.event == "voltage_min"
    assert 0.0 <= seg.outputs.voltage - m.params.v_min < 1e-5
    assert seg.n_event_steps <= 3  # the first trial, one just before, one just past


def test_event_location_estimate():
    """The event location's estimate of the zero: the quadratic through three evenly spread
    margins (g = 1 - t^2 at t = -1, 0, 2 gives 1 exactly), the line through the closest two
    when they are spread unevenly, the secant of the bracket when the third point is
    missing."""
    root = longstep._bracket_root
    assert abs(root(1.0, -3.0, 2.0, -1.0, 0.0) - 1.0) < 1e-14
    # g = 1 - t near 0 (the points at -0.01 and 0), bent far away: the local line
    assert abs(root(1.0, -50.0, 20.0, -0.01, 1.01) - 1.0) < 1e-12
    assert root(1.0, -3.0, 2.0, np.nan, 0.0) == 2.0 * 1.0 / 4.0
    # through (0, 1), (2, -1), (-1, 0): 1 + t/3 - 2 t^2/3, zeros -1 and 1.5
    assert abs(root(1.0, -1.0, 2.0, -1.0, 0.0) - 1.5) < 1e-14
