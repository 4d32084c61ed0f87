"""Tests for battery_env.constraints."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from battery_env import constraints
from battery_env.constraints import Constraint, ConstraintSet
from battery_env.model.outputs import SCALAR_OUTPUTS, Outputs

# A plausible state near the end of a fast charge: plating (eta_sr < 0), the positive
# electrode surface close to depletion at x = L, electrolyte above its minimum everywhere.
SCALARS = {
    "time": 120.0,
    "current": -134.0,
    "voltage": 4.05,
    "temperature": 305.15,
    "soc": 0.71,
    "ocv": 3.92,
    "power": -542.7,
    "eta_sr": -0.012,
    "ce_x0": 2650.0,
    "ce_xL": 180.0,
    "theta_n_x0": 0.62,
    "theta_n_xLn": 0.87,
    "theta_p_xLnLs": 0.55,
    "theta_p_xL": 0.48,
    "ce_min": 180.0,
    "ce_max": 2650.0,
}


@pytest.fixture(params=["mapping", "outputs"])
def record(request):
    """The same scalars as a plain dict and as the model's Outputs object."""
    if request.param == "mapping":
        return dict(SCALARS)
    return Outputs(dict(SCALARS), {"x": np.linspace(0.0, 1.0, 3)})


def test_scalars_fixture_covers_all_model_outputs():
    assert set(SCALARS) == set(SCALAR_OUTPUTS)


# -- Constraint --------------------------------------------------------------------------------
def test_margin_signs_lower_and_upper(record):
    lo = Constraint("ce_xL_min", "ce_xL", "lower", 150.0)
    hi = Constraint("ce_x0_max", "ce_x0", "upper", 3000.0)
    assert lo.margin(record) == pytest.approx(30.0)  # 180 - 150
    assert hi.margin(record) == pytest.approx(350.0)  # 3000 - 2650
    plate = Constraint("eta_sr_min", "eta_sr", "lower", 0.0)
    assert plate.margin(record) == pytest.approx(-0.012)
    assert not plate.satisfied(record)
    assert lo.sign == 1.0 and hi.sign == -1.0


def test_unit_defaults_to_the_output_unit_and_can_be_given():
    assert Constraint("a", "ce_xL", "lower", 150).unit == "mol/m^3"
    assert Constraint("a", "temperature", "upper", 318.15).unit == "K"
    assert Constraint("a", "theta_n_x0", "upper", 0.9).unit == "-"
    assert Constraint("a", "voltage", "upper", 4.2, unit="volt").unit == "volt"


def test_constraint_validation_names_the_argument():
    with pytest.raises(ValueError, match="^bound"):
        Constraint("v", "voltage", "max", 4.2)
    with pytest.raises(ValueError, match="^limit"):
        Constraint("v", "voltage", "upper", math.inf)
    with pytest.raises(ValueError, match="^limit"):
        Constraint("v", "voltage", "upper", float("nan"))
    with pytest.raises(ValueError, match="^output"):
        Constraint("v", "cell_voltage", "upper", 4.2)
    with pytest.raises(ValueError, match="^name"):
        Constraint("", "voltage", "upper", 4.2)
    with pytest.raises(TypeError, match="^limit"):
        Constraint("v", "voltage", "upper", "4.2")
    with pytest.raises(TypeError, match="^hard"):
        Constraint("v", "voltage", "upper", 4.2, hard="yes")


def test_constraint_is_frozen_and_limit_is_float():
    c = Constraint("v", "voltage", "upper", 4)
    assert isinstance(c.limit, float) and c.limit == 4.0
    with pytest.raises(AttributeError):
        c.limit = 4.1  # type: ignore[misc]


def test_missing_output_raises_keyerror():
    c = Constraint.at_most("voltage", 4.2)
    with pytest.raises(KeyError, match="voltage"):
        c.margin({"current": 1.0})
    with pytest.raises(KeyError, match="voltage"):
        c.margin(object())


# -- the provided sets -------------------------------------------------------------------------
def test_paper_set_limits_and_names():
    cs = constraints.paper()
    assert len(cs) == 15
    assert all(c.hard for c in cs)
    expected = {
        "theta_n_x0_min": 0.01,
        "theta_n_x0_max": 0.9,
        "theta_n_xLn_min": 0.01,
        "theta_n_xLn_max": 0.9,
        "theta_p_xLnLs_min": 0.5,
        "theta_p_xLnLs_max": 0.99,
        "theta_p_xL_min": 0.5,
        "theta_p_xL_max": 0.99,
        "ce_x0_min": 150.0,
        "ce_x0_max": 3000.0,
        "ce_xL_min": 150.0,
        "ce_xL_max": 3000.0,
        "temperature_min": 273.15,
        "temperature_max": 318.15,
        "eta_sr_min": 0.0,
    }
    assert dict(zip(cs.names, cs.limits, strict=True)) == expected
    for c in cs:
        assert c.bound == ("lower" if c.name.endswith("_min") else "upper")
    assert set(cs.outputs) == {
        "theta_n_x0",
        "theta_n_xLn",
        "theta_p_xLnLs",
        "theta_p_xL",
        "ce_x0",
        "ce_xL",
        "temperature",
        "eta_sr",
    }


def test_paper_margins_costs_violations(record):
    cs = constraints.paper()
    m = cs.margins(record)
    assert list(m) == list(cs.names)
    assert m["theta_n_xLn_max"] == pytest.approx(0.03)  # 0.9 - 0.87
    assert m["theta_p_xL_min"] == pytest.approx(-0.02)  # 0.48 - 0.5
    assert m["ce_xL_min"] == pytest.approx(30.0)
    assert m["temperature_max"] == pytest.approx(13.0)  # 318.15 - 305.15
    assert m["temperature_min"] == pytest.approx(32.0)
    assert m["eta_sr_min"] == pytest.approx(-0.012)
    costs = cs.costs(record)
    assert costs["eta_sr_min"] == pytest.approx(0.012)
    assert costs["theta_p_xL_min"] == pytest.approx(0.02)
    assert sum(v > 0 for v in costs.values()) == 2
    assert cs.cost(record) == pytest.approx(0.032)
    assert cs.violated(record) == ["theta_p_xL_min", "eta_sr_min"]
    assert not cs.satisfied(record)
    assert cs.worst(record) == ("theta_p_xL_min", pytest.approx(-0.02))


def test_voltage_only_plating_cccv(record):
    vo = constraints.voltage_only()
    assert vo.names == ("voltage_min", "voltage_max")
    assert tuple(vo.limits) == (2.8, 3.9)
    assert vo.margins(record) == {
        "voltage_min": pytest.approx(1.25),
        "voltage_max": pytest.approx(-0.15),
    }
    assert constraints.cccv().margins(record) == {"voltage_max": pytest.approx(0.15)}
    assert constraints.cccv(4.0).violated(record) == ["voltage_max"]
    assert constraints.plating().names == ("eta_sr_min",)
    assert constraints.voltage_only(3.0, 4.1).satisfied(record)
    with pytest.raises(ValueError, match="^v_min"):
        constraints.voltage_only(4.0, 3.0)
    with pytest.raises(ValueError, match="^v_max"):
        constraints.voltage_only(2.8, math.nan)


# -- ConstraintSet behaviour -------------------------------------------------------------------
def test_duplicate_names_rejected():
    with pytest.raises(ValueError, match="^constraints.*eta_sr_min"):
        ConstraintSet([Constraint.at_least("eta_sr", 0.0), Constraint.at_least("eta_sr", 0.01)])
    with pytest.raises(ValueError, match="duplicate"):
        constraints.paper() + constraints.plating()
    with pytest.raises(TypeError):
        ConstraintSet(["voltage_max"])  # type: ignore[list-item]


def test_combination_selection_and_membership():
    cs = constraints.plating() + constraints.voltage_only()
    assert cs.names == ("eta_sr_min", "voltage_min", "voltage_max")
    assert cs.outputs == ("eta_sr", "voltage")
    np.testing.assert_array_equal(cs.index, [0, 1, 1])
    np.testing.assert_array_equal(cs.signs, [1.0, 1.0, -1.0])
    assert cs["voltage_max"].limit == 3.9
    assert cs[0].name == "eta_sr_min"
    assert cs[1:].names == ("voltage_min", "voltage_max")
    assert cs[["voltage_max", "eta_sr_min"]].names == ("voltage_max", "eta_sr_min")
    assert cs.select("voltage_max").names == ("voltage_max",)
    assert cs.drop("voltage_min").names == ("eta_sr_min", "voltage_max")
    assert "voltage_min" in cs and "ce_xL_min" not in cs
    assert cs["eta_sr_min"] in cs
    c = Constraint.at_most("temperature", 318.15)
    assert (cs + c).names[-1] == "temperature_max"
    assert (c + cs).names[0] == "temperature_max"
    with pytest.raises(KeyError):
        cs["ce_xL_min"]
    with pytest.raises(ValueError, match="^names"):
        cs.select("ce_xL_min")


def test_with_limits_and_replace_return_new_sets(record):
    base = constraints.paper()
    cs = base.with_limits(temperature_max=303.15, ce_xL_min=200.0)
    assert base["temperature_max"].limit == 318.15  # original unchanged
    assert cs["temperature_max"].limit == 303.15
    m = cs.margins(record)
    assert m["temperature_max"] == pytest.approx(-2.0)
    assert m["ce_xL_min"] == pytest.approx(-20.0)
    assert cs.with_limits({"eta_sr_min": -0.02})["eta_sr_min"].limit == -0.02
    with pytest.raises(ValueError, match="^limits"):
        base.with_limits(voltage_max=4.2)
    with pytest.raises(ValueError, match="^limit"):
        base.with_limits(ce_xL_min=math.nan)
    soft = base.replace("eta_sr_min", hard=False, limit=0.005)
    assert not soft["eta_sr_min"].hard and soft["eta_sr_min"].limit == 0.005
    moved = base.replace("ce_xL_min", output="ce_min")
    assert moved["ce_xL_min"].output == "ce_min" and moved["ce_xL_min"].unit == "mol/m^3"
    with pytest.raises(ValueError, match="^name"):
        base.replace("nope", limit=1.0)


def test_hard_only_and_soft_subsets(record):
    cs = constraints.paper().replace("eta_sr_min", hard=False).replace("theta_p_xL_min", hard=False)
    assert cs.soft.names == ("theta_p_xL_min", "eta_sr_min")
    assert len(cs.hard) == 13
    assert not cs.satisfied(record)
    assert cs.satisfied(record, hard_only=True)
    assert cs.violated(record, hard_only=True) == []
    np.testing.assert_array_equal(~cs.hard_mask, [c.name in cs.soft for c in cs])


def test_empty_set():
    cs = ConstraintSet()
    assert len(cs) == 0 and cs.margins(SCALARS) == {} and cs.satisfied(SCALARS)
    assert cs.margins_array({"voltage": np.ones(3)}).shape == (0, 1)
    with pytest.raises(ValueError, match="^worst"):
        cs.worst(SCALARS)


def test_nan_output_counts_as_violated():
    cs = constraints.voltage_only()
    bad = {"voltage": math.nan}
    assert math.isnan(cs.margins(bad)["voltage_max"])
    assert cs.costs(bad)["voltage_max"] == math.inf
    assert cs.violated(bad) == ["voltage_min", "voltage_max"]
    assert not cs.satisfied(bad)
    assert cs.worst(bad)[0] == "voltage_min"


def test_immutability_equality_pickle():
    cs = constraints.paper()
    with pytest.raises(AttributeError):
        cs.foo = 1  # type: ignore[attr-defined]
    with pytest.raises(ValueError):
        cs.limits[0] = 5.0  # read-only array
    assert cs == constraints.paper()
    assert cs != constraints.paper().with_limits(eta_sr_min=0.001)
    assert hash(cs) == hash(constraints.paper())
    back = pickle.loads(pickle.dumps(cs))
    assert back == cs and back.names == cs.names
    np.testing.assert_array_equal(back.index, cs.index)


def test_repr_is_a_table():
    text = repr(
        constraints.voltage_only() + constraints.plating().replace("eta_sr_min", hard=False)
    )
    lines = text.splitlines()
    assert lines[0] == "ConstraintSet(3 constraints)"
    assert lines[1].split() == ["name", "output", "bound", "limit", "unit", "kind"]
    assert lines[2].split() == ["voltage_min", "voltage", ">=", "2.8", "V", "hard"]
    assert lines[4].split() == ["eta_sr_min", "eta_sr", ">=", "0", "V", "soft"]


# -- vectorised fast paths ---------------------------------------------------------------------
def test_margins_array_matches_scalar_margins():
    cs = constraints.paper() + constraints.voltage_only()
    rng = np.random.default_rng(3)
    n = 7
    series = {name: SCALARS[name] + 0.01 * rng.standard_normal(n) for name in SCALARS}
    arr = cs.margins_array(series)
    assert arr.shape == (len(cs), n)
    for j in range(n):
        rec = {name: float(series[name][j]) for name in SCALARS}
        np.testing.assert_allclose(arr[:, j], list(cs.margins(rec).values()), rtol=0, atol=1e-12)
    # a list of per-time records gives the same, and scalars broadcast
    records = [Outputs({k: float(v[j]) for k, v in series.items()}, {}) for j in range(n)]
    np.testing.assert_allclose(cs.margins_array(records), arr, atol=1e-12)
    const = cs.margins_array({**series, "temperature": 300.0})
    np.testing.assert_allclose(const[cs.names.index("temperature_max")], 18.15)


def test_margins_from_vector_and_index_arrays():
    cs = (
        constraints.plating() + constraints.voltage_only() + constraints.paper().select("ce_xL_min")
    )
    assert cs.outputs == ("eta_sr", "voltage", "ce_xL")
    y = np.array([0.004, 3.95, 140.0])
    np.testing.assert_allclose(cs.margins_from_vector(y), [0.004, 1.15, -0.05, -10.0], atol=1e-12)
    # the documented formula
    np.testing.assert_allclose(
        cs.signs * (y[cs.index] - cs.limits), cs.margins_from_vector(y), atol=0
    )
    Y = np.column_stack([y, y + [0.0, 0.1, 20.0]])
    M = cs.margins_from_vector(Y)
    assert M.shape == (4, 2)
    np.testing.assert_allclose(M[:, 1], [0.004, 1.25, -0.15, 10.0], atol=1e-12)
    np.testing.assert_allclose(cs.values({"eta_sr": 0.004, "voltage": 3.95, "ce_xL": 140.0}), y)
    with pytest.raises(ValueError, match="^y"):
        cs.margins_from_vector(np.zeros(2))
    with pytest.raises(ValueError, match="^values"):
        cs.margins_array({"eta_sr": np.zeros(3), "voltage": np.zeros(2), "ce_xL": np.zeros(3)})


# ---------------------------------------------------------------- where rest is feasible
def _rest_margins(model, cs, soc):
    return cs.margins(model.outputs(model.initial_state(soc=soc)))


@pytest.fixture(scope="module")
def models():
    from battery_env import DFN

    return {name: DFN(name) for name in ("paper", "marquis2019", "fastdfn")}


def test_feasible_rest_soc_paper_cell_and_paper_set(models):
    m = models["paper"]
    cs = constraints.paper()
    lo, hi = cs.feasible_rest_soc(m)
    # below SOC 0.1668 the bulk theta_p is above 0.99 (0.2082 with dfn_rg.m's n_Li = 2.5975;
    # n_Li is now derived from the paper's 96 % equilibrium at 4.2 V)
    assert 0.1667 < lo < 0.1668
    assert hi == pytest.approx(0.9, abs=2e-6)  # theta_n <= 0.9, SOC = bulk theta_n here
    at_lo, below = _rest_margins(m, cs, lo), _rest_margins(m, cs, lo - 2e-6)
    assert min(at_lo.values()) >= 0.0 and at_lo["theta_p_xL_max"] < 1e-5
    assert below["theta_p_xL_max"] < 0.0
    assert min(_rest_margins(m, cs, hi).values()) >= 0.0
    assert _rest_margins(m, cs, hi + 2e-6)["theta_n_x0_max"] < 0.0


@pytest.mark.parametrize("params", ["paper", "marquis2019", "fastdfn"])
@pytest.mark.parametrize("name", ["paper", "voltage_only", "cccv", "plating"])
def test_feasible_rest_soc_ends_are_tight_for_every_set(models, params, name):
    m = models[params]
    cs = getattr(constraints, name)()
    lo, hi = cs.feasible_rest_soc(m, tol=1e-7)
    assert 0.0 <= lo < hi <= 1.0
    for soc in np.linspace(lo, hi, 9):
        assert min(_rest_margins(m, cs, soc).values()) >= 0.0
    for soc, inside in ((lo - 1e-6, lo > 0.0), (hi + 1e-6, hi < 1.0)):
        if inside:  # just outside an interior end: infeasible, or not a start at all
            try:
                margins = _rest_margins(m, cs, soc)
            except ValueError:
                continue
            assert min(margins.values()) < 0.0


def test_rest_state_is_an_equilibrium(models):
    """A cell at rest keeps its margins: the window needs no relaxation."""
    m = models["paper"]
    cs = constraints.paper()
    lo, _ = cs.feasible_rest_soc(m)
    s = m.initial_state(soc=lo + 1e-4)
    m0 = cs.margins(m.outputs(s))
    for _ in range(6):
        s, out = m.step(s, 0.0, 100.0)
    m1 = cs.margins(out)
    for n in m0:
        assert m1[n] == pytest.approx(m0[n], abs=1e-9)
    assert min(m1.values()) >= 0.0


def test_a_relaxing_state_ends_at_its_bulk_soc_window(models):
    """Charging lowers the surface theta_p below its limit, but at rest it relaxes back."""
    m = models["paper"]
    cs = constraints.paper()
    lo, _ = cs.feasible_rest_soc(m)
    s = m.initial_state(soc=lo - 0.002)
    assert cs.margins(m.outputs(s))["theta_p_xL_max"] < 0.0
    s, out = m.step(s, -67.0, 2.0)  # 1C for 2 s: SOC still below the window
    assert out.soc < lo and cs.margins(out)["theta_p_xL_max"] > 0.0  # feasible while charging
    for _ in range(30):
        s, out = m.step(s, 0.0, 60.0)
    assert cs.margins(out)["theta_p_xL_max"] < 0.0  # infeasible again at rest


def test_feasible_rest_soc_is_cached_per_model_and_set(models):
    m = models["paper"]
    cs = constraints.paper()
    calls = []
    original = m.initial_state

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    w = cs.feasible_rest_soc(m, tol=1e-5)
    m.initial_state = counting
    try:
        assert constraints.paper().feasible_rest_soc(m, tol=1e-5) == w  # equal set: cached
        assert not calls
        constraints.voltage_only().feasible_rest_soc(m, tol=1e-5)
        assert calls  # another set: computed
    finally:
        del m.initial_state
    # an equal model (another object, same signature) shares the cached window
    from battery_env import DFN

    twin = DFN("paper")
    twin.initial_state = counting
    calls.clear()
    assert cs.feasible_rest_soc(twin, tol=1e-5) == w and not calls


def test_feasible_rest_soc_errors(models):
    m = models["paper"]
    with pytest.raises(ValueError, match="constraints: no SOC"):
        constraints.voltage_only(3.0, 3.1).feasible_rest_soc(m)
    with pytest.raises(ValueError, match="tol"):
        constraints.paper().feasible_rest_soc(m, tol=0.0)
    with pytest.raises(ValueError, match="n_grid"):
        constraints.paper().feasible_rest_soc(m, n_grid=2)
    # soft constraints do not count
    soft = constraints.voltage_only(3.0, 3.1).replace("voltage_max", hard=False)
    soft = soft.replace("voltage_min", hard=False)
    assert soft.feasible_rest_soc(m)[0] < 0.2


# ---------------------------------------------------------------- MarginTracker
def test_margin_tracker_matches_the_set_and_keeps_statistics():
    cs = constraints.paper() + constraints.voltage_only(2.8, 4.0)
    tr = constraints.MarginTracker(cs, {"voltage_max": 0.5})
    rng = np.random.default_rng(0)
    records = []
    for _ in range(50):
        d = {k: v * (1.0 + 0.05 * rng.standard_normal()) for k, v in SCALARS.items()}
        records.append(d)
    costs: dict[str, float] = {}
    worst = {n: math.inf for n in cs.names}
    viol = {n: 0.0 for n in cs.names}
    total = 0.0
    for k, d in enumerate(records):
        first = k % 5 == 0
        margins, ncost, violated = tr.update(d, 0.5, costs, first)
        assert margins == cs.margins(d)
        if first:
            period = {n: 0.0 for n in cs.names}
        for n, mg in margins.items():
            period[n] = max(period[n], max(0.0, -mg))
            worst[n] = min(worst[n], mg)
            viol[n] += 0.5 if mg < 0 else 0.0
        assert {n: costs[f"cost_{n}"] for n in cs.names} == pytest.approx(period)
        expect = sum(
            max(0.0, -mg) / (0.5 if n == "voltage_max" else 1.0) for n, mg in margins.items()
        )
        assert ncost == pytest.approx(expect)
        assert violated == (not cs.satisfied(d, hard_only=True))
        total += 0.5 if violated else 0.0
    assert dict(zip(cs.names, tr.worst, strict=True)) == worst
    assert dict(zip(cs.names, tr.time_in_violation, strict=True)) == pytest.approx(viol)
    assert tr.total_violation_time == pytest.approx(total)
    # evaluate() does not touch the statistics; reset() forgets them
    before = list(tr.worst)
    margins, costs2, violated = tr.evaluate({**SCALARS, "eta_sr": -5.0})
    assert tr.worst == before and costs2["cost_eta_sr_min"] == pytest.approx(5.0) and violated
    tr.reset()
    assert tr.worst == [math.inf] * len(cs) and tr.total_violation_time == 0.0


def test_margin_tracker_nan_and_arguments():
    cs = constraints.plating()
    tr = constraints.MarginTracker(cs)
    costs: dict[str, float] = {}
    margins, ncost, violated = tr.update({"eta_sr": math.nan}, 1.0, costs, True)
    assert math.isnan(margins["eta_sr_min"]) and costs["cost_eta_sr_min"] == math.inf
    assert violated and tr.total_violation_time == 1.0
    with pytest.raises(ValueError, match="scales"):
        constraints.MarginTracker(cs, {"nope": 1.0})
    with pytest.raises(ValueError, match="scales"):
        constraints.MarginTracker(cs, {"eta_sr_min": 0.0})
    with pytest.raises(TypeError, match="constraints"):
        constraints.MarginTracker([Constraint.at_least("eta_sr", 0.0)])
