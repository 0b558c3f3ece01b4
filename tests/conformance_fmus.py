"""Small FMI 2.0 and FMI 3.0 Model Exchange FMUs that exercise the parts of the standard other
tools' FMUs use: no inputs, Float32, discrete and Boolean variables, FMI 3 arrays with sizes from
structural parameters, declared types with units and nominals, clocks, duplicate archive
entries, models without states or without any variable.

Each model is a linear system written by hand twice: as C equations compiled with gcc against
fmpy's FMI headers, and as closed-form A, B, C, D next to its builder (the ``*_MATRICES``
functions), which the tests compare with casapeak's linearisation.

The C runtime (``_RUNTIME``) keeps every real value in one array ``r`` (an FMI 3 array variable
is a contiguous block of it) and reads and writes variables by value reference; a Float32
variable is rounded to float on every set and get, as a single-precision FMU would store it.
Where a model declares directional derivatives the runtime computes them as
``f(z + seed) - f(z)`` on the model's own equations: exact for these linear models up to
rounding of the operating-point values (all operating points used are 0 or small integers).
"""

from __future__ import annotations

import math
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# --- the C runtime ---------------------------------------------------------------------------------
_RUNTIME = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>
#if FMI3
#include "fmi3Functions.h"
#else
#include "fmi2Functions.h"
#endif

typedef struct { double r[NV]; int ints[NI + 1]; double time; } Model;

static void evaluate(double *r) {
EQUATIONS
}

static int lookup(unsigned vr, int *off, int *size) {
    for (int i = 0; i < NVAR; i++)
        if (VR[i] == (int)vr) { *off = OFF[i]; *size = SIZE[i]; return F32[i] ? 2 : 1; }
    return 0;
}

static void *instantiate_model(void) {
    Model *m = (Model *)calloc(1, sizeof(Model));
    memcpy(m->r, START, sizeof(START));
    for (int i = 0; i < NI; i++) m->ints[i] = INT_START[i];
    evaluate(m->r);
    return m;
}

static int get_values(Model *m, const unsigned vr[], size_t n, double v[], size_t nv, int want_f32) {
    size_t k = 0;
    evaluate(m->r);
    for (size_t i = 0; i < n; i++) {
        int off, size, kind = lookup(vr[i], &off, &size);
        if (!kind || (kind == 2) != want_f32 || k + size > nv) return 1;
        for (int j = 0; j < size; j++) v[k++] = kind == 2 ? (double)(float)m->r[off + j] : m->r[off + j];
    }
    return k != nv;
}

static int set_values(Model *m, const unsigned vr[], size_t n, const double v[], size_t nv, int want_f32) {
    size_t k = 0;
    for (size_t i = 0; i < n; i++) {
        int off, size, kind = lookup(vr[i], &off, &size);
        if (!kind || (kind == 2) != want_f32 || k + size > nv) return 1;
        for (int j = 0; j < size; j++, k++) m->r[off + j] = kind == 2 ? (double)(float)v[k] : v[k];
    }
    return k != nv;
}

/* d unknowns / d knowns along seed, as f(z + seed) - f(z): exact for linear equations */
static int directional(Model *m, const unsigned u[], size_t nu, const unsigned kn[], size_t nk,
                       const double seed[], double out[], size_t nout) {
    if (nu == 0 || nk == 0) return 1;  /* as some exporters do: "memory allocation failed" */
    double base[NV], pert[NV];
    memcpy(base, m->r, sizeof(base));
    evaluate(base);
    memcpy(pert, base, sizeof(pert));
    size_t s = 0;
    for (size_t i = 0; i < nk; i++) {
        int off, size;
        if (!lookup(kn[i], &off, &size)) return 1;
        for (int j = 0; j < size; j++) pert[off + j] += seed[s++];
    }
    evaluate(pert);
    size_t k = 0;
    for (size_t i = 0; i < nu; i++) {
        int off, size;
        if (!lookup(u[i], &off, &size) || k + size > nout) return 1;
        for (int j = 0; j < size; j++, k++) out[k] = pert[off + j] - base[off + j];
    }
    return k != nout;
}

static int get_ints(Model *m, const unsigned vr[], size_t n, long long v[]) {
    for (size_t i = 0; i < n; i++) {
        int found = 0;
        for (int j = 0; j < NI; j++) if (INT_VR[j] == (int)vr[i]) { v[i] = m->ints[j]; found = 1; }
        if (!found) return 1;
    }
    return 0;
}

static int set_ints(Model *m, const unsigned vr[], size_t n, const long long v[], int in_ct_mode) {
    for (size_t i = 0; i < n; i++) {
        int found = 0;
        for (int j = 0; j < NI; j++) if (INT_VR[j] == (int)vr[i]) {
            if (in_ct_mode && INT_INPUT[j]) return 1;  /* discrete inputs: not in continuous-time mode */
            m->ints[j] = (int)v[i]; found = 1;
        }
        if (!found) return 1;
    }
    return 0;
}

#if FMI3
typedef struct { Model m; int ct; } Instance;
#define M(c) (&((Instance *)(c))->m)
#define OK(bad) ((bad) ? fmi3Error : fmi3OK)
const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) { return fmi3OK; }
fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    Model *m = (Model *)instantiate_model();
    inst->m = *m; free(m);
    return inst;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean stopDef, fmi3Float64 t1) { M(c)->time = t0; return fmi3OK; }
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { evaluate(M(c)->r); return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { ((Instance *)c)->ct = 0; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *val, fmi3Boolean *next, fmi3Float64 *tnext) {
    *need = fmi3False; *term = fmi3False; *nom = fmi3False; *val = fmi3False; *next = fmi3False; *tnext = 0;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { ((Instance *)c)->ct = 1; return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSet, fmi3Boolean *enter, fmi3Boolean *term) {
    *enter = fmi3False; *term = fmi3False; return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { M(c)->time = t; return fmi3OK; }
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    return OK(get_values(M(c), vr, n, v, nv, 0));
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    return OK(set_values(M(c), vr, n, v, nv, 0));
}
fmi3Status fmi3GetFloat32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float32 v[], size_t nv) {
    double buf[NV + 1];
    if (nv > NV || get_values(M(c), vr, n, buf, nv, 1)) return fmi3Error;
    for (size_t i = 0; i < nv; i++) v[i] = (float)buf[i];
    return fmi3OK;
}
fmi3Status fmi3SetFloat32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float32 v[], size_t nv) {
    double buf[NV + 1];
    if (nv > NV) return fmi3Error;
    for (size_t i = 0; i < nv; i++) buf[i] = v[i];
    return OK(set_values(M(c), vr, n, buf, nv, 1));
}
fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    long long buf[64];
    if (n > 64 || get_ints(M(c), vr, n, buf)) return fmi3Error;
    for (size_t i = 0; i < n; i++) v[i] = (fmi3Int32)buf[i];
    return fmi3OK;
}
fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv) {
    long long buf[64];
    if (n > 64) return fmi3Error;
    for (size_t i = 0; i < n; i++) buf[i] = v[i];
    return OK(set_ints(M(c), vr, n, buf, ((Instance *)c)->ct));
}
fmi3Status fmi3GetUInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 v[], size_t nv) {
    long long buf[64];
    if (n > 64 || get_ints(M(c), vr, n, buf)) return fmi3Error;
    for (size_t i = 0; i < n; i++) v[i] = (fmi3UInt64)buf[i];
    return fmi3OK;
}
fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Boolean v[], size_t nv) {
    long long buf[64];
    if (n > 64 || get_ints(M(c), vr, n, buf)) return fmi3Error;
    for (size_t i = 0; i < n; i++) v[i] = buf[i] != 0;
    return fmi3OK;
}
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t nx) {
    if (nx != NX) return fmi3Error;
    for (int i = 0; i < NX; i++) M(c)->r[STATE[i]] = x[i];
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    if (nx != NX) return fmi3Error;
    for (int i = 0; i < NX; i++) x[i] = M(c)->r[STATE[i]];
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t nx) {
    if (nx != NX) return fmi3Error;
    evaluate(M(c)->r);
    for (int i = 0; i < NX; i++) dx[i] = M(c)->r[DERIV[i]];
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    for (size_t i = 0; i < nx; i++) x[i] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *nx) { *nx = NX; return fmi3OK; }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *nz) { *nz = 0; return fmi3OK; }
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t nz) { return fmi3OK; }
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                        const fmi3ValueReference k[], size_t nk, const fmi3Float64 seed[],
                                        size_t ns, fmi3Float64 out[], size_t nout) {
    return OK(directional(M(c), u, nu, k, nk, seed, out, nout));
}
#else
#define M(c) ((Model *)(c))
#define OK(bad) ((bad) ? fmi2Error : fmi2OK)
static int ct_mode;
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    ct_mode = 0;
    return instantiate_model();
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef,
                               fmi2Real t1) { M(c)->time = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { evaluate(M(c)->r); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    return OK(get_values(M(c), vr, n, v, n, 0));
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    return OK(set_values(M(c), vr, n, v, n, 0));
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    long long buf[64];
    if (n > 64 || get_ints(M(c), vr, n, buf)) return fmi2Error;
    for (size_t i = 0; i < n; i++) v[i] = (fmi2Integer)buf[i];
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    long long buf[64];
    if (n > 64) return fmi2Error;
    for (size_t i = 0; i < n; i++) buf[i] = v[i];
    return OK(set_ints(M(c), vr, n, buf, ct_mode));
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    long long buf[64];
    if (n > 64 || get_ints(M(c), vr, n, buf)) return fmi2Error;
    for (size_t i = 0; i < n; i++) v[i] = buf[i] != 0;
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { return fmi2Error; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    return OK(directional(M(c), u, nu, k, nk, dk, du, nu));
}
fmi2Status fmi2EnterEventMode(fmi2Component c) { ct_mode = 0; return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) { memset(e, 0, sizeof(*e)); return fmi2OK; }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { ct_mode = 1; return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter, fmi2Boolean *term) {
    *enter = fmi2False; *term = fmi2False; return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { M(c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    if (nx != NX) return fmi2Error;
    for (int i = 0; i < NX; i++) M(c)->r[STATE[i]] = x[i];
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    if (nx != NX) return fmi2Error;
    for (int i = 0; i < NX; i++) x[i] = M(c)->r[STATE[i]];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    if (nx != NX) return fmi2Error;
    evaluate(M(c)->r);
    for (int i = 0; i < NX; i++) dx[i] = M(c)->r[DERIV[i]];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    for (size_t i = 0; i < nx; i++) x[i] = 1.0;
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) { return fmi2OK; }
#endif
"""


@dataclass(frozen=True)
class Value:
    """One real variable of the C runtime: value reference, C name, number of elements, start."""

    vr: int
    c_name: str
    size: int = 1
    start: tuple = (0.0,)
    float32: bool = False


def _c_source(values, equations: str, states, derivatives, ints=()) -> str:
    """The runtime specialised to one model.

    ``values``: Value list; ``states`` / ``derivatives``: C names (with element index, e.g.
    ``'x[1]'``) in state-vector order; ``ints``: (vr, start, is_input) of Integer/Boolean values.
    """
    offsets, defines, start = {}, [], []
    for v in values:
        offsets[v.c_name] = len(start)
        starts = list(v.start) * (v.size if len(v.start) == 1 else 1)
        assert len(starts) == v.size, v
        start.extend(starts)
        if v.size == 1:
            defines.append(f"#define {v.c_name} (r[{offsets[v.c_name]}])")
        else:
            defines.append(f"#define {v.c_name}(i) (r[{offsets[v.c_name]} + (i)])")

    def offset(ref):
        name, _, index = ref.partition("[")
        return offsets[name] + (int(index.rstrip("]")) if index else 0)

    def array(values_, ctype="int"):
        return "{" + ", ".join(str(x) for x in values_) + "}" if values_ else "{0}"

    n = max(len(states), 1)
    head = [
        f"#define NV {max(len(start), 1)}", f"#define NVAR {len(values)}", f"#define NX {len(states)}",
        f"#define NI {len(ints)}",
        f"static const int VR[] = {array([v.vr for v in values])};",
        f"static const int OFF[] = {array([offsets[v.c_name] for v in values])};",
        f"static const int SIZE[] = {array([v.size for v in values])};",
        f"static const int F32[] = {array([int(v.float32) for v in values])};",
        f"static const double START[{max(len(start), 1)}] = {array([repr(float(s)) for s in start] or [0.0])};",
        f"static const int STATE[{n}] = {array([offset(s) for s in states])};",
        f"static const int DERIV[{n}] = {array([offset(d) for d in derivatives])};",
        f"static const int INT_VR[{max(len(ints), 1)}] = {array([i[0] for i in ints])};",
        f"static const int INT_START[{max(len(ints), 1)}] = {array([i[1] for i in ints])};",
        f"static const int INT_INPUT[{max(len(ints), 1)}] = {array([int(i[2]) for i in ints])};",
    ]
    # the C names are macros only inside evaluate(): elsewhere x, u, ... are parameter names
    undefs = [f"#undef {v.c_name}" for v in values]
    body = "\n".join(defines + [equations] + undefs)
    return "\n".join(head) + "\n" + _RUNTIME.replace("EQUATIONS", body)


def _stubs(source: str, fmi3: bool) -> str:
    """Definitions, returning an error status, of every FMI function ``source`` does not define.

    fmpy binds all functions of the standard when it loads a binary, so each must exist; the
    signatures are taken from the ``fmi*FunctionTypes.h`` typedefs fmpy ships.
    """
    import re

    prefix = "fmi3" if fmi3 else "fmi2"
    header = Path(fmpy_headers(), f"{prefix}FunctionTypes.h").read_text()
    header = re.sub(r"/\*.*?\*/", "", header, flags=re.S)
    out = []
    for ret, name, args in re.findall(rf"typedef\s+([\w\s\*]+?)\s*\b({prefix}\w+)TYPE\s*\(([^;]*?)\)\s*;",
                                      header, flags=re.S):
        if re.search(rf"\b{name}\s*\(", source) or "CallbackFunction" in name or "Callback" in name:
            continue
        ret = " ".join(ret.split())
        if ret == "void":
            body = "{ }"
        elif ret.endswith("Status"):
            body = f"{{ return {prefix}Error; }}"
        else:
            body = "{ return 0; }"
        out.append(f"{ret} {name}({' '.join(args.split())}) {body}")
    return "\n".join(out)


def fmpy_headers() -> str:
    import os

    import fmpy

    return os.path.join(os.path.dirname(fmpy.__file__), "c-code")


def _build(folder: Path, name: str, fmi3: bool, xml: str, source: str, extra_entries=(),
           platform: str | None = None) -> Path:
    """Compile ``source`` and zip it with ``xml`` into ``folder/name.fmu``."""
    folder = Path(folder)
    build = folder / f"{name}_build"
    build.mkdir(parents=True, exist_ok=True)
    src = build / f"{name}.c"
    src.write_text(source + "\n" + _stubs(source, fmi3) + "\n")
    lib = build / f"{name}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", f"-DFMI3={int(fmi3)}", "-I", fmpy_headers(),
                    "-o", str(lib), str(src), "-lm"], check=True, capture_output=True)
    platform = platform or ("x86_64-linux" if fmi3 else "linux64")
    fmu = folder / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", xml)
        zf.write(lib, f"binaries/{platform}/{name}.so")
        for entry, data in extra_entries:
            zf.writestr(entry, data)
    return fmu


def _fmi2_xml(name: str, variables: str, outputs: str, derivatives: str, dd: bool = False,
              types: str = "") -> str:
    flag = ' providesDirectionalDerivative="true"' if dd else ""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{8c4e810f-3df3-4a00-8276-176fa3c9f000}}"
    generationTool="tests/conformance_fmus.py" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="{name}"{flag}/>
  {types}
  <ModelVariables>
{variables}
  </ModelVariables>
  <ModelStructure>
    {f"<Outputs>{outputs}</Outputs>" if outputs else ""}
    {f"<Derivatives>{derivatives}</Derivatives>" if derivatives else ""}
  </ModelStructure>
</fmiModelDescription>
"""


#: FMI 3 requires exactly one independent variable (the time); the runtime never reads it.
_FMI3_TIME = '    <Float64 name="time" valueReference="999" causality="independent" variability="continuous"/>'


def _unit_definitions(*units: str) -> str:
    """<UnitDefinitions> for the units a model uses (the standard requires each to be defined)."""
    return "<UnitDefinitions>" + "".join(f'<Unit name="{u}"/>' for u in units) + "</UnitDefinitions>"


def _fmi3_xml(name: str, variables: str, structure: str, dd: bool = False, types: str = "",
              kinds: str | None = None) -> str:
    variables = _FMI3_TIME + variables
    flag = ' providesDirectionalDerivatives="true"' if dd else ""
    kinds = kinds if kinds is not None else f'<ModelExchange modelIdentifier="{name}"{flag}/>'
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="{name}" instantiationToken="{{8c4e810f-3df3-4a00-8276-176fa3c9f000}}"
    generationTool="tests/conformance_fmus.py">
  {kinds}
  {types}
  <ModelVariables>
{variables}
  </ModelVariables>
  <ModelStructure>
{structure}
  </ModelStructure>
</fmiModelDescription>
"""


# --- no inputs (the Dahlquist test equation, der(x) = -k x) ----------------------------------------
DAHLQUIST_K = 2.0


def dahlquist_matrices(k: float = DAHLQUIST_K):
    """dx/dt = -k x, y = x: A = [[-k]], B and D empty (no inputs), C = [[1]]; eigenvalue -k."""
    return np.array([[-k]]), np.zeros((1, 0)), np.array([[1.0]]), np.zeros((1, 0))


def build_dahlquist(folder: Path, fmi3: bool = False, dd: bool = False) -> Path:
    """A model without inputs: state x (an output) with der(x) = -k x, parameter k."""
    name = f"dahlquist{3 if fmi3 else 2}{'_dd' if dd else ''}"
    values = [Value(0, "x", start=(1.0,)), Value(1, "der_x"), Value(2, "k", start=(DAHLQUIST_K,))]
    source = _c_source(values, "    der_x = -k * x;", ["x"], ["der_x"])
    if fmi3:
        xml = _fmi3_xml(name, """
    <Float64 name="x" valueReference="0" causality="output" variability="continuous" initial="exact" start="1"/>
    <Float64 name="der(x)" valueReference="1" variability="continuous" derivative="0"/>
    <Float64 name="k" valueReference="2" causality="parameter" variability="fixed" start="2"/>""", """
    <Output valueReference="0"/>
    <ContinuousStateDerivative valueReference="1"/>
    <InitialUnknown valueReference="1"/>""", dd=dd)
    else:
        xml = _fmi2_xml(name, """
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous" initial="exact"><Real start="1"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" variability="continuous"><Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="2" causality="parameter" variability="fixed"><Real start="2"/></ScalarVariable>""",
                        '<Unknown index="1" dependencies="1"/>', '<Unknown index="2" dependencies="1"/>', dd=dd)
    return _build(folder, name, fmi3, xml, source)


# --- Float32 feedthrough ------------------------------------------------------------------------------
def feedthrough_matrices():
    """No states; y32 = u32 (Float32), y64 = 2 u64 (Float64), z32 = fl32(4 u64) (Float32 output
    of a Float64 input): D = [[1, 0], [0, 2], [0, 4]]."""
    return np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((3, 0)), np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 4.0]])


def build_feedthrough32(folder: Path) -> Path:
    """FMI 3: a Float32 input passed through to a Float32 output, a Float64 pair beside it, and a
    Float32 output of the Float64 input."""
    name = "feedthrough32"
    values = [Value(0, "u32", float32=True), Value(1, "y32", float32=True), Value(2, "u64"), Value(3, "y64"),
              Value(4, "z32", float32=True)]
    # the Float32 outputs are computed in float, as a single-precision FMU computes them
    source = _c_source(values, "    y32 = (double)(float)u32;\n    y64 = 2.0 * u64;\n"
                               "    z32 = (double)(float)(4.0 * u64);", [], [])
    xml = _fmi3_xml(name, """
    <Float32 name="u32" valueReference="0" causality="input" variability="continuous" start="0"/>
    <Float32 name="y32" valueReference="1" causality="output" variability="continuous"/>
    <Float64 name="u64" valueReference="2" causality="input" variability="continuous" start="0"/>
    <Float64 name="y64" valueReference="3" causality="output" variability="continuous"/>
    <Float32 name="z32" valueReference="4" causality="output" variability="continuous"/>""", """
    <Output valueReference="1" dependencies="0"/>
    <Output valueReference="3" dependencies="2"/>
    <Output valueReference="4" dependencies="2"/>""")
    return _build(folder, name, True, xml, source)


# --- discrete and Boolean variables -----------------------------------------------------------------
def discrete_matrices():
    """dx/dt = -x + u, y = 3 x (the continuous part; the discrete variables are no channels)."""
    return np.array([[-1.0]]), np.array([[1.0]]), np.array([[3.0]]), np.array([[0.0]])


def build_discrete(folder: Path, fmi3: bool = False) -> Path:
    """A continuous loop (u -> x -> y) beside a discrete Real output, an Integer input
    (``gear``) and a Boolean output (``reset``)."""
    name = f"discrete{3 if fmi3 else 2}"
    values = [Value(0, "x"), Value(1, "der_x"), Value(2, "u"), Value(3, "y"), Value(4, "yd", start=(5.0,))]
    source = _c_source(values, "    der_x = -x + u;\n    y = 3.0 * x;", ["x"], ["der_x"],
                       ints=[(10, 1, True), (11, 0, False)])
    if fmi3:
        xml = _fmi3_xml(name, """
    <Float64 name="x" valueReference="0" variability="continuous" initial="exact" start="0"/>
    <Float64 name="der(x)" valueReference="1" variability="continuous" derivative="0"/>
    <Float64 name="u" valueReference="2" causality="input" variability="continuous" start="0"/>
    <Float64 name="y" valueReference="3" causality="output" variability="continuous"/>
    <Float64 name="yd" valueReference="4" causality="output" variability="discrete" initial="exact" start="5"/>
    <Int32 name="gear" valueReference="10" causality="input" variability="discrete" start="1"/>
    <Boolean name="reset" valueReference="11" causality="output" variability="discrete"/>""", """
    <Output valueReference="3" dependencies="0"/>
    <Output valueReference="4" dependencies=""/>
    <Output valueReference="11" dependencies=""/>
    <ContinuousStateDerivative valueReference="1" dependencies="0 2"/>""")
    else:
        xml = _fmi2_xml(name, """
    <ScalarVariable name="x" valueReference="0" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" variability="continuous"><Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous"><Real/></ScalarVariable>
    <ScalarVariable name="yd" valueReference="4" causality="output" variability="discrete" initial="exact"><Real start="5"/></ScalarVariable>
    <ScalarVariable name="gear" valueReference="10" causality="input" variability="discrete"><Integer start="1"/></ScalarVariable>
    <ScalarVariable name="reset" valueReference="11" causality="output" variability="discrete"><Boolean/></ScalarVariable>""",
                        '<Unknown index="4" dependencies="1"/><Unknown index="5" dependencies=""/>'
                        '<Unknown index="7" dependencies=""/>',
                        '<Unknown index="2" dependencies="1 3"/>')
    return _build(folder, name, fmi3, xml, source)


# --- FMI 3 arrays (a state-space model like the StateSpace reference model) ---------------------------
STATESPACE_A = ((-1.0, 2.0), (-3.0, -4.0))
STATESPACE_B = ((1.0, 0.0, 0.5), (0.0, 2.0, 0.0))
STATESPACE_C = ((1.0, 1.0), (0.0, 3.0))
STATESPACE_D = ((0.0, 0.0, 0.0), (0.25, 0.0, 0.0))


def statespace_matrices():
    """The parameters themselves: the model is dx/dt = A x + B u, y = C x + D u."""
    return tuple(np.array(m) for m in (STATESPACE_A, STATESPACE_B, STATESPACE_C, STATESPACE_D))


def build_statespace(folder: Path, dd: bool = True) -> Path:
    """FMI 3 with array variables: n = 2 states and r = 2 outputs sized by structural parameters,
    m = 3 inputs by a fixed Dimension; A, B, C, D are array parameters (row-major starts)."""
    name = f"statespace3{'_dd' if dd else ''}"
    flat = {k: [x for row in m for x in row] for k, m in
            zip("ABCD", (STATESPACE_A, STATESPACE_B, STATESPACE_C, STATESPACE_D))}
    values = [Value(10, "A", 4, tuple(flat["A"])), Value(11, "B", 6, tuple(flat["B"])),
              Value(12, "C", 4, tuple(flat["C"])), Value(13, "D", 6, tuple(flat["D"])),
              Value(20, "u", 3), Value(21, "y", 2), Value(22, "x", 2), Value(23, "der_x", 2)]
    equations = """    for (int i = 0; i < 2; i++) {
        der_x(i) = 0.0; y(i) = 0.0;
        for (int j = 0; j < 2; j++) { der_x(i) += A(2 * i + j) * x(j); y(i) += C(2 * i + j) * x(j); }
        for (int j = 0; j < 3; j++) { der_x(i) += B(3 * i + j) * u(j); y(i) += D(3 * i + j) * u(j); }
    }"""
    source = _c_source(values, equations, ["x[0]", "x[1]"], ["der_x[0]", "der_x[1]"])

    def starts(k):
        return " ".join(repr(v) for v in flat[k])

    xml = _fmi3_xml(name, f"""
    <UInt64 name="n" valueReference="1" causality="structuralParameter" variability="fixed" start="2"/>
    <UInt64 name="r" valueReference="3" causality="structuralParameter" variability="fixed" start="2"/>
    <Float64 name="A" valueReference="10" causality="parameter" variability="tunable" start="{starts('A')}">
      <Dimension valueReference="1"/><Dimension valueReference="1"/></Float64>
    <Float64 name="B" valueReference="11" causality="parameter" variability="tunable" start="{starts('B')}">
      <Dimension valueReference="1"/><Dimension start="3"/></Float64>
    <Float64 name="C" valueReference="12" causality="parameter" variability="tunable" start="{starts('C')}">
      <Dimension valueReference="3"/><Dimension valueReference="1"/></Float64>
    <Float64 name="D" valueReference="13" causality="parameter" variability="tunable" start="{starts('D')}">
      <Dimension valueReference="3"/><Dimension start="3"/></Float64>
    <Float64 name="u" valueReference="20" causality="input" start="0 0 0"><Dimension start="3"/></Float64>
    <Float64 name="y" valueReference="21" causality="output"><Dimension valueReference="3"/></Float64>
    <Float64 name="x" valueReference="22" initial="exact" start="0 0"><Dimension valueReference="1"/></Float64>
    <Float64 name="der(x)" valueReference="23" derivative="22"><Dimension valueReference="1"/></Float64>""", """
    <Output valueReference="21" dependencies="22 20"/>
    <ContinuousStateDerivative valueReference="23" dependencies="22 20"/>""", dd=dd)
    return _build(folder, name, True, xml, source)


# --- declared types with units and nominals: a drivetrain -------------------------------------------
#: Motor inertia J1 and load inertia J2 (kg m^2), shaft stiffness k (N m/rad) and damping d (N m s/rad).
DRIVETRAIN = {"J1": 0.02, "J2": 0.05, "k": 4000.0, "d": 0.4}
#: The nominal of the type Angle (rad) that phi1 and phi2 inherit: sets their finite-difference step.
ANGLE_NOMINAL = 1e-3


def drivetrain_matrices(J1=DRIVETRAIN["J1"], J2=DRIVETRAIN["J2"], k=DRIVETRAIN["k"], d=DRIVETRAIN["d"]):
    """Two inertias on a shaft, states (phi1, w1, phi2, w2), torque tau on J1, speed w2 out.

    J1 phi1'' = tau - k (phi1 - phi2) - d (w1 - w2);  J2 phi2'' = k (phi1 - phi2) + d (w1 - w2).
    """
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-k / J1, -d / J1, k / J1, d / J1],
                  [0.0, 0.0, 0.0, 1.0],
                  [k / J2, d / J2, -k / J2, -d / J2]])
    B = np.array([[0.0], [1.0 / J1], [0.0], [0.0]])
    C = np.array([[0.0, 0.0, 0.0, 1.0]])
    return A, B, C, np.zeros((1, 1))


def drivetrain_response(omega, J1=DRIVETRAIN["J1"], J2=DRIVETRAIN["J2"], k=DRIVETRAIN["k"], d=DRIVETRAIN["d"]):
    """Load speed over motor torque, w2/tau = (d s + k) / (s (J1 J2 s^2 + (J1 + J2)(d s + k))),
    from the two torque balances above eliminated by hand (rad/s per N m)."""
    s = 1j * np.asarray(omega, dtype=float)
    c = d * s + k
    return c / (s * (J1 * J2 * s ** 2 + (J1 + J2) * c))


def drivetrain_resonance_rad_s(J1=DRIVETRAIN["J1"], J2=DRIVETRAIN["J2"], k=DRIVETRAIN["k"]):
    """Undamped torsional resonance sqrt(k (J1 + J2) / (J1 J2)), rad/s."""
    return math.sqrt(k * (J1 + J2) / (J1 * J2))


def build_drivetrain_fmi2(folder: Path, dd: bool = False, name: str = "drivetrain2",
                          platform: str | None = None) -> Path:
    """FMI 2.0 drivetrain as Dymola exports one: Modelica.SIunits declared types (Angle with a
    nominal, AngularVelocity, Torque, Inertia) carry the units, the output ``speed`` is an alias
    (same value reference) of the state ``inertia2.w``."""
    p = DRIVETRAIN
    values = [Value(0, "phi1"), Value(1, "w1"), Value(2, "phi2"), Value(3, "w2"),
              Value(4, "a1"), Value(5, "a2"), Value(6, "tau"),
              Value(7, "J1", start=(p["J1"],)), Value(8, "J2", start=(p["J2"],)),
              Value(9, "k", start=(p["k"],)), Value(10, "d", start=(p["d"],))]
    equations = """    double shaft = k * (phi1 - phi2) + d * (w1 - w2);
    a1 = (tau - shaft) / J1;
    a2 = shaft / J2;"""
    source = _c_source(values, equations, ["phi1", "w1", "phi2", "w2"], ["w1", "a1", "w2", "a2"])
    types = _unit_definitions("rad", "rad/s", "rad/s2", "N.m", "kg.m2", "N.m/rad", "N.m.s/rad") + f"""
  <TypeDefinitions>
    <SimpleType name="Modelica.SIunits.Angle"><Real quantity="Angle" unit="rad" nominal="{ANGLE_NOMINAL!r}"/></SimpleType>
    <SimpleType name="Modelica.SIunits.AngularVelocity"><Real quantity="AngularVelocity" unit="rad/s"/></SimpleType>
    <SimpleType name="Modelica.SIunits.AngularAcceleration"><Real unit="rad/s2"/></SimpleType>
    <SimpleType name="Modelica.SIunits.Torque"><Real quantity="Torque" unit="N.m"/></SimpleType>
    <SimpleType name="Modelica.SIunits.Inertia"><Real quantity="MomentOfInertia" unit="kg.m2"/></SimpleType>
    <SimpleType name="Modelica.SIunits.RotationalSpringConstant"><Real unit="N.m/rad"/></SimpleType>
    <SimpleType name="Modelica.SIunits.RotationalDampingConstant"><Real unit="N.m.s/rad"/></SimpleType>
  </TypeDefinitions>"""

    def sv(name_, vr, attrs, real):
        return f'    <ScalarVariable name="{name_}" valueReference="{vr}" {attrs}><Real {real}/></ScalarVariable>'

    variables = "\n".join([
        sv("inertia1.phi", 0, 'variability="continuous" initial="exact"', 'declaredType="Modelica.SIunits.Angle" start="0"'),  # 1
        sv("inertia1.w", 1, 'variability="continuous" initial="exact"', 'declaredType="Modelica.SIunits.AngularVelocity" start="0"'),  # 2
        sv("inertia2.phi", 2, 'variability="continuous" initial="exact"', 'declaredType="Modelica.SIunits.Angle" start="0"'),  # 3
        sv("inertia2.w", 3, 'variability="continuous" initial="exact"', 'declaredType="Modelica.SIunits.AngularVelocity" start="0"'),  # 4
        sv("der(inertia1.phi)", 1, 'variability="continuous"', 'derivative="1"'),  # 5
        sv("inertia1.a", 4, 'variability="continuous"', 'declaredType="Modelica.SIunits.AngularAcceleration" derivative="2"'),  # 6
        sv("der(inertia2.phi)", 3, 'variability="continuous"', 'derivative="3"'),  # 7
        sv("inertia2.a", 5, 'variability="continuous"', 'declaredType="Modelica.SIunits.AngularAcceleration" derivative="4"'),  # 8
        sv("tau", 6, 'causality="input" variability="continuous" description="motor torque"', 'declaredType="Modelica.SIunits.Torque" start="0"'),  # 9
        sv("speed", 3, 'causality="output" variability="continuous" description="load speed"', 'declaredType="Modelica.SIunits.AngularVelocity"'),  # 10
        sv("inertia1.J", 7, 'causality="parameter" variability="fixed"', f'declaredType="Modelica.SIunits.Inertia" start="{p["J1"]!r}"'),  # 11
        sv("inertia2.J", 8, 'causality="parameter" variability="fixed"', f'declaredType="Modelica.SIunits.Inertia" start="{p["J2"]!r}"'),  # 12
        sv("spring.c", 9, 'causality="parameter" variability="fixed"', f'declaredType="Modelica.SIunits.RotationalSpringConstant" start="{p["k"]!r}"'),  # 13
        sv("damper.d", 10, 'causality="parameter" variability="fixed"', f'declaredType="Modelica.SIunits.RotationalDampingConstant" start="{p["d"]!r}"'),  # 14
    ])
    xml = _fmi2_xml(name, variables, '<Unknown index="10" dependencies="4"/>',
                    '<Unknown index="5" dependencies="2"/><Unknown index="6" dependencies="1 2 3 4 9"/>'
                    '<Unknown index="7" dependencies="4"/><Unknown index="8" dependencies="1 2 3 4"/>',
                    dd=dd, types=types)
    return _build(folder, name, False, xml, source, platform=platform)


def build_declared_types_fmi3(folder: Path) -> Path:
    """FMI 3 model with Float64Type definitions: der(p) = v, der(v) = F / m - c v; the position
    type has unit m and nominal 1e-3, the force type unit N and nominal 100."""
    name = "declared3"
    values = [Value(0, "p"), Value(1, "v"), Value(2, "a"), Value(3, "F"), Value(4, "m", start=(2.0,)),
              Value(5, "c", start=(0.5,))]
    source = _c_source(values, "    a = F / m - c * v;", ["p", "v"], ["v", "a"])
    types = _unit_definitions("m", "m/s", "m/s2", "N", "kg") + """
  <TypeDefinitions>
    <Float64Type name="Position" quantity="Length" unit="m" nominal="0.001"/>
    <Float64Type name="Velocity" unit="m/s"/>
    <Float64Type name="Force" unit="N" nominal="100"/>
  </TypeDefinitions>"""
    xml = _fmi3_xml(name, """
    <Float64 name="p" valueReference="0" causality="output" variability="continuous" initial="exact" start="0" declaredType="Position"/>
    <Float64 name="v" valueReference="1" variability="continuous" initial="exact" start="0" declaredType="Velocity" derivative="0"/>
    <Float64 name="a" valueReference="2" variability="continuous" derivative="1" unit="m/s2"/>
    <Float64 name="F" valueReference="3" causality="input" variability="continuous" start="0" declaredType="Force"/>
    <Float64 name="m" valueReference="4" causality="parameter" variability="fixed" start="2" unit="kg"/>
    <Float64 name="c" valueReference="5" causality="parameter" variability="fixed" start="0.5"/>""", """
    <Output valueReference="0"/>
    <ContinuousStateDerivative valueReference="1"/>
    <ContinuousStateDerivative valueReference="2"/>""", types=types)
    return _build(folder, name, True, xml, source)


def declared_types_matrices(m=2.0, c=0.5):
    """States (p, v), input F, output p: A = [[0, 1], [0, -c]], B = [[0], [1/m]], C = [[1, 0]]."""
    return (np.array([[0.0, 1.0], [0.0, -c]]), np.array([[0.0], [1.0 / m]]), np.array([[1.0, 0.0]]),
            np.zeros((1, 1)))


# --- models without states, or without anything to linearise -----------------------------------------
GAIN = 3.0


def build_gain(folder: Path, fmi3: bool = False, dd: bool = False) -> Path:
    """No states: y = 3 u, D = [[3]] (a static gain)."""
    name = f"gain{3 if fmi3 else 2}{'_dd' if dd else ''}"
    values = [Value(0, "u"), Value(1, "y")]
    source = _c_source(values, f"    y = {GAIN!r} * u;", [], [])
    if fmi3:
        xml = _fmi3_xml(name, """
    <Float64 name="u" valueReference="0" causality="input" start="0"/>
    <Float64 name="y" valueReference="1" causality="output"/>""", '    <Output valueReference="1" dependencies="0"/>', dd=dd)
    else:
        xml = _fmi2_xml(name, """
    <ScalarVariable name="u" valueReference="0" causality="input"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output"><Real/></ScalarVariable>""",
                        '<Unknown index="2" dependencies="1"/>', "", dd=dd)
    return _build(folder, name, fmi3, xml, source)


def build_empty(folder: Path) -> Path:
    """FMI 2 model with one parameter and nothing else: no states, inputs or outputs."""
    name = "empty2"
    source = _c_source([Value(0, "p", start=(1.0,))], "", [], [])
    xml = _fmi2_xml(name, """
    <ScalarVariable name="p" valueReference="0" causality="parameter" variability="fixed"><Real start="1"/></ScalarVariable>""", "", "")
    return _build(folder, name, False, xml, source)


# --- clocks -----------------------------------------------------------------------------------------
def build_clocked(folder: Path) -> Path:
    """FMI 3 ME model with an input clock and a clocked output beside a continuous loop
    (dx/dt = -x + u, y = x): the continuous part linearises, the clocked output is refused."""
    name = "clocked3"
    values = [Value(0, "x"), Value(1, "der_x"), Value(2, "u"), Value(3, "y"), Value(5, "sampled")]
    source = _c_source(values, "    der_x = -x + u;\n    y = x;", ["x"], ["der_x"])
    xml = _fmi3_xml(name, """
    <Float64 name="x" valueReference="0" initial="exact" start="0"/>
    <Float64 name="der(x)" valueReference="1" derivative="0"/>
    <Float64 name="u" valueReference="2" causality="input" start="0"/>
    <Float64 name="y" valueReference="3" causality="output"/>
    <Clock name="tick" valueReference="4" causality="input" intervalVariability="triggered"/>
    <Float64 name="sampled" valueReference="5" causality="output" variability="discrete" clocks="4" initial="calculated"/>""", """
    <Output valueReference="3" dependencies="0"/>
    <Output valueReference="5"/>
    <ContinuousStateDerivative valueReference="1" dependencies="0 2"/>""")
    return _build(folder, name, True, xml, source)


def clocked_matrices():
    return np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]])


# --- archive layout -----------------------------------------------------------------------------------
def with_duplicate_entry(fmu: Path, out: Path, identical: bool) -> Path:
    """A copy of ``fmu`` whose modelDescription.xml is written twice, byte-identical or not
    (some FMU builds append a second identical copy)."""
    import warnings

    with zipfile.ZipFile(fmu) as src:
        entries = [(i.filename, src.read(i)) for i in src.infolist()]
    xml = dict(entries)["modelDescription.xml"]
    second = xml if identical else xml.replace(b'generationTool="', b'generationTool="another ')
    with warnings.catch_warnings():  # zipfile warns "Duplicate name": that is the point here
        warnings.simplefilter("ignore", UserWarning)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, data in entries:
                zf.writestr(name, data)
            zf.writestr("modelDescription.xml", second)
    return out


# --- per-session cache: the one of tests/fmu_factory.py (keyed by the builder's module and name) ----
from fmu_factory import cached  # noqa: E402,F401
