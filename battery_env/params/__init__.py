"""Parameter sets as data: ``get("paper")``, ``get("marquis2019")``, ``get("fastdfn")``,
``get("chen2020")`` (LG M50, NMC811/graphite), ``get("prada2013")`` (A123 LFP/graphite).

Sets imported from PyBaMM (:func:`from_pybamm`) and saved as JSON files in ``params/data/``
are available by their file name too (``get("pybamm_mohtat2020")``), without PyBaMM;
:func:`load` reads any saved set.
"""

from __future__ import annotations

from pathlib import Path

from . import chen2020, fastdfn, marquis2019, paper, prada2013
from .base import MaterialFunction, MaterialKind, ParameterSet, constant_function
from .io import load
from .perturb import perturb, perturb_random
from .pybamm_import import PybammImportError, from_pybamm

_REGISTRY = {
    "paper": paper.make,
    "marquis2019": marquis2019.make,
    "fastdfn": fastdfn.make,
    "chen2020": chen2020.make,
    "prada2013": prada2013.make,
}


#: Saved sets (imported from PyBaMM) shipped with the package, by file stem.
DATA_DIR = Path(__file__).resolve().parent / "data"


def _data_sets() -> dict[str, Path]:
    return {p.stem: p for p in sorted(DATA_DIR.glob("*.json"))}


def available() -> list[str]:
    """Names of the hand-written sets (:func:`get` also takes those of :func:`imported`)."""
    return sorted(_REGISTRY)


def imported() -> list[str]:
    """Names of the saved PyBaMM imports shipped in ``params/data/`` (for :func:`get`)."""
    return sorted(_data_sets())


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
            f"params: unknown parameter set {name_or_params!r}; available: {available()}, "
            f"imported from PyBaMM: {imported()}"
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
    "imported",
    "load",
    "perturb",
    "perturb_random",
]
