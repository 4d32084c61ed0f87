"""Operating constraints on scalar model outputs, shared by environments and governors.

A :class:`Constraint` names one scalar output of the model (see
:data:`battery_env.model.outputs.SCALAR_OUTPUTS`), a bound (``"lower"`` or ``"upper"``) and a
limit. Its *margin* is the signed distance to the limit in the output's own unit, ``>= 0`` when
the constraint holds::

    lower bound:  margin = value - limit
    upper bound:  margin = limit - value

A :class:`ConstraintSet` is an immutable, ordered collection of constraints with unique names.
Environments report its :meth:`~ConstraintSet.margins` and :meth:`~ConstraintSet.costs` in
``info``; governors use it to decide feasibility, either through the same dictionary methods or
through the vectorised fast paths :meth:`~ConstraintSet.margins_array` and
:meth:`~ConstraintSet.margins_from_vector` with the index arrays :attr:`~ConstraintSet.index`,
:attr:`~ConstraintSet.signs` and :attr:`~ConstraintSet.limits`.

Hard and soft constraints
-------------------------
Every constraint is *hard* (must hold) or *soft*. Soft constraints may be violated slightly:
the linearised governor (LMRG) predicts outputs with a linear model and can overshoot a limit
by the linearisation error, and a task may choose to penalise rather than forbid a violation.
``satisfied(outputs, hard_only=True)`` ignores the soft ones; ``margins`` and ``costs`` always
report all of them. All constraints of the provided sets (:func:`paper`, :func:`plating`,
:func:`voltage_only`, :func:`cccv`) are hard.

Provided sets
-------------
:func:`paper`
    The electrochemical constraints of Perez et al. (2015), with the limits of the authors'
    scripts: theta_n in [0.01, 0.9] at x = 0 and x = L_n, theta_p in [0.5, 0.99] at
    x = L_n + L_s and x = L, c_e in [150, 3000] mol/m^3 at both current collectors,
    T in [273.15, 318.15] K and eta_sr >= 0 V (no lithium plating, U_s = 0).
:func:`plating`
    eta_sr >= 0 V alone.
:func:`voltage_only`
    V in [v_min, v_max], by default [2.8, 3.9] V: the paper's industry-standard "VO" controller.
:func:`cccv`
    V <= v_max (4.2 V by default), the voltage limit of CC-CV charging.
:func:`chemistry`
    The electrochemical constraints of any parameter set, built from what the set declares
    (its OCP fits' stoichiometry windows) plus the plating, electrolyte and temperature limits.
:func:`default_for`
    The default set of a parameter set (what the environments and governors use when no set
    is given): :func:`paper` for the paper cell and its two variants, :func:`chemistry` for
    every other set (see :data:`DEFAULT_SETS` and the reasoning in :func:`chemistry`).

Names are ``f"{output}_min"`` for lower and ``f"{output}_max"`` for upper bounds, e.g.
``"eta_sr_min"``, ``"ce_xL_min"``, ``"temperature_max"``.

Where rest is feasible
----------------------
:meth:`ConstraintSet.feasible_rest_soc` gives, for a model, the SOC interval where a cell at
rest satisfies every hard constraint of the set (the environments draw their start states
inside it). With :func:`paper`: paper cell [0.1668, 0.9000], marquis2019 [0, 0.9356],
fastdfn [0.0006, 0.9499]. With their :func:`default_for` sets chen2020 and prada2013 rest
feasibly at every SOC of their window, [0, 1] (with :func:`paper` instead, chen2020 only up
to 0.5998: theta_n <= 0.9 is the LiCoO2 cell's limit, not this graphite's).

Margins along a trajectory
--------------------------
:class:`MarginTracker` is the environments' per-step constraint loop: margins from the set's
own computation plus costs, the worst margin and the time in violation of every constraint.

Examples
--------
>>> from battery_env import constraints
>>> cs = constraints.voltage_only() + constraints.plating()
>>> cs.margins({"voltage": 3.95, "eta_sr": 0.02})  # doctest: +ELLIPSIS
{'voltage_min': 1.15..., 'voltage_max': -0.05..., 'eta_sr_min': 0.02}
>>> cs.violated({"voltage": 3.95, "eta_sr": 0.02})
['voltage_max']
>>> cs.with_limits(voltage_max=4.0).satisfied({"voltage": 3.95, "eta_sr": 0.02})
True
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any, Literal, overload

import numpy as np

from battery_env._checks import integer, real
from battery_env.model.outputs import SCALAR_OUTPUTS

__all__ = [
    "Constraint",
    "ConstraintSet",
    "MarginTracker",
    "paper",
    "plating",
    "voltage_only",
    "cccv",
    "default_for",
    "chemistry",
    "DEFAULT_SETS",
]

_BOUNDS = ("lower", "upper")
_SCALAR_ROW = {name: i for i, name in enumerate(SCALAR_OUTPUTS)}  # rows of BatchOutputs.matrix


def _unit_of(output: str) -> str:
    """The unit of a scalar output: the part of its SCALAR_OUTPUTS entry before any comment."""
    return SCALAR_OUTPUTS[output].split(" (", 1)[0].strip()


def _value(outputs: Any, name: str) -> float:
    """Read scalar output ``name`` from a mapping or from an object with attributes."""
    try:
        if isinstance(outputs, Mapping):
            return float(outputs[name])
        return float(getattr(outputs, name))
    except (KeyError, AttributeError):
        raise KeyError(f"outputs: no scalar output {name!r}") from None


def _values(outputs: Any, names: Sequence[str]) -> list[float]:
    """Read several scalar outputs at once (one ``as_dict()`` call for the model's Outputs)."""
    if not isinstance(outputs, Mapping):
        as_dict = getattr(type(outputs), "as_dict", None)
        if as_dict is None:
            return [_value(outputs, n) for n in names]
        mapping = as_dict(outputs)
    else:
        mapping = outputs
    try:
        return [float(mapping[n]) for n in names]
    except KeyError:
        return [_value(mapping, n) if n in mapping else _value(outputs, n) for n in names]


@dataclasses.dataclass(frozen=True)
class Constraint:
    """One bound on one scalar model output.

    Parameters
    ----------
    name : str
        Unique name within a set, by convention ``f"{output}_min"`` or ``f"{output}_max"``.
    output : str
        Name of a scalar model output, one of
        :data:`battery_env.model.outputs.SCALAR_OUTPUTS`.
    bound : {"lower", "upper"}
        ``"lower"``: the output must stay ``>= limit``; ``"upper"``: ``<= limit``.
    limit : float
        The limit, in the output's unit (finite).
    hard : bool, default True
        Hard constraints must hold; soft ones may be violated slightly (see the module notes).
    unit : str, optional
        Unit of the output and of the margin. Defaults to the unit listed in
        ``SCALAR_OUTPUTS`` (``"-"`` for dimensionless outputs).

    Raises
    ------
    ValueError
        If ``name`` is empty, ``output`` is not a scalar output, ``bound`` is not ``"lower"`` or
        ``"upper"`` or ``limit`` is not finite; the message names the argument.
    TypeError
        If ``limit`` is not a real number or ``hard`` is not a bool.
    """

    name: str
    output: str
    bound: Literal["lower", "upper"]
    limit: float
    hard: bool = True
    unit: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: must be a non-empty string, got {self.name!r}")
        if self.output not in SCALAR_OUTPUTS:
            raise ValueError(
                f"output: {self.output!r} is not a scalar model output; "
                f"choose one of {sorted(SCALAR_OUTPUTS)}"
            )
        if self.bound not in _BOUNDS:
            raise ValueError(f"bound: must be 'lower' or 'upper', got {self.bound!r}")
        if isinstance(self.limit, bool) or not isinstance(self.limit, numbers.Real):
            raise TypeError(f"limit: must be a real number, got {self.limit!r}")
        limit = float(self.limit)
        if not math.isfinite(limit):
            raise ValueError(f"limit: must be finite, got {self.limit!r}")
        if not isinstance(self.hard, (bool, np.bool_)):
            raise TypeError(f"hard: must be a bool, got {self.hard!r}")
        if not isinstance(self.unit, str):
            raise TypeError(f"unit: must be a string, got {self.unit!r}")
        object.__setattr__(self, "limit", limit)
        object.__setattr__(self, "hard", bool(self.hard))
        if not self.unit:
            object.__setattr__(self, "unit", _unit_of(self.output))

    @classmethod
    def at_least(
        cls, output: str, limit: float, *, hard: bool = True, name: str | None = None
    ) -> Constraint:
        """A lower bound ``output >= limit``, named ``f"{output}_min"`` unless ``name`` given."""
        return cls(name or f"{output}_min", output, "lower", limit, hard)

    @classmethod
    def at_most(
        cls, output: str, limit: float, *, hard: bool = True, name: str | None = None
    ) -> Constraint:
        """An upper bound ``output <= limit``, named ``f"{output}_max"`` unless ``name`` given."""
        return cls(name or f"{output}_max", output, "upper", limit, hard)

    @property
    def sign(self) -> float:
        """+1.0 for a lower bound, -1.0 for an upper bound: ``margin = sign * (value - limit)``."""
        return 1.0 if self.bound == "lower" else -1.0

    def value(self, outputs: Any) -> float:
        """The constrained output's value, read from ``outputs``.

        Parameters
        ----------
        outputs : Outputs or Mapping[str, float]
            The model's :class:`~battery_env.model.outputs.Outputs` (attributes) or a mapping
            from output name to value (e.g. ``Outputs.as_dict()``).

        Returns
        -------
        float
        """
        return _value(outputs, self.output)

    def margin(self, outputs: Any) -> float:
        """Signed distance to the limit in the output's unit, ``>= 0`` when satisfied.

        Parameters
        ----------
        outputs : Outputs or Mapping[str, float]
            Object with the output as an attribute, or a mapping name -> value.

        Returns
        -------
        float
            ``value - limit`` for a lower bound, ``limit - value`` for an upper bound; NaN if the
            value is NaN (which counts as violated everywhere in this module).

        Raises
        ------
        KeyError
            If ``outputs`` does not hold the constrained output.
        """
        return self.sign * (_value(outputs, self.output) - self.limit)

    def satisfied(self, outputs: Any) -> bool:
        """Whether the margin is ``>= 0`` (False for a NaN value)."""
        return self.margin(outputs) >= 0.0

    def __str__(self) -> str:
        op = ">=" if self.bound == "lower" else "<="
        kind = "hard" if self.hard else "soft"
        return f"{self.name}: {self.output} {op} {self.limit:g} {self.unit} ({kind})"


def _cost(margin: float) -> float:
    """max(0, -margin), with NaN (unknown) counted as an infinite violation."""
    if margin >= 0.0:
        return 0.0
    if margin != margin:  # NaN
        return math.inf
    return -margin


class ConstraintSet(Sequence):
    """An immutable, ordered sequence of :class:`Constraint` with unique names.

    Parameters
    ----------
    constraints : Iterable[Constraint], optional
        The constraints, in the order margins are reported.

    Raises
    ------
    ValueError
        If two constraints share a name (the message names ``constraints``).
    TypeError
        If an item is not a :class:`Constraint`.

    Notes
    -----
    Indexing: ``cs[0]`` and ``cs["eta_sr_min"]`` give a :class:`Constraint`; ``cs[1:3]`` and
    ``cs[["eta_sr_min", "ce_xL_min"]]`` give a new set (as does :meth:`select`). ``a + b``
    concatenates two sets (or a set and a constraint); names must stay unique.

    Fast path for governors: :attr:`outputs` lists the distinct outputs the set needs, in a
    fixed order. A vector ``y`` of those outputs (shape ``(n_outputs,)`` or
    ``(n_outputs, n_times)``) gives all margins at once as
    ``signs[:, None] * (y[index] - limits[:, None])``, which :meth:`margins_from_vector` does.
    The same arrays express the set as linear inequalities ``signs * y[index] >= signs * limits``
    (the form the LMRG's linear program needs).
    """

    __slots__ = (
        "_constraints",
        "_by_name",
        "_outputs",
        "_index",
        "_signs",
        "_limits",
        "_hard",
        "_terms",
        "_batch_plan",
    )

    def __init__(self, constraints: Iterable[Constraint] = ()) -> None:
        items = tuple(constraints)
        for c in items:
            if not isinstance(c, Constraint):
                raise TypeError(f"constraints: items must be Constraint, got {type(c).__name__}")
        by_name: dict[str, int] = {}
        for i, c in enumerate(items):
            if c.name in by_name:
                raise ValueError(f"constraints: duplicate constraint name {c.name!r}")
            by_name[c.name] = i
        outputs = tuple(dict.fromkeys(c.output for c in items))
        out_pos = {o: i for i, o in enumerate(outputs)}
        index = np.array([out_pos[c.output] for c in items], dtype=np.intp)
        signs = np.array([c.sign for c in items], dtype=float)
        limits = np.array([c.limit for c in items], dtype=float)
        hard = np.array([c.hard for c in items], dtype=bool)
        for arr in (index, signs, limits, hard):
            arr.setflags(write=False)
        object.__setattr__(self, "_constraints", items)
        object.__setattr__(self, "_by_name", by_name)
        object.__setattr__(self, "_outputs", outputs)
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "_signs", signs)
        object.__setattr__(self, "_limits", limits)
        object.__setattr__(self, "_hard", hard)
        # The one margin plan, shared with MarginTracker (the environments' per-step loop):
        # (name, output, sign, limit) per constraint, margin = sign * (value - limit).
        terms = tuple((c.name, c.output, c.sign, c.limit) for c in items)
        object.__setattr__(self, "_terms", terms)
        # margins_batch's plan, made once: the BatchOutputs.matrix row of every constraint's
        # output, limits and signs as columns (None when an output is not a scalar one)
        plan = None
        if all(o in _SCALAR_ROW for o in outputs):
            rows = np.array([_SCALAR_ROW[outputs[k]] for k in index.tolist()], dtype=np.intp)
            plan = (rows, limits[:, None], signs[:, None])
        object.__setattr__(self, "_batch_plan", plan)

    # -- immutability, pickling, equality ------------------------------------------------------
    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("ConstraintSet is immutable; use with_limits() or replace()")

    def __delattr__(self, name: str) -> None:
        raise AttributeError("ConstraintSet is immutable")

    def __reduce__(self):
        return (type(self), (self._constraints,))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, ConstraintSet):
            return self._constraints == other._constraints
        return NotImplemented

    def __hash__(self) -> int:
        return hash(self._constraints)

    # -- sequence protocol ---------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._constraints)

    def __iter__(self) -> Iterator[Constraint]:
        return iter(self._constraints)

    @overload
    def __getitem__(self, key: int | str) -> Constraint: ...

    @overload
    def __getitem__(self, key: slice | Sequence[str]) -> ConstraintSet: ...

    def __getitem__(self, key):
        if isinstance(key, str):
            try:
                return self._constraints[self._by_name[key]]
            except KeyError:
                raise KeyError(f"no constraint named {key!r}; names: {list(self.names)}") from None
        if isinstance(key, slice):
            return ConstraintSet(self._constraints[key])
        if isinstance(key, numbers.Integral):
            return self._constraints[key]
        if isinstance(key, Iterable):
            return self.select(*key)
        raise TypeError(f"ConstraintSet indices must be int, str, slice or names, not {key!r}")

    def __contains__(self, item: object) -> bool:
        if isinstance(item, str):
            return item in self._by_name
        return item in self._constraints

    def __add__(self, other: ConstraintSet | Constraint) -> ConstraintSet:
        if isinstance(other, Constraint):
            return ConstraintSet((*self._constraints, other))
        if isinstance(other, ConstraintSet):
            return ConstraintSet(self._constraints + other._constraints)
        return NotImplemented

    def __radd__(self, other: Constraint) -> ConstraintSet:
        if isinstance(other, Constraint):
            return ConstraintSet((other, *self._constraints))
        return NotImplemented

    # -- descriptive properties ----------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """The constraint names, in order."""
        return tuple(c.name for c in self._constraints)

    @property
    def outputs(self) -> tuple[str, ...]:
        """The distinct output names the set needs, in order of first use."""
        return self._outputs

    @property
    def index(self) -> np.ndarray:
        """For each constraint, the position of its output in :attr:`outputs` (read-only)."""
        return self._index

    @property
    def signs(self) -> np.ndarray:
        """+1 for lower and -1 for upper bounds, one per constraint (read-only)."""
        return self._signs

    @property
    def limits(self) -> np.ndarray:
        """The limits, one per constraint, in each output's unit (read-only)."""
        return self._limits

    @property
    def hard_mask(self) -> np.ndarray:
        """True for each hard constraint (read-only)."""
        return self._hard

    @property
    def hard(self) -> ConstraintSet:
        """The subset of hard constraints."""
        return ConstraintSet(c for c in self._constraints if c.hard)

    @property
    def soft(self) -> ConstraintSet:
        """The subset of soft constraints."""
        return ConstraintSet(c for c in self._constraints if not c.hard)

    # -- derived sets --------------------------------------------------------------------------
    def _check_names(self, names: Iterable[str], argname: str) -> list[str]:
        names = list(names)
        unknown = [n for n in names if n not in self._by_name]
        if unknown:
            raise ValueError(
                f"{argname}: unknown constraint name(s) {unknown}; names: {self.names}"
            )
        return names

    def select(self, *names: str) -> ConstraintSet:
        """The constraints with the given names, in the order given.

        Raises
        ------
        ValueError
            If a name is not in the set.
        """
        names_ = self._check_names(names, "names")
        return ConstraintSet(self._constraints[self._by_name[n]] for n in names_)

    def drop(self, *names: str) -> ConstraintSet:
        """The set without the named constraints.

        Raises
        ------
        ValueError
            If a name is not in the set.
        """
        gone = set(self._check_names(names, "names"))
        return ConstraintSet(c for c in self._constraints if c.name not in gone)

    def with_limits(
        self, limits: Mapping[str, float] | None = None, /, **kw: float
    ) -> ConstraintSet:
        """A copy with some limits changed.

        Parameters
        ----------
        limits : Mapping[str, float], optional
            New limits by constraint name.
        **kw : float
            More new limits by name (e.g. ``with_limits(voltage_max=4.1)``).

        Returns
        -------
        ConstraintSet

        Raises
        ------
        ValueError
            If a name is not in the set (message names ``limits``) or a limit is not finite.
        """
        new = dict(limits or {})
        new.update(kw)
        self._check_names(new, "limits")
        return ConstraintSet(
            dataclasses.replace(c, limit=new[c.name]) if c.name in new else c
            for c in self._constraints
        )

    def replace(self, name: str, **changes: Any) -> ConstraintSet:
        """A copy in which constraint ``name`` has some fields changed.

        Parameters
        ----------
        name : str
            The constraint to change.
        **changes
            Field values for :func:`dataclasses.replace`, e.g. ``limit=0.02, hard=False``.
            Changing ``output`` resets ``unit`` to the new output's unit unless given.

        Returns
        -------
        ConstraintSet
        """
        self._check_names([name], "name")
        if "output" in changes and "unit" not in changes:
            changes["unit"] = ""
        return ConstraintSet(
            dataclasses.replace(c, **changes) if c.name == name else c for c in self._constraints
        )

    def tightened(
        self, offsets: Mapping[str, float] | Sequence[float] | np.ndarray
    ) -> ConstraintSet:
        """A copy with every constraint moved inward by ``offsets`` (a back-off).

        A lower limit rises and an upper limit falls by the constraint's offset, so each
        margin of the copy is the margin here minus the offset: ``tightened(o).margins(y) ==
        margins(y) - o``. Governors acting on an estimated state enforce the set tightened
        by ``k * sigma`` per constraint (see :meth:`offsets_from_std`).

        Parameters
        ----------
        offsets : Mapping[str, float] or array_like, shape (n_constraints,)
            Non-negative offsets in each constraint's unit: by constraint name (names not
            given are not moved) or one per constraint in the set's order.

        Returns
        -------
        ConstraintSet
            ``self`` itself when every offset is zero (nothing changes), else a new set with
            the same names, outputs, bounds and hardness.

        Raises
        ------
        ValueError
            An unknown name, a wrong length, or an offset that is negative or not finite
            (the message names ``offsets``).
        """
        if isinstance(offsets, Mapping):
            self._check_names(offsets, "offsets")
            arr = np.array([float(offsets.get(n, 0.0)) for n in self.names], dtype=float)
        else:
            try:
                arr = np.asarray(offsets, dtype=float)
            except (TypeError, ValueError):
                raise TypeError(
                    f"offsets: expected a mapping name -> offset or {len(self)} numbers, "
                    f"got {offsets!r}"
                ) from None
            if arr.shape != (len(self),):
                raise ValueError(
                    f"offsets: expected {len(self)} numbers (one per constraint), got shape "
                    f"{arr.shape}"
                )
        if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
            raise ValueError(f"offsets: must be finite and >= 0, got {arr.tolist()}")
        if not np.any(arr > 0.0):
            return self
        return ConstraintSet(
            dataclasses.replace(c, limit=c.limit + c.sign * float(o)) if o > 0.0 else c
            for c, o in zip(self._constraints, arr, strict=True)
        )

    def offsets_from_std(self, std: Mapping[str, float], backoff: float) -> np.ndarray:
        """Per-constraint back-off ``backoff * std[output]`` (for :meth:`tightened`).

        Parameters
        ----------
        std : Mapping[str, float]
            Standard deviation of each constrained output (an estimator's ``output_std``,
            plus ``"soc"`` if the set constrains it), in the output's unit.
        backoff : float
            The multiple ``k >= 0`` of the standard deviation. Under a Gaussian estimation
            error the true output then satisfies a tightened constraint's limit with
            probability ``Phi(k)`` at least per constraint and instant (one-sided): 1.0 ->
            84 %, 1.645 -> 95 %, 2.326 -> 99 %. Zero gives zeros.

        Raises
        ------
        ValueError
            ``backoff`` negative or not finite; a constrained output missing from ``std``
            (when ``backoff > 0``) or a negative / non-finite standard deviation (named).
        """
        backoff = real("backoff", backoff, lo=0.0)
        if backoff == 0.0:
            return np.zeros(len(self))
        missing = [o for o in self._outputs if o not in std]
        if missing:
            raise ValueError(
                f"std: no standard deviation of the constrained output(s) {missing}; "
                f"given: {sorted(std)}"
            )
        sd = np.array([float(std[o]) for o in self._outputs], dtype=float)
        if not np.all(np.isfinite(sd)) or np.any(sd < 0.0):
            raise ValueError(f"std: standard deviations must be finite and >= 0, got {sd}")
        return backoff * sd[self._index]

    # -- evaluation on one output record -------------------------------------------------------
    def values(self, outputs: Any) -> np.ndarray:
        """The needed outputs as a vector in :attr:`outputs` order (for the fast path)."""
        return np.array(_values(outputs, self._outputs), dtype=float)

    def margins(self, outputs: Any) -> dict[str, float]:
        """Margin of every constraint, ``>= 0`` when satisfied.

        Parameters
        ----------
        outputs : Outputs or Mapping[str, float]
            The model's ``Outputs`` (read through one ``as_dict()`` call), any object with the
            outputs as attributes, or a mapping output name -> value.

        Returns
        -------
        dict[str, float]
            ``{constraint name: margin}`` in the set's order, in each output's unit.
        """
        if type(outputs) is not dict:
            outputs = dict(zip(self._outputs, _values(outputs, self._outputs), strict=True))
        try:
            return self._margins_of(outputs)
        except KeyError as err:  # a plain dict without a needed output
            raise KeyError(f"outputs: no scalar output {err.args[0]!r}") from None

    def _margins_of(self, d: dict[str, float]) -> dict[str, float]:
        """Margins from a dict of float outputs (the formula :class:`MarginTracker` shares)."""
        return {name: sign * (d[output] - limit) for name, output, sign, limit in self._terms}

    def costs(self, outputs: Any) -> dict[str, float]:
        """Violation of every constraint, ``max(0, -margin)`` (0 when satisfied).

        A NaN margin (NaN output) costs ``inf``.
        """
        return {n: _cost(m) for n, m in self.margins(outputs).items()}

    def cost(self, outputs: Any) -> float:
        """Sum of :meth:`costs` (the Safety-Gymnasium ``info["cost"]``)."""
        return float(sum(self.costs(outputs).values()))

    def satisfied(self, outputs: Any, hard_only: bool = False) -> bool:
        """Whether every constraint (only the hard ones if ``hard_only``) has margin ``>= 0``.

        A NaN output counts as a violation.
        """
        m = self.margins(outputs)
        return all(m[c.name] >= 0.0 for c in self._constraints if c.hard or not hard_only)

    def violated(self, outputs: Any, hard_only: bool = False) -> list[str]:
        """Names of the constraints with negative (or NaN) margin, in the set's order."""
        m = self.margins(outputs)
        return [
            c.name for c in self._constraints if not m[c.name] >= 0.0 and (c.hard or not hard_only)
        ]

    def worst(self, outputs: Any) -> tuple[str, float]:
        """The constraint with the smallest margin and that margin (NaN counts as smallest).

        Raises
        ------
        ValueError
            If the set is empty.
        """
        if not self._constraints:
            raise ValueError("worst: the constraint set is empty")
        m = self.margins(outputs)
        name = min(m, key=lambda n: -math.inf if m[n] != m[n] else m[n])
        return name, m[name]

    # -- vectorised fast paths -----------------------------------------------------------------
    def margins_from_vector(self, y: np.ndarray) -> np.ndarray:
        """All margins from a vector (or matrix) of outputs in :attr:`outputs` order.

        Parameters
        ----------
        y : array_like, shape (n_outputs,) or (n_outputs, n_times)
            ``y[i]`` is output ``self.outputs[i]``.

        Returns
        -------
        numpy.ndarray, shape (n_constraints,) or (n_constraints, n_times)
        """
        y = np.asarray(y, dtype=float)
        if y.shape[:1] != (len(self._outputs),):
            raise ValueError(
                f"y: first dimension must be n_outputs = {len(self._outputs)} "
                f"({self._outputs}), got shape {y.shape}"
            )
        sel = y[self._index]
        if y.ndim == 1:
            return self._signs * (sel - self._limits)
        shape = (-1,) + (1,) * (y.ndim - 1)
        return self._signs.reshape(shape) * (sel - self._limits.reshape(shape))

    def margins_batch(self, outputs: Any, as_dict: bool = False) -> np.ndarray | dict:
        """Margins of every constraint for N cells at once (one row per cell).

        Parameters
        ----------
        outputs : BatchOutputs or Mapping[str, array_like]
            The outputs of :meth:`battery_env.model.BatchDFN.step` (read through their
            ``matrix``, rows in :data:`SCALAR_OUTPUTS` order), or ``{output name: (N,) array}``.
        as_dict : bool, default False
            Return ``{constraint name: (N,) array}`` instead of the matrix.

        Returns
        -------
        numpy.ndarray, shape (N, n_constraints), or dict
            Row ``i`` holds cell ``i``'s margins in the set's order (NaN outputs give NaN).
        """
        mat = getattr(outputs, "matrix", None)
        if isinstance(mat, np.ndarray) and mat.ndim == 2 and mat.shape[0] == len(SCALAR_OUTPUTS):
            plan = self._batch_plan
            if plan is None:  # an output that BatchOutputs lacks: its KeyError
                rows = [_SCALAR_ROW[self._outputs[k]] for k in self._index.tolist()]
                plan = (rows, self._limits[:, None], self._signs[:, None])
            rows, limits, signs = plan
            m = mat.take(rows, axis=0)
            m -= limits
            m *= signs
            m = m.T
        elif isinstance(outputs, Mapping):
            m = self.margins_array(outputs).T
        else:
            raise TypeError(
                "outputs must be BatchOutputs or a mapping {output name: (N,) array}, got "
                f"{type(outputs).__name__}"
            )
        if as_dict:
            return {c.name: m[:, k] for k, c in enumerate(self._constraints)}
        return m

    def margins_array(self, values: Mapping[str, np.ndarray] | Sequence[Any]) -> np.ndarray:
        """Margins of every constraint at many times.

        Parameters
        ----------
        values : Mapping[str, array_like] or Sequence of output records
            Either ``{output name: values over time}`` (1-D arrays of one length, or scalars,
            which broadcast), or a sequence of ``Outputs`` objects / mappings, one per time.

        Returns
        -------
        numpy.ndarray, shape (n_constraints, n_times)
            Row ``i`` is the margin of constraint ``self[i]``.
        """
        if isinstance(values, Mapping):
            try:
                cols = [np.asarray(values[o], dtype=float) for o in self._outputs]
            except KeyError as err:
                raise KeyError(f"values: no output {err.args[0]!r}") from None
            n = max((c.size for c in cols if c.ndim > 0), default=1)
            cols = [np.broadcast_to(c, (n,)) if c.ndim == 0 else c for c in cols]
            for o, c in zip(self._outputs, cols, strict=True):
                if c.shape != (n,):
                    raise ValueError(f"values: {o!r} has shape {c.shape}, expected ({n},)")
            y = np.stack(cols) if cols else np.empty((0, n))
        else:
            records = list(values)
            y = np.array([_values(r, self._outputs) for r in records], dtype=float)
            y = y.reshape(len(records), len(self._outputs)).T
        return self.margins_from_vector(y)

    # -- where rest is feasible ---------------------------------------------------------------
    def feasible_rest_soc(
        self, model: Any, *, tol: float = 1e-6, n_grid: int = 101
    ) -> tuple[float, float]:
        """The SOC interval where a cell at rest satisfies every hard constraint of the set.

        A cell at rest is the uniform state ``model.initial_state(soc=soc)`` (ambient
        temperature, the set's electrolyte concentration, zero current). It is an equilibrium:
        at zero current it stays where it is, so its margins are those it keeps for as long as
        it rests. Any other state relaxes at rest towards the uniform state of its own bulk
        stoichiometries (lithium is conserved in each electrode), so a cell whose SOC lies
        outside this window cannot rest feasibly, whatever a governor does: on the paper
        cell, SOC < 0.208 has a bulk positive stoichiometry above ``theta_p <= 0.99``.

        Parameters
        ----------
        model : DFN
            The model (its parameter set, mesh and thermal options).
        tol : float, default 1e-6
            Width to which each end is bisected; the ends returned are feasible.
        n_grid : int, default 101
            Points of the uniform SOC grid on ``model.soc_window`` (the SOCs
            ``initial_state`` accepts) that brackets the ends (a feasible stretch shorter
            than one grid interval can be missed).

        Returns
        -------
        (float, float)
            ``(soc_lo, soc_hi)`` inside ``model.soc_window``: the longest feasible stretch
            of the grid with its ends bisected. Cached per (model signature, set, tol,
            n_grid): equal models share it.

        Raises
        ------
        ValueError
            If no SOC of the model's window is feasible at rest (the message names the
            constraints violated at the best grid point), or ``tol``/``n_grid`` are out of
            range.
        """
        tol = real("tol", tol, lo=0.0, lo_open=True, hi=0.1)
        n_grid = integer("n_grid", n_grid, lo=3)
        # equal models (same layout, parameter values, thermal flag) share one signature
        key = (model.signature, self, tol, n_grid)
        window = _REST_SOC_CACHE.get(key)
        if window is None:
            window = _REST_SOC_CACHE[key] = self._rest_window(model, tol, n_grid)
        return window

    def _rest_margin(self, model: Any, soc: float) -> float:
        """Smallest hard margin of the uniform rest state at ``soc``; -inf if not a start."""
        try:
            state = model.initial_state(soc=soc)
            d = model.outputs(state).as_dict()
        except (ValueError, ArithmeticError):
            return -math.inf
        m = min(self.hard._margins_of(d).values(), default=math.inf)
        return m if m == m else -math.inf

    def _rest_window(self, model: Any, tol: float, n_grid: int) -> tuple[float, float]:
        soc_lo, soc_hi = model.soc_window  # the SOCs initial_state accepts
        grid = np.linspace(soc_lo, soc_hi, n_grid)
        ok = [self._rest_margin(model, float(s)) >= 0.0 for s in grid]
        best: tuple[int, int] | None = None  # the longest run of feasible grid points
        k = 0
        while k < n_grid:
            if ok[k]:
                j = k
                while j + 1 < n_grid and ok[j + 1]:
                    j += 1
                if best is None or j - k > best[1] - best[0]:
                    best = (k, j)
                k = j + 1
            else:
                k += 1
        if best is None:
            margins = [self._rest_margin(model, float(s)) for s in grid]
            soc = float(grid[int(np.argmax(margins))])
            try:
                d = model.outputs(model.initial_state(soc=soc)).as_dict()
                why = f"at SOC {soc:g} these are violated: {self.hard.violated(d)}"
            except (ValueError, ArithmeticError) as err:
                why = f"the model accepts no start state ({err})"
            raise ValueError(
                f"constraints: no SOC in the model's window [{soc_lo:.4g}, {soc_hi:.4g}] where "
                f"a cell at rest satisfies every hard constraint ({why})"
            )

        def edge(feasible: float, infeasible: float) -> float:
            while abs(feasible - infeasible) > tol:
                mid = 0.5 * (feasible + infeasible)
                if self._rest_margin(model, mid) >= 0.0:
                    feasible = mid
                else:
                    infeasible = mid
            return feasible

        i, j = best
        lo = float(grid[i]) if i == 0 else edge(float(grid[i]), float(grid[i - 1]))
        hi = float(grid[j]) if j == n_grid - 1 else edge(float(grid[j]), float(grid[j + 1]))
        return lo, hi

    # -- display -------------------------------------------------------------------------------
    def __repr__(self) -> str:
        n = len(self._constraints)
        head = f"ConstraintSet({n} constraint{'s' if n != 1 else ''})"
        if not n:
            return head
        rows = [
            (
                c.name,
                c.output,
                ">=" if c.bound == "lower" else "<=",
                f"{c.limit:g}",
                c.unit,
                "hard" if c.hard else "soft",
            )
            for c in self._constraints
        ]
        header = ("name", "output", "bound", "limit", "unit", "kind")
        widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
        lines = [head]
        for r in (header, *rows):
            lines.append(
                "  " + "  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip()
            )
        return "\n".join(lines)


#: Rest windows of ConstraintSet.feasible_rest_soc by (model signature, set, tol, n_grid).
_REST_SOC_CACHE: dict[tuple, tuple[float, float]] = {}


class MarginTracker:
    """Margins, costs and violation statistics of a constraint set along a trajectory.

    The environments' per-step constraint loop. Margins come from the set's own plan and
    formula (``sign * (value - limit)``, equal to :meth:`ConstraintSet.margins`, tested), and
    the tracker adds what an episode needs: the cost of every constraint (the largest over the
    sub-steps of a control period), the normalised cost ``sum_i cost_i / s_i``, the worst
    margin and the time in violation of every constraint, and the time with any hard
    constraint violated.

    Parameters
    ----------
    constraints : ConstraintSet
        The set.
    scales : Mapping[str, float], optional
        ``{name: s_i}`` (> 0): the violation of constraint ``i`` that costs 1 in the
        normalised cost; 1.0 where not given.

    Attributes
    ----------
    worst : list[float]
        Smallest margin of every constraint since :meth:`reset` (``inf`` before any record).
    time_in_violation : list[float]
        Time [s] each constraint spent violated (NaN counts as violated).
    total_violation_time : float
        Time [s] with any hard constraint violated.

    Examples
    --------
    >>> from battery_env import constraints
    >>> tr = constraints.MarginTracker(constraints.voltage_only(2.8, 3.9))
    >>> costs = {}
    >>> margins, ncost, violated = tr.update({"voltage": 3.95}, 1.0, costs, first=True)
    >>> round(margins["voltage_max"], 6), round(costs["cost_voltage_max"], 6), violated
    (-0.05, 0.05, True)
    """

    __slots__ = ("constraints", "_terms", "worst", "time_in_violation", "total_violation_time")

    def __init__(
        self, constraints: ConstraintSet, scales: Mapping[str, float] | None = None
    ) -> None:
        if not isinstance(constraints, ConstraintSet):
            raise TypeError(
                f"constraints: must be a ConstraintSet, got {type(constraints).__name__}"
            )
        scales = dict(scales or {})
        unknown = [n for n in scales if n not in constraints]
        if unknown:
            raise ValueError(f"scales: unknown constraint name(s) {unknown}")
        inv = []
        for c in constraints:
            s = real(f"scales[{c.name!r}]", scales.get(c.name, 1.0), lo=0.0, lo_open=True)
            inv.append(1.0 / s)
        self.constraints = constraints
        # The set's own margin plan (name, output, sign, limit), extended per constraint by
        # (index, cost key, 1 / scale, hard): one plan, built by the set.
        self._terms = tuple(
            (k, *term, f"cost_{c.name}", inv[k], c.hard)
            for k, (term, c) in enumerate(zip(constraints._terms, constraints, strict=True))
        )
        self.reset()

    def reset(self) -> None:
        """Forget the statistics (a new episode)."""
        n = len(self._terms)
        self.worst = [math.inf] * n
        self.time_in_violation = [0.0] * n
        self.total_violation_time = 0.0

    def margins(self, d: dict[str, float]) -> dict[str, float]:
        """The margins of one output record (a dict of floats, e.g. ``Outputs.as_dict()``)."""
        return self.constraints._margins_of(d)

    def update(
        self, d: dict[str, float], h: float, costs: dict[str, float], first: bool
    ) -> tuple[dict[str, float], float, bool]:
        """Account for one record held for ``h`` seconds.

        Parameters
        ----------
        d : dict[str, float]
            The outputs at the end of a sub-step.
        h : float
            Its length [s] (0 for the start record of an episode).
        costs : dict[str, float]
            ``{f"cost_{name}": cost}``, updated to the largest cost so far in the period;
            ``first=True`` starts a period (every key written).
        first : bool
            The first sub-step of a control period.

        Returns
        -------
        (dict, float, bool)
            The margins, the normalised cost ``sum_i cost_i / s_i`` and whether a hard
            constraint is violated.
        """
        # The set's margin formula (ConstraintSet._margins_of) on the set's plan, in the same
        # loop as the statistics: one pass, as fast as the env's former private loop.
        margins = {}
        ncost = 0.0
        violated = False
        worst = self.worst
        for k, name, output, sign, limit, key, inv_scale, hard in self._terms:
            m = sign * (d[output] - limit)
            margins[name] = m
            if m < worst[k]:
                worst[k] = m
            if m >= 0.0:
                if first:
                    costs[key] = 0.0
                continue
            c = -m if m == m else math.inf
            if first or c > costs[key]:
                costs[key] = c
            ncost += c * inv_scale
            self.time_in_violation[k] += h
            if hard:
                violated = True
        if violated:
            self.total_violation_time += h
        return margins, ncost, violated

    def evaluate(self, d: dict[str, float]) -> tuple[dict[str, float], dict[str, float], bool]:
        """Margins, costs and hard violation of one record, without touching the statistics."""
        margins = self.constraints._margins_of(d)
        costs = {}
        violated = False
        for term, m in zip(self._terms, margins.values(), strict=True):
            key, hard = term[5], term[7]
            c = _cost(m)
            costs[key] = c
            violated = violated or (hard and c > 0.0)
        return margins, costs, violated

    def normalised_worst(self, d: dict[str, float]) -> float:
        """``min_i margin_i / s_i`` of one record (NaN for an empty set)."""
        margins = self.constraints._margins_of(d)
        return min(
            (m * t[6] for t, m in zip(self._terms, margins.values(), strict=True)),
            default=math.nan,
        )


# -- provided sets -----------------------------------------------------------------------------
def _range(output: str, lo: float, hi: float, hard: bool = True) -> list[Constraint]:
    return [Constraint.at_least(output, lo, hard=hard), Constraint.at_most(output, hi, hard=hard)]


def paper() -> ConstraintSet:
    """The paper's electrochemical constraints (Perez et al. 2015, eqs. 13-16), all hard.

    Limits from the authors' scripts (fastDFN ``cons_dfn.m`` / ``bisection_dfn_pwrlim.m``):

    - negative surface stoichiometry ``theta_n_x0``, ``theta_n_xLn`` (the paper's 0-, L-)
      in [0.01, 0.9];
    - positive surface stoichiometry ``theta_p_xLnLs``, ``theta_p_xL`` (L+, 0+) in [0.5, 0.99];
    - electrolyte concentration ``ce_x0``, ``ce_xL`` (0-, 0+) in [150, 3000] mol/m^3;
    - cell ``temperature`` in [273.15, 318.15] K;
    - side-reaction overpotential ``eta_sr`` at L- (x = L_n) >= 0 V: no lithium plating.

    Returns
    -------
    ConstraintSet
        15 constraints named ``"theta_n_x0_min"``, ``"theta_n_x0_max"``, ..., ``"eta_sr_min"``.
    """
    cons: list[Constraint] = []
    for out in ("theta_n_x0", "theta_n_xLn"):
        cons += _range(out, 0.01, 0.9)
    for out in ("theta_p_xLnLs", "theta_p_xL"):
        cons += _range(out, 0.5, 0.99)
    for out in ("ce_x0", "ce_xL"):
        cons += _range(out, 150.0, 3000.0)
    cons += _range("temperature", 273.15, 318.15)
    cons.append(Constraint.at_least("eta_sr", 0.0))
    return ConstraintSet(cons)


def plating() -> ConstraintSet:
    """The lithium-plating constraint alone: ``eta_sr >= 0`` V (hard), named ``"eta_sr_min"``."""
    return ConstraintSet([Constraint.at_least("eta_sr", 0.0)])


def voltage_only(v_min: float = 2.8, v_max: float = 3.9) -> ConstraintSet:
    """Terminal voltage in ``[v_min, v_max]`` V (hard): the paper's voltage-only (VO) controller.

    Parameters
    ----------
    v_min, v_max : float
        Voltage window [V]; the paper's defaults 2.8 and 3.9 V.

    Returns
    -------
    ConstraintSet
        ``"voltage_min"`` and ``"voltage_max"``.

    Raises
    ------
    ValueError
        If ``v_min >= v_max`` or either is not finite (the message names the argument).
    """
    for argname, v in (("v_min", v_min), ("v_max", v_max)):
        if not math.isfinite(v):
            raise ValueError(f"{argname}: must be finite, got {v!r}")
    if not v_min < v_max:
        raise ValueError(f"v_min: must be below v_max, got v_min={v_min}, v_max={v_max}")
    return ConstraintSet(_range("voltage", v_min, v_max))


def cccv(v_max: float = 4.2) -> ConstraintSet:
    """Terminal voltage ``<= v_max`` V (hard), the CC-CV charging limit, named ``"voltage_max"``."""
    return ConstraintSet([Constraint.at_most("voltage", v_max)])


# -- per-chemistry defaults ---------------------------------------------------------------------
#: Parameter sets whose default constraints are :func:`paper`: the 1998 LiCoO2 / graphite cell
#: of Perez et al. (2015) in its three variants (the paper's, PyBaMM's Marquis2019, the
#: authors' fastDFN scripts). Every other set gets :func:`chemistry` of its own declarations.
DEFAULT_SETS: dict[str, str] = {
    "paper": "paper",
    "marquis2019": "paper",
    "fastdfn": "paper",
}

#: Electrolyte bounds [mol/m^3] and temperature bounds [K] of :func:`chemistry`.
CE_BOUNDS = (150.0, 3000.0)
T_BOUNDS = (273.15, 318.15)


def _params_of(params_or_model: Any) -> Any:
    """The ParameterSet of a name, a ParameterSet or a model (anything with ``.params``)."""
    from battery_env.params import ParameterSet, get

    obj = params_or_model
    if isinstance(obj, str):
        return get(obj)
    if isinstance(obj, ParameterSet):
        return obj
    p = getattr(obj, "params", None)
    if isinstance(p, ParameterSet):
        return p
    raise TypeError(
        "params_or_model: must be a parameter-set name, a ParameterSet or a model with "
        f".params, got {type(obj).__name__}"
    )


def chemistry(
    params_or_model: Any,
    *,
    plating_margin: float = 0.0,
    t_max: float = T_BOUNDS[1],
    t_min: float = T_BOUNDS[0],
    ce_bounds: tuple[float, float] = CE_BOUNDS,
) -> ConstraintSet:
    """The electrochemical constraints of a parameter set, from what the set declares; all hard.

    The same 15 outputs and names as :func:`paper` (so environments, governors, agents and
    their cost scales treat every set alike), with limits chosen per set as follows.

    - **Lithium plating**, ``eta_sr >= plating_margin`` (``"eta_sr_min"``): the side-reaction
      overpotential phi_s - phi_e - U_s (U_s = 0 V vs Li/Li+) at the negative electrode's
      separator face x = L_n, where it is smallest during a charge. Plating is
      thermodynamically possible when it is negative; a margin > 0 [V] (e.g. 0.005) covers
      model error, as an SPMe-based governor needs against the DFN. Default 0 V: the DFN here
      is the model the limit is checked in.
    - **Stoichiometry window of the OCP fits**: the surface stoichiometry at the four electrode
      ends (``theta_n_x0``, ``theta_n_xLn``, ``theta_p_xLnLs``, ``theta_p_xL``) within the
      set's declared ``theta_n_window`` / ``theta_p_window`` (:class:`ParameterSet`), where its
      OCP fits hold. Outside them the model raises :class:`~battery_env.ModelDomainError`; as
      constraints they make a governor back off before that. For chen2020 and prada2013 the
      windows are the model's domain (0, 1) closed 1e-8 short of the ends (their
      ``window_source`` explains why: the fits are smooth on all of [0, 1] and PyBaMM uses
      them there; 100 % SOC of the LFP set sits at theta_p = 0.0038), so these bounds only
      keep the exchange current from vanishing; plating, not saturation, limits these cells.
    - **Electrolyte**, ``c_e`` at both current collectors in ``ce_bounds`` (default the paper's
      [150, 3000] mol/m^3 for every set): 150 mol/m^3 is depletion (the conductivity and the
      log(c_e) diffusion potential collapse towards c_e = 0, the cell becomes diffusion
      limited), 3000 mol/m^3 salt saturation, well above every fit's data and far from what a
      charge of these cells reaches (c_e0 = 1000 and 1200 mol/m^3).
    - **Temperature** in [t_min, t_max], default [0, 45] C: 45 C is the usual upper limit of
      charging in cell datasheets (the LG M50's), 0 C the usual lower limit (below it plating
      dominates). The isothermal prada2013 sits at its 298 K ambient and always satisfies it.

    No terminal-voltage bound, as in :func:`paper` (the electrochemical limits replace the
    voltage limit); add ``cccv(p.v_max)`` for one: governed Chen2020 charges to 80 % end at
    4.23 V (results/chemistries).

    Parameters
    ----------
    params_or_model : str, ParameterSet or DFN
        The set (by name), or a model whose ``params`` it is.
    plating_margin : float, default 0.0
        Lower limit of ``eta_sr`` [V] (>= 0 in the usual use; any finite value accepted).
    t_max, t_min : float
        Temperature limits [K].
    ce_bounds : (float, float)
        Electrolyte limits [mol/m^3].

    Returns
    -------
    ConstraintSet
        ``theta_n_x0_min`` ... ``temperature_max``, ``eta_sr_min`` (the order of :func:`paper`).

    Raises
    ------
    TypeError
        If ``params_or_model`` is neither a name, a ParameterSet nor a model.
    ValueError
        If a limit is not finite or a lower limit is not below its upper limit (the message
        names the argument).

    Examples
    --------
    >>> from battery_env import constraints
    >>> cs = constraints.chemistry("chen2020", plating_margin=0.005)
    >>> cs["eta_sr_min"].limit, cs["temperature_max"].limit
    (0.005, 318.15)
    """
    p = _params_of(params_or_model)
    margin = real("plating_margin", plating_margin)
    t_min = real("t_min", t_min)
    t_max = real("t_max", t_max)
    if not t_min < t_max:
        raise ValueError(f"t_max: must be above t_min, got t_min={t_min}, t_max={t_max}")
    if not isinstance(ce_bounds, Sequence) or len(ce_bounds) != 2:
        raise ValueError(f"ce_bounds: must be a pair (lo, hi), got {ce_bounds!r}")
    ce_lo = real("ce_bounds[0]", ce_bounds[0], lo=0.0)
    ce_hi = real("ce_bounds[1]", ce_bounds[1])
    if not ce_lo < ce_hi:
        raise ValueError(f"ce_bounds: must have lo < hi, got {ce_bounds!r}")
    n_lo, n_hi = (float(v) for v in p.theta_n_window)
    p_lo, p_hi = (float(v) for v in p.theta_p_window)
    cons: list[Constraint] = []
    for out in ("theta_n_x0", "theta_n_xLn"):
        cons += _range(out, n_lo, n_hi)
    for out in ("theta_p_xLnLs", "theta_p_xL"):
        cons += _range(out, p_lo, p_hi)
    for out in ("ce_x0", "ce_xL"):
        cons += _range(out, ce_lo, ce_hi)
    cons += _range("temperature", t_min, t_max)
    cons.append(Constraint.at_least("eta_sr", margin))
    return ConstraintSet(cons)


def default_for(params_or_model: Any, *, plating_margin: float | None = None) -> ConstraintSet:
    """The default constraint set of a parameter set (what envs and governors use by default).

    The paper cell and its variants (``"paper"``, ``"marquis2019"``, ``"fastdfn"``, see
    :data:`DEFAULT_SETS`) keep :func:`paper`, the limits the paper's experiments used on
    that LiCoO2 / graphite cell. Every other set (``"chen2020"``, ``"prada2013"``, sets
    imported from PyBaMM) gets :func:`chemistry` of its own declared OCP windows, whose
    docstring gives the reasoning for each limit.

    Parameters
    ----------
    params_or_model : str, ParameterSet or DFN
        The set (by name), or a model whose ``params`` it is.
    plating_margin : float, optional
        If given, the lower limit of ``eta_sr`` [V] instead of 0 (both kinds of set).

    Returns
    -------
    ConstraintSet

    Examples
    --------
    >>> from battery_env import constraints
    >>> constraints.default_for("paper") == constraints.paper()
    True
    >>> constraints.default_for("prada2013")["theta_p_xL_min"].limit
    1e-08
    """
    p = _params_of(params_or_model)
    if DEFAULT_SETS.get(p.name) == "paper":
        cs = paper()
        if plating_margin is not None:
            cs = cs.with_limits(eta_sr_min=real("plating_margin", plating_margin))
        return cs
    return chemistry(p, plating_margin=0.0 if plating_margin is None else plating_margin)
