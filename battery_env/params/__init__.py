"""Parameter sets as data: ``get("paper")``, ``get("marquis2019")``, ``get("fastdfn")``.

Sets imported from PyBaMM (:func:`from_pybamm`) and saved as JSON files in ``params/data/``
are available by their file name too (``get("pybamm_ramadass2004")``), without PyBaMM;
:func:`load` reads any saved set.
"""

from __future__ import annotations

from pathlib import Path

from . import fastdfn, marquis2019, paper
from .base import MaterialFunction, MaterialKind, ParameterSet, constant_function
from .io import load
from .pybamm_import import PybammImportError, from_pybamm

_REGISTRY = {"paper": paper.make, "marquis2019": marquis2019.make, "fastdfn": fastdfn.make}


#: Saved sets (imported from PyBaMM) shipped with the package, by file stem.
DATA_DIR = Path(__file__).resolve().parent / "data"


def _data_sets() -> dict[str, Path]:
    return {p.stem: p for p in sorted(DATA_DIR.glob("*.json"))}


def available() -> list[str]:
    """Names accepted by :func:`get`."""
    return sorted(set(_REGISTRY) | set(_data_sets()))


def get(name_or_params: str | ParameterSet) -> ParameterSet:
    """Return a parameter set by registry name, or pass a :class:`ParameterSet` through."""
    if isinstance(name_or_params, ParameterSet):
        return name_or_params
    if isinstance(name_or_params, str) and name_or_params not in _REGISTRY:
        files = _data_sets()
        if name_or_params in files:
            return load(files[name_or_params])
    if not isinstance(name_or_params, str) or name_or_params not in _REGISTRY:
        raise ValueError(
            f"params: unknown parameter set {name_or_params!r}; available: {available()}"
        )
    return _REGISTRY[name_or_params]()


__all__ = [
    "MaterialFunction",
    "MaterialKind",
    "ParameterSet",
    "PybammImportError",
    "available",
    "constant_function",
    "from_pybamm",
    "get",
    "load",
]
