"""Finite-volume mesh in x: uniform cells in each of the three regions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mesh:
    """Cells per region: ``n_n`` negative electrode, ``n_s`` separator, ``n_p`` positive."""

    n_n: int = 10
    n_s: int = 5
    n_p: int = 10

    def __post_init__(self):
        for name, v, lo in (("n_n", self.n_n, 2), ("n_s", self.n_s, 1), ("n_p", self.n_p, 2)):
            if not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(f"mesh {name} must be an integer >= {lo}, got {v!r}")

    @property
    def n_cells(self) -> int:
        return self.n_n + self.n_s + self.n_p

    def scaled(self, factor: int) -> Mesh:
        """The mesh with every region refined by ``factor``."""
        return Mesh(self.n_n * factor, self.n_s * factor, self.n_p * factor)

    def widths(self, L_n: float, L_s: float, L_p: float) -> np.ndarray:
        return np.concatenate(
            [
                np.full(self.n_n, L_n / self.n_n),
                np.full(self.n_s, L_s / self.n_s),
                np.full(self.n_p, L_p / self.n_p),
            ]
        )


def make_mesh(spec) -> Mesh:
    """A :class:`Mesh`, or a tuple ``(n_n, n_s, n_p)``, or None for the default."""
    if spec is None:
        return Mesh()
    if isinstance(spec, Mesh):
        return spec
    if isinstance(spec, tuple | list) and len(spec) == 3:
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in spec):
            raise ValueError(f"mesh must be (n_n, n_s, n_p) of integers, got {spec!r}")
        return Mesh(*[int(v) for v in spec])
    raise ValueError(f"mesh must be a Mesh or (n_n, n_s, n_p), got {spec!r}")
