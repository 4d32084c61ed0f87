"""State estimation from what a battery management system measures (voltage, current,
temperature): the :class:`Sensor` model, the :class:`EKF` and the sigma-point :class:`UKF`
on the DFN itself, both returning a :class:`StateEstimate`, a multi-hypothesis start
for either (:class:`GaussianSum`), and N EKFs stepped together (:class:`BatchEKF`)."""

from .base import DFNFilter, StateEstimate
from .batch import BatchEKF
from .calibration import model_error_std
from .ekf import EKF, EKFEstimate
from .mixture import GaussianSum
from .sensors import Measurement, Sensor
from .ukf import UKF

__all__ = [
    "Sensor",
    "Measurement",
    "EKF",
    "EKFEstimate",
    "BatchEKF",
    "UKF",
    "GaussianSum",
    "StateEstimate",
    "DFNFilter",
    "model_error_std",
]
