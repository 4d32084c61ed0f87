"""Typed model errors. Both derive from :class:`ModelError` so callers can catch either."""

from __future__ import annotations


class ModelError(RuntimeError):
    """Base class of the simulator's own failures (never raised for bad arguments)."""


class ModelDomainError(ModelError):
    """A state left the model's domain (c_e <= 0 or a surface stoichiometry outside (0, 1)).

    Attributes
    ----------
    variable : str
        Which quantity, e.g. ``"c_e"`` or ``"theta_surf_p"``.
    location : float
        Where, as x in metres from the negative current collector.
    value : float
        The offending value.
    """

    def __init__(self, variable: str, location: float, value: float, time: float | None = None):
        self.variable = variable
        self.location = float(location)
        self.value = float(value)
        self.time = time
        when = "" if time is None else f" at t = {time:.6g} s"
        super().__init__(
            f"{variable} = {value:.6g} at x = {location * 1e6:.2f} um left the model domain{when}"
        )


class SolverError(ModelError):
    """Newton's method failed even with sub-stepping."""
