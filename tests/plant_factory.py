"""Plants a stranger might bring: linear multi-mass FMUs with their own names, order, sizes and units.

Nothing here is shipped. :func:`build_mass_chain` exports, with CasADi's DaeBuilder (FMI 3.0 Model
Exchange), and :func:`build_mass_chain_fmi2` writes in C (FMI 2.0, Model Exchange and
Co-Simulation), ``n`` masses in a chain: mass ``i`` (kg) driven by its own force, springs ``k_c``
between neighbours, a soft spring ``k_g`` and damper ``c_g`` to the ground, dampers ``c_c``
between neighbours. Each output is one mass's position in millimetres (``unit="mm"``, the value
``1000 x``), so the plant's gains are not the SI ones; inputs and outputs are declared in orders
of their own. :func:`chain_matrices` gives the same model's A, B, C, D by hand (the known answer).

Equations (SI inside, x in m, F in N)::

    m_i x_i'' = F_i - k_g x_i - c_g x_i' + sum_{j = i +- 1} (k_c (x_j - x_i) + c_c (x_j' - x_i'))
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import fmu_factory


@dataclass(frozen=True)
class MassChain:
    """A chain plant: masses, couplings, and how it names and orders its signals.

    Parameters
    ----------
    masses_kg : tuple of float
    input_names, output_names : tuple of str
        ``input_names[i]`` drives mass ``i``; ``output_names[i]`` measures mass ``i`` (mm).
    input_order, output_order : tuple of int
        Declaration order in the model description (indices of masses).
    """

    masses_kg: tuple[float, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_order: tuple[int, ...] = ()
    output_order: tuple[int, ...] = ()
    k_c: float = 10.0                     # soft couplings (modes below 1 Hz): a decentralised loop per mass
    c_c: float = 0.5
    k_g: float = 2.0
    c_g: float = 0.5
    output_scale: float = 1000.0          # mm per m
    output_unit: str = "mm"
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.masses_kg)

    def pairs(self) -> list[str]:
        """``IN:OUT`` pairs (mass by mass), for ``casapeak init --pair``."""
        return [f"{i}:{o}" for i, o in zip(self.input_names, self.output_names)]


def chain_matrices(plant: MassChain):
    """Hand-derived A, B, C, D; states (x_0, v_0, x_1, v_1, ...), inputs and outputs by mass index."""
    n = plant.n
    K = np.zeros((n, n))
    Cd = np.zeros((n, n))
    for i in range(n):
        K[i, i] += plant.k_g
        Cd[i, i] += plant.c_g
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                K[i, i] += plant.k_c
                K[i, j] -= plant.k_c
                Cd[i, i] += plant.c_c
                Cd[i, j] -= plant.c_c
    Minv = np.diag(1.0 / np.asarray(plant.masses_kg))
    A = np.zeros((2 * n, 2 * n))
    A[0::2, 1::2] = np.eye(n)
    A[1::2, 0::2] = -Minv @ K
    A[1::2, 1::2] = -Minv @ Cd
    B = np.zeros((2 * n, n))
    B[1::2, :] = Minv
    C = np.zeros((n, 2 * n))
    C[:, 0::2] = plant.output_scale * np.eye(n)
    return A, B, C, np.zeros((n, n))


def build_mass_chain(folder: Path, name: str, plant: MassChain) -> Path:
    """Export ``plant`` with casadi.DaeBuilder as an FMI 3.0 ME FMU ``folder/name.fmu``."""
    import casadi as ca

    from tests.fmu_factory import fmpy_headers

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = plant.n
    in_order = plant.input_order or tuple(range(n))
    out_order = plant.output_order or tuple(range(n))
    dae = ca.DaeBuilder(name)
    x = [dae.add(f"q{i}", "local", "continuous", dict(unit="m", start=0.0, initial="exact")) for i in range(n)]
    v = [dae.add(f"w{i}", "local", "continuous", dict(unit="m/s", start=0.0, initial="exact")) for i in range(n)]
    F = [None] * n
    for i in in_order:
        F[i] = dae.add(plant.input_names[i], "input", dict(unit="N", description=f"force on mass {i}"))
    for i in range(n):
        coupling = 0
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                coupling = coupling + plant.k_c * (x[j] - x[i]) + plant.c_c * (v[j] - v[i])
        dae.eq(dae.der(x[i]), v[i])
        dae.eq(dae.der(v[i]), (F[i] - plant.k_g * x[i] - plant.c_g * v[i] + coupling) / plant.masses_kg[i])
    for i in out_order:
        y = dae.add(plant.output_names[i], "output", "continuous",
                    dict(unit=plant.output_unit, description=f"position of mass {i}"))
        dae.eq(y, plant.output_scale * x[i])
    with contextlib.chdir(folder):
        files = dae.export_fmu(dict(no_warning=True))
        files = dae.compile_fmu(files, dict(include_dirs=[fmpy_headers()]))
        out = dae.pack_fmu(files, dict(path=f"{name}.fmu"))
    return folder / Path(out).name


#: A 2x2 plant: Greek-letter names, inputs declared in the reverse order of the outputs, mm.
PLANT_2X2 = MassChain(masses_kg=(4.0, 1.5), input_names=("drive_alpha", "drive_beta"),
                      output_names=("enc_alpha", "enc_beta"), input_order=(1, 0), output_order=(0, 1))

#: A 3x3 plant: other names again, outputs declared out of order.
PLANT_3X3 = MassChain(masses_kg=(2.0, 3.0, 1.0), input_names=("u_left", "u_mid", "u_right"),
                      output_names=("pos_left_mm", "pos_mid_mm", "pos_right_mm"), input_order=(0, 1, 2),
                      output_order=(2, 0, 1))


def stranger_plants() -> dict[str, MassChain]:
    return {"chain2": PLANT_2X2, "chain3": PLANT_3X3}


def declared(plant: MassChain, what: str) -> Sequence[str]:
    names = plant.input_names if what == "inputs" else plant.output_names
    order = (plant.input_order if what == "inputs" else plant.output_order) or tuple(range(plant.n))
    return [names[i] for i in order]


# --- a linear plant as a hand-written FMI 2.0 FMU ---------------------------------------------------
LINEAR_C_SOURCE = r"""/* A linear plant x' = A x + B u, y = C x as an FMI 2.0 FMU (Model Exchange + Co-Simulation),
 * built by tests/plant_factory.py; the matrices are in plant_matrices.h (generated).
 * Value references: states 0..NX-1, derivatives NX..2NX-1, inputs 2NX.., outputs 2NX+NU.. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "plant_matrices.h"

typedef struct { double x[NX]; double u[NU]; double time; } Model;

static void deriv(const Model *m, const double *x, double *dx) {
    for (int i = 0; i < NX; i++) {
        double s = 0.0;
        for (int j = 0; j < NX; j++) s += A_[i * NX + j] * x[j];
        for (int j = 0; j < NU; j++) s += B_[i * NU + j] * m->u[j];
        dx[i] = s;
    }
}
static double output(const Model *m, int i) {
    double s = 0.0;
    for (int j = 0; j < NX; j++) s += C_[i * NX + j] * m->x[j];
    return s;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    return calloc(1, sizeof(Model));
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef, fmi2Real t1) {
    ((Model *)c)->time = t0; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { memset(c, 0, sizeof(Model)); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Model *m = (Model *)c;
    double dx[NX];
    deriv(m, m->x, dx);
    for (size_t i = 0; i < n; i++) {
        unsigned r = vr[i];
        if (r < NX) v[i] = m->x[r];
        else if (r < 2 * NX) v[i] = dx[r - NX];
        else if (r < 2 * NX + NU) v[i] = m->u[r - 2 * NX];
        else if (r < 2 * NX + NU + NY) v[i] = output(m, (int)(r - 2 * NX - NU));
        else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Model *m = (Model *)c;
    for (size_t i = 0; i < n; i++) {
        unsigned r = vr[i];
        if (r < NX) m->x[r] = v[i];
        else if (r >= 2 * NX && r < 2 * NX + NU) m->u[r - 2 * NX] = v[i];
        else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
""" + fmu_factory.FMI2_NO_STATE_C + r"""fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    return fmi2Error;
}
fmi2Status fmi2EnterEventMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) { memset(e, 0, sizeof(*e)); return fmi2OK; }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter, fmi2Boolean *term) {
    *enter = fmi2False; *term = fmi2False; return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Model *)c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    if (nx != NX) return fmi2Error;
    memcpy(((Model *)c)->x, x, NX * sizeof(double)); return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    if (nx != NX) return fmi2Error;
    memcpy(x, ((Model *)c)->x, NX * sizeof(double)); return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    if (nx != NX) return fmi2Error;
    deriv((Model *)c, ((Model *)c)->x, dx); return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) { return fmi2OK; }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    for (size_t i = 0; i < nx; i++) x[i] = 1.0;
    return fmi2OK;
}
/* Co-Simulation: classical RK4 steps of at most 2e-5 s */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Model *m = (Model *)c;
    int n = (int)ceil(h / 2e-5);
    double dt = h / (n > 0 ? n : 1), k1[NX], k2[NX], k3[NX], k4[NX], xt[NX];
    for (int s = 0; s < n; s++) {
        deriv(m, m->x, k1);
        for (int i = 0; i < NX; i++) xt[i] = m->x[i] + 0.5 * dt * k1[i];
        deriv(m, xt, k2);
        for (int i = 0; i < NX; i++) xt[i] = m->x[i] + 0.5 * dt * k2[i];
        deriv(m, xt, k3);
        for (int i = 0; i < NX; i++) xt[i] = m->x[i] + dt * k3[i];
        deriv(m, xt, k4);
        for (int i = 0; i < NX; i++) m->x[i] += dt / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    }
    m->time = t + h;
    return fmi2OK;
}
""" + fmu_factory.FMI2_NO_STATUS_C


def _c_array(name: str, m: np.ndarray) -> str:
    values = ", ".join(repr(float(v)) for v in np.asarray(m, dtype=float).ravel()) or "0.0"
    return f"static const double {name}[] = {{{values}}};\n"


def _linear_fmi2_description(name: str, plant: MassChain, kinds) -> str:
    n, nx = plant.n, 2 * plant.n
    in_order = plant.input_order or tuple(range(n))
    out_order = plant.output_order or tuple(range(n))
    rows = []      # (name, vr, causality, type xml); the XML index is the position + 1
    for i in range(n):
        rows.append((f"q{i}", 2 * i, "local", '<Real start="0" unit="m"/>', "exact"))
        rows.append((f"w{i}", 2 * i + 1, "local", '<Real start="0" unit="m/s"/>', "exact"))
    index_of_state = {r[1]: k + 1 for k, r in enumerate(rows)}
    for j in range(nx):
        unit = "m/s" if j % 2 == 0 else "m/s2"
        rows.append((f"der({rows[j][0]})", nx + j, "local", f'<Real derivative="{index_of_state[j]}" unit="{unit}"/>',
                     None))
    for i in in_order:
        rows.append((plant.input_names[i], nx + nx + i, "input", '<Real start="0" unit="N"/>', None))
    for i in out_order:
        rows.append((plant.output_names[i], nx + nx + n + i, "output", f'<Real unit="{plant.output_unit}"/>', None))
    index = {r[1]: k + 1 for k, r in enumerate(rows)}
    lines = []
    for nm, vr, caus, typ, init in rows:
        var = "continuous"
        ini = f' initial="{init}"' if init else ""
        lines.append(f'    <ScalarVariable name="{nm}" valueReference="{vr}" causality="{caus}" '
                     f'variability="{var}"{ini}>{typ}</ScalarVariable>')
    A, B, C, _ = chain_matrices(plant)
    outputs = "".join(f'      <Unknown index="{index[nx + nx + n + i]}" dependencies="{index[2 * i]}"/>\n'
                      for i in out_order)
    derivs = []
    for j in range(nx):
        deps = [index[k] for k in range(nx) if A[j, k] != 0] + [index[nx + nx + k] for k in range(n) if B[j, k] != 0]
        derivs.append(f'      <Unknown index="{index[nx + j]}" dependencies="{" ".join(map(str, sorted(deps)))}"/>\n')
    kind_xml = ""
    if "ME" in kinds:
        kind_xml += f'  <ModelExchange modelIdentifier="{name}" completedIntegratorStepNotNeeded="true"/>\n'
    if "CS" in kinds:
        kind_xml += f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>\n'
    units = "".join(f'    <Unit name="{u}"/>\n' for u in sorted({"m", "m/s", "m/s2", "N", plant.output_unit}))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{casapeak-linear-{name}}}"
  generationTool="casapeak tests/plant_factory.py" numberOfEventIndicators="0">
{kind_xml}  <UnitDefinitions>
{units}  </UnitDefinitions>
  <ModelVariables>
{chr(10).join(lines)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outputs}    </Outputs>
    <Derivatives>
{"".join(derivs)}    </Derivatives>
  </ModelStructure>
</fmiModelDescription>
"""


def build_mass_chain_fmi2(folder: Path, name: str, plant: MassChain, kinds=("ME", "CS")) -> Path:
    """The chain as a hand-written FMI 2.0 FMU (ME and/or CS) ``folder/name.fmu``, compiled with gcc."""
    import subprocess
    import zipfile

    from tests.fmu_factory import fmpy_headers

    folder = Path(folder)
    build = folder / f"{name}_build"
    build.mkdir(parents=True, exist_ok=True)
    A, B, C, _ = chain_matrices(plant)
    header = (f"#define NX {A.shape[0]}\n#define NU {B.shape[1]}\n#define NY {C.shape[0]}\n"
              + _c_array("A_", A) + _c_array("B_", B) + _c_array("C_", C))
    (build / "plant_matrices.h").write_text(header)
    src = build / f"{name}.c"
    src.write_text(LINEAR_C_SOURCE)
    lib = build / f"{name}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-I", fmpy_headers(), "-I", str(build), "-o", str(lib),
                    str(src), "-lm"], check=True, capture_output=True)
    fmu = folder / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", _linear_fmi2_description(name, plant, kinds))
        zf.write(lib, f"binaries/linux64/{name}.so")
    return fmu
