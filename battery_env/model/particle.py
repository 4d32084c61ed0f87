"""Solid-diffusion (particle) models as linear state-space maps.

Each model describes one spherical particle by ``dp/dt = D * A0 @ p + B0 * j`` with the pore-wall
molar flux j [mol/(m^2 s)] (positive = lithium leaving the particle), the surface concentration
``c_ss = C0 @ p + (d0 / D) * j`` and the volume average ``c_bar = w @ p``. D [m^2/s] is the
(temperature dependent) solid diffusivity, so the matrices depend on the radius only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ParticleMatrices:
    A0: np.ndarray  # (n, n), multiply by D [m^2/s] to get 1/s
    B0: np.ndarray  # (n,), [1/m]
    C0: np.ndarray  # (n,), surface row
    d0: float  # [m]; c_ss gets (d0 / D) j
    w: np.ndarray  # (n,), volume-average weights
    diagonal: bool  # A0 is diagonal

    @property
    def n_states(self) -> int:
        return self.B0.size

    def uniform(self, c0: float) -> np.ndarray:
        """States of a particle at uniform concentration c0."""
        if self.diagonal:  # Pade: deviations are zero, c_bar = c0
            p = np.zeros(self.n_states)
            p[-1] = c0
            return p
        return np.full(self.n_states, float(c0))


class PadeParticle:
    """Third-order Pade approximation of spherical diffusion (Forman et al. 2011).

    Modal realisation: two surface-deviation states q1, q2 [mol/m^3] and the volume average
    c_bar, with ``dq_i/dt = lambda_i q_i + r_i j``, ``dc_bar/dt = -(3/R) j`` and
    ``c_ss = q1 + q2 + c_bar``. It matches the exact transfer function's low-frequency moments,
    so quasi-steady surface gradients (c_ss - c_bar = -j R / (5 D)) are exact.
    """

    name = "pade3"

    def matrices(self, R: float) -> ParticleMatrices:
        disc = 1.5 * np.sqrt(2429.0)
        mu = np.array([-94.5 + disc, -94.5 - disc])  # poles of s R^2 / D
        other = mu[::-1]
        resid = -21.0 * (mu**2 + 60.0 * mu + 495.0) / (mu * (mu - other))  # times 1/R
        A0 = np.diag([mu[0] / R**2, mu[1] / R**2, 0.0])
        B0 = np.array([resid[0] / R, resid[1] / R, -3.0 / R])
        return ParticleMatrices(A0, B0, np.ones(3), 0.0, np.array([0.0, 0.0, 1.0]), True)


class FiniteVolumeParticle:
    """Finite volumes in r: ``n_shells`` shells, exactly conservative.

    Shell widths shrink geometrically towards the surface by the factor ``grading`` per
    shell (1: equal widths; 1.3 with 10 shells makes the outer shell 10.6x thinner than the
    inner one), which resolves the thin surface layer a current step makes in a slow particle
    with few states. Face fluxes take the difference of the neighbouring shell-centre values
    over their distance; the surface value extrapolates the outer shell with the flux
    condition, ``c_ss = c_last - j dr_last / (2 D)``.
    """

    name = "fv"

    def __init__(self, n_shells: int = 20, grading: float = 1.0):
        if isinstance(n_shells, bool) or not isinstance(n_shells, int | np.integer) or n_shells < 2:
            raise ValueError(f"particle: n_shells must be an integer >= 2, got {n_shells!r}")
        ok = isinstance(grading, float | int) and not isinstance(grading, bool)
        if not ok or not 1.0 <= float(grading) <= 3.0:
            raise ValueError(f"particle: grading must be a number in [1, 3], got {grading!r}")
        self.n_shells = int(n_shells)
        self.grading = float(grading)

    @property
    def label(self) -> str:
        """``fv(n)`` or ``fv(n, grading)`` (what a model's signature records)."""
        if self.grading == 1.0:
            return f"fv({self.n_shells})"
        return f"fv({self.n_shells}, {self.grading!r})"

    def faces(self, R: float) -> np.ndarray:
        """Shell faces 0 = r_0 < ... < r_n = R."""
        widths = self.grading ** -np.arange(self.n_shells, dtype=float)
        r = np.concatenate([[0.0], np.cumsum(widths)])
        r *= R / r[-1]
        r[-1] = R
        return r

    def matrices(self, R: float) -> ParticleMatrices:
        n = self.n_shells
        r = self.faces(R)
        if self.grading == 1.0:
            r = np.arange(n + 1) * (R / n)  # the equal-width faces exactly (as before)
        dr = np.diff(r)
        mid = 0.5 * (r[1:] + r[:-1])
        vol = (r[1:] ** 3 - r[:-1] ** 3) / 3.0
        A0 = np.zeros((n, n))
        for k in range(1, n):  # interior face k between shells k-1 and k
            g = r[k] ** 2 / (mid[k] - mid[k - 1])
            A0[k - 1, k - 1] -= g / vol[k - 1]
            A0[k - 1, k] += g / vol[k - 1]
            A0[k, k] -= g / vol[k]
            A0[k, k - 1] += g / vol[k]
        B0 = np.zeros(n)
        B0[-1] = -(R**2) / vol[-1]
        C0 = np.zeros(n)
        C0[-1] = 1.0
        return ParticleMatrices(A0, B0, C0, -dr[-1] / 2.0, vol / (R**3 / 3.0), False)


def make_particle(spec) -> PadeParticle | FiniteVolumeParticle:
    """``"pade3"`` (default), ``"fv"``, ``("fv", n_shells)`` or ``("fv", n_shells, grading)``,
    or a particle object."""
    if isinstance(spec, PadeParticle | FiniteVolumeParticle):
        return spec
    if not isinstance(spec, str | tuple | None):
        raise ValueError(
            f"particle must be 'pade3', 'fv', ('fv', n_shells) or ('fv', n_shells, grading), "
            f"got {spec!r}"
        )
    if spec in ("pade3", "pade", None):
        return PadeParticle()
    if spec == "fv":
        return FiniteVolumeParticle()
    if isinstance(spec, tuple) and len(spec) in (2, 3) and spec[0] == "fv":
        return FiniteVolumeParticle(*spec[1:])
    raise ValueError(
        f"particle must be 'pade3', 'fv', ('fv', n_shells) or ('fv', n_shells, grading), "
        f"got {spec!r}"
    )
