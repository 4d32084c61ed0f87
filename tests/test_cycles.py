"""Tests for battery_env.cycles: schedules, vehicle model, profile scaling."""

from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np
import pytest

from battery_env.cycles import (
    PAPER_K,
    VehicleModel,
    available_cycles,
    build_profile,
    load_cycle,
    paper_profiles,
    profile_stats,
    profile_table,
    repeat_cycle,
)

MPH = 0.44704  # m/s, exact

# From data/PROVENANCE.md: rows, T [s], max speed [m/s], distance [km], mean speed over T [m/s],
# max acceleration [m/s^2] (mph, mph/s for the EPA cycles; km/h, m/s^2 for WLTC).
README_TABLE = {
    "udds": (1370, 1369, 56.70 * MPH, 11.990, 19.59 * MPH, 3.3 * MPH),
    "us06": (601, 600, 80.30 * MPH, 12.888, 48.05 * MPH, 8.4 * MPH),
    "la92": (1436, 1435, 67.20 * MPH, 15.797, 24.63 * MPH, 6.9 * MPH),
    "sc03": (601, 600, 54.80 * MPH, 5.761, 21.48 * MPH, 5.1 * MPH),
    "hwfet": (766, 765, 59.90 * MPH, 16.507, 48.27 * MPH, 3.2 * MPH),
    "ftp75": (1875, 1874, 56.70 * MPH, 17.769, 21.21 * MPH, 3.3 * MPH),
    "wltc3b": (1801, 1800, 131.3 / 3.6, 23.266, 46.53 / 3.6, 1.67),
}

PAPER_KEYS_AND_LABELS = {
    "US06x3": "US06x3",
    "UDDSx2": "UDDSx2",
    "SC04x4": "SC03x4 (paper: SC04x4)",
    "LA92x2": "LA92x2",
    "DC1": "HWFETx2 (stand-in for DC1)",
    "DC2": "WLTC3b (stand-in for DC2)",
}


# -- schedules ---------------------------------------------------------------------------------
def test_available_cycles():
    assert available_cycles() == ("udds", "us06", "la92", "sc03", "hwfet", "ftp75", "wltc3b")


def test_package_data_is_shipped():
    data = resources.files("battery_env.cycles").joinpath("data")
    for name in available_cycles():
        assert data.joinpath(f"{name}.csv").is_file()
    assert "SC04" in data.joinpath("PROVENANCE.md").read_text()


@pytest.mark.parametrize("name", list(README_TABLE))
def test_schedules_match_provenance_table(name):
    rows, duration, vmax, dist_km, vmean, amax = README_TABLE[name]
    t, v = load_cycle(name)
    assert t.shape == v.shape == (rows,)
    assert t[0] == 0.0 and t[-1] == duration
    np.testing.assert_array_equal(np.diff(t), 1.0)
    assert v[0] == 0.0 and v[-1] == 0.0
    assert v.max() == pytest.approx(vmax, abs=1e-4)
    distance_km = float(np.sum(0.5 * (v[1:] + v[:-1]))) / 1000.0
    assert distance_km == pytest.approx(dist_km, rel=1e-3)
    assert distance_km * 1000.0 / duration == pytest.approx(vmean, rel=1e-3)
    assert np.max(np.diff(v)) == pytest.approx(amax, abs=0.05 * MPH if name != "wltc3b" else 0.005)


def test_udds_distance_is_11_990_km():
    t, v = load_cycle("udds")
    assert np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) == pytest.approx(11990.0, rel=1e-3)


def test_names_case_insensitive_and_sc04_alias():
    t1, v1 = load_cycle("US06")
    t2, v2 = load_cycle(" us06 ")
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(load_cycle("SC04")[1], load_cycle("sc03")[1])
    np.testing.assert_array_equal(load_cycle("WLTC_3b")[1], load_cycle("wltc3b")[1])
    np.testing.assert_array_equal(load_cycle("FTP-75")[1], load_cycle("ftp75")[1])


def test_load_cycle_returns_fresh_arrays():
    _, v = load_cycle("udds")
    v[:] = -1.0
    assert load_cycle("udds")[1].max() == pytest.approx(56.7 * MPH, abs=1e-4)


def test_ftp75_is_udds_plus_first_505_s():
    _, udds = load_cycle("udds")
    _, ftp = load_cycle("ftp75")
    np.testing.assert_array_equal(ftp[:1370], udds)
    np.testing.assert_array_equal(ftp[1370:], udds[1:506])


@pytest.mark.parametrize("name, n, rows", [("us06", 3, 1801), ("udds", 2, 2739), ("sc03", 4, 2401)])
def test_repeat_drops_duplicated_t0_rows(name, n, rows):
    t1, v1 = load_cycle(name)
    t, v = repeat_cycle(name, n)
    assert t.shape == v.shape == (rows,)
    np.testing.assert_array_equal(t, np.arange(rows))
    np.testing.assert_array_equal(v, np.concatenate([v1] + [v1[1:]] * (n - 1)))
    np.testing.assert_array_equal(repeat_cycle(name, 1)[1], v1)


def test_bad_names_and_arguments_raise_valueerror_naming_them():
    with pytest.raises(ValueError, match="^name: unknown drive cycle 'sc05'"):
        load_cycle("sc05")
    with pytest.raises(ValueError, match="^name"):
        load_cycle(6)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="^name"):
        repeat_cycle("nedc", 2)
    with pytest.raises(ValueError, match="^n:"):
        repeat_cycle("us06", 0)
    with pytest.raises(ValueError, match="^n:"):
        repeat_cycle("us06", 1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="^cycle"):
        build_profile("DC1", one_c=67.0)
    with pytest.raises(ValueError, match="^one_c"):
        build_profile("us06", one_c=0.0)
    with pytest.raises(ValueError, match="^k:"):
        build_profile("us06", one_c=67.0, k=-1.0)
    with pytest.raises(ValueError, match="^repeats"):
        build_profile("us06", 0, one_c=67.0)
    with pytest.raises(ValueError, match="^scale"):
        build_profile("us06", one_c=67.0, scale="energy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="^peak_c_rate"):
        build_profile("us06", one_c=67.0, scale="peak")
    with pytest.raises(ValueError, match="^peak_c_rate"):
        build_profile("us06", one_c=67.0, peak_c_rate=3.0)
    with pytest.raises(ValueError, match="^net_discharge_Ah_m2"):
        build_profile("us06", one_c=67.0, scale="none", net_discharge_Ah_m2=10.0)
    with pytest.raises(ValueError, match="^rest_s"):
        build_profile("us06", one_c=67.0, rest_s=-5)
    with pytest.raises(ValueError, match="^vehicle"):
        build_profile("us06", one_c=67.0, vehicle="EV")  # type: ignore[arg-type]


# -- vehicle model -----------------------------------------------------------------------------
def test_vehicle_defaults():
    veh = VehicleModel()
    assert (veh.mass_kg, veh.drag_coefficient, veh.frontal_area_m2) == (1600.0, 0.28, 2.3)
    assert (veh.rolling_resistance, veh.air_density_kg_m3, veh.gravity_m_s2) == (0.01, 1.2, 9.81)
    assert (veh.drivetrain_efficiency, veh.regen_share) == (0.9, 0.6)
    assert (veh.aux_power_W, veh.pack_energy_Wh) == (0.0, 18800.0)


def test_vehicle_hand_computed_powers_and_signs():
    # 0 -> 10 m/s in 1 s, cruise 1 s, 10 -> 0 m/s in 1 s.
    # aero = 0.5 * 1.2 * 0.28 * 2.3 = 0.3864 kg/m; rolling = 0.01 * 1600 * 9.81 = 156.96 N.
    veh = VehicleModel()
    speed = [0.0, 10.0, 10.0, 0.0]
    np.testing.assert_allclose(
        veh.tractive_force(speed), [16000 + 9.66 + 156.96, 38.64 + 156.96, -16000 + 9.66 + 156.96]
    )
    wheel = veh.wheel_power(speed)
    np.testing.assert_allclose(wheel, [80833.1, 1956.0, -79166.9])
    batt = veh.battery_power(speed)
    # traction: P / 0.9 (more than at the wheel); braking: 0.6 * 0.9 * P (less, negative)
    np.testing.assert_allclose(batt, [80833.1 / 0.9, 1956.0 / 0.9, -79166.9 * 0.54])
    assert batt[0] > wheel[0] > 0 and wheel[2] < batt[2] < 0
    np.testing.assert_allclose(veh.c_rate(speed), batt / 18800.0)
    assert veh.c_rate(speed)[0] == pytest.approx(4.7774, abs=1e-4)  # 1/h


def test_vehicle_regen_share_and_efficiency_limits():
    speed = [0.0, 10.0, 10.0, 0.0]
    wheel = VehicleModel().wheel_power(speed)
    no_regen = VehicleModel(regen_share=0.0).battery_power(speed)
    assert no_regen[2] == 0.0 and no_regen[0] > 0
    ideal = VehicleModel(regen_share=1.0, drivetrain_efficiency=1.0).battery_power(speed)
    np.testing.assert_allclose(ideal, wheel)
    aux = VehicleModel(aux_power_W=500.0).battery_power(speed)
    np.testing.assert_allclose(aux - VehicleModel().battery_power(speed), 500.0)
    halved = VehicleModel(pack_energy_Wh=9400.0).c_rate(speed)
    np.testing.assert_allclose(halved, 2.0 * VehicleModel().c_rate(speed))


def test_vehicle_energy_balance_over_a_cycle():
    # Inertial energy telescopes to zero over a cycle from rest to rest, so the wheel energy
    # is the aerodynamic plus rolling-resistance work.
    veh = VehicleModel()
    _, v = load_cycle("us06")
    vbar = 0.5 * (v[1:] + v[:-1])
    road = 0.3864 * vbar**3 + 156.96 * vbar * (vbar > 0)
    assert np.sum(veh.wheel_power(v)) == pytest.approx(np.sum(road), rel=1e-10)
    # rolling: 156.96 N * 12.888 km = 0.562 kWh; aero 1.065 kWh
    assert 156.96 * np.sum(vbar) / 3.6e6 == pytest.approx(156.96 * 12888.0 / 3.6e6, rel=1e-3)
    assert np.sum(veh.wheel_power(v)) / 3.6e6 == pytest.approx(1.627, abs=1e-3)  # kWh


def test_vehicle_validation():
    with pytest.raises(ValueError, match="^regen_share"):
        VehicleModel(regen_share=1.5)
    with pytest.raises(ValueError, match="^drivetrain_efficiency"):
        VehicleModel(drivetrain_efficiency=0.0)
    with pytest.raises(ValueError, match="^pack_energy_Wh"):
        VehicleModel(pack_energy_Wh=-1.0)
    with pytest.raises(ValueError, match="^mass_kg"):
        VehicleModel(mass_kg=float("nan"))
    with pytest.raises(ValueError, match="^speed_mps"):
        VehicleModel().c_rate([3.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        VehicleModel().mass_kg = 2000.0  # type: ignore[misc]


def test_us06_peak_is_5c_with_default_vehicle():
    _, v = load_cycle("us06")
    c = VehicleModel().c_rate(v)
    assert c.shape == (600,)
    assert c.max() == pytest.approx(5.0, rel=0.02)
    # measured: 5.0041C over [299, 300) s (72.1 -> 74.9 mph, 2.8 mph/s at 73.5 mph)
    assert c.max() == pytest.approx(5.004, abs=5e-4)
    assert int(np.argmax(c)) == 299
    assert c.min() == pytest.approx(-1.566, abs=5e-4)  # peak regenerative charge
    assert profile_stats(build_profile("us06", one_c=67.0, scale="none")).peak_discharge_c == (
        pytest.approx(5.004, abs=5e-4)
    )


# -- profiles ----------------------------------------------------------------------------------
@pytest.mark.parametrize("k", PAPER_K)
def test_paper_scaling_reproduces_net_discharge_for_all_six(k):
    profiles = paper_profiles(k, 67.0)
    assert {key: p.name for key, p in profiles.items()} == PAPER_KEYS_AND_LABELS
    for p in profiles.values():
        assert p.net_discharge_Ah_m2 == pytest.approx(0.4 * k * 35.0, rel=1e-12)
        assert np.sum(p.current_A_m2) / 3600.0 == pytest.approx(0.4 * k * 35.0, rel=1e-12)
        assert p.scale == "paper" and p.k == k and p.one_c == 67.0


def test_paper_profiles_shapes_and_distances():
    p = paper_profiles(1.0, 67.0)
    assert {key: len(prof) for key, prof in p.items()} == {
        "US06x3": 1800,
        "UDDSx2": 2738,
        "SC04x4": 2400,
        "LA92x2": 2870,
        "DC1": 1530,
        "DC2": 1800,
    }
    assert p["UDDSx2"].distance_km == pytest.approx(2 * 11.990, rel=1e-3)
    assert p["SC04x4"].cycle == "sc03" and p["SC04x4"].repeats == 4
    assert p["DC1"].cycle == "hwfet" and p["DC2"].cycle == "wltc3b"
    np.testing.assert_array_equal(p["US06x3"].t_s, np.arange(1800.0))


def test_paper_scaling_is_linear_in_k_and_independent_of_one_c():
    a = build_profile("la92", 2, one_c=67.0, k=1.0)
    b = build_profile("la92", 2, one_c=67.0, k=1.4)
    c = build_profile("la92", 2, one_c=24.0, k=1.0)
    np.testing.assert_allclose(b.current_A_m2, 1.4 * a.current_A_m2, rtol=1e-13)
    np.testing.assert_allclose(c.current_A_m2, a.current_A_m2, rtol=1e-13)
    # the shape is the vehicle model's: a positive multiple of it
    raw = VehicleModel().c_rate(repeat_cycle("la92", 2)[1]) * 67.0
    np.testing.assert_allclose(a.current_A_m2, a.scale_factor * raw, rtol=1e-13)
    assert a.scale_factor > 0
    alt = build_profile("la92", 2, one_c=67.0, net_discharge_Ah_m2=0.4 * 67.0, k=1.2)
    assert alt.net_discharge_Ah_m2 == pytest.approx(1.2 * 0.4 * 67.0, rel=1e-12)


def test_us06x3_at_1p4_stats():
    # 1.4 * 14 A h/m^2 over three US06: the 5.004C vehicle peak becomes 4.121C at one_c = 67.
    s = profile_stats(paper_profiles(1.4, 67.0)["US06x3"])
    assert s.duration_s == 1800.0
    assert s.distance_km == pytest.approx(3 * 12.888, rel=1e-3)
    assert s.net_discharge_Ah_m2 == pytest.approx(19.6, rel=1e-12)
    assert s.discharge_Ah_m2 - s.charge_Ah_m2 == pytest.approx(19.6, rel=1e-12)
    assert s.peak_discharge_c == pytest.approx(4.121, abs=1e-3)
    assert s.peak_charge_c == pytest.approx(1.289, abs=1e-3)
    assert s.rms_c == pytest.approx(1.039, abs=1e-3)


def test_peak_and_none_scaling():
    p = build_profile("udds", 2, one_c=24.0, scale="peak", peak_c_rate=3.0)
    assert np.max(np.abs(p.current_A_m2)) == pytest.approx(72.0, rel=1e-13)
    p14 = build_profile("udds", 2, one_c=24.0, scale="peak", peak_c_rate=3.0, k=1.4)
    assert np.max(np.abs(p14.current_A_m2)) == pytest.approx(1.4 * 72.0, rel=1e-13)
    raw = build_profile("us06", one_c=67.0, scale="none")
    _, v = load_cycle("us06")
    np.testing.assert_allclose(raw.current_A_m2, 67.0 * VehicleModel().c_rate(v), rtol=1e-14)
    assert raw.scale_factor == 1.0
    assert raw.current_A_m2.max() == pytest.approx(5.004 * 67.0, abs=0.05)


def test_regen_intervals_are_charging_and_idle_is_zero():
    p = build_profile("us06", one_c=67.0)
    _, v = load_cycle("us06")
    decel = np.diff(v) < -0.5  # hard braking: well beyond the road load
    accel = np.diff(v) > 0.5
    assert np.all(p.current_A_m2[decel] < 0) and np.all(p.current_A_m2[accel] > 0)
    idle = (v[1:] == 0) & (v[:-1] == 0)
    assert idle.sum() > 0 and np.all(p.current_A_m2[idle] == 0.0)


def test_rest_and_current_at():
    p = build_profile("sc03", 4, one_c=67.0, rest_s=486)
    assert len(p) == 2400 + 486 and p.duration_s == 2886.0 and p.rest_s == 486
    assert np.all(p.current_A_m2[2400:] == 0.0) and np.all(p.speed_mps[2400:] == 0.0)
    assert p.net_discharge_Ah_m2 == pytest.approx(14.0, rel=1e-12)
    i = p.current_A_m2
    assert p.current_at(100.0) == i[100] and p.current_at(100.999) == i[100]
    np.testing.assert_array_equal(p.current_at([0.0, 1.5, 5000.0]), [i[0], i[1], 0.0])
    with pytest.raises(ValueError, match="^t_s"):
        p.current_at(-1.0)
    assert build_profile("sc03", 4, one_c=67.0).name == "SC03x4"
    assert build_profile("sc04", 1, one_c=67.0).name == "SC03"


def test_profile_arrays_are_read_only():
    p = build_profile("hwfet", 2, one_c=67.0)
    with pytest.raises(ValueError):
        p.current_A_m2[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.name = "x"  # type: ignore[misc]


def test_profile_stats_and_table():
    p = build_profile("wltc3b", one_c=67.0, k=1.4)
    s = profile_stats(p)
    assert s.name == "WLTC3b" and s.duration_s == 1800.0
    assert s.distance_km == pytest.approx(23.266, rel=1e-3)
    assert s.peak_discharge_c == pytest.approx(p.current_A_m2.max() / 67.0)
    assert s.peak_charge_c == pytest.approx(-p.current_A_m2.min() / 67.0) and s.peak_charge_c > 0
    # the C-rates follow the one_c argument
    s24 = profile_stats(p, one_c=24.0)
    assert s24.rms_c == pytest.approx(s.rms_c * 67.0 / 24.0)
    assert s24.net_discharge_Ah_m2 == s.net_discharge_Ah_m2
    assert set(s.as_dict()) >= {"peak_discharge_c", "peak_charge_c", "rms_c", "distance_km"}
    table = profile_table(paper_profiles(1.4, 67.0))
    lines = table.splitlines()
    assert len(lines) == 2 + 6
    assert lines[4].startswith("| SC03x4 (paper: SC04x4) | 2400 | 23.043 |")
