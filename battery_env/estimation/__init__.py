"""State estimation from what a battery management system measures (voltage, current,
temperature): the :class:`Sensor` model, the :class:`EKF` and the sigma-point :class:`UKF`
on the DFN itself, both returning a :class:`StateEstimate`, a multi-hypothesis start
for either (:class:`GaussianSum`), and N EKFs or N UKFs stepped together (:class:`BatchEKF`,
:class:`BatchUKF`)."""

from .base import DFNFilter, StateEstimate
from .batch import BatchEKF
from .batch_ukf import BatchUKF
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
    "BatchUKF",
    "GaussianSum",
    "StateEstimate",
    "DFNFilter",
    "model_error_std",
]
