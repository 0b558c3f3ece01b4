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


@dataclass(frozen=True)
class LinearPlant:
    """A linear plant ``x' = A x + B u``, ``y = C x`` with its own names and units (an FMI 2.0 test FMU).

    Parameters
    ----------
    A, B, C : ndarray
        ``(nx, nx)``, ``(nx, nu)``, ``(ny, nx)``, SI units inside.
    state_names : tuple of str
        One per state; state ``2 i`` is a position whose derivative is state ``2 i + 1`` only when
        the model says so (units per state in ``state_units``).
    input_names, output_names : tuple of str
    input_units, output_units, state_units : tuple of str
    input_order, output_order : tuple of int
        Declaration order in the model description (indices into the names).
    descriptions : mapping of str to str
        Variable descriptions (an FMU may declare an input a disturbance there).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]
    state_units: tuple[str, ...]
    input_order: tuple[int, ...] = ()
    output_order: tuple[int, ...] = ()
    descriptions: dict = field(default_factory=dict)

    def matrices(self):
        """``(A, B, C, D)`` with ``D = 0``."""
        return self.A, self.B, self.C, np.zeros((self.C.shape[0], self.B.shape[1]))


def chain_as_linear(plant: MassChain) -> LinearPlant:
    """The chain's hand-derived model (:func:`chain_matrices`) with its names, units and order."""
    A, B, C, _ = chain_matrices(plant)
    n = plant.n
    return LinearPlant(A, B, C, tuple(f"{s}{i}" for i in range(n) for s in ("q", "w")), plant.input_names,
                       plant.output_names, ("N",) * n, (plant.output_unit,) * n, ("m", "m/s") * n,
                       plant.input_order, plant.output_order)


def _linear_fmi2_description(name: str, plant: LinearPlant, kinds) -> str:
    A, B, C, _ = plant.matrices()
    nx, nu, ny = A.shape[0], B.shape[1], C.shape[0]
    in_order = plant.input_order or tuple(range(nu))
    out_order = plant.output_order or tuple(range(ny))
    rows = []      # (name, vr, causality, type xml, initial); the XML index is the position + 1
    for j in range(nx):
        rows.append((plant.state_names[j], j, "local", f'<Real start="0" unit="{plant.state_units[j]}"/>', "exact"))
    index_of_state = {r[1]: k + 1 for k, r in enumerate(rows)}
    for j in range(nx):
        rows.append((f"der({plant.state_names[j]})", nx + j, "local",
                     f'<Real derivative="{index_of_state[j]}" unit="{plant.state_units[j]}/s"/>', None))
    for i in in_order:
        rows.append((plant.input_names[i], nx + nx + i, "input", f'<Real start="0" unit="{plant.input_units[i]}"/>',
                     None))
    for i in out_order:
        rows.append((plant.output_names[i], nx + nx + nu + i, "output", f'<Real unit="{plant.output_units[i]}"/>', None))
    index = {r[1]: k + 1 for k, r in enumerate(rows)}
    lines = []
    for nm, vr, caus, typ, init in rows:
        ini = f' initial="{init}"' if init else ""
        text = plant.descriptions.get(nm)
        desc = f' description="{text}"' if text else ""
        lines.append(f'    <ScalarVariable name="{nm}" valueReference="{vr}" causality="{caus}" '
                     f'variability="continuous"{desc}{ini}>{typ}</ScalarVariable>')
    outputs = "".join(
        f'      <Unknown index="{index[nx + nx + nu + i]}" '
        f'dependencies="{" ".join(str(index[k]) for k in range(nx) if C[i, k] != 0)}"/>\n' for i in out_order)
    derivs = []
    for j in range(nx):
        deps = [index[k] for k in range(nx) if A[j, k] != 0] + [index[nx + nx + k] for k in range(nu) if B[j, k] != 0]
        derivs.append(f'      <Unknown index="{index[nx + j]}" dependencies="{" ".join(map(str, sorted(deps)))}"/>\n')
    kind_xml = ""
    if "ME" in kinds:
        kind_xml += f'  <ModelExchange modelIdentifier="{name}" completedIntegratorStepNotNeeded="true"/>\n'
    if "CS" in kinds:
        kind_xml += f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>\n'
    all_units = set(plant.state_units) | {f"{u}/s" for u in plant.state_units} | set(plant.input_units) \
        | set(plant.output_units)
    units = "".join(f'    <Unit name="{u}"/>\n' for u in sorted(all_units))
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
    return build_linear_fmi2(folder, name, chain_as_linear(plant), kinds)


def build_linear_fmi2(folder: Path, name: str, plant: LinearPlant, kinds=("ME", "CS")) -> Path:
    """``plant`` as a hand-written FMI 2.0 FMU (ME and/or CS) ``folder/name.fmu``, compiled with gcc."""
    import subprocess
    import zipfile

    from tests.fmu_factory import fmpy_headers

    folder = Path(folder)
    build = folder / f"{name}_build"
    build.mkdir(parents=True, exist_ok=True)
    A, B, C, _ = plant.matrices()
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


# --- plants that are not mass chains ------------------------------------------------------------
def springs_plant(m_a: float = 4.0, m_b: float = 2.5, f_a_hz: float = 2.0, f_b_hz: float = 3.0,
                  k_ab: float = 100.0, zeta: float = 0.02) -> LinearPlant:
    """Two carriages on springs (a stable type-0 plant), with a disturbance force on both.

    Carriage ``a`` (``m_a`` kg) and ``b`` sit on suspension springs to the ground tuned so that each
    alone rings at ``f_a_hz`` / ``f_b_hz`` (``k = m (2 pi f)^2``, damping ratio ``zeta``), coupled by a
    spring ``k_ab`` (N/m). Inputs: the forces ``F_a``, ``F_b`` and ``d_F`` (N, a floor force acting on
    both carriages, declared a disturbance in its description); outputs ``pa``, ``pb`` (m)::

        m_a xa'' = F_a + d_F - k_a xa - c_a xa' - k_ab (xa - xb)
        m_b xb'' = F_b + d_F - k_b xb - c_b xb' - k_ab (xb - xa)
    """
    k_a, k_b = m_a * (2 * np.pi * f_a_hz) ** 2, m_b * (2 * np.pi * f_b_hz) ** 2
    c_a, c_b = 2 * zeta * m_a * 2 * np.pi * f_a_hz, 2 * zeta * m_b * 2 * np.pi * f_b_hz
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-(k_a + k_ab) / m_a, -c_a / m_a, k_ab / m_a, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [k_ab / m_b, 0.0, -(k_b + k_ab) / m_b, -c_b / m_b]])
    B = np.array([[0.0, 0.0, 0.0], [1 / m_a, 0.0, 1 / m_a], [0.0, 0.0, 0.0], [0.0, 1 / m_b, 1 / m_b]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return LinearPlant(A, B, C, ("xa", "va", "xb", "vb"), ("F_a", "F_b", "d_F"), ("pa", "pb"), ("N", "N", "N"),
                       ("m", "m"), ("m", "m/s", "m", "m/s"), input_order=(2, 0, 1),
                       descriptions={"d_F": "disturbance force from the floor on both carriages"})


def drivetrain_plant(j_motor: float = 0.02, j_load: float = 0.06, k_shaft: float = 400.0,
                     c_shaft: float = 0.2) -> LinearPlant:
    """A drivetrain with a rigid-body mode: motor and load inertias (kg m^2) on a shaft (N m/rad, N m s/rad).

    Input the motor torque ``tau`` (N m); outputs the speeds ``w_motor``, ``w_load`` (rad/s): from
    ``tau`` to ``w_motor`` the plant is ``1 / ((J_m + J_l) s)`` at low frequency (an integrator), with an
    anti-resonance at ``sqrt(k / J_l)`` and a resonance at ``sqrt(k (J_m + J_l) / (J_m J_l))`` (defaults:
    12.99 Hz and 25.99 Hz)::

        J_m phi_m'' = tau - k (phi_m - phi_l) - c (w_m - w_l)
        J_l phi_l'' =       k (phi_m - phi_l) + c (w_m - w_l)
    """
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-k_shaft / j_motor, -c_shaft / j_motor, k_shaft / j_motor, c_shaft / j_motor],
                  [0.0, 0.0, 0.0, 1.0],
                  [k_shaft / j_load, c_shaft / j_load, -k_shaft / j_load, -c_shaft / j_load]])
    B = np.array([[0.0], [1 / j_motor], [0.0], [0.0]])
    C = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return LinearPlant(A, B, C, ("phi_m", "w_m", "phi_l", "w_l"), ("tau",), ("w_motor", "w_load"), ("N.m",),
                       ("rad/s", "rad/s"), ("rad", "rad/s", "rad", "rad/s"))


def current_loop_plant(inductance_h: float = 2e-3, resistance_ohm: float = 0.5) -> LinearPlant:
    """A current loop ``i / v = 1 / (L s + R)`` (A/V): one state, corner ``R / (2 pi L)`` (39.8 Hz)."""
    A = np.array([[-resistance_ohm / inductance_h]])
    B = np.array([[1.0 / inductance_h]])
    C = np.array([[1.0]])
    return LinearPlant(A, B, C, ("i_coil",), ("v_coil",), ("i_meas",), ("V",), ("A",), ("A",))


#: The plant-swapping study's test plants by name: chains by the two chain builders, the others in C.
SWAPPING_PLANTS = ("chain2", "chain3", "springs", "drivetrain", "current_loop")


def build_swapping_plant(folder: Path, name: str) -> Path:
    """One of :data:`SWAPPING_PLANTS` as an FMU ``folder/name.fmu`` (the 2x2 chain FMI 3.0, the rest FMI 2.0)."""
    if name == "chain2":
        return build_mass_chain(folder, name, PLANT_2X2)
    if name == "chain3":
        return build_mass_chain_fmi2(folder, name, PLANT_3X3)
    plants = {"springs": springs_plant, "drivetrain": drivetrain_plant, "current_loop": current_loop_plant}
    return build_linear_fmi2(folder, name, plants[name]())


def swapping_plants(folder: Path, names=SWAPPING_PLANTS) -> dict[str, Path]:
    """The test plants of the plant-swapping study (:data:`SWAPPING_PLANTS`), each built once per test
    session under ``folder`` (the shared cache :func:`fmu_factory.cached`)."""
    return {n: fmu_factory.cached(folder, build_swapping_plant, name=n) for n in names}
