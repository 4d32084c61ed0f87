"""battery_env: a fast, validated Doyle-Fuller-Newman cell as Gymnasium environments.

>>> from battery_env import DFN
>>> model = DFN("marquis2019", thermal=False)
>>> state = model.initial_state(soc=0.8)
>>> state2, out = model.step(state, current=model.one_c, dt=1.0)
"""

from . import envs, params  # envs registers the Gymnasium environments
from .envs import CellEnv, DriveCycleEnv, FastChargeEnv
from .estimation import Measurement, Sensor
from .model import (
    DFN,
    SCALAR_OUTPUTS,
    BatchDFN,
    Linearization,
    Mesh,
    ModelDomainError,
    ModelError,
    Outputs,
    SolverError,
    State,
)

__version__ = "0.1.0"

__all__ = [
    "DFN",
    "BatchDFN",
    "Linearization",
    "Mesh",
    "ModelDomainError",
    "ModelError",
    "Outputs",
    "SCALAR_OUTPUTS",
    "SolverError",
    "State",
    "params",
    "CellEnv",
    "DriveCycleEnv",
    "FastChargeEnv",
    "Measurement",
    "Sensor",
    "envs",
]
