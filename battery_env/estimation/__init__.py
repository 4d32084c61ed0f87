"""State estimation from what a battery management system measures (voltage, current,
temperature): the :class:`Sensor` model and the :class:`EKF` on the DFN itself."""

from .ekf import EKF, EKFEstimate
from .sensors import Measurement, Sensor

__all__ = ["Sensor", "Measurement", "EKF", "EKFEstimate"]
