"""Model states and the signature that says which model made them.

A :class:`State` carries a :class:`ModelSignature`: the layout (mesh, particle model and the
sizes of the unknown vectors), the parameter values and the thermal flag of the model that
made it. Signatures are interned, so two models with the same configuration share one
signature object and :meth:`DFN.check_state` compares them with ``is``; an unpickled
signature is interned again on load, so states survive pickling (process pools) unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ModelSignature", "State"]

_INTERNED: dict[tuple, ModelSignature] = {}


@dataclass(frozen=True)
class ModelSignature:
    """What makes two models' states interchangeable.

    Attributes
    ----------
    mesh : tuple of int
        Cells per region ``(n_n, n_s, n_p)``.
    particle : str
        Particle model, e.g. ``"pade3"`` or ``"fv(20)"``.
    nx, nz : int
        Sizes of the differential and algebraic unknown vectors.
    params_name : str
        Name of the parameter set.
    params_values : tuple of (str, str)
        Every parameter field as ``(name, repr(value))`` (material functions by their name
        and compiled form), so a set changed by ``replace`` is a different set.
    thermal : bool
        Lumped thermal model or isothermal.
    """

    mesh: tuple[int, int, int]
    particle: str
    nx: int
    nz: int
    params_name: str
    params_values: tuple[tuple[str, str], ...] = field(repr=False)
    thermal: bool

    def __reduce__(self):
        return (intern_signature, tuple(getattr(self, f.name) for f in dataclasses.fields(self)))

    def differences(self, other: ModelSignature) -> list[str]:
        """Human-readable list of what differs between ``self`` (the model) and ``other``."""
        out = []
        if other.mesh != self.mesh:
            out.append(f"mesh {other.mesh} instead of {self.mesh}")
        if other.particle != self.particle:
            out.append(f"particle model {other.particle!r} instead of {self.particle!r}")
        elif other.mesh == self.mesh and (other.nx, other.nz) != (self.nx, self.nz):
            out.append(f"nx/nz {other.nx}/{other.nz} instead of {self.nx}/{self.nz}")
        if other.params_name != self.params_name:
            out.append(f"parameter set {other.params_name!r} instead of {self.params_name!r}")
        elif other.params_values != self.params_values:
            mine = dict(self.params_values)
            changed = [k for k, v in other.params_values if mine.get(k) != v]
            out.append(f"parameter set {other.params_name!r} with other values of {changed}")
        if other.thermal != self.thermal:
            out.append(f"thermal={other.thermal} instead of thermal={self.thermal}")
        return out


def intern_signature(*fields_) -> ModelSignature:
    """The canonical :class:`ModelSignature` with these field values."""
    key = tuple(fields_)
    sig = _INTERNED.get(key)
    if sig is None:
        sig = _INTERNED[key] = ModelSignature(*fields_)
    return sig


def _restore_state(*values) -> State:
    """Unpickling / deep-copy hook: states come back with read-only arrays."""
    for v in values:
        if isinstance(v, np.ndarray) and v.flags.writeable:
            v.setflags(write=False)
    return State(*values)


@dataclass(frozen=True, eq=False)
class State:
    """A model state. Immutable: :meth:`DFN.step` returns a new one.

    Attributes
    ----------
    time : float
        Simulated time [s].
    current : float
        Current [A/m^2] that ``z`` is consistent with (the last applied one).
    x, z : ndarray
        Differential and algebraic unknowns (read-only arrays).
    x_prev : ndarray or None
        Differential unknowns one step earlier (BDF2 history), or None.
    dt_prev : float or None
        Length of the step that led from ``x_prev`` to ``x``.
    z_prev : ndarray or None
        Algebraic unknowns one step earlier (used only for the Newton predictor).
    current_prev : float or None
        Current of that earlier step.
    sens : ndarray or None
        ``d[x; z]/dI`` of the step that led here (Newton predictor after a current change).
    signature : ModelSignature or None
        The model that made the state (see :meth:`DFN.check_state`).

    Notes
    -----
    States compare by identity (their arrays make value equality ambiguous). Pickled or
    deep-copied states come back with read-only arrays, like fresh ones.
    """

    time: float
    current: float
    x: np.ndarray
    z: np.ndarray
    x_prev: np.ndarray | None = None
    dt_prev: float | None = None
    z_prev: np.ndarray | None = None
    current_prev: float | None = None
    sens: np.ndarray | None = None
    signature: ModelSignature | None = field(default=None, repr=False)

    def __reduce__(self):
        return (_restore_state, tuple(getattr(self, f.name) for f in dataclasses.fields(self)))

    def copy(self) -> State:
        """States are immutable, so a copy is the state itself; provided for clarity."""
        return self
