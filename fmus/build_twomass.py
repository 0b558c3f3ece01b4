"""Build ``fmus/twomass_fmi2.fmu`` (FMI 2.0, ME + CS) and ``fmus/twomass_fmi2_cs.fmu`` (CS only).

The C source ``fmus/src/twomass_fmi2/twomass.c`` is compiled with gcc against the FMI 2 headers
that fmpy ships; ``modelDescription.xml`` is written here from :mod:`fmus.twomass`. Both FMUs carry
the same binary; the CS-only one simply has no ``<ModelExchange>`` element, so that casapeak's
import can test its "a Co-Simulation-only FMU cannot be linearised" error.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from casapeak.exceptions import FMUError
from fmus import twomass
from fmus._buildtools import (
    BUILD_RECORD_PATH, FMUS_DIR, build_record, fmpy_include_dir, sources_sha256, uuid_from_hash, write_zip,
)

MODEL_IDENTIFIER = "twomass"
SOURCE_DIR = FMUS_DIR / "src" / "twomass_fmi2"
SOURCES = [SOURCE_DIR / "twomass.c", FMUS_DIR / "twomass.py", Path(__file__).resolve(),
           FMUS_DIR / "_buildtools.py"]
CFLAGS = ["-O2", "-std=c99", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-fvisibility=default"]


def _scalar(name: str, vr: int, causality: str, variability: str, initial: str | None, unit: str,
            description: str, start: float | None = None, derivative: int | None = None) -> str:
    attrs = f'name={quoteattr(name)} valueReference="{vr}" description={quoteattr(description)} ' \
            f'causality="{causality}" variability="{variability}"'
    if initial:
        attrs += f' initial="{initial}"'
    real = f'unit="{unit}"'
    if start is not None:
        real += f' start="{start!r}"'
    if derivative is not None:
        real += f' derivative="{derivative}"'
    return f"    <ScalarVariable {attrs}>\n      <Real {real}/>\n    </ScalarVariable>"


def model_description(guid: str, model_exchange: bool = True) -> str:
    """The FMI 2.0 ``modelDescription.xml`` text (deterministic)."""
    variables = []
    index = {}  # name -> 1-based index in ModelVariables
    rows = []
    for name, (vr, value, unit, desc) in twomass.PARAMETERS.items():
        rows.append((name, vr, "parameter", "fixed", "exact", unit, desc, value, None))
    for name, (vr, unit, desc) in twomass.INPUTS.items():
        rows.append((name, vr, "input", "continuous", None, unit, desc, 0.0, None))
    for name, (vr, unit, desc) in twomass.OUTPUTS.items():
        rows.append((name, vr, "output", "continuous", "calculated", unit, desc, None, None))
    # States x1, x2 (start exact 0) and v1, v2, which are both states and derivatives of x1, x2.
    st = twomass.STATES
    rows.append(("x1", st["x1"][0], "local", "continuous", "exact", "m", st["x1"][2], 0.0, None))
    rows.append(("v1", st["v1"][0], "local", "continuous", "exact", "m/s", st["v1"][2], 0.0, "x1"))
    rows.append(("x2", st["x2"][0], "local", "continuous", "exact", "m", st["x2"][2], 0.0, None))
    rows.append(("v2", st["v2"][0], "local", "continuous", "exact", "m/s", st["v2"][2], 0.0, "x2"))
    dl = twomass.DERIVATIVES_LOCAL
    rows.append(("a1", dl["a1"][0], "local", "continuous", "calculated", "m/s2", dl["a1"][2], None, "v1"))
    rows.append(("a2", dl["a2"][0], "local", "continuous", "calculated", "m/s2", dl["a2"][2], None, "v2"))
    for i, (name, *_rest) in enumerate(rows, start=1):
        index[name] = i
    for name, vr, caus, var, init, unit, desc, start, der_of in rows:
        variables.append(_scalar(name, vr, caus, var, init, unit, desc, start,
                                 None if der_of is None else index[der_of]))

    def deps(*names: str) -> str:
        return " ".join(str(index[n]) for n in names)

    all_states = ("x1", "v1", "x2", "v2")
    outputs = [
        f'      <Unknown index="{index["x_motor"]}" dependencies="{deps("x1")}"/>',
        f'      <Unknown index="{index["x_load"]}" dependencies="{deps("x2")}"/>',
        f'      <Unknown index="{index["acc_load"]}" dependencies="{deps("d_F", *all_states)}"/>',
    ]
    # The order of <Derivatives> defines the state vector: (x1, v1, x2, v2), as in the C code.
    derivatives = [
        f'      <Unknown index="{index["v1"]}" dependencies="{deps("v1")}"/>',
        f'      <Unknown index="{index["a1"]}" dependencies="{deps("F", *all_states)}"/>',
        f'      <Unknown index="{index["v2"]}" dependencies="{deps("v2")}"/>',
        f'      <Unknown index="{index["a2"]}" dependencies="{deps("d_F", *all_states)}"/>',
    ]
    initial = [f'      <Unknown index="{index[n]}"/>' for n in ("x_motor", "x_load", "acc_load", "a1", "a2")]
    units = "".join(f'    <Unit name="{u}"/>\n' for u in ("N", "N.s/m", "N/m", "kg", "m", "m/s", "m/s2"))
    common = (f'modelIdentifier="{MODEL_IDENTIFIER}" canGetAndSetFMUstate="false" canSerializeFMUstate="false" '
              f'providesDirectionalDerivative="false" canNotUseMemoryManagementFunctions="true"')
    me = f"  <ModelExchange {common} completedIntegratorStepNotNeeded=\"true\"/>\n" if model_exchange else ""
    cs = (f"  <CoSimulation {common} canHandleVariableCommunicationStepSize=\"true\" "
          f"canInterpolateInputs=\"false\" maxOutputDerivativeOrder=\"0\"/>\n")
    description = ("One-axis two-mass stage (motor m1 driven by F, load m2 on spring k / damper c, "
                   f"disturbance d_F on the load); hand-written C. Co-Simulation: RK4, internal step "
                   f"<= {twomass.CS_MAX_STEP_S:g} s, inputs held over the communication step.")
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="2.0" modelName="twomass" guid="{guid}" '
        f'description={quoteattr(description)} generationTool="casapeak fmus/build.py" '
        'variableNamingConvention="flat" numberOfEventIndicators="0">\n'
        f"{me}{cs}"
        f"  <UnitDefinitions>\n{units}  </UnitDefinitions>\n"
        '  <DefaultExperiment startTime="0" stopTime="0.1"/>\n'
        "  <ModelVariables>\n" + "\n".join(variables) + "\n  </ModelVariables>\n"
        "  <ModelStructure>\n"
        "    <Outputs>\n" + "\n".join(outputs) + "\n    </Outputs>\n"
        "    <Derivatives>\n" + "\n".join(derivatives) + "\n    </Derivatives>\n"
        "    <InitialUnknowns>\n" + "\n".join(initial) + "\n    </InitialUnknowns>\n"
        "  </ModelStructure>\n"
        "</fmiModelDescription>\n"
    )


def compile_binary(guid: str, out_dir: Path) -> Path:
    """Compile ``twomass.c`` into ``<out_dir>/twomass.so`` with gcc; returns the path."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise FMUError("building twomass_fmi2.fmu needs gcc on PATH; none was found")
    target = out_dir / f"{MODEL_IDENTIFIER}.so"
    cmd = [gcc, *CFLAGS, f"-I{fmpy_include_dir()}", f'-DMODEL_GUID="{guid}"',
           "-o", str(target), str(SOURCE_DIR / "twomass.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise FMUError(f"gcc failed to compile {SOURCE_DIR / 'twomass.c'} (exit {proc.returncode}):\n"
                       f"{' '.join(cmd)}\n{proc.stderr}")
    return target


def build(out_dir: Path = FMUS_DIR) -> dict[str, Path]:
    """Build both two-mass FMUs into ``out_dir``; returns {'me_cs': path, 'cs_only': path}."""
    out_dir = Path(out_dir)
    parameters = {n: v[1] for n, v in twomass.PARAMETERS.items()}
    source_hash, per_file = sources_sha256(SOURCES, extra={"parameters": parameters})
    guid = "{" + uuid_from_hash(source_hash) + "}"
    record = build_record("twomass_fmi2", source_hash, per_file, parameters, guid=guid,
                          cflags=CFLAGS, cs_max_step_s=twomass.CS_MAX_STEP_S)
    with tempfile.TemporaryDirectory(prefix="casapeak_twomass_") as tmp:
        so_path = compile_binary(guid, Path(tmp))
        binary = so_path.read_bytes()
    source = (SOURCE_DIR / "twomass.c").read_bytes()
    record_bytes = (json.dumps(record, indent=2, sort_keys=True) + "\n").encode()
    paths = {}
    for key, filename, with_me in (("me_cs", "twomass_fmi2.fmu", True), ("cs_only", "twomass_fmi2_cs.fmu", False)):
        entries = {
            "modelDescription.xml": model_description(guid, model_exchange=with_me).encode(),
            f"binaries/linux64/{MODEL_IDENTIFIER}.so": binary,
            "sources/twomass.c": source,
            BUILD_RECORD_PATH: record_bytes,
        }
        paths[key] = out_dir / filename
        write_zip(paths[key], entries)
    return paths
