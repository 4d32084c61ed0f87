"""The UKF from low SOC under fast charge: the sigma-point moments over the prior
restricted to the model's domain (``UKF(domain="truncate")``).

Paper cell, the true SOC drawn in 0.3-0.5, the filter started from the first (rest)
reading (``soc_std0 = 0.2``), then 20 s of charge at 2.8C-3.8C with the default sensor. The
cell's lower SOC edge is 0.151: the SOC direction's minus sigma point shrinks to fit while
the plus one reaches SOC ~0.67, where the charge voltage climbs steeply. The default
(``"shrink"``) extrapolates the fitted parabola past the edge: seeds 1, 2, 8 and 11 end
-0.24, -0.24, -0.23 and -0.19 off (stds 0.007-0.017). Truncated, they end within 0.01
(measured -9e-4, 4.9e-3, 5.0e-3, -1e-4; at most 1.2 of their stds).
"""

from __future__ import annotations

import numpy as np
import pytest

from battery_env import DFN
from battery_env.estimation import UKF, BatchUKF, Sensor

SEEDS = (1, 2, 8, 11)


def low_soc_fast_charge(model: DFN, seed: int, steps: int = 20):
    """The readings and true SOCs of the scenario of the module docstring (a rest reading
    first)."""
    rng = np.random.default_rng(seed)
    truth = model.initial_state(soc=float(rng.uniform(0.3, 0.5)))
    sensor = Sensor()
    out = model.outputs(truth)
    readings, socs = [sensor.measure(out, rng)], [out.soc]
    for _ in range(steps):
        truth, out = model.step(truth, -float(rng.uniform(2.8, 3.8)) * model.one_c, 1.0)
        readings.append(sensor.measure(out, rng))
        socs.append(out.soc)
    return readings, socs


@pytest.fixture(scope="module")
def model():
    return DFN("paper")


def soc_error(model, seed: int, **options) -> tuple[float, float]:
    """The UKF's SOC error and SOC std at the end of the scenario."""
    readings, socs = low_soc_fast_charge(model, seed)
    f = UKF(model, **options)
    for y in readings:
        est = f.step(y)
    return est.soc - socs[-1], est.soc_std


@pytest.mark.parametrize("seed", SEEDS)
def test_truncated_ukf_from_low_soc_under_fast_charge_stays_on_the_truth(model, seed):
    err, std = soc_error(model, seed, domain="truncate")
    assert abs(err) <= 0.01, (seed, err, std)
    assert abs(err) <= 2.5 * std, (seed, err, std)


def test_default_ukf_diverges_there(model):
    """The reproduction: the default's parabola past the edge walks the estimate down."""
    err, std = soc_error(model, 8)
    assert err < -0.15 and std < 0.05, (err, std)


def test_truncated_batch_ukf_equals_single_filters(model):
    """BatchUKF over two of the seeds with the truncated moments: bit for bit the single
    UKFs (the truncation is in the shared prediction generator)."""
    runs = [low_soc_fast_charge(model, s, steps=8) for s in (1, 8)]
    singles = [UKF(model, domain="truncate") for _ in runs]
    batch = BatchUKF(model, 2, domain="truncate")
    for k in range(9):
        got = batch.step([r[0][k] for r in runs])
        for c, f in enumerate(singles):
            want = f.step(runs[c][0][k])
            np.testing.assert_array_equal(got[c].state.x, want.state.x)
            np.testing.assert_array_equal(got[c].covariance, want.covariance)
            assert got[c].soc == want.soc and got[c].soc_std == want.soc_std


def test_bad_domain_option_is_named(model):
    with pytest.raises(ValueError, match="domain"):
        UKF(model, domain="clip")
    with pytest.raises(ValueError, match="domain"):
        BatchUKF(model, 2, domain="clip")
