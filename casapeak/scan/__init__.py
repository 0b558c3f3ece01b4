"""Closed-loop experiments on an FMU plant: the constant-velocity scan and sweep identification.

::

    from casapeak.scan import ScanSetpoint, run_scan, ScanResult, identify_frd
    res = run_scan("fmus/stage6dof.fmu", default_stage_controllers(), ScanSetpoint(velocity_m_s=0.2, start_m=-0.15))
    res.error            # (6, n_t) error records, res.t_s their time base
    res.spectrum()       # amplitude spectrum of the constant-velocity window
    ident = identify_frd("fmus/stage6dof.fmu", default_stage_controllers(), band_hz=(1, 300))
    ident.frd            # measured 6x6 plant FRD

- :mod:`casapeak.scan.setpoint`: the scan setpoint (rest, accelerate, constant velocity, stop);
- :mod:`casapeak.scan.noise`: floor vibration and sensor noise from a seeded generator;
- :mod:`casapeak.scan.simulate`: the closed-loop simulation engine over the FMU and the scan;
- :mod:`casapeak.scan.identify`: multisine identification of the plant FRD in closed loop.
"""

from casapeak.scan.identify import (
    IdentificationResult,
    MultisineDesign,
    compare_frd,
    design_multisine,
    identify_frd,
    sampled_plant_frd,
)
from casapeak.scan.noise import FloorVibration, SensorNoise
from casapeak.scan.setpoint import ScanSetpoint
from casapeak.scan.simulate import ClosedLoopSimulator, LoopRecord, ScanResult, discretise_controllers, run_scan

__all__ = ["ScanSetpoint", "FloorVibration", "SensorNoise", "ClosedLoopSimulator", "LoopRecord", "ScanResult",
           "discretise_controllers", "run_scan", "identify_frd", "IdentificationResult", "MultisineDesign",
           "design_multisine", "sampled_plant_frd", "compare_frd"]
