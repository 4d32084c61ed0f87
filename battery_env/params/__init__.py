"""Parameter sets as data: ``get("paper")``, ``get("marquis2019")``, ``get("fastdfn")``,
``get("chen2020")`` (LG M50, NMC811/graphite), ``get("prada2013")`` (A123 LFP/graphite)."""

from __future__ import annotations

from . import chen2020, fastdfn, marquis2019, paper, prada2013
from .base import MaterialFunction, MaterialKind, ParameterSet, constant_function

_REGISTRY = {
    "paper": paper.make,
    "marquis2019": marquis2019.make,
    "fastdfn": fastdfn.make,
    "chen2020": chen2020.make,
    "prada2013": prada2013.make,
}


def available() -> list[str]:
    """Names accepted by :func:`get`."""
    return sorted(_REGISTRY)


def get(name_or_params: str | ParameterSet) -> ParameterSet:
    """Return a parameter set by registry name, or pass a :class:`ParameterSet` through."""
    if isinstance(name_or_params, ParameterSet):
        return name_or_params
    if not isinstance(name_or_params, str) or name_or_params not in _REGISTRY:
        raise ValueError(
            f"params: unknown parameter set {name_or_params!r}; available: {available()}"
        )
    return _REGISTRY[name_or_params]()


__all__ = [
    "MaterialFunction",
    "MaterialKind",
    "ParameterSet",
    "available",
    "constant_function",
    "get",
]
