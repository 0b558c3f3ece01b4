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

import importlib

#: Where each public name lives. Imported on first use (PEP 562), not with the package: the
#: scan's engine pulls scipy.signal (0.3-0.6 s), which ``casapeak.scan.disturbance`` - read by
#: every configuration - does not need.
_HOMES = {
    "IdentificationResult": "identify", "MultisineDesign": "identify", "compare_frd": "identify",
    "design_multisine": "identify", "identify_frd": "identify", "sampled_plant_frd": "identify",
    "FloorVibration": "noise", "SensorNoise": "noise", "ScanSetpoint": "setpoint",
    "ClosedLoopSimulator": "simulate", "LoopRecord": "simulate", "ScanResult": "simulate",
    "discretise_controllers": "simulate", "run_scan": "simulate",
}

__all__ = ["ScanSetpoint", "FloorVibration", "SensorNoise", "ClosedLoopSimulator", "LoopRecord", "ScanResult",
           "discretise_controllers", "run_scan", "identify_frd", "IdentificationResult", "MultisineDesign",
           "design_multisine", "sampled_plant_frd", "compare_frd"]


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'casapeak.scan' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"casapeak.scan.{home}"), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
