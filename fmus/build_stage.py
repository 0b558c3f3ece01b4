"""Build ``fmus/stage6dof.fmu``: FMI 3.0 Model Exchange, exported by ``casadi.DaeBuilder``.

Steps: register the equations of :mod:`fmus.stage_model` in a DaeBuilder; ``export_fmu`` (C code
with forward and adjoint directional derivatives); patch what casadi 3.8 gets wrong or leaves
non-deterministic (below); ``compile_fmu`` against fmpy's FMI 3 headers; ``pack_fmu``; then the
archive is rewritten with fixed timestamps so that the bytes depend on the sources only.

Workarounds for casadi 3.8.2 ``export_fmu`` (numbered as in ``fmus/README.md``; each is checked
here, so a casadi that changes the behaviour makes the build fail loudly instead of patching
blindly):

1. States without start values: exported local states get ``initial="calculated"`` and no
   ``start``, and fmpy refuses start values for them. Fixed at the source: the states are
   registered with ``dict(start=0.0, initial="exact")``, which casadi writes through; the C
   wrapper's start vector holds 0 for them as well and ``fmi3SetFloat64`` on them before
   initialisation is kept by ``fmi3EnterInitializationMode``.
2. ``fmi3GetEventIndicators`` returns ``fmi3Fatal`` when the model has no event indicators
   (``#else`` branch of ``#if N_ZERO > 0`` in ``<name>_wrap.c``), which kills fmpy's Euler solver
   (it calls the function with ``nEventIndicators = 0``). Patched to return ``fmi3OK`` for
   ``nEventIndicators == 0`` and ``fmi3Error`` otherwise.
3. Parameters with variability ``"fixed"`` are filed as constants (category ``c``) and their start
   values are baked into the C code, so setting them in the FMU has no effect. They are declared
   ``"tunable"``.
4. Units are written as ``unit="N"`` but no ``<UnitDefinitions>`` are emitted, so fmpy's
   ``read_model_description`` (which validates by default) rejects the file ("The unit "N" of
   variable "F_x" is not defined"). The definitions, with SI base-unit exponents, are inserted.
5. The helper variables ``__assign__der(pos_x)__`` are not legal names under the declared
   ``variableNamingConvention="structured"`` (fmpy's validation reports each). The convention is
   set to ``"flat"``, under which every name here (also ``der(pos_x)``) is legal; the C code
   refers to value references only.
6. ``modelDescription.xml`` has a random ``instantiationToken`` and a ``generationDateAndTime``
   timestamp. The token is replaced by a UUID derived from the source hash (the C wrapper does
   not check the token, so the binary does not depend on it) and the timestamp attribute, which
   is optional in FMI 3.0, is removed; ``pack_fmu``'s zip timestamps are removed by repacking.
7. ``compile_fmu`` needs ``include_dirs`` with fmpy's FMI 3 headers. The serialised oracle
   (``with_serialization``) is left out: it is not needed to run the FMU and keeps the archive
   small.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import zipfile
from pathlib import Path

import casadi as ca

from casapeak.exceptions import FMUError
from fmus import stage_model
from fmus._buildtools import (
    BUILD_RECORD_PATH, FMUS_DIR, build_record, fmpy_include_dir, sources_sha256, uuid_from_hash, write_zip,
)

MODEL_IDENTIFIER = "stage6dof"
SOURCES = [FMUS_DIR / "stage_model.py", Path(__file__).resolve(), FMUS_DIR / "_buildtools.py"]
FMU_PATH = FMUS_DIR / "stage6dof.fmu"
#: casadi's "shell" compiler builds without optimisation by default; -O2 makes the FMU's
#: derivative calls ~2.6x faster (the closed-loop scan's cost) with the same bits: no fast-math,
#: and baseline x86-64 has no fused multiply-add to contract into
COMPILER_OPTIONS = {"compiler_flags": ["-O2"]}

_EVENT_FATAL = """#else
  // No zero crossings
  return fmi3Fatal;
#endif"""
_EVENT_FIXED = """#else
  // No zero crossings (patched by casapeak fmus/build_stage.py: casadi returned fmi3Fatal here,
  // which stops importers that call this function with nEventIndicators = 0)
  (void)instance;
  (void)eventIndicators;
  return nEventIndicators == 0 ? fmi3OK : fmi3Error;
#endif"""


def make_dae() -> ca.DaeBuilder:
    """Register the stage equations in a DaeBuilder (inputs, outputs, states, parameters in order)."""
    dae = ca.DaeBuilder(MODEL_IDENTIFIER)
    s: dict[str, object] = {}
    for name in stage_model.INPUTS:
        unit, desc = stage_model.INPUT_INFO[name]
        s[name] = dae.add(name, "input", dict(start=0.0, unit=unit, description=desc))
    outputs = {}
    for name in stage_model.OUTPUTS:
        unit, desc = stage_model.OUTPUT_INFO[name]
        outputs[name] = dae.add(name, "output", dict(unit=unit, description=desc))
    for name in stage_model.STATES:
        unit, desc = stage_model.STATE_INFO[name]
        # Workaround 1: a start value and initial="exact" so that importers may set the state.
        s[name] = dae.add(name, dict(start=0.0, initial="exact", unit=unit, description=desc))
    for name, (value, unit, desc) in stage_model.DEFAULT_PARAMETERS.items():
        # "tunable", not "fixed": casadi 3.8 files fixed parameters as constants (category c) and
        # bakes their start values into the C code, so setting them in the FMU had no effect.
        s[name] = dae.add(name, "parameter", "tunable", dict(start=float(value), unit=unit, description=desc))
    xdot, y = stage_model.stage_equations(s)
    for name, rhs in zip(stage_model.STATES, xdot):
        dae.eq(dae.der(s[name]), rhs)
    for name, expr in zip(stage_model.OUTPUTS, y):
        dae.eq(outputs[name], expr)
    if dae.nc() != 0 or dae.np() != len(stage_model.DEFAULT_PARAMETERS):
        raise FMUError(f"expected all {len(stage_model.DEFAULT_PARAMETERS)} parameters as tunable (category p); "
                       f"casadi filed {dae.np()} as p and {dae.nc()} as constants c (workaround 3)")
    return dae


def _patch_wrapper(path: Path) -> None:
    text = path.read_text()
    if text.count(_EVENT_FATAL) != 1:
        raise FMUError(f"{path}: expected casadi's fmi3GetEventIndicators 'return fmi3Fatal' branch exactly once "
                       "(casadi changed its FMU wrapper; review workaround 2 in fmus/build_stage.py)")
    path.write_text(text.replace(_EVENT_FATAL, _EVENT_FIXED))


#: SI base-unit exponents of every unit the model uses (FMI 3 <BaseUnit> attributes).
BASE_UNITS: dict[str, dict[str, int]] = {
    "1": {}, "m": {"m": 1}, "rad": {"rad": 1}, "kg": {"kg": 1}, "Hz": {"s": -1},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1}, "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2}, "kg.m2": {"kg": 1, "m": 2},
    "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1}, "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "rad/m": {"rad": 1, "m": -1},
}


def _unit_definitions(units: list[str]) -> str:
    unknown = sorted(set(units) - set(BASE_UNITS))
    if unknown:
        raise FMUError(f"units {unknown} have no base-unit definition; add them to BASE_UNITS in {__file__}")
    lines = ["    <UnitDefinitions>"]
    for unit in sorted(set(units)):
        exps = BASE_UNITS[unit]
        if exps:
            attrs = " ".join(f'{k}="{v}"' for k, v in sorted(exps.items()))
            lines.append(f'        <Unit name="{unit}">\n            <BaseUnit {attrs}/>\n        </Unit>')
        else:
            lines.append(f'        <Unit name="{unit}">\n            <BaseUnit/>\n        </Unit>')
    lines.append("    </UnitDefinitions>")
    return "\n".join(lines) + "\n"


def _patch_model_description(path: Path, token: str) -> None:
    text = path.read_text()
    if "<UnitDefinitions>" in text:
        raise FMUError(f"{path}: casadi now writes <UnitDefinitions>; review workaround 4 in fmus/build_stage.py")
    units = re.findall(r' unit="([^"]*)"', text)
    text, n_me = re.subn(r"(<ModelExchange [^>]*/>\n)", lambda m: m.group(1) + _unit_definitions(units), text,
                         count=1)
    text, n_conv = re.subn(r'variableNamingConvention="structured"', 'variableNamingConvention="flat"', text,
                           count=1)
    if n_me != 1 or n_conv != 1:
        raise FMUError(f"{path}: expected one <ModelExchange .../> element and variableNamingConvention="
                       f'"structured" (found {n_me} and {n_conv}); casadi changed its XML writer')
    new, n_token = re.subn(r'instantiationToken="[^"]*"', f'instantiationToken="{token}"', text, count=1)
    new, n_date = re.subn(r' generationDateAndTime="[^"]*"', "", new, count=1)
    if n_token != 1:
        raise FMUError(f"{path}: expected one instantiationToken attribute, found {n_token}")
    if n_date > 1:
        raise FMUError(f"{path}: expected at most one generationDateAndTime attribute")
    # Every state must now carry a start value (workaround 1 worked).
    for name in stage_model.STATES:
        m = re.search(rf'<Float64 [^>]*name="{re.escape(name)}"[^>]*/>', new)
        if m is None or 'start="0"' not in m.group(0) or 'initial="exact"' not in m.group(0):
            raise FMUError(f"{path}: state {name!r} has no start=\"0\" initial=\"exact\" "
                           f"(got {m.group(0) if m else 'no variable'})")
    path.write_text(new)


def build(out_path: Path = FMU_PATH, keep_dir: Path | None = None) -> Path:
    """Export, patch, compile and pack the stage FMU; returns its path.

    Parameters
    ----------
    out_path : Path
        Where to write the ``.fmu``.
    keep_dir : Path, optional
        If given, the generated C sources and XML are also left there (for inspection).
    """
    out_path = Path(out_path)
    parameters = {n: v[0] for n, v in stage_model.DEFAULT_PARAMETERS.items()}
    source_hash, per_file = sources_sha256(SOURCES, extra={"parameters": parameters})
    token = "{" + uuid_from_hash(source_hash) + "}"
    record = build_record("stage6dof_fmi3_me", source_hash, per_file, parameters, instantiation_token=token,
                          workarounds=["states registered with start=0, initial=exact",
                                       "fmi3GetEventIndicators returns fmi3OK for nEventIndicators == 0",
                                       "deterministic instantiationToken, no generationDateAndTime",
                                       "UnitDefinitions inserted", "variableNamingConvention flat",
                                       "parameters tunable (fixed ones are baked into the C code)",
                                       "no serialised oracle"])
    dae = make_dae()
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="casapeak_stage_") as tmp:
        try:
            os.chdir(tmp)  # export_fmu and compile_fmu write into the current folder
            files = dae.export_fmu(dict(no_warning=True, with_serialization=False))
            _patch_wrapper(Path(tmp) / f"{MODEL_IDENTIFIER}_wrap.c")
            _patch_model_description(Path(tmp) / "modelDescription.xml", token)
            files = dae.compile_fmu(files, dict(include_dirs=[fmpy_include_dir()], compiler_options=COMPILER_OPTIONS))
            Path(tmp, "casapeak_build.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
            files["casapeak_build.json"] = BUILD_RECORD_PATH
            packed = Path(tmp) / dae.pack_fmu(files, dict(path=os.path.join(tmp, "packed.fmu")))
        finally:
            os.chdir(cwd)
        # pack_fmu stamps the current time on each entry: rewrite with fixed stamps, sorted.
        with zipfile.ZipFile(packed) as zf:
            entries = {info.filename.removeprefix("./"): zf.read(info) for info in zf.infolist()
                       if not info.is_dir()}
        if keep_dir is not None:
            for name, data in entries.items():
                target = Path(keep_dir) / name
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
    write_zip(out_path, entries)
    return out_path
