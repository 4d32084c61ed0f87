"""Argument checks shared by the model, the environments and the governors.

Every public entry point validates its arguments with these, so a bad value always raises
the same kind of error with the argument's name in the message: ``TypeError`` for a value of
the wrong kind (a string where a number belongs), ``ValueError`` for a number out of range.
``bool`` is never accepted as a number. The wrong-kind error is :class:`ArgumentTypeError`,
both a ``TypeError`` and a ``ValueError`` (DESIGN.md promises ``ValueError`` for a
non-numeric current; ``TypeError`` is what Python users expect).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
from threadpoolctl import ThreadpoolController

__all__ = ["ArgumentTypeError", "real", "integer", "boolean", "choice", "single_threaded_blas"]


class ArgumentTypeError(TypeError, ValueError):
    """An argument of the wrong kind (catchable as ``TypeError`` or ``ValueError``)."""


def real(
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """``value`` as a finite float, optionally inside ``[lo, hi]`` (open ends on request).

    Raises
    ------
    ArgumentTypeError
        ``value`` is not a real number (a one-element array counts as one).
    ValueError
        ``value`` is not finite or outside the interval.
    """
    if type(value) is not float:
        if isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "iuf":
            value = value.reshape(-1)[0]
        if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
            raise ArgumentTypeError(f"{name} must be a real number, got {value!r}")
        value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {value!r}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        raise ValueError(f"{name} must be {'<' if hi_open else '<='} {hi:g}, got {value!r}")
    return value


def integer(name: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int (not a bool, not a float), optionally inside ``[lo, hi]``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise ArgumentTypeError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if lo is not None and v < lo:
        raise ValueError(f"{name} must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {v}")
    return v


def boolean(name: str, value: Any) -> bool:
    """``value`` if it is a ``bool`` (or ``numpy.bool_``); a string like ``"no"`` is refused."""
    if not isinstance(value, bool | np.bool_):
        raise ArgumentTypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def choice(name: str, value: Any, options: tuple) -> Any:
    """``value`` if it is one of ``options``."""
    if not any(value is o or (type(value) is type(o) and value == o) for o in options):
        raise ValueError(f"{name} must be one of {list(options)}, got {value!r}")
    return value


_THREADPOOLS: ThreadpoolController | None = None


def single_threaded_blas():
    """Context pinning BLAS to one thread.

    Small dense and banded linear algebra is fastest single-threaded, above all on a busy
    machine where a threaded BLAS can be 30x slower.
    """
    global _THREADPOOLS
    if _THREADPOOLS is None:
        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api="blas")
