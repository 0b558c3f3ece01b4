"""Fixed per-axis controllers (paper Sec. 2.2, Fig. 2) and the peak filter of eq. (1).

- :mod:`casapeak.controllers.blocks`: PID, PhaseLead, Notch, LowPass, PeakFilter, DisturbanceObserver;
- :mod:`casapeak.controllers.axis`: AxisController (a chain of blocks), ControllerSet (the diagonal C);
- :mod:`casapeak.controllers.defaults`: ``default_stage_controllers()`` tuned for the shipped stage;
- :mod:`casapeak.controllers.auto`: ``auto_tune(P)``, controllers shaped from a plant's own FRD (import it
  from there: it uses :mod:`casapeak.loop`, which imports this package).
"""

from casapeak.controllers.axis import AxisController, ControllerSet, DiscreteControllerSet, DiscreteStateSpace
from casapeak.controllers.blocks import (
    MIN_SAMPLES_PER_PERIOD,
    PID,
    Block,
    DisturbanceObserver,
    LowPass,
    Notch,
    PeakFilter,
    PhaseLead,
    TransferFunction,
    block_from_description,
)
from casapeak.controllers.defaults import DEFAULT_TUNING, STAGE_AXES, axis_controller, default_stage_controllers

__all__ = [
    "Block", "block_from_description", "PID", "PhaseLead", "Notch", "LowPass", "PeakFilter", "DisturbanceObserver",
    "TransferFunction",
    "AxisController", "ControllerSet", "DiscreteStateSpace", "DiscreteControllerSet",
    "default_stage_controllers", "axis_controller", "DEFAULT_TUNING", "STAGE_AXES", "MIN_SAMPLES_PER_PERIOD",
]
