"""Typed model errors. Both derive from :class:`ModelError` so callers can catch either."""

from __future__ import annotations


class ModelError(RuntimeError):
    """Base class of the simulator's own failures (never raised for bad arguments)."""


class ModelDomainError(ModelError):
    """A state or an output left the model's domain.

    Raised when c_e <= 0, a surface stoichiometry leaves the OCP-fit window its parameter
    set declares, or an output evaluated on a face (``theta_n_x0``, ``ce_xL``, ...) leaves
    those physical bounds.

    Attributes
    ----------
    variable : str
        Which quantity, e.g. ``"c_e"``, ``"theta_surf_p"`` or ``"theta_p_xLnLs"``.
    location : float
        Where, as x in metres from the negative current collector.
    value : float
        The offending value.
    time : float or None
        Simulated time [s] of the state, where known.
    window : tuple of float or None
        The interval the value had to lie in, where there is one.
    """

    def __init__(
        self,
        variable: str,
        location: float,
        value: float,
        time: float | None = None,
        window: tuple[float, float] | None = None,
    ):
        self.variable = variable
        self.location = float(location)
        self.value = float(value)
        self.time = time
        self.window = window
        when = "" if time is None else f" at t = {time:.6g} s"
        where = "" if window is None else f" [{window[0]:.10g}, {window[1]:.10g}]"
        super().__init__(
            f"{variable} = {value:.10g} at x = {location * 1e6:.2f} um left the model "
            f"domain{where}{when}"
        )

    def __reduce__(self):
        return (type(self), (self.variable, self.location, self.value, self.time, self.window))


class SolverError(ModelError):
    """Newton's method failed even with sub-stepping."""


class NewtonFailure(Exception):
    """Internal: one Newton solve failed (the model rescues it, or raises SolverError).

    ``domain`` holds the :class:`ModelDomainError` when the failure is a domain exit.
    """

    def __init__(self, msg: str, domain: ModelDomainError | None = None):
        super().__init__(msg if domain is None else f"{msg}: {domain}")
        self.domain = domain


#: Meaning of the compiled Newton's failure codes.
NEWTON_STATUS = {
    1: "singular Newton matrix",
    2: "non-finite Newton update",
    3: "Newton diverging",
    4: "no Newton convergence",
}
