"""Parameter sets as JSON files: :meth:`ParameterSet.save` and :func:`load`.

A file holds every field of the set; each material function is stored as its compiled form,
``{"name", "kind", "coef"}`` (the :class:`~battery_env.params.MaterialKind` by name and its
coefficient vector), so a set with compiled material functions round-trips exactly (floats are
written with 17 significant digits by ``json``'s ``repr``). Loading needs neither PyBaMM nor
the module that built the set. Material functions of the analytic kinds other than
``CONSTANT`` and ``SPLINE`` are evaluated on load through the compiled kernel's own
``eval_material`` (the NumPy and compiled engines then agree to the last bit on them).
"""

from __future__ import annotations

import dataclasses
import json
from functools import partial
from pathlib import Path

import numpy as np

from .base import MaterialFunction, MaterialKind, ParameterSet, constant_function
from .spline import spline_from_coefficients

FORMAT = "battery_env.ParameterSet"
VERSION = 1
_MATERIALS = ("ocp_n", "ocp_p", "dUdT_n", "dUdT_p", "D_e", "kappa")


def _kernel_eval(kind: int, coef: np.ndarray, x):
    from ..model.kernel import eval_material

    xa = np.asarray(x, dtype=float)
    flat = np.ascontiguousarray(xa.ravel())
    v, d = np.empty_like(flat), np.empty_like(flat)
    eval_material(kind, coef, flat, v, d)
    return v.reshape(xa.shape), d.reshape(xa.shape)


def _kernel_value(kind, coef, x):
    return _kernel_eval(kind, coef, x)[0]


def _kernel_deriv(kind, coef, x):
    return _kernel_eval(kind, coef, x)[1]


def material_from_spec(name: str, kind: MaterialKind, coef) -> MaterialFunction:
    """Rebuild a material function from its compiled form ``(kind, coef)``."""
    kind = MaterialKind(kind)
    if kind == MaterialKind.CONSTANT:
        return constant_function(name, float(coef[0]))
    if kind == MaterialKind.SPLINE:
        return spline_from_coefficients(name, coef)
    c = np.array(coef, dtype=float)
    c.setflags(write=False)
    k = int(kind)
    return MaterialFunction(
        name,
        partial(_kernel_value, k, c),
        partial(_kernel_deriv, k, c),
        vd=partial(_kernel_eval, k, c),
        compiled=(kind, tuple(float(v) for v in coef)),
    )


def _to_list(v):
    return [_to_list(c) if isinstance(c, tuple) else c for c in v]


def _to_tuple(v):
    # JSON keeps ints and floats apart (default_mesh stays ints, windows floats)
    return tuple(_to_tuple(c) if isinstance(c, list) else c for c in v)


def to_dict(params: ParameterSet) -> dict:
    """The JSON-able dict of a parameter set (see the module docstring).

    Raises
    ------
    ValueError
        A material function has no compiled form (it cannot be stored as data).
    """
    out: dict = {"format": FORMAT, "version": VERSION}
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if f.name in _MATERIALS:
            if v.compiled is None:
                raise ValueError(
                    f"params: material function {f.name} ({v.name!r}) has no compiled form "
                    "and cannot be saved"
                )
            kind, coef = v.compiled
            v = {"name": v.name, "kind": kind.name, "coef": [float(c) for c in coef]}
        elif isinstance(v, tuple):
            v = _to_list(v)
        out[f.name] = v
    return out


def from_dict(data: dict) -> ParameterSet:
    """Inverse of :func:`to_dict`.

    Raises
    ------
    ValueError
        Not a saved parameter set, or fields missing or unknown.
    """
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"path: not a saved {FORMAT} (no 'format': {FORMAT!r} entry)")
    if data.get("version") != VERSION:
        raise ValueError(f"path: unsupported {FORMAT} version {data.get('version')!r}")
    names = {f.name for f in dataclasses.fields(ParameterSet)}
    given = set(data) - {"format", "version"}
    if given - names:
        raise ValueError(f"path: unknown parameter-set fields {sorted(given - names)}")
    kw = {}
    for key in given:
        v = data[key]
        if key in _MATERIALS:
            v = material_from_spec(v["name"], MaterialKind[v["kind"]], v["coef"])
        elif isinstance(v, list):
            v = _to_tuple(v)
        kw[key] = v
    try:
        return ParameterSet(**kw)
    except TypeError as exc:  # a required field missing
        raise ValueError(f"path: incomplete parameter set: {exc}") from None


def save(params: ParameterSet, path) -> Path:
    """Write ``params`` as JSON to ``path``; returns the path."""
    path = Path(path)
    path.write_text(json.dumps(to_dict(params), indent=1) + "\n")
    return path


def load(path) -> ParameterSet:
    """Read a parameter set written by :meth:`ParameterSet.save` (no PyBaMM needed)."""
    path = Path(path)
    with path.open() as fh:
        return from_dict(json.load(fh))
