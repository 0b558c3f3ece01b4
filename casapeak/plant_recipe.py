"""What a design study needs to know about its plant, in one place: the extension point of the pipeline.

A :class:`PlantRecipe` holds the plant's names (the input/output pairs, the scanned axis), the
scan set-up (direction, velocity, length, stroke, feedforward), the disturbance added in the loop,
and the factory of the fixed controllers. :func:`recipe_from_config` builds it from a study
configuration; a study script swaps any part (``dataclasses.replace(recipe, controllers=...)``)
instead of subclassing the pipeline.

Controller factories are called with the :class:`casapeak.study.study.Study` and return a
:class:`casapeak.controllers.ControllerSet` keyed by the plant's outputs, in their order:

- ``"stage-default"``: the shipped stage's hand-tuned controllers
  (:func:`casapeak.controllers.default_stage_controllers`), re-tuned from the FMU's parameter
  values; only for a plant whose outputs are the stage's six axes;
- ``"rigid-body"``: per axis PID + disturbance observer + lead + low-pass
  (:func:`casapeak.controllers.defaults.axis_controller`, no notches) for the mass
  ``1 / (|P_ii(j w)| w^2)`` read from the plant's own FRD at the lowest grid frequency (or given),
  crossing over at ``controllers.target_crossover_hz`` (default: a third of the frequency where
  ``|P_ii|`` leaves the rigid-body line by 3 dB, at most ``sample_rate_hz / 200``);
- ``"auto"``: loop-shaped per axis from the plant's FRD (:mod:`casapeak.controllers.auto`);
- ``"designed"``: tuned per axis from the plant's FRD under (20) and (21) by IPOPT and a CCCP
  (:mod:`casapeak.controllers.designed`);
- ``"coefficients"``: given in the configuration as transfer-function coefficients or a measured
  FRD (:func:`casapeak.measured.controllers_from_spec`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import ConfigError, InfeasibleError, SpecificationError
from casapeak.scan.disturbance import Disturbance, parse_disturbance

__all__ = ["ScanSetup", "PlantRecipe", "recipe_from_config", "CONTROLLER_FACTORIES", "rigid_body_controllers",
           "stage_default_controllers", "auto_controllers", "coefficient_controllers", "MeasuredControllers",
           "rigid_body_mass", "rigid_body_crossover_hz"]

log = logging.getLogger(__name__)

#: The shipped stage's axes and the FMU parameter of each axis's mass / inertia.
_STAGE_TRANSLATIONS = ("x", "y", "z")


@dataclass(frozen=True)
class ScanSetup:
    """The constant-velocity scan: which output moves, how fast, how far, within which stroke.

    Parameters
    ----------
    axis : str
        The scanned output.
    velocity_m_s : float
        Velocity during the window (output units per s).
    constant_velocity_s : float
        Window length, s; the scan length is ``velocity * constant_velocity_s``.
    accel_m_s2 : float
    start_m : float or None
        Rest position before the scan; None centres the constant-velocity part on 0 where the FMU
        has a ``pos_<axis>`` state to place it there, else the scan starts where the FMU starts.
    stroke : mapping axis -> float
        Half ranges (output units); axes not given keep the simulation's defaults.
    feedforward_mass_kg : float or None
        Acceleration feedforward on the scanned axis; None: the FMU's ``mass_kg`` on a stage
        translation, else the rigid-body mass read from the plant's FRD.
    pitch_parameter : str
        FMU parameter holding the pitch of a built-in position-periodic disturbance ('' if none).
    settle_s : float or None
        Time after the acceleration left out of the window, s; None: :meth:`settle_for`.
    """

    axis: str
    velocity_m_s: float = 0.2
    constant_velocity_s: float = 1.5
    accel_m_s2: float = 5.0
    start_m: float | None = None
    stroke: Mapping[str, float] = field(default_factory=dict)
    feedforward_mass_kg: float | None = None
    pitch_parameter: str = ""
    settle_s: float | None = None

    @property
    def scan_length_m(self) -> float:
        return self.velocity_m_s * self.constant_velocity_s

    def setpoint(self):
        from casapeak.scan import ScanSetpoint

        start = -self.scan_length_m / 2 if self.start_m is None else self.start_m
        settle = {} if self.settle_s is None else {"settle_s": self.settle_s}
        return ScanSetpoint(velocity_m_s=self.velocity_m_s, scan_length_m=self.scan_length_m,
                            accel_m_s2=self.accel_m_s2, start_m=start, axis=self.axis, **settle)

    @staticmethod
    def settle_for(crossover_hz: float) -> float:
        """``max(0.15 s, 40 / (2 pi f_c))``: the paper's 0.15 s, or five time constants of the
        slowest part of a PID loop's transient (its integral corner near ``f_c / 8``)."""
        if not (crossover_hz > 0 and math.isfinite(crossover_hz)):
            return 0.15
        return max(0.15, 40.0 / (2 * math.pi * crossover_hz))

    def feedforward_for(self, parameter_values: Mapping[str, float], plant_frd=None) -> float:
        """The feedforward mass: as given; the FMU's ``mass_kg`` on a stage translation; else the
        rigid-body mass of the scanned axis read from ``plant_frd`` (:func:`rigid_body_mass`), else 0.

        Parameters
        ----------
        parameter_values : mapping of str to float
            The FMU's parameter values (by name) the study runs with.
        plant_frd : FRD, optional
            The plant's FRD (omega in rad/s), for a plant without ``mass_kg``.

        Returns
        -------
        float
            Input units per (output unit s^-2): kg on a translation, kg m^2 on a rotation.
        """
        if self.feedforward_mass_kg is not None:
            return float(self.feedforward_mass_kg)
        if self.axis in _STAGE_TRANSLATIONS and "mass_kg" in parameter_values:
            return float(parameter_values["mass_kg"])
        if plant_frd is not None and self.axis in plant_frd.outputs:
            return rigid_body_mass(plant_frd, list(plant_frd.outputs).index(self.axis))
        return 0.0

    def expected_pitch_m(self, parameter_values: Mapping[str, float]) -> float | None:
        """The pitch named by ``pitch_parameter`` if the FMU has that parameter (> 0), else None.

        Parameters
        ----------
        parameter_values : mapping of str to float
            The FMU's parameter values by name; the pitch is in m (rad on a rotation axis).
        """
        if not self.pitch_parameter:
            return None
        value = parameter_values.get(self.pitch_parameter)
        return float(value) if value is not None and value > 0 else None

    def to_dict(self) -> dict:
        return {"axis": self.axis, "velocity_m_s": self.velocity_m_s, "scan_length_m": self.scan_length_m,
                "constant_velocity_s": self.constant_velocity_s, "accel_m_s2": self.accel_m_s2,
                "start_m": self.setpoint().start_m, "stroke": dict(self.stroke),
                "feedforward_mass_kg": self.feedforward_mass_kg, "pitch_parameter": self.pitch_parameter}


ControllerFactory = Callable[["object"], "object"]


@dataclass(frozen=True)
class PlantRecipe:
    """Names, scan, disturbance and controllers of one plant (see the module docstring).

    Parameters
    ----------
    inputs, outputs : tuple of str
        Paired in order: ``inputs[i]`` is the command of the loop measuring ``outputs[i]``.
    scan : ScanSetup
    disturbance : Disturbance
    controllers : callable(study) -> ControllerSet
    controller_label : str
        How summaries name the controllers (the preset, or a study's own name).
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    scan: ScanSetup
    disturbance: Disturbance = Disturbance()
    controllers: ControllerFactory = None
    controller_label: str = ""

    def __post_init__(self):
        if len(self.inputs) != len(self.outputs) or not self.outputs:
            raise SpecificationError(f"a plant recipe pairs one input per output; got inputs {list(self.inputs)}, "
                                     f"outputs {list(self.outputs)}")
        if self.scan.axis not in self.outputs:
            raise SpecificationError(f"the scanned axis {self.scan.axis!r} is not one of the outputs "
                                     f"{list(self.outputs)}")
        if self.controllers is None:
            raise SpecificationError("a plant recipe needs a controller factory")

    @property
    def actuators(self) -> dict[str, str]:
        """Output -> the input that drives it."""
        return dict(zip(self.outputs, self.inputs))


# --- controller factories ----------------------------------------------------------------------
def stage_default_controllers(study):
    """The stage's hand-tuned controllers, in the plant's output order (stage outputs only).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The study; its recipe names the outputs and its FMU parameters re-tune the controllers.
    """
    from casapeak.config import STAGE_AXES
    from casapeak.controllers import ControllerSet, default_stage_controllers

    outputs = list(study.recipe.outputs)
    if sorted(outputs) != sorted(STAGE_AXES):
        raise ConfigError(f"controllers.preset = 'stage-default' is tuned for the shipped stage's axes "
                          f"{list(STAGE_AXES)}; plant.outputs are {outputs}. Use preset 'auto' (tuned from "
                          f"this plant's FRD) or 'rigid-body'")
    cs = default_stage_controllers(study.model_parameters())
    return ControllerSet(cs.controllers, outputs)


def rigid_body_mass(P, i: int) -> float:
    """``1 / (|P_ii(j w_0)| w_0^2)`` at the lowest frequency ``w_0`` of the FRD ``P`` (kg or kg m^2).

    Parameters
    ----------
    P : FRD
        The plant, omega in rad/s; at ``w_0`` its diagonal follows the rigid-body line ``1 / (m s^2)``.
    i : int
        The axis: index of the output (and of the input paired with it).
    """
    w0 = float(P.omega[0])
    mag = float(abs(P.response[i, i, 0]))
    if not (mag > 0 and math.isfinite(mag)):
        raise SpecificationError(f"output {P.outputs[i]!r}: |P_ii| = {mag!r} at {w0 / (2 * np.pi):.4g} Hz; no "
                                 "rigid-body mass can be read from it")
    return 1.0 / (mag * w0 ** 2)


def rigid_body_crossover_hz(P, i: int, mass: float, sample_rate_hz: float) -> float:
    """A third of the first frequency where ``|P_ii| m w^2`` leaves 1 by 3 dB, at most ``fs / 200``; Hz.

    Parameters
    ----------
    P : FRD
        The plant, omega in rad/s.
    i : int
        Index of the axis's output (and paired input).
    mass : float
        The axis's rigid-body mass, input units per (output unit s^-2) (:func:`rigid_body_mass`).
    sample_rate_hz : float
        The loop's sample rate, Hz.
    """
    r_db = 20 * np.log10(np.abs(P.response[i, i]) * mass * P.omega ** 2)
    off = np.nonzero(np.abs(r_db) > 3.0)[0]
    f_dev = float(P.freq_hz[off[0]]) if off.size else float(P.freq_hz[-1])
    return min(f_dev / 3.0, sample_rate_hz / 200.0)


def rigid_body_controllers(study):
    """Per axis :func:`~casapeak.controllers.defaults.axis_controller` for the FRD's rigid-body mass.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The study; ``controllers.rigid_body_mass`` and ``target_crossover_hz`` of its config,
        where given, replace what is read from its plant's FRD.
    """
    from casapeak.controllers import ControllerSet
    from casapeak.controllers.defaults import axis_controller

    cfg = study.config.controllers
    P = study.tuning_plant_frd()
    given = dict(cfg.rigid_body_mass)
    target = cfg.target_crossover_hz
    out = {}
    for i, axis in enumerate(study.recipe.outputs):
        mass = float(given[axis]) if axis in given else rigid_body_mass(P, i)
        fc = float(target) if target != "auto" else rigid_body_crossover_hz(P, i, mass, cfg.sample_rate_hz)
        out[axis] = axis_controller(axis, mass, fc, {"mode1_freq_hz": 0.0, "mode2_freq_hz": 0.0})
    return ControllerSet(out, list(study.recipe.outputs))


def auto_controllers(study):
    """Loop-shaped per axis from the plant's FRD (``casapeak.controllers.auto``).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The study; the tuning's details per axis are kept as its ``tuning_details``.
    """
    try:
        from casapeak.controllers.auto import AutoTuneSettings, auto_tune
    except ImportError as err:
        raise ConfigError("controllers.preset = 'auto' needs casapeak.controllers.auto, which this installation "
                          "does not have; use 'rigid-body' or 'stage-default'") from err
    from casapeak.controllers import ControllerSet

    cfg = study.config.controllers
    target = cfg.target_crossover_hz
    design = study.config.design
    # the unfiltered loops must clear the design's own margin circle (the pre-condition of the design)
    settings = AutoTuneSettings(target_crossover_hz=None if target == "auto" else float(target),
                                phase_margin_deg=float(cfg.phase_margin_deg),
                                sample_rate_hz=float(cfg.sample_rate_hz),
                                circle_gm_db=float(design.gain_margin_db),
                                circle_pm_deg=float(design.phase_margin_deg))
    try:
        result = auto_tune(study.tuning_plant_frd(), settings)
    except InfeasibleError as err:  # the keys of this study's configuration that change the tuning
        raise InfeasibleError(f"{err}\n(in the configuration: controllers.target_crossover_hz gives the crossover, "
                              "controllers.phase_margin_deg the phase margin, design.gain_margin_db and "
                              "design.phase_margin_deg the circle; or set controllers.preset = 'rigid-body' or "
                              "'coefficients')") from err
    study.tuning_details = result.axes
    cs = result.controllers
    return ControllerSet(cs.controllers, list(study.recipe.outputs))


class MeasuredControllers:
    """Fixed controllers known only as a measured diagonal FRD: the part of the
    :class:`~casapeak.controllers.ControllerSet` interface the frequency-domain stages use,
    by interpolation on the file's grid (no discretisation, no state space).

    Parameters
    ----------
    frd : FRD
        The diagonal controller FRD, omega in rad/s; output ``u_<axis>`` (or ``<axis>``) per axis.
    """

    def __init__(self, frd):
        self._frd = frd
        self.axis_order = tuple(o[len("u_"):] if o.startswith("u_") else o for o in frd.outputs)

    def __repr__(self) -> str:
        return f"MeasuredControllers(axes={list(self.axis_order)}, {self._frd.n_freq} points)"

    def frequency_responses(self, omega) -> np.ndarray:
        """Diagonal responses, complex ``(n_axes, n_freq)``, interpolated on the file's grid.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s, within the file's grid.
        """
        return self._frd.interpolate(np.asarray(omega, dtype=float)).diagonal_elements()

    def frd(self, omega, inputs=None, outputs=None):
        """The diagonal controller FRD on ``omega``, as :meth:`casapeak.controllers.ControllerSet.frd`.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s, within the file's grid.
        inputs, outputs : sequence of str, optional
            Channel names (default: ``e_<axis>`` and ``u_<axis>``).
        """
        from casapeak.frd import FRD

        ins = tuple(inputs) if inputs is not None else tuple(f"e_{a}" for a in self.axis_order)
        outs = tuple(outputs) if outputs is not None else tuple(f"u_{a}" for a in self.axis_order)
        return FRD.diagonal(omega, self.frequency_responses(omega), inputs=ins, outputs=outs,
                            metadata={"kind": "controllers", "source": "measured FRD"})


def coefficient_controllers(study):
    """``controllers.coefficients`` (per-axis transfer functions or FRD files) or ``controllers.frd``
    (:func:`casapeak.measured.controllers_from_spec`).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The study whose ``[controllers]`` table gives them.
    """
    from casapeak.frd import FRD
    from casapeak.measured import controllers_from_spec

    cfg = study.config.controllers
    spec = {"frd": cfg.frd} if cfg.frd else cfg.coefficients
    C = controllers_from_spec(spec, list(study.recipe.outputs),
                              where="controllers" if cfg.frd else "controllers.coefficients")
    return MeasuredControllers(C) if isinstance(C, FRD) else C


def designed_controllers(study):
    """Tuned per axis from the plant's FRD under (20) and (21) (``casapeak.controllers.designed``).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The study; the tuning's numbers per axis are kept as its ``tuning_details``.
    """
    from casapeak.controllers.designed import designed_controllers as factory

    # measured data: the controllers the records were taken with, the reference of the n x n
    # stability count where there is no state space (handed in: designed.py does not import this module)
    known = coefficient_controllers(study) if not study.has_state_space and study.config.controllers.coefficients \
        else None
    return factory(study, known=known)


CONTROLLER_FACTORIES: dict[str, ControllerFactory] = {
    "stage-default": stage_default_controllers,
    "rigid-body": rigid_body_controllers,
    "auto": auto_controllers,
    "coefficients": coefficient_controllers,
    "designed": designed_controllers,
}


def recipe_from_config(config) -> PlantRecipe:
    """The recipe a validated configuration describes.

    Parameters
    ----------
    config : StudyConfig
        A study configuration as :func:`casapeak.config.validate` returns it.
    """
    sc = config.scan
    axis = sc.axis
    if sc.source == "measured" and axis not in config.plant.outputs:
        axis = config.design.axes[0]  # measured records: no scan to set up, the axis only names the records
    scan = ScanSetup(axis=axis, velocity_m_s=float(sc.velocity_m_s),
                     constant_velocity_s=float(sc.constant_velocity_s), accel_m_s2=float(sc.accel_m_s2),
                     start_m=None if sc.start_m == "centre" else float(sc.start_m),
                     stroke={k: float(v) for k, v in sc.stroke.items()},
                     feedforward_mass_kg=None if sc.feedforward_mass_kg == "auto" else float(sc.feedforward_mass_kg),
                     pitch_parameter=sc.pitch_parameter,
                     settle_s=None if sc.settle_s == "auto" else float(sc.settle_s))
    preset = config.controllers.preset
    return PlantRecipe(inputs=tuple(config.plant.inputs), outputs=tuple(config.plant.outputs),
                       scan=scan, disturbance=parse_disturbance(config.disturbance.to_dict()),
                       controllers=CONTROLLER_FACTORIES[preset], controller_label=preset)
