"""Road-load vehicle model: speed schedule -> wheel power -> battery power -> C-rate.

Discretisation
--------------
A schedule gives speeds ``v_0, ..., v_N`` at ``t_k = k * dt`` (dt = 1 s for the shipped
cycles). The model returns one value per interval ``[t_k, t_{k+1})``, ``N`` values in all, the
power that acts over that interval (a zero-order hold, as a current profile is applied):

- acceleration by forward difference, ``a_k = (v_{k+1} - v_k) / dt``;
- speed at the interval mean, ``vbar_k = (v_k + v_{k+1}) / 2``;
- tractive force ``F_k = m a_k + 0.5 rho Cd A vbar_k^2 + Crr m g [vbar_k > 0]``;
- wheel power ``P_k = F_k vbar_k``.

With this choice the inertial energy over an interval, ``m a_k vbar_k dt``, equals the change of
kinetic energy ``m (v_{k+1}^2 - v_k^2) / 2`` exactly (it telescopes to zero over a cycle that
starts and ends at rest), and the rolling-resistance energy is ``Crr m g`` times the
trapezoidal distance, the distance the schedules' documentation quotes. The road is flat.

Battery power (positive = discharge) converts wheel power through the drivetrain:
traction ``P_batt = P_wheel / eta``; braking ``P_batt = regen_share * P_wheel * eta`` (a
negative number: the share of braking power the friction brakes do not take, recovered with
efficiency ``eta``); plus a constant auxiliary load. The C-rate is ``P_batt / E_pack`` with
power in W and energy in Wh, so in 1/h: the battery is assumed to sit at its nominal voltage,
so that power is proportional to current and ``I = C-rate * one_c``.

With the defaults (a generic mid-size EV) the US06 peak is 5.00C (5.004, measured with this
discretisation; a backward difference with the end-of-interval speed would give 5.13C).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["VehicleModel"]


@dataclasses.dataclass(frozen=True)
class VehicleModel:
    """A generic mid-size battery-electric car on a flat road.

    Parameters
    ----------
    mass_kg : float, default 1600
        Test mass m [kg] (no rotational-inertia allowance).
    drag_coefficient : float, default 0.28
        Aerodynamic drag coefficient Cd [-].
    frontal_area_m2 : float, default 2.3
        Frontal area A [m^2].
    rolling_resistance : float, default 0.010
        Rolling-resistance coefficient Crr [-], applied while moving.
    air_density_kg_m3 : float, default 1.2
        Air density rho [kg/m^3].
    gravity_m_s2 : float, default 9.81
        Gravitational acceleration g [m/s^2].
    drivetrain_efficiency : float, default 0.9
        Battery-to-wheel efficiency eta [-], the same in both directions.
    regen_share : float, default 0.6
        Share of the braking (negative) wheel power that the motor recovers [-]; the rest goes
        to the friction brakes.
    aux_power_W : float, default 0.0
        Constant auxiliary load on the battery [W] (none by default).
    pack_energy_Wh : float, default 18800
        Nominal pack energy [Wh]. 18.8 kWh makes the US06 peak 5C (5.004C measured).

    Raises
    ------
    ValueError
        If a parameter is out of range (the message names it).
    """

    mass_kg: float = 1600.0
    drag_coefficient: float = 0.28
    frontal_area_m2: float = 2.3
    rolling_resistance: float = 0.010
    air_density_kg_m3: float = 1.2
    gravity_m_s2: float = 9.81
    drivetrain_efficiency: float = 0.9
    regen_share: float = 0.6
    aux_power_W: float = 0.0
    pack_energy_Wh: float = 18800.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"{f.name}: must be a real number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("mass_kg", "pack_energy_Wh", "gravity_m_s2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("drag_coefficient", "frontal_area_m2", "rolling_resistance"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.air_density_kg_m3 < 0:
            raise ValueError(f"air_density_kg_m3: must be >= 0, got {self.air_density_kg_m3}")
        if not 0 < self.drivetrain_efficiency <= 1:
            raise ValueError(
                f"drivetrain_efficiency: must be in (0, 1], got {self.drivetrain_efficiency}"
            )
        if not 0 <= self.regen_share <= 1:
            raise ValueError(f"regen_share: must be in [0, 1], got {self.regen_share}")

    @staticmethod
    def _intervals(speed_mps, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(speed_mps, dtype=float)
        if v.ndim != 1 or v.size < 2:
            raise ValueError(f"speed_mps: need a 1-D schedule of >= 2 samples, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("speed_mps: must be finite")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s: must be finite and > 0, got {dt_s!r}")
        return 0.5 * (v[1:] + v[:-1]), np.diff(v) / dt_s

    def tractive_force(self, speed_mps, dt_s: float = 1.0) -> np.ndarray:
        """Force at the wheels [N], one value per interval (see the module notes).

        Parameters
        ----------
        speed_mps : array_like, shape (N + 1,)
            Speed [m/s] sampled every ``dt_s`` seconds.
        dt_s : float, default 1.0
            Sampling interval [s].

        Returns
        -------
        numpy.ndarray, shape (N,)
            ``m a + 0.5 rho Cd A vbar^2 + Crr m g`` (rolling resistance only while moving).
        """
        vbar, accel = self._intervals(speed_mps, dt_s)
        aero = 0.5 * self.air_density_kg_m3 * self.drag_coefficient * self.frontal_area_m2
        rolling = self.rolling_resistance * self.mass_kg * self.gravity_m_s2
        return self.mass_kg * accel + aero * vbar**2 + rolling * (vbar > 0)

    def wheel_power(self, speed_mps, dt_s: float = 1.0) -> np.ndarray:
        """Power at the wheels [W] per interval, positive when driving, negative when braking.

        Parameters
        ----------
        speed_mps : array_like, shape (N + 1,)
            Speed [m/s] sampled every ``dt_s`` seconds.
        dt_s : float, default 1.0
            Sampling interval [s].

        Returns
        -------
        numpy.ndarray, shape (N,)
            ``F_k * vbar_k`` over ``[t_k, t_{k+1})``.
        """
        vbar, _ = self._intervals(speed_mps, dt_s)
        return self.tractive_force(speed_mps, dt_s) * vbar

    def battery_power(self, speed_mps, dt_s: float = 1.0) -> np.ndarray:
        """Battery power [W] per interval, positive = discharge.

        Traction (``P_wheel > 0``): ``P_wheel / eta``. Braking: ``regen_share * P_wheel * eta``
        (negative, charging). Plus ``aux_power_W`` throughout.

        Parameters
        ----------
        speed_mps : array_like, shape (N + 1,)
            Speed [m/s] sampled every ``dt_s`` seconds.
        dt_s : float, default 1.0
            Sampling interval [s].

        Returns
        -------
        numpy.ndarray, shape (N,)
        """
        p = self.wheel_power(speed_mps, dt_s)
        eta = self.drivetrain_efficiency
        return np.where(p > 0, p / eta, self.regen_share * eta * p) + self.aux_power_W

    def c_rate(self, speed_mps, dt_s: float = 1.0) -> np.ndarray:
        """Battery C-rate [1/h] per interval: battery power [W] / pack energy [Wh].

        Positive = discharge. Multiply by a cell's ``one_c`` [A/m^2] for a current density (the
        pack is taken to sit at its nominal voltage).

        Parameters
        ----------
        speed_mps : array_like, shape (N + 1,)
            Speed [m/s] sampled every ``dt_s`` seconds.
        dt_s : float, default 1.0
            Sampling interval [s].

        Returns
        -------
        numpy.ndarray, shape (N,)
        """
        return self.battery_power(speed_mps, dt_s) / self.pack_energy_Wh
