"""The read-only output record of one model state."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

#: Scalar outputs every :class:`Outputs` carries, with their units. ``as_dict()`` gives these.
SCALAR_OUTPUTS: dict[str, str] = {
    "time": "s",
    "current": "A/m^2 (positive = discharge)",
    "voltage": "V",
    "temperature": "K",
    "soc": "-",
    "ocv": "V (open-circuit voltage of the bulk stoichiometries)",
    "power": "W/m^2 (voltage * current, positive = discharge)",
    "eta_sr": "V (phi_s - phi_e - U_s at x = L_n, U_s = 0; plating when negative)",
    "ce_x0": "mol/m^3 (electrolyte at x = 0)",
    "ce_xL": "mol/m^3 (electrolyte at x = L)",
    "theta_n_x0": "- (negative surface stoichiometry at x = 0)",
    "theta_n_xLn": "- (negative surface stoichiometry at x = L_n)",
    "theta_p_xLnLs": "- (positive surface stoichiometry at x = L_n + L_s)",
    "theta_p_xL": "- (positive surface stoichiometry at x = L)",
    "ce_min": "mol/m^3 (smallest electrolyte concentration anywhere)",
    "ce_max": "mol/m^3 (largest electrolyte concentration anywhere)",
}


class Outputs:
    """Outputs of a state: scalars as attributes, profiles as read-only arrays.

    Scalars are those of :data:`SCALAR_OUTPUTS`. Profiles (over cell centres): ``x`` [m],
    ``c_e`` [mol/m^3], ``phi_e`` [V], ``x_n``/``x_p`` [m], ``phi_s_n``/``phi_s_p`` [V],
    ``j_n``/``j_p`` [mol/(m^2 s)] (pore-wall flux, positive = Li leaving the particle),
    ``theta_surf_n``/``theta_surf_p`` and ``theta_bulk_n``/``theta_bulk_p`` [-].
    """

    __slots__ = ("_scalars", "_profiles", "_profile_fn")

    def __init__(self, scalars: dict[str, float], profiles=None, profile_fn=None):
        object.__setattr__(self, "_scalars", scalars)
        object.__setattr__(self, "_profiles", profiles)
        object.__setattr__(self, "_profile_fn", profile_fn)

    def _get_profiles(self) -> dict[str, np.ndarray]:
        profiles = object.__getattribute__(self, "_profiles")
        if profiles is None:
            profiles = object.__getattribute__(self, "_profile_fn")()
            for arr in profiles.values():
                arr.setflags(write=False)
            object.__setattr__(self, "_profiles", profiles)
            object.__setattr__(self, "_profile_fn", None)
        return profiles

    def __getattr__(self, name: str):
        scalars = object.__getattribute__(self, "_scalars")
        if name in scalars:
            return scalars[name]
        if name.startswith("_"):
            raise AttributeError(name)
        profiles = self._get_profiles()
        if name in profiles:
            return profiles[name]
        raise AttributeError(f"Outputs has no field {name!r}")

    def __setattr__(self, name, value):
        raise AttributeError("Outputs is read-only")

    def __getstate__(self):
        return (self._scalars, self._get_profiles())

    def __setstate__(self, state):
        scalars, profiles = state
        object.__setattr__(self, "_scalars", scalars)
        object.__setattr__(self, "_profiles", profiles)
        object.__setattr__(self, "_profile_fn", None)

    def as_dict(self) -> dict[str, float]:
        """The scalar outputs as a new ``{name: float}`` dict."""
        return dict(self._scalars)

    @property
    def profiles(self):
        """The profile arrays as a read-only mapping."""
        return MappingProxyType(self._get_profiles())

    def __repr__(self) -> str:
        s = self._scalars
        return (
            f"Outputs(t={s['time']:.1f} s, I={s['current']:.3g} A/m^2, V={s['voltage']:.4f} V, "
            f"T={s['temperature']:.2f} K, soc={s['soc']:.4f}, eta_sr={s['eta_sr']:.4f} V)"
        )
