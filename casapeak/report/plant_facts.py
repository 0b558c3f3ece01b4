"""What a report says about the plant a study ran on: its size, names, units and sources.

The study runs on any plant (:mod:`casapeak.plant_recipe`): the shipped stage FMU, an FMU with
other names, sizes and units, a Co-Simulation-only FMU whose FRD is identified open loop, or
measured data (``plant.source = "measured"``). :func:`plant_facts` reads the plant and scan
stage summaries of a results folder and says, once, which of these it was, so that captions,
tables and units follow the plant instead of assuming the shipped stage.

Units come, in this order, from the FMU's model description (the plant stage records the
declared unit of every input and output), from the shipped stage's axis names (a plant whose
outputs are exactly the stage's six axes, e.g. measured data exported from the stage), or are
left out: a number without a unit is better than one with a wrong unit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from casapeak.config import SHIPPED_STAGE_FMU, STAGE_AXES, STAGE_COMMANDS

__all__ = ["PlantFacts", "plant_facts", "STAGE_UNITS", "UNIT_DECLARED", "UNIT_STAGE_NAME", "UNIT_UNKNOWN"]

#: The shipped stage's axes and their units (translations in m, rotations in rad).
STAGE_UNITS = {"x": "m", "y": "m", "z": "m", "theta_z": "rad", "theta_x": "rad", "theta_y": "rad"}
_STAGE_INPUT_UNITS = {"F_x": "N", "F_y": "N", "F_z": "N", "T_x": "N m", "T_y": "N m", "T_z": "N m"}

#: Where a unit came from, as the report says it.
UNIT_DECLARED = "declared by the FMU"
UNIT_STAGE_NAME = "the shipped stage's axis names"
UNIT_UNKNOWN = "not known (none declared)"


@dataclass(frozen=True)
class PlantFacts:
    """The plant of one results folder, as a report describes it.

    Attributes
    ----------
    inputs, outputs : tuple of str
        The plant's commands and measured outputs, paired in order.
    output_units, input_units : dict
        Unit of each output / input ('' where not known).
    unit_origin : dict
        For each output, where its unit came from (one of ``UNIT_*``).
    shipped_stage : bool
        The plant is the shipped stage FMU (fmus/stage6dof.fmu), the only plant the paper's
        Table 1 and the stage's notes are about.
    plant_file, scan_file : str or None
        File names of the measured FRD / error records ("from data"); None when simulated.
    identified_open_loop : bool
        The plant FRD was identified open loop on a Co-Simulation-only FMU.
    fmu_name : str
        File name of the FMU (or of the measured FRD).
    method : str
        How the plant FRD was obtained, as the plant stage recorded it.
    loop_delay_s : float or None
        The loop delay added to the FRD, s; None where the FRD is used as measured.
    records_carried : dict or None
        Measured records carried to the study's own controllers (``scan.json``
        ``carried_to_controllers``: ``from``, ``to``); None where used as measured.
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    output_units: dict[str, str] = field(default_factory=dict)
    input_units: dict[str, str] = field(default_factory=dict)
    unit_origin: dict[str, str] = field(default_factory=dict)
    shipped_stage: bool = False
    plant_file: str | None = None
    scan_file: str | None = None
    identified_open_loop: bool = False
    fmu_name: str = ""
    method: str = ""
    loop_delay_s: float | None = None
    records_carried: dict | None = None

    @property
    def n(self) -> int:
        """Number of loops (outputs)."""
        return len(self.outputs)

    @property
    def size(self) -> str:
        """``'2x2'``: outputs by inputs."""
        return f"{len(self.outputs)}x{len(self.inputs)}"

    def unit(self, axis: str) -> str:
        """Unit of output ``axis`` ('' where not known).

        Parameters
        ----------
        axis : str
            A plant output's name.
        """
        return self.output_units.get(axis, "")

    def element_unit(self, axis: str, command: str) -> str:
        """Unit of the FRD element ``axis / command`` ('' unless both units are known).

        Parameters
        ----------
        axis : str
            A plant output's name.
        command : str
            A plant input's name.
        """
        out, inp = self.unit(axis), self.input_units.get(command, "")
        return f"{out}/{inp}" if out and inp else ""

    @property
    def plant_source(self) -> str:
        """Where the plant FRD came from, in words."""
        if self.plant_file:
            return f"from data: the measured FRD {self.plant_file}"
        if self.identified_open_loop:
            return (f"identified open loop on the Co-Simulation-only FMU {self.fmu_name} (multisine; no "
                    "equations to linearise)")
        return f"linearised from the FMU {self.fmu_name} ({self.method})"

    @property
    def scan_source(self) -> str:
        """Where the error records came from, in words."""
        if self.scan_file and self.records_carried:
            c = self.records_carried
            return (f"from data: the measured error records {self.scan_file}, taken with {c.get('from')} and carried "
                    f"to the '{c.get('to')}' controllers by e_new = (I + P C_new)^-1 (I + P C_old) e_old "
                    "(casapeak.carried_records)")
        if self.scan_file:
            return f"from data: the measured error records {self.scan_file}"
        return f"simulated on the FMU {self.fmu_name}"

    @property
    def units_text(self) -> str:
        """The outputs' units and where they came from, in words."""
        parts = [f"{a}: {self.unit(a) or 'no unit'}" for a in self.outputs]
        origins = sorted(set(self.unit_origin.values()))
        return f"{'; '.join(parts)} ({', '.join(origins)})"


def _declared(summary: dict, kind: str) -> dict[str, str]:
    units = (summary.get("units") or {}).get(kind) or {}
    return {str(k): str(v) for k, v in units.items() if v}


def plant_facts(plant: dict, scan: dict | None = None) -> PlantFacts:
    """The facts of a plant from its plant stage summary (``plant.json``) and scan summary.

    Parameters
    ----------
    plant : dict
        The plant stage's summary.
    scan : dict, optional
        The scan stage's summary (for the source of the error records).
    """
    scan = scan or {}
    outputs = tuple(str(s) for s in plant.get("outputs") or ())
    inputs = tuple(str(s) for s in plant.get("inputs") or ())
    from_data = bool(plant.get("from_data"))
    fmu = str(plant.get("fmu", ""))
    plant_file = Path(str(plant["frd_file"])).name if from_data and plant.get("frd_file") else None
    if from_data and plant_file is None:
        plant_file = fmu.removeprefix("from data: ") or "a measured FRD"
    source = str(scan.get("source", ""))
    scan_file = source.removeprefix("from data: ") if scan.get("from_data") else None
    stage_names = set(outputs) == set(STAGE_AXES) and len(outputs) == len(STAGE_AXES)
    declared_out, declared_in = _declared(plant, "outputs"), _declared(plant, "inputs")
    out_units, origin = {}, {}
    for a in outputs:
        if a in declared_out:
            out_units[a], origin[a] = declared_out[a], UNIT_DECLARED
        elif stage_names:
            out_units[a], origin[a] = STAGE_UNITS[a], UNIT_STAGE_NAME
        else:
            out_units[a], origin[a] = "", UNIT_UNKNOWN
    in_units = {}
    for c in inputs:
        if c in declared_in:
            in_units[c] = declared_in[c]
        elif stage_names and set(inputs) == set(STAGE_COMMANDS):
            in_units[c] = _STAGE_INPUT_UNITS[c]
        else:
            in_units[c] = ""
    shipped = (not from_data and Path(fmu).name == SHIPPED_STAGE_FMU.name and stage_names)
    method = str(plant.get("method", ""))
    delay = plant.get("loop_delay_s")
    return PlantFacts(inputs=inputs, outputs=outputs, output_units=out_units, input_units=in_units,
                      unit_origin=origin, shipped_stage=shipped, plant_file=plant_file, scan_file=scan_file,
                      identified_open_loop=(not from_data and "identified open loop" in method),
                      fmu_name=plant_file if from_data else Path(fmu).name, method=method,
                      loop_delay_s=None if from_data or delay is None else float(delay),
                      records_carried=scan.get("carried_to_controllers"))
