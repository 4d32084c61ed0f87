"""Perturbed copies of a parameter set: the plant of a model-mismatch study.

A battery management system's model of a cell is never exact: diffusivities and reaction
rates are known to some tens of percent, and the cell loses capacity as it ages. To study an
estimator or a governor under that mismatch, build the *plant* from a perturbed copy and the
estimator / governor from the nominal set::

    from battery_env import DFN, params
    nominal = params.get("paper")
    plant = DFN(params.perturb(nominal, diffusivity=1.1, reaction_rate=0.8, capacity=0.95))
    model = DFN(nominal)                      # what the estimator and the governor believe

What each factor scales (each a positive number; a pair ``(negative, positive)`` scales the
two electrodes separately):

``diffusivity``
    The solid diffusivities ``D_s_n``, ``D_s_p`` (at the reference temperature; the
    activation energies are kept).
``reaction_rate``
    The exchange-current prefactors ``k_n``, ``k_p`` (the exchange current density scales
    with them).
``capacity`` (one number, <= 1 for a fade)
    Loss of active material in both electrodes: ``eps_s_n``, ``eps_s_p`` and the cyclable
    lithium ``n_li`` together, so the cell's capacity (its charge between two SOCs) scales by
    the factor while the balance of the electrodes, hence the OCV against SOC, is kept. The
    specific areas ``a = 3 eps_s / R`` scale with it (less active surface carries the same
    current).

Nothing else changes, including the set's ``name`` (so :func:`battery_env.constraints.default_for`
picks the same constraints for the plant as for the nominal model); the factors are recorded
in ``notes``.

:func:`perturb_random` draws the factors of a randomized benchmark: independent uniform
factors per electrode in ``[1 - spread, 1 + spread]`` and a capacity in ``[1 - fade, 1]``
from a seeded generator.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .._checks import ArgumentTypeError, real
from .base import ParameterSet

__all__ = ["perturb", "perturb_random"]

Factor = float | tuple[float, float]


def _pair(name: str, value: Any) -> tuple[float, float]:
    """A positive factor, or a (negative, positive) pair of them, as a pair."""
    if isinstance(value, tuple | list):
        if len(value) != 2:
            raise ValueError(
                f"{name}: expected one factor or a (negative, positive) pair, got {value!r}"
            )
        return (
            real(f"{name}[0]", value[0], lo=0.0, lo_open=True),
            real(f"{name}[1]", value[1], lo=0.0, lo_open=True),
        )
    v = real(name, value, lo=0.0, lo_open=True)
    return v, v


def perturb(
    params: ParameterSet,
    *,
    diffusivity: Factor = 1.0,
    reaction_rate: Factor = 1.0,
    capacity: float = 1.0,
) -> ParameterSet:
    """A copy of ``params`` with diffusivities, reaction rates and capacity scaled.

    Parameters
    ----------
    params : ParameterSet
        The nominal set (not modified).
    diffusivity : float or (float, float)
        Factor on ``D_s_n`` and ``D_s_p`` (or a pair: negative, positive). Default 1.
    reaction_rate : float or (float, float)
        Factor on ``k_n`` and ``k_p`` (or a pair). Default 1.
    capacity : float
        Factor on the capacity, in (0, 1.5]: ``eps_s_n``, ``eps_s_p`` and ``n_li`` scaled
        together (loss of active material at constant electrode balance). Default 1.

    Returns
    -------
    ParameterSet
        The perturbed copy (``params`` itself when every factor is 1).

    Raises
    ------
    TypeError, ValueError
        ``params`` not a ParameterSet, or a factor that is not a positive finite number
        (the message names it); ``capacity`` above 1.5 (no physical cell gains that much).

    Examples
    --------
    >>> from battery_env import params
    >>> p = params.get("paper")
    >>> q = params.perturb(p, diffusivity=1.1, reaction_rate=(0.8, 1.2), capacity=0.95)
    >>> round(q.D_s_n / p.D_s_n, 12), round(q.k_p / p.k_p, 12), round(q.n_li / p.n_li, 12)
    (1.1, 1.2, 0.95)
    """
    if not isinstance(params, ParameterSet):
        raise ArgumentTypeError(f"params: expected a ParameterSet, got {type(params).__name__}")
    dn, dp = _pair("diffusivity", diffusivity)
    kn, kp = _pair("reaction_rate", reaction_rate)
    cap = real("capacity", capacity, lo=0.0, hi=1.5, lo_open=True)
    if (dn, dp, kn, kp, cap) == (1.0,) * 5:
        return params
    note = (
        f"perturbed copy: D_s x ({dn:g}, {dp:g}), k x ({kn:g}, {kp:g}), capacity x {cap:g} "
        "(eps_s_n, eps_s_p, n_li)"
    )
    return dataclasses.replace(
        params,
        D_s_n=params.D_s_n * dn,
        D_s_p=params.D_s_p * dp,
        k_n=params.k_n * kn,
        k_p=params.k_p * kp,
        eps_s_n=params.eps_s_n * cap,
        eps_s_p=params.eps_s_p * cap,
        n_li=params.n_li * cap,
        notes=f"{params.notes}\n{note}" if params.notes else note,
    )


def perturb_random(
    params: ParameterSet,
    seed: int | np.random.Generator,
    *,
    diffusivity: float = 0.1,
    reaction_rate: float = 0.2,
    capacity_fade: float = 0.05,
) -> tuple[ParameterSet, dict[str, float]]:
    """A randomly perturbed copy of ``params`` (for randomized benchmarks), and its factors.

    Parameters
    ----------
    params : ParameterSet
        The nominal set.
    seed : int or numpy.random.Generator
        Seed (or generator) of the draw; the same seed gives the same copy.
    diffusivity : float
        Relative spread of the solid diffusivities, in [0, 1): each electrode's factor is
        uniform in ``[1 - diffusivity, 1 + diffusivity]`` (default 0.1: +-10 %).
    reaction_rate : float
        Relative spread of the reaction rates, likewise (default 0.2: +-20 %).
    capacity_fade : float
        Largest capacity loss, in [0, 1): the capacity factor is uniform in
        ``[1 - capacity_fade, 1]`` (default 0.05).

    Returns
    -------
    ParameterSet, dict
        The copy, and the factors drawn: ``D_s_n``, ``D_s_p``, ``k_n``, ``k_p``,
        ``capacity``.

    Raises
    ------
    TypeError, ValueError
        A bad argument (named).
    """
    if isinstance(seed, np.random.Generator):
        rng = seed
    elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        rng = np.random.default_rng(int(seed))
    else:
        raise ArgumentTypeError(f"seed: expected an int or a numpy Generator, got {seed!r}")
    sd = real("diffusivity", diffusivity, lo=0.0, hi=1.0, hi_open=True)
    sk = real("reaction_rate", reaction_rate, lo=0.0, hi=1.0, hi_open=True)
    fade = real("capacity_fade", capacity_fade, lo=0.0, hi=1.0, hi_open=True)
    u = rng.uniform(-1.0, 1.0, size=4)
    f = {
        "D_s_n": 1.0 + sd * u[0],
        "D_s_p": 1.0 + sd * u[1],
        "k_n": 1.0 + sk * u[2],
        "k_p": 1.0 + sk * u[3],
        "capacity": 1.0 - fade * rng.uniform(0.0, 1.0),
    }
    out = perturb(
        params,
        diffusivity=(f["D_s_n"], f["D_s_p"]),
        reaction_rate=(f["k_n"], f["k_p"]),
        capacity=f["capacity"],
    )
    return out, f
