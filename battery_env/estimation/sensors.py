"""A battery-management-system sensor: what a BMS reads of a cell's voltage, current, temperature.

Each reading is the true value with a static error (current offset and gain error), white
Gaussian noise, and the quantisation of the converter::

    V_m = Q(V + n_V),                        n_V ~ N(0, sigma_V^2)
    I_m = Q((1 + gain) I + offset + n_I),    n_I ~ N(0, (sigma_I_rel |I| + sigma_I_abs)^2)
    T_m = Q(T + n_T),                        n_T ~ N(0, sigma_T^2)

with ``Q(y) = step * round(y / step)`` (no quantisation for a step of 0). The defaults are
those of a typical automotive cell-monitoring chip and Hall/shunt current sensor: a 2 mV
voltage noise with 1 mV resolution, 0.5 % current noise of the reading, a current offset of
0.1 A/m^2 and a gain error of 0.2 %, 0.5 K thermistor noise with 0.1 K resolution. Currents
are per m^2 of plate area, like the model's (A/m^2; the paper cell's 1C is 67 A/m^2).

References
----------
G. L. Plett, *Battery Management Systems, Vol. II: Equivalent-Circuit Methods*, Artech House
(2015), ch. 3 (sensor errors: noise, offset, gain, quantisation).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .._checks import ArgumentTypeError, real

__all__ = ["Sensor", "Measurement"]


@dataclass(frozen=True)
class Measurement:
    """A :class:`Sensor` reading: ``voltage`` [V], ``current`` [A/m^2], ``temperature`` [K]."""

    voltage: float
    current: float
    temperature: float


@dataclass(frozen=True)
class Sensor:
    """Noise, bias and quantisation of a BMS's voltage, current and temperature readings.

    Parameters
    ----------
    sigma_v : float
        Standard deviation of the voltage noise [V] (default 2 mV).
    sigma_i_rel : float
        Current noise standard deviation as a fraction of ``|I|`` [-] (default 0.5 %).
    sigma_i_abs : float
        Absolute current noise standard deviation [A/m^2] (default 0.05).
    current_offset : float
        Constant current bias [A/m^2] (default 0.1).
    current_gain_error : float
        Relative gain error of the current sensor [-] (default 0.002: reads 0.2 % high).
    sigma_t : float
        Standard deviation of the temperature noise [K] (default 0.5 K).
    v_step, i_step, t_step : float
        Quantisation steps [V], [A/m^2], [K] (defaults 1 mV, 0.01 A/m^2, 0.1 K; 0 = none).

    Raises
    ------
    TypeError, ValueError
        A parameter that is not a finite real number, or a negative standard deviation or
        step (named in the message); ``current_gain_error`` must be > -1.

    Examples
    --------
    >>> import numpy as np
    >>> s = Sensor(sigma_v=0.001)
    >>> m = s.measure({"voltage": 3.9, "current": 67.0, "temperature": 298.15},
    ...               np.random.default_rng(0))
    """

    sigma_v: float = 2e-3
    sigma_i_rel: float = 5e-3
    sigma_i_abs: float = 0.05
    current_offset: float = 0.1
    current_gain_error: float = 2e-3
    sigma_t: float = 0.5
    v_step: float = 1e-3
    i_step: float = 0.01
    t_step: float = 0.1

    def __post_init__(self) -> None:
        for name in ("sigma_v", "sigma_i_rel", "sigma_i_abs", "sigma_t", "v_step", "i_step",
                     "t_step"):  # fmt: skip
            object.__setattr__(self, name, real(name, getattr(self, name), lo=0.0))
        object.__setattr__(self, "current_offset", real("current_offset", self.current_offset))
        object.__setattr__(
            self,
            "current_gain_error",
            real("current_gain_error", self.current_gain_error, lo=-1.0, lo_open=True),
        )

    def current_std(self, current: float) -> float:
        """Standard deviation of the current noise at ``current`` [A/m^2]."""
        return self.sigma_i_rel * abs(current) + self.sigma_i_abs

    def measure(self, outputs, rng: np.random.Generator) -> Measurement:
        """A noisy reading of ``outputs`` (an ``Outputs`` or a mapping with ``voltage``,
        ``current`` and ``temperature``), drawing from ``rng`` (three normal draws).

        Raises
        ------
        TypeError
            ``rng`` is not a ``numpy.random.Generator`` (global random state is never used).
        ValueError
            A true value is missing or not finite.
        """
        if not isinstance(rng, np.random.Generator):
            raise ArgumentTypeError(
                f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), got {rng!r}"
            )
        vals = []
        for name in ("voltage", "current", "temperature"):
            if isinstance(outputs, Mapping):
                v = outputs.get(name)
            else:
                v = getattr(outputs, name, None)
            if v is None:
                raise ValueError(f"outputs: no {name!r} value in {type(outputs).__name__}")
            vals.append(real(f"outputs[{name!r}]", v))
        v, i, t = vals
        n = rng.standard_normal(3)
        vm = v + self.sigma_v * n[0]
        im = (1.0 + self.current_gain_error) * i + self.current_offset
        im += self.current_std(i) * n[1]
        tm = t + self.sigma_t * n[2]
        return Measurement(_quantise(vm, self.v_step), _quantise(im, self.i_step),
                           _quantise(tm, self.t_step))  # fmt: skip


def _quantise(y: float, step: float) -> float:
    return float(step * np.round(y / step)) if step > 0 else float(y)
