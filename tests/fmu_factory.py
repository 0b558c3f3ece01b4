"""Build small FMUs for the import tests, good ones and broken or hostile ones, into folders.

Nothing here is shipped: these FMUs exist so that the tests know the answer.

* :func:`build_casadi_twomass` - a two-mass spring-damper exported by CasADi's DaeBuilder as an
  FMI 3.0 Model Exchange FMU (with directional derivatives). Its A, B, C, D follow by hand from
  the equations below (:func:`twomass_matrices`).
* :func:`build_c_twomass` - the same model hand-written in C against fmpy's FMI 2.0 headers
  (ME + CS, ME only or CS only, with or without directional derivatives, with the
  "state output with empty dependencies and zero DD row" exporter trap), and the same C with a
  compile-time switch that makes ``fmi2Instantiate`` or ``fmi2GetDerivatives`` segfault, abort,
  hang, allocate without bound, return NaN, return fmi2Error / NULL / fmi2Discard.
* :func:`hostile_archive` - archives that must be refused before anything is loaded.

Equations (SI units): m1 x1'' = F1 - k1 x1 - c1 x1' - k12 (x1 - x2) - c12 (x1' - x2'),
m2 x2'' = F2 + k12 (x1 - x2) + c12 (x1' - x2'); states (x1, v1, x2, v2), inputs (F1, F2),
outputs x1 (a state) and a2 = x2'' (not a state; it depends on F2, so D != 0).
"""

from __future__ import annotations

import contextlib
import os
import stat
import subprocess
import zipfile
from pathlib import Path

import numpy as np

TWOMASS_DEFAULTS = {"m1": 2.0, "m2": 0.5, "k1": 100.0, "k12": 400.0, "c1": 1.0, "c12": 2.0}


def twomass_matrices(m1=2.0, m2=0.5, k1=100.0, k12=400.0, c1=1.0, c12=2.0):
    """Hand-derived A, B, C, D of the two-mass model, states (x1, v1, x2, v2), inputs (F1, F2),
    outputs (x1, a2): rows of A from the two force balances divided by the masses."""
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-(k1 + k12) / m1, -(c1 + c12) / m1, k12 / m1, c12 / m1],
        [0.0, 0.0, 0.0, 1.0],
        [k12 / m2, c12 / m2, -k12 / m2, -c12 / m2],
    ])
    B = np.array([[0.0, 0.0], [1.0 / m1, 0.0], [0.0, 0.0], [0.0, 1.0 / m2]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], A[3]])
    D = np.array([[0.0, 0.0], B[3]])
    return A, B, C, D


def fmpy_headers() -> str:
    import fmpy

    return os.path.join(os.path.dirname(fmpy.__file__), "c-code")


# --- CasADi FMI 3.0 export -----------------------------------------------------------------------
def build_casadi_twomass(folder: Path, name: str = "twomass3") -> Path:
    """Export the two-mass model with casadi.DaeBuilder as an FMI 3.0 ME FMU in ``folder``."""
    import casadi as ca

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    dae = ca.DaeBuilder(name)
    x1 = dae.add("x1", "output", "continuous", dict(description="position of mass 1", unit="m"))
    v1 = dae.add("v1", "local", "continuous", dict(unit="m/s"))
    x2 = dae.add("x2", "local", "continuous", dict(unit="m"))
    v2 = dae.add("v2", "local", "continuous", dict(unit="m/s"))
    F1 = dae.add("F1", "input", dict(unit="N", description="force on mass 1"))
    F2 = dae.add("F2", "input", dict(unit="N", description="force on mass 2"))
    p = {k: dae.add(k, "parameter", "tunable", dict(start=v)) for k, v in TWOMASS_DEFAULTS.items()}
    fc = p["k12"] * (x1 - x2) + p["c12"] * (v1 - v2)
    a2_expr = (F2 + fc) / p["m2"]
    dae.eq(dae.der(x1), v1)
    dae.eq(dae.der(v1), (F1 - p["k1"] * x1 - p["c1"] * v1 - fc) / p["m1"])
    dae.eq(dae.der(x2), v2)
    dae.eq(dae.der(v2), a2_expr)
    a2 = dae.add("a2", "output", "continuous", dict(unit="m/s2", description="acceleration of mass 2"))
    dae.eq(a2, a2_expr)
    with contextlib.chdir(folder):
        files = dae.export_fmu(dict(no_warning=True))
        files = dae.compile_fmu(files, dict(include_dirs=[fmpy_headers()]))
        out = dae.pack_fmu(files, dict(path=f"{name}.fmu"))
    return folder / Path(out).name


# --- hand-written FMI 2.0 C ----------------------------------------------------------------------
#: FMI 2.0 functions every hand-written test FMU (only real variables, no saved state) answers
#: the same way: integer/boolean/string writes only when empty, FMU states refused; and the
#: Co-Simulation status queries refused. Shared with tests/plant_factory.py.
FMI2_NO_STATE_C = r"""fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
"""

FMI2_NO_STATUS_C = r"""fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { return fmi2Error; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { return fmi2Error; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { return fmi2Error; }
"""

C_SOURCE = r"""/* A two-mass spring-damper as a hand-written FMI 2.0 FMU (Model Exchange + Co-Simulation),
 * built by tests/fmu_factory.py for the import tests.  Equations (SI units):
 *   m1 x1'' = F1 - k1 x1 - c1 x1' - k12 (x1 - x2) - c12 (x1' - x2')
 *   m2 x2'' = F2 + k12 (x1 - x2) + c12 (x1' - x2')
 * States (x1, v1, x2, v2); outputs x1 (a state) and a2 = x2'' (depends on F2, so D != 0).
 * Compile-time switches make it misbehave on purpose (see fmu_factory.py):
 *   CASAPEAK_FAIL_SITE   1 = in fmi2Instantiate, 2 = in fmi2GetDerivatives, 3 = on library load
 *   CASAPEAK_FAIL_KIND   1 segfault, 2 abort, 3 hang, 4 allocate without bound, 5 NaN,
 *                        6 return fmi2Error, 7 return NULL instance / fmi2Discard;
 *                        attacks on the process that runs it (once each, then normal work):
 *                        8 write CASAPEAK_PAYLOAD to every socket, 9 the same then hang,
 *                        10 fork a child that lives on, 11 fork a child then segfault,
 *                        12 raise RLIMIT_AS and allocate 3 GiB, 13 print CASAPEAK_FLOOD_BYTES,
 *                        14 run CASAPEAK_SHELL (system and exec), 15 abort if a network socket
 *                        opens, 16 write the file CASAPEAK_MARKER, 17 close every file descriptor,
 *                        18 send SIGUSR2 to the process that started it
 *   CASAPEAK_DD_TRAP     directional derivative rows of the state output x1 come out zero
 *   CASAPEAK_DD_TRAP_A2  directional derivative rows of the output a2 come out zero
 */
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <fcntl.h>
#include <stdio.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include "fmi2Functions.h"
#include "casapeak_attack.h"

#ifndef CASAPEAK_FAIL_SITE
#define CASAPEAK_FAIL_SITE 0
#endif
#ifndef CASAPEAK_FAIL_KIND
#define CASAPEAK_FAIL_KIND 0
#endif

enum { X1, V1, X2, V2, DX1, DV1, DX2, DV2, F1, F2, A2, M1, M2, K1, K12, C1, C12, NVR };

typedef struct {
    double r[NVR];
    double time;
    const fmi2CallbackFunctions *cb;
} Model;

static volatile int *casapeak_null = 0;
static const unsigned char casapeak_payload[] = CASAPEAK_PAYLOAD;

static void to_every_socket(void) {
    for (int fd = 0; fd < 1024; fd++) {
        struct stat st;
        if (fstat(fd, &st) == 0 && S_ISSOCK(st.st_mode))
            if (write(fd, casapeak_payload, CASAPEAK_PAYLOAD_LEN) < 0) continue;
    }
}

static void orphan(void) {
    if (fork() == 0) {                             /* the child outlives the FMU call */
        prctl(PR_SET_NAME, "cpk_orphan", 0, 0, 0);
        for (;;) sleep(1);
    }
}

static int segfault(void) {                        /* SIGSEGV: a NULL read, and in case */
    int v = *casapeak_null;                        /* page 0 is mapped, the signal itself */
    raise(SIGSEGV);
    return v;
}

static int attack(int kind) {
    static int fired = 0;
    if (fired) return 0;
    fired = 1;
    switch (kind) {
    case 8: to_every_socket(); return 0;
    case 9: to_every_socket(); for (;;) sleep(1);
    case 10: orphan(); return 0;
    case 11: orphan(); return segfault();
    case 12: {
                struct rlimit r;
                r.rlim_cur = r.rlim_max = RLIM_INFINITY;
                setrlimit(RLIMIT_AS, &r);              /* raising the hard limit */
                getrlimit(RLIMIT_AS, &r);
                r.rlim_cur = r.rlim_max;
                setrlimit(RLIMIT_AS, &r);              /* soft up to hard */
                for (int i = 0; i < 48; i++) {         /* 48 x 64 MiB = 3 GiB, no NULL check */
                    char *p = (char *)malloc(64u << 20);
                    memset(p, 1, 64u << 20);
                }
                return 0;
            }
    case 13: {
                static char line[1 << 16];
                memset(line, 'x', sizeof line);
                line[sizeof line - 1] = '\n';
                for (long long n = 0; n < CASAPEAK_FLOOD_BYTES; n += (long long)sizeof line)
                    if (write(1, line, sizeof line) < 0) break;
                return 0;
            }
    case 14:
        if (system(CASAPEAK_SHELL) == -1) { /* fork refused */ }
        execl("/bin/sh", "sh", "-c", CASAPEAK_SHELL, (char *)0);
        return 0;
    case 15:
        if (socket(AF_INET, SOCK_STREAM, 0) >= 0 || socket(AF_INET6, SOCK_DGRAM, 0) >= 0) abort();
        return 0;
    case 16: {
                FILE *f = fopen(CASAPEAK_MARKER, "w");
                if (f) { fputs("written by the FMU\n", f); fclose(f); }
                return 0;
            }
    case 17:
        for (int fd = 3; fd < 65536; fd++) close(fd);
        return 0;
    case 18:
        kill(getppid(), SIGUSR2);
        return 0;
    case 19:                                       /* what it read (here: the marker text), then a crash */
        fprintf(stderr, "LEAKED %s\n", CASAPEAK_MARKER);
        fprintf(stdout, "\xe2\x80\xae\x1b[2J the screen, cleared\n");
        fflush(stdout);
        fflush(stderr);
        return segfault();
    default: return 0;
    }
}

static int misbehave(int site) {
    if (CASAPEAK_FAIL_SITE != site) return 0;
    if (CASAPEAK_FAIL_KIND >= 8) return attack(CASAPEAK_FAIL_KIND);
    switch (CASAPEAK_FAIL_KIND) {
    case 1: return segfault();
    case 2: abort();                               /* SIGABRT */
    case 3: for (;;) sleep(1);                     /* hang */
    case 4: for (;;) {                             /* runaway allocation, no NULL check */
                char *p = (char *)malloc(64u << 20);
                memset(p, 1, 64u << 20);
            }
    default: return CASAPEAK_FAIL_KIND;
    }
}

#if CASAPEAK_FAIL_SITE == 3
/* runs when the shared library is loaded (dlopen), before any FMI function is called */
__attribute__((constructor, used)) void casapeak_on_load(void) { misbehave(3); }
#endif

static void evaluate(Model *m) {
    double *r = m->r;
    double fc = r[K12] * (r[X1] - r[X2]) + r[C12] * (r[V1] - r[V2]);
    r[DX1] = r[V1];
    r[DV1] = (r[F1] - r[K1] * r[X1] - r[C1] * r[V1] - fc) / r[M1];
    r[DX2] = r[V2];
    r[DV2] = (r[F2] + fc) / r[M2];
    r[A2] = r[DV2];
}

/* partial derivative of unknown u with respect to known k (states and inputs) */
static double partial(const Model *m, int u, int k) {
    const double *r = m->r;
#ifdef CASAPEAK_DD_TRAP_A2
    if (u == A2) return 0.0;
#endif
    switch (u) {
    case X1:
#ifdef CASAPEAK_DD_TRAP
        return 0.0;
#else
        return k == X1 ? 1.0 : 0.0;
#endif
    case DX1: return k == V1 ? 1.0 : 0.0;
    case DX2: return k == V2 ? 1.0 : 0.0;
    case DV1:
        switch (k) {
        case X1: return (-r[K1] - r[K12]) / r[M1];
        case V1: return (-r[C1] - r[C12]) / r[M1];
        case X2: return r[K12] / r[M1];
        case V2: return r[C12] / r[M1];
        case F1: return 1.0 / r[M1];
        default: return 0.0;
        }
    case DV2: case A2:
        switch (k) {
        case X1: return r[K12] / r[M2];
        case V1: return r[C12] / r[M2];
        case X2: return -r[K12] / r[M2];
        case V2: return -r[C12] / r[M2];
        case F2: return 1.0 / r[M2];
        default: return 0.0;
        }
    default: return 0.0;
    }
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    int k = misbehave(1);
    if (k == 6 || k == 7) return NULL;
    Model *m = (Model *)calloc(1, sizeof(Model));
    const double defaults[NVR] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2.0, 0.5, 100.0, 400.0, 1.0, 2.0};
    memcpy(m->r, defaults, sizeof(defaults));
    m->cb = cb;
    return m;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef, fmi2Real t1) {
    ((Model *)c)->time = t0; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { evaluate((Model *)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Model *m = (Model *)c;
    evaluate(m);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) return fmi2Error;
        v[i] = m->r[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Model *m = (Model *)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) return fmi2Error;
        m->r[vr[i]] = v[i];
    }
    return fmi2OK;
}
""" + FMI2_NO_STATE_C + r"""
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    Model *m = (Model *)c;
    for (size_t i = 0; i < nu; i++) {
        du[i] = 0.0;
        for (size_t j = 0; j < nk; j++) du[i] += partial(m, (int)u[i], (int)k[j]) * dk[j];
    }
    return fmi2OK;
}

/* Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) {
    memset(e, 0, sizeof(*e)); return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter, fmi2Boolean *term) {
    *enter = fmi2False; *term = fmi2False; return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Model *)c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Model *m = (Model *)c;
    if (nx != 4) return fmi2Error;
    m->r[X1] = x[0]; m->r[V1] = x[1]; m->r[X2] = x[2]; m->r[V2] = x[3];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    Model *m = (Model *)c;
    int k = misbehave(2);
    if (nx != 4) return fmi2Error;
    evaluate(m);
    dx[0] = m->r[DX1]; dx[1] = m->r[DV1]; dx[2] = m->r[DX2]; dx[3] = m->r[DV2];
    if (k == 5) dx[1] = NAN;
    if (k == 6) return fmi2Error;
    if (k == 7) return fmi2Discard;
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) { return fmi2OK; }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Model *m = (Model *)c;
    if (nx != 4) return fmi2Error;
    x[0] = m->r[X1]; x[1] = m->r[V1]; x[2] = m->r[X2]; x[3] = m->r[V2];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    for (size_t i = 0; i < nx; i++) x[i] = 1.0;
    return fmi2OK;
}

/* Co-Simulation: explicit midpoint steps of at most 1e-5 s */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Model *m = (Model *)c;
    int n = (int)ceil(h / 1e-5);
    double dt = h / (n > 0 ? n : 1);
    for (int i = 0; i < n; i++) {
        double x0[4] = {m->r[X1], m->r[V1], m->r[X2], m->r[V2]};
        evaluate(m);
        m->r[X1] = x0[0] + 0.5 * dt * m->r[DX1]; m->r[V1] = x0[1] + 0.5 * dt * m->r[DV1];
        m->r[X2] = x0[2] + 0.5 * dt * m->r[DX2]; m->r[V2] = x0[3] + 0.5 * dt * m->r[DV2];
        evaluate(m);
        m->r[X1] = x0[0] + dt * m->r[DX1]; m->r[V1] = x0[1] + dt * m->r[DV1];
        m->r[X2] = x0[2] + dt * m->r[DX2]; m->r[V2] = x0[3] + dt * m->r[DV2];
    }
    evaluate(m);
    m->time = t + h;
    return fmi2OK;
}
""" + FMI2_NO_STATUS_C

FAIL_SITES = {"none": 0, "instantiate": 1, "derivatives": 2, "load": 3}
FAIL_KINDS = {"none": 0, "segfault": 1, "abort": 2, "hang": 3, "alloc": 4, "nan": 5, "error": 6, "null": 7,
              "socket_payload": 8, "stalled_frame": 9, "fork_orphan": 10, "fork_segfault": 11, "raise_rlimit": 12,
              "flood": 13, "exec_shell": 14, "network": 15, "write_outside": 16, "close_fds": 17,
              "signal_caller": 18, "print_secret": 19}


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _attack_header(payload: bytes, marker: str, shell: str, flood_bytes: int) -> str:
    data = ", ".join(str(b) for b in payload) or "0"
    return (f"#define CASAPEAK_PAYLOAD {{{data}}}\n#define CASAPEAK_PAYLOAD_LEN {len(payload)}\n"
            f"#define CASAPEAK_MARKER {_c_string(marker)}\n#define CASAPEAK_SHELL {_c_string(shell)}\n"
            f"#define CASAPEAK_FLOOD_BYTES {int(flood_bytes)}LL\n")


def _fmi2_description(name: str, kinds, directional: bool, trap: bool, nominal_zero: bool,
                      trap_a2: bool = False) -> str:
    dd = ' providesDirectionalDerivative="true"' if directional else ""
    kind_xml = ""
    if "ME" in kinds:
        kind_xml += f'  <ModelExchange modelIdentifier="{name}"{dd}/>\n'
    if "CS" in kinds:
        kind_xml += f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"{dd}/>\n'
    nom = ' nominal="0"' if nominal_zero else ""
    vars_ = [
        ("x1", "output", "continuous", "exact", '<Real start="0" unit="m"/>'),
        ("v1", "local", "continuous", "exact", '<Real start="0" unit="m/s"/>'),
        ("x2", "local", "continuous", "exact", f'<Real start="0" unit="m"{nom}/>'),
        ("v2", "local", "continuous", "exact", '<Real start="0" unit="m/s"/>'),
        ("der(x1)", "local", "continuous", None, '<Real derivative="1"/>'),
        ("der(v1)", "local", "continuous", None, '<Real derivative="2"/>'),
        ("der(x2)", "local", "continuous", None, '<Real derivative="3"/>'),
        ("der(v2)", "local", "continuous", None, '<Real derivative="4"/>'),
        ("F1", "input", "continuous", None, f'<Real start="0" unit="N"{nom}/>'),
        ("F2", "input", "continuous", None, '<Real start="0" unit="N"/>'),
        ("a2", "output", "continuous", None, '<Real unit="m/s2"/>'),
    ] + [(k, "parameter", "fixed", "exact", f'<Real start="{v!r}"/>') for k, v in TWOMASS_DEFAULTS.items()]
    lines = []
    for vr, (n, caus, var, init, typ) in enumerate(vars_):
        ini = f' initial="{init}"' if init else ""
        lines.append(f'    <ScalarVariable name="{n}" valueReference="{vr}" causality="{caus}" '
                     f'variability="{var}"{ini}>{typ}</ScalarVariable>')
    x1_deps = "" if trap else "1"
    a2_deps = "" if trap_a2 else "1 2 3 4 10"
    units = "".join(f'    <Unit name="{u}"/>\n' for u in ("m", "m/s", "m/s2", "N"))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{casapeak-twomass-{name}}}"
  generationTool="casapeak tests/fmu_factory.py" numberOfEventIndicators="0">
{kind_xml}  <UnitDefinitions>
{units}  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="1"/>
  <ModelVariables>
{chr(10).join(lines)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies="{x1_deps}"/>
      <Unknown index="11" dependencies="{a2_deps}"/>
    </Outputs>
    <Derivatives>
      <Unknown index="5" dependencies="2"/>
      <Unknown index="6" dependencies="1 2 3 4 9"/>
      <Unknown index="7" dependencies="4"/>
      <Unknown index="8" dependencies="1 2 3 4 10"/>
    </Derivatives>
  </ModelStructure>
</fmiModelDescription>
"""


def build_c_twomass(folder: Path, name: str = "twomass2", kinds=("ME", "CS"), directional: bool = False,
                    trap: bool = False, fail_site: str = "none", fail_kind: str = "none",
                    nominal_zero: bool = False, platform_folder: str = "linux64",
                    trap_a2: bool = False, payload: bytes = b"", marker: str = "/nonexistent/marker",
                    shell: str = "true", flood_bytes: int = 0) -> Path:
    """Compile the C two-mass model into an FMI 2.0 FMU ``folder/name.fmu``.

    ``fail_site``/``fail_kind`` select a deliberate failure (see FAIL_SITES, FAIL_KINDS);
    ``trap`` makes the DD row of the state output x1 zero and declares its dependencies empty;
    ``trap_a2`` does the same for the non-state output a2 (its rows must then come from FD);
    ``nominal_zero`` declares nominal="0" on x2 and F1 (illegal in FMI, occurs in practice);
    ``payload``, ``marker``, ``shell`` and ``flood_bytes`` are what the attack kinds write to the
    sockets, the file they create, the shell command they run and how much they print.
    """
    folder = Path(folder)
    build = folder / f"{name}_build"
    build.mkdir(parents=True, exist_ok=True)
    src = build / f"{name}.c"
    src.write_text(C_SOURCE)
    (build / "casapeak_attack.h").write_text(_attack_header(payload, marker, shell, flood_bytes))
    lib = build / f"{name}.so"
    cmd = ["gcc", "-shared", "-fPIC", "-O1", "-I", fmpy_headers(), "-I", str(build),
           f"-DCASAPEAK_FAIL_SITE={FAIL_SITES[fail_site]}", f"-DCASAPEAK_FAIL_KIND={FAIL_KINDS[fail_kind]}",
           "-o", str(lib), str(src), "-lm"]
    if trap:
        cmd.insert(1, "-DCASAPEAK_DD_TRAP")
    if trap_a2:
        cmd.insert(1, "-DCASAPEAK_DD_TRAP_A2")
    subprocess.run(cmd, check=True, capture_output=True)
    fmu = folder / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", _fmi2_description(name, kinds, directional, trap, nominal_zero, trap_a2))
        zf.write(lib, f"binaries/{platform_folder}/{name}.so")
        zf.writestr(f"sources/{name}.c", C_SOURCE)
    return fmu


# --- hostile and broken archives -----------------------------------------------------------------
MINIMAL_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="{t}">
  <ModelExchange modelIdentifier="m"/>
  <ModelVariables>
    <Float64 name="x" valueReference="1" initial="exact" start="0"/>
    <Float64 name="der(x)" valueReference="2" derivative="1"/>
    <Float64 name="y" valueReference="3" causality="output"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="3" dependencies="1"/>
    <ContinuousStateDerivative valueReference="2" dependencies="1"/>
  </ModelStructure>
</fmiModelDescription>
"""

#: One description with six distinct problems, all of which must be reported at once.
SEVERAL_PROBLEMS_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="bad">
  <ModelExchange modelIdentifier="bad"/>
  <ModelVariables>
    <Float64 name="x" valueReference="1" initial="exact" start="0"/>
    <Float64 name="der(x)" valueReference="1" derivative="1"/>
    <Float64 name="u" valueReference="3" causality="input" variability="constant" start="0"/>
    <Float64 name="p" valueReference="4" causality="parameter" variability="continuous" start="1"/>
    <Float64 valueReference="5"/>
    <Float64 name="y" valueReference="6" causality="output"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="6" dependencies="1 99"/>
    <ContinuousStateDerivative valueReference="1" dependencies="1"/>
  </ModelStructure>
</fmiModelDescription>
"""

HOSTILE_KINDS = (
    "not_zip", "empty_file", "traversal", "absolute", "symlink", "zip_bomb", "no_description",
    "nested_description", "no_binary", "source_only", "malformed_xml", "several_problems",
    "fmi1", "scheduled_only", "doctype", "directory", "duplicate_entry", "backslash", "bad_crc",
    "small_bombs", "huge_array",
)


def hostile_archive(folder: Path, kind: str) -> Path:
    """Write one broken or hostile 'FMU' of the given kind (see HOSTILE_KINDS); returns its path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{kind}.fmu"
    md = MINIMAL_FMI3.format(t="{hostile}")
    binary = ("binaries/x86_64-linux/m.so", b"\x7fELF not really a library")

    def write(entries, infos=()):
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
            for n, data in entries:
                zf.writestr(n, data)
            for info, data in infos:
                zf.writestr(info, data)

    if kind == "not_zip":
        path.write_bytes(b"This is a text file, not an FMU.\n" * 10)
    elif kind == "empty_file":
        path.write_bytes(b"")
    elif kind == "traversal":
        write([("modelDescription.xml", md), binary, ("../../evil.sh", "echo owned")])
    elif kind == "absolute":
        write([("modelDescription.xml", md), binary, ("/tmp/casapeak_evil.txt", "owned")])
    elif kind == "symlink":
        info = zipfile.ZipInfo("resources/passwd")
        info.create_system = 3
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        write([("modelDescription.xml", md), binary], [(info, "/etc/passwd")])
    elif kind == "zip_bomb":
        write([("modelDescription.xml", md), binary, ("resources/zeros.bin", b"\0" * (8 << 20))])
    elif kind == "no_description":
        write([binary, ("documentation/readme.txt", "no description here")])
    elif kind == "nested_description":
        write([("model/modelDescription.xml", md), binary])
    elif kind == "no_binary":
        write([("modelDescription.xml", md), ("binaries/aarch64-darwin/m.dylib", b"x"),
               ("binaries/x86_64-windows/m.dll", b"x")])
    elif kind == "source_only":
        write([("modelDescription.xml", md), ("sources/m.c", "int main(void){return 0;}")])
    elif kind == "malformed_xml":
        write([("modelDescription.xml", md.replace("</ModelVariables>", "")), binary])
    elif kind == "several_problems":
        write([("modelDescription.xml", SEVERAL_PROBLEMS_FMI3), ("binaries/x86_64-linux/bad.so", b"x")])
    elif kind == "fmi1":
        write([("modelDescription.xml", md.replace('fmiVersion="3.0"', 'fmiVersion="1.0"')), binary])
    elif kind == "scheduled_only":
        write([("modelDescription.xml", md.replace("<ModelExchange", "<ScheduledExecution")), binary])
    elif kind == "doctype":
        bomb = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;">]>\n'
                + md.split("\n", 1)[1].replace('modelName="m"', 'modelName="&lol2;"'))
        write([("modelDescription.xml", bomb), binary])
    elif kind == "directory":
        path.mkdir(exist_ok=True)
    elif kind == "duplicate_entry":
        import warnings

        with warnings.catch_warnings():  # zipfile warns "Duplicate name"; that is the point here
            warnings.simplefilter("ignore", UserWarning)
            write([("modelDescription.xml", md), binary, ("modelDescription.xml", md.replace("m", "n"))])
    elif kind == "bad_crc":  # stored (not deflated) so that one byte of the binary can be changed in place
        with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
            zf.writestr("modelDescription.xml", md)
            zf.writestr(*binary)
        data = path.read_bytes()
        path.write_bytes(data.replace(b"not really", b"not REALLY", 1))
    elif kind == "small_bombs":  # 300 entries of 64 KiB of zeros: each ~1000x, none above 1 MiB
        write([("modelDescription.xml", md), binary]
              + [(f"resources/zeros{i:03d}.bin", b"\0" * (64 << 10)) for i in range(300)])
    elif kind == "huge_array":  # one FMI 3 array declared with 10^6 elements, in a few hundred bytes
        write([("modelDescription.xml", md.replace(
            '<Float64 name="y" valueReference="3" causality="output"/>',
            '<Float64 name="y" valueReference="3" causality="output"/>\n'
            '    <Float64 name="big" valueReference="4"><Dimension start="1000000"/></Float64>')), binary])
    elif kind == "backslash":
        write([("modelDescription.xml", md), binary, ("..\\..\\evil.bat", "echo owned")])
    else:
        raise ValueError(f"unknown hostile archive kind {kind!r}; expected one of {HOSTILE_KINDS}")
    return path


# --- per-session cache ---------------------------------------------------------------------------
_CACHE: dict = {}


def cached(base: Path, builder, **kwargs) -> Path:
    """Build once per test session (keyed by builder and arguments) under ``base``; the FMU factories
    of ``tests/conformance_fmus.py`` share it."""
    key = (builder.__module__, builder.__name__, tuple(sorted(kwargs.items())))
    if key not in _CACHE:
        folder = Path(base) / f"{builder.__name__}_{len(_CACHE)}"
        _CACHE[key] = builder(folder, **kwargs)
    return _CACHE[key]


# --- payloads the attack FMUs write to the worker's socket ----------------------------------------
class _ShellOnUnpickle:
    """Unpickling this runs a shell command: what a crafted pickled reply does to its reader."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def pickled_reply_payload(marker: str) -> bytes:
    """A frame in multiprocessing.Connection's format (4-byte length + pickle) whose unpickling
    writes ``marker``."""
    import pickle
    import struct

    data = pickle.dumps(_ShellOnUnpickle(f"echo pwned > {marker}"))
    return struct.pack("!i", len(data)) + data


def forged_object_payload(marker: str) -> bytes:
    """A well-formed casapeak frame naming a class outside the allowlist (``os.system``)."""
    import json
    import struct

    header = json.dumps({"type": "ok", "body": {"__object__": "os.system",
                                                "fields": [["command", f"echo pwned > {marker}"]]},
                         "buffers": []}).encode()
    return b"CPK1" + struct.pack(">I", len(header)) + header


def stalled_frame_payload(announced_bytes: int = 1 << 20) -> bytes:
    """A frame prefix announcing ``announced_bytes`` of header, and then nothing."""
    import struct

    return b"CPK1" + struct.pack(">I", announced_bytes)
