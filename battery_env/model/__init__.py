"""The DFN cell model: parameters -> mesh -> residual + exact Jacobian -> implicit stepper."""

from .dfn import DFN, Linearization, OutputLinearization, State
from .errors import ModelDomainError, ModelError, SolverError
from .mesh import Mesh
from .outputs import SCALAR_OUTPUTS, Outputs
from .particle import FiniteVolumeParticle, PadeParticle
from .state import ModelSignature

__all__ = [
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
