"""State estimation from what a battery management system measures (voltage, current,
temperature): the :class:`Sensor` model, the :class:`EKF` and the sigma-point :class:`UKF`
on the DFN itself, both returning a :class:`StateEstimate`."""

from .base import DFNFilter, StateEstimate
from .ekf import EKF, EKFEstimate
from .sensors import Measurement, Sensor
from .ukf import UKF

__all__ = ["Sensor", "Measurement", "EKF", "EKFEstimate", "UKF", "StateEstimate", "DFNFilter"]
