"""The DFN cell model: parameters -> mesh -> residual + exact Jacobian -> implicit stepper.

Modules: ``dfn`` (the :class:`DFN` API, state checks, BDF stepping and the numerical rescue),
``state`` (:class:`State` and the model signature it carries), ``layout`` (geometry, index
maps, banded order, sparsity pattern), the two engines behind one interface, ``reference``
(readable NumPy) and ``compiled`` (numba, with the kernels in ``kernel``), ``batch``
(:class:`BatchDFN`, N cells per call, compiled in ``kernel_batch``), ``outputs``,
``mesh``, ``particle`` and ``errors``.
"""

from .batch import CELL_PARAMS, BatchDFN, BatchOutputs, BatchSegments, BatchState, CellStatus
from .dfn import DFN, Linearization, OutputLinearization, State
from .errors import ModelDomainError, ModelError, SolverError
from .mesh import Mesh
from .outputs import SCALAR_OUTPUTS, Outputs
from .particle import FiniteVolumeParticle, PadeParticle
from .state import ModelSignature

__all__ = [
    "BatchDFN",
    "BatchOutputs",
    "BatchSegments",
    "BatchState",
    "CELL_PARAMS",
    "CellStatus",
    "DFN",
    "FiniteVolumeParticle",
    "Linearization",
    "Mesh",
    "ModelDomainError",
    "ModelError",
    "ModelSignature",
    "OutputLinearization",
    "Outputs",
    "PadeParticle",
    "SCALAR_OUTPUTS",
    "SolverError",
    "State",
]
