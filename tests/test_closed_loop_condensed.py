"""Closed-loop steps of finite-volume-particle models solve Newton on the condensed matrix.

The condensed Newton (:func:`battery_env.model.kernel_reuse.newton_step_cond`) must land on
the banded Newton's solution to the Newton tolerance, depend on its arguments alone (no
state carried between calls), fall back to the banded Newton when it fails, and be used by
the batched kernel exactly as by the single model (``tests/test_batch_model.py`` holds the
rows to the single steps to 1e-12).
"""

from __future__ import annotations

import numpy as np
import pytest

import battery_env.model.compiled as compiled
from battery_env import DFN


def _model(name: str, condensed: bool, **kw) -> DFN:
    """A model whose engine was built with or without the closed-loop condensation."""
    old = compiled.CLOSED_LOOP_CONDENSE
    compiled.CLOSED_LOOP_CONDENSE = condensed
    try:
        return DFN(name, **kw)
    finally:
        compiled.CLOSED_LOOP_CONDENSE = old


def _trajectory(m: DFN, currents: np.ndarray):
    s = m.initial_state(soc=0.5)
    vs, xs = [], []
    for c in currents:
        s, out = m.step(s, float(c) * m.one_c, 1.0)
        vs.append(out.voltage)
        xs.append(np.concatenate([s.x, s.z]))
    return np.array(vs), np.array(xs), s


def test_which_models_condense():
    """Finite-volume particles (no flux projection) condense; the Pade models do not."""
    for name in ("chen2020", "prada2013"):
        assert DFN(name)._engine.cond is not None, name
    for name in ("paper", "marquis2019", "fastdfn"):
        assert DFN(name)._engine.cond is None, name
    assert _model("chen2020", False)._engine.cond is None


@pytest.mark.parametrize(("name", "thermal"), [("chen2020", True), ("chen2020", False),
                                               ("prada2013", False)])  # fmt: skip
def test_condensed_equals_banded_newton_to_tolerance(name, thermal):
    """120 steps of currents jumping in [-2, 2] C every 3 steps: voltages within 1e-9 V and
    every unknown within 1e-8 (relative to its size, at least 1) of the banded Newton's; the
    current sensitivities within 1e-6 of their largest entry."""
    rng = np.random.default_rng(3)
    currents = np.repeat(rng.uniform(-2.0, 2.0, 40), 3)
    va, xa, sa = _trajectory(_model(name, False, thermal=thermal), currents)
    vb, xb, sb = _trajectory(_model(name, True, thermal=thermal), currents)
    assert np.abs(va - vb).max() <= 1e-9
    assert (np.abs(xa - xb) / np.maximum(np.abs(xa), 1.0)).max() <= 1e-8
    assert np.abs(sa.sens - sb.sens).max() <= 1e-6 * np.abs(sa.sens).max()


def test_condensed_step_depends_on_its_arguments_alone():
    """The same state and current give the same bits whatever was stepped in between (the
    scratch factorisation is not reused across calls)."""
    m = DFN("chen2020")
    s = m.initial_state(soc=0.4)
    s, _ = m.step(s, m.one_c, 1.0)
    a, out_a = m.step(s, -2.0 * m.one_c, 1.0)
    other = m.initial_state(soc=0.9)
    for c in (3.0, -1.0, 0.5):
        other, _ = m.step(other, c * m.one_c, 1.0)
    b, out_b = m.step(s, -2.0 * m.one_c, 1.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.z, b.z)
    assert np.array_equal(a.sens, b.sens) and out_a.voltage == out_b.voltage


def test_condensed_failure_falls_back_to_the_banded_newton(monkeypatch):
    """A solver failure of the condensed Newton (status 1-4) reruns the banded Newton from the
    same guess: the step is then bit for bit the banded model's."""
    m = _model("chen2020", True)
    ref = _model("chen2020", False)
    calls = []

    def failing(y, *args):
        calls.append(1)
        y[:] = np.nan  # leaves a wrecked iterate behind, as a diverged Newton would
        return 3, 12, -1, 0.0

    monkeypatch.setattr(compiled._kr, "newton_cond_call", failing)
    s, s_ref = m.initial_state(soc=0.5), ref.initial_state(soc=0.5)
    for c in (1.0, 1.0, -1.5):
        s, out = m.step(s, c * m.one_c, 1.0)
        s_ref, out_ref = ref.step(s_ref, c * ref.one_c, 1.0)
        assert np.array_equal(s.x, s_ref.x) and np.array_equal(s.z, s_ref.z)
        assert out.voltage == out_ref.voltage
    assert len(calls) == 3


def test_condensed_domain_exit_is_reported_not_retried(monkeypatch):
    """A converged point outside the domain (status 5: c_e <= 0) is the step's domain error,
    named and located; the banded Newton is never run for it, and the state is untouched."""
    from battery_env.model import ModelDomainError

    m = DFN("chen2020")
    s = m.initial_state(soc=0.5)
    x0 = s.x.copy()
    banded = []
    monkeypatch.setattr(compiled._kr, "newton_cond_call", lambda y, *a: (5, 2, 3, -1e-3))
    real = compiled._k.newton_call
    monkeypatch.setattr(compiled._k, "newton_call", lambda *a: banded.append(1) or real(*a))
    with pytest.raises(ModelDomainError) as err:
        m.step(s, m.one_c, 1.0)
    assert err.value.variable == "c_e" and err.value.value == -1e-3
    assert banded == []
    assert np.array_equal(s.x, x0)
