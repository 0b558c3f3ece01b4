"""The 6-DOF high-precision scan stage (wafer chuck), defined once in CasADi symbolic form.

The same equations give

* the FMI 3.0 Model Exchange FMU ``fmus/stage6dof.fmu`` (``fmus/build.py`` registers them in a
  ``casadi.DaeBuilder`` and exports C code with directional derivatives), and
* the exact linear model :func:`linear_model` (CasADi jacobians of the same expressions),

so the FMU and the Python model cannot drift apart.

Axis order everywhere is the paper's: ``x, y, theta_z, z, theta_x, theta_y``.

Physics
-------
Rigid body
    A 0.3 m x 0.3 m x 0.05 m chuck of ``mass_kg`` = 25 kg with principal inertias about its centre
    of gravity (CoG) ``Jxx_kg_m2`` = ``Jyy_kg_m2`` = 0.20 and ``Jzz_kg_m2`` = 0.375 kg m^2. The
    generalised coordinates are the CoG translations and the small rotations about the CoG axes,
    measured relative to the metrology frame, which stands on the floor. **Small-angle kinematics**:
    rotations are small (micro-radians in a scan), so the rotation matrix is ``I + skew(theta)``,
    gyroscopic and centripetal terms (second order in the rates) are dropped, and the mass matrix
    is constant and diagonal. The only nonlinearity left is the cogging force.
Suspension
    A weak spring/damper per axis (cables, air-bearing preload) acting about the CoG:
    ``susp_k_*`` and ``susp_c_*``. Nominal values put the suspension modes at 0.30-0.50 Hz with
    about 5 % damping, so the plant is a double integrator ``1/(M s^2)`` across the control band
    (10-500 Hz): at 10 Hz the suspension changes ``|P|`` by less than 0.3 % (1.5 % in x, where
    the cogging stiffness adds to it).
Floor vibration
    The coordinates are relative to the frame, so a floor (frame) acceleration ``floor_acc_*``
    acts as the base excitation ``-M a_floor`` on the translations (the suspension then carries
    the relative motion). Disturbance forces ``d_F_*`` act directly at the CoG.
Actuators
    Eight actuators: X1, X2 push along x at y = +a, -a; Y1, Y2 push along y at x = +a, -a;
    Z1..Z4 push along z at the corners (+b, +b), (-b, +b), (-b, -b), (+b, -b), with
    a = ``act_arm_xy_m`` and b = ``act_arm_z_m``; the actuator plane contains the nominal CoG.
    The six logical commands ``F_x, F_y, T_z, F_z, T_x, T_y`` (a wrench about the nominal CoG) are
    distributed by the nominal gain-scheduling matrix ``G = pinv(T_nom)`` (minimum-norm split,
    closed form below). The real actuators sit at the nominal points plus placement errors
    (``act_<A>_err_<axis>_m``), have gain errors (``act_<A>_gain_err``), and the real CoG is
    offset from the nominal point by ``cog_offset_*_m``; the wrench they produce about the real
    CoG is therefore ``T_act diag(1 + g) G u`` with off-diagonal terms, e.g. ``F_x -> theta_z``
    through the y offset of the CoG and the X pair's gain mismatch (``m c_y / J_zz`` and
    ``m a (g_X1 - g_X2) / (2 J_zz)`` in the Gershgorin ratio) and ``F_z -> theta_x`` alike.
    Nominal values give rigid-body Gershgorin ratios ``|P_ij / P_jj|`` below -24 dB everywhere
    over 10-300 Hz, the largest of each column between -25 and -34 dB; near the 450 Hz mode the
    rotation rows rise to about -8 dB.
Sensors
    Translations are measured at the point of interest (``meas_point_*_m``, the wafer surface,
    25 mm above the CoG plane by default), so they mix rotations in through the Abbe arms
    (``x_m = x + r_z theta_y - r_y theta_z`` etc.). Rotations come from sensor pairs a baseline
    ``2 sensor_half_baseline_m`` apart whose gains differ by ``sensor_mismatch_*``, so each rotation
    reading mixes in a translation (``theta_z,m = theta_z - delta x / (2 s)`` etc.).
Flexible modes
    Two lightly damped modes (default 450 Hz torsion, 720 Hz bending; ``mode<k>_freq_hz``,
    ``mode<k>_damping``, modal mass ``mode<k>_mass_kg``), written in unit-displacement modal
    coordinates ``eta_k``: ``m_k (eta'' + 2 zeta w eta' + w^2 eta) = sum_i phi_k,i f_i`` with the
    mode-shape value ``mode<k>_act_<A>`` (along the line of action, 1) at actuator ``A`` and force
    ``f_i``, and ``y += psi_k eta_k`` with the shape seen by each measured output,
    ``mode<k>_sens_<axis>`` (1 for translations, rad/m for rotations). The shapes are not
    orthogonal to the gain-scheduling matrix, so each mode shows in diagonal and off-diagonal
    entries of the 6x6 plant.
Cogging
    A force along x, periodic in the x position with the magnet pitch ``cogging_pitch_m`` (30 mm:
    0.2 m/s gives 6.67 Hz and harmonics at 13.3 and 20 Hz):
    ``F_cog = -cogging_enable * sum_n A_n sin(2 pi n x / p + phi_n)``, n = 1, 2, 3.
    **What the linearisation sees of it:** only its x-derivative at the operating point,
    ``dF_cog/dx = -sum_n A_n (2 pi n / p) cos(2 pi n x / p + phi_n)``, a position-dependent
    stiffness. With the nominal values it is +1.4 kN/m of restoring stiffness at x = 0 (the x
    suspension mode moves from 0.30 Hz to 1.23 Hz) and ranges from +1.9 kN/m (1.4 Hz) to
    -1.3 kN/m over a pitch; where it is negative the linear model has an unstable real pole pair
    of up to about 1.1 Hz. All of this is far below the control band. The force itself (-4.3 to
    +6.8 N, -1.53 N at x = 0), the 6.67 Hz disturbance in a scan, is invisible to the linear
    model; only a simulation of the FMU at constant velocity shows it.

States (16): ``pos_<axis>`` (6, m or rad), ``vel_<axis>`` (6, m/s or rad/s), ``mode1_q``,
``mode1_dq``, ``mode2_q``, ``mode2_dq`` (m and m/s of the modal coordinate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np

from casapeak.exceptions import DimensionError, UnknownVariableError

__all__ = [
    "AXES",
    "ACTUATORS",
    "DEFAULT_PARAMETERS",
    "INPUTS",
    "OUTPUTS",
    "STATES",
    "control_inputs",
    "disturbance_inputs",
    "measured_outputs",
    "state_names",
    "parameter_names",
    "stage_equations",
    "linear_model",
]

#: Axis order of commands, outputs and generalised coordinates (the paper's order).
AXES: tuple[str, ...] = ("x", "y", "theta_z", "z", "theta_x", "theta_y")
_ROTATIONAL = {"theta_z", "theta_x", "theta_y"}

#: Logical force/torque commands, in axis order (N, N, N m, N, N m, N m).
CONTROL_INPUTS: tuple[str, ...] = ("F_x", "F_y", "T_z", "F_z", "T_x", "T_y")
#: Disturbance inputs: floor (frame) acceleration (m/s^2) and forces at the CoG (N).
DISTURBANCE_INPUTS: tuple[str, ...] = (
    "floor_acc_x", "floor_acc_y", "floor_acc_z", "d_F_x", "d_F_y", "d_F_z",
)
INPUTS: tuple[str, ...] = CONTROL_INPUTS + DISTURBANCE_INPUTS
OUTPUTS: tuple[str, ...] = AXES
STATES: tuple[str, ...] = (
    tuple(f"pos_{a}" for a in AXES)
    + tuple(f"vel_{a}" for a in AXES)
    + ("mode1_q", "mode1_dq", "mode2_q", "mode2_dq")
)
N_MODES = 2

#: Physical actuators: name -> (line-of-action direction, nominal position as multiples of a or b).
ACTUATORS: dict[str, tuple[str, tuple[float, float]]] = {
    "X1": ("x", (0.0, +1.0)),
    "X2": ("x", (0.0, -1.0)),
    "Y1": ("y", (+1.0, 0.0)),
    "Y2": ("y", (-1.0, 0.0)),
    "Z1": ("z", (+1.0, +1.0)),
    "Z2": ("z", (-1.0, +1.0)),
    "Z3": ("z", (-1.0, -1.0)),
    "Z4": ("z", (+1.0, -1.0)),
}
# Placement errors that matter: the two coordinates across each line of action (an error
# along the line of action does not change the wrench).
_ERROR_AXES = {"x": ("y", "z"), "y": ("x", "z"), "z": ("x", "y")}

_UNITS_POS = {a: ("rad" if a in _ROTATIONAL else "m") for a in AXES}


def _default_parameters() -> dict[str, tuple[float, str, str]]:
    p: dict[str, tuple[float, str, str]] = {}
    mass, jxx, jyy, jzz = 25.0, 0.20, 0.20, 0.375
    p["mass_kg"] = (mass, "kg", "Mass of the chuck with payload")
    p["Jxx_kg_m2"] = (jxx, "kg.m2", "Inertia about the x axis through the CoG")
    p["Jyy_kg_m2"] = (jyy, "kg.m2", "Inertia about the y axis through the CoG")
    p["Jzz_kg_m2"] = (jzz, "kg.m2", "Inertia about the z axis through the CoG")
    p["cog_offset_x_m"] = (0.15e-3, "m", "x offset of the real CoG from the nominal point")
    p["cog_offset_y_m"] = (-0.20e-3, "m", "y offset of the real CoG from the nominal point")
    p["cog_offset_z_m"] = (0.10e-3, "m", "z offset of the real CoG from the actuator plane")
    # Suspension: round stiffnesses giving 0.30-0.50 Hz with ~5 % damping for the nominal body.
    inertia = {"x": mass, "y": mass, "theta_z": jzz, "z": mass, "theta_x": jxx, "theta_y": jyy}
    freq_hz = {"x": 0.30, "y": 0.35, "theta_z": 0.40, "z": 0.50, "theta_x": 0.45, "theta_y": 0.45}
    for a in AXES:
        w = 2 * math.pi * freq_hz[a]
        k = float(f"{inertia[a] * w * w:.3g}")
        c = float(f"{2 * 0.05 * inertia[a] * w:.3g}")
        if a in _ROTATIONAL:
            p[f"susp_k_{a}_N_m_per_rad"] = (k, "N.m/rad", f"Suspension stiffness about {a[-1]}")
            p[f"susp_c_{a}_N_m_s_per_rad"] = (c, "N.m.s/rad", f"Suspension damping about {a[-1]}")
        else:
            p[f"susp_k_{a}_N_per_m"] = (k, "N/m", f"Suspension stiffness along {a}")
            p[f"susp_c_{a}_N_s_per_m"] = (c, "N.s/m", f"Suspension damping along {a}")
    p["act_arm_xy_m"] = (0.12, "m", "Lever arm a of the X and Y actuator pairs")
    p["act_arm_z_m"] = (0.12, "m", "Corner coordinate b of the four Z actuators")
    placement = {
        "X1": (0.4e-3, 0.05e-3), "X2": (-0.2e-3, -0.1e-3),
        "Y1": (-0.3e-3, -0.25e-3), "Y2": (0.35e-3, 0.15e-3),
        "Z1": (0.5e-3, -0.3e-3), "Z2": (-0.4e-3, 0.2e-3),
        "Z3": (0.3e-3, 0.45e-3), "Z4": (-0.25e-3, -0.35e-3),
    }
    gain_err = {"X1": 0.003, "X2": -0.002, "Y1": -0.002, "Y2": 0.003,
                "Z1": 0.004, "Z2": -0.003, "Z3": 0.002, "Z4": -0.002}
    for name, (direction, _) in ACTUATORS.items():
        for e_axis, value in zip(_ERROR_AXES[direction], placement[name]):
            p[f"act_{name}_err_{e_axis}_m"] = (
                value, "m", f"Placement error of actuator {name} along {e_axis}")
    for name in ACTUATORS:
        p[f"act_{name}_gain_err"] = (gain_err[name], "1", f"Relative force-constant error of actuator {name}")
    p["meas_point_x_m"] = (0.015, "m", "x of the measured point (point of interest) from the nominal CoG")
    p["meas_point_y_m"] = (-0.020, "m", "y of the measured point from the nominal CoG")
    p["meas_point_z_m"] = (0.025, "m", "Height of the measured point (wafer surface) above the CoG plane")
    p["sensor_half_baseline_m"] = (0.10, "m", "Half distance s between the paired sensors used for rotations")
    p["sensor_mismatch_theta_z"] = (0.003, "1", "Relative gain difference of the x sensor pair (theta_z)")
    p["sensor_mismatch_theta_x"] = (0.003, "1", "Relative gain difference of the z sensor pair along y (theta_x)")
    p["sensor_mismatch_theta_y"] = (-0.004, "1", "Relative gain difference of the z sensor pair along x (theta_y)")
    # Mode shapes (unit-displacement normalised). The actuator values were chosen so that the
    # logical commands see the modal participations b = G^T phi (per N or N m of command):
    # mode 1 (torsion) mainly in theta_x/theta_y, weakly in x/y/theta_z; mode 2 (bending)
    # mainly in z and x/y.
    modes = {
        1: dict(freq=450.0, damping=0.015, mass=6.0, name="torsion",
                act={"X1": -0.045, "X2": 0.075, "Y1": 0.05, "Y2": -0.07,
                     "Z1": 0.653, "Z2": 0.077, "Z3": -0.643, "Z4": -0.067},
                sens={"x": 0.03, "y": -0.02, "theta_z": 0.01, "z": 0.003,
                      "theta_x": 0.15, "theta_y": -0.12}),
        2: dict(freq=720.0, damping=0.012, mass=8.0, name="bending",
                act={"X1": 0.288, "X2": 0.312, "Y1": 0.262, "Y2": 0.238,
                     "Z1": -0.4, "Z2": -0.376, "Z3": -0.4, "Z4": -0.424},
                sens={"x": 0.01, "y": 0.008, "theta_z": 0.005, "z": -0.05,
                      "theta_x": 0.02, "theta_y": 0.02}),
    }
    for k, m in modes.items():
        p[f"mode{k}_freq_hz"] = (m["freq"], "Hz", f"Natural frequency of flexible mode {k} ({m['name']})")
        p[f"mode{k}_damping"] = (m["damping"], "1", f"Damping ratio of flexible mode {k}")
        p[f"mode{k}_mass_kg"] = (m["mass"], "kg", f"Modal mass of mode {k} (unit-displacement shape)")
        for name, value in m["act"].items():
            p[f"mode{k}_act_{name}"] = (value, "1", f"Shape of mode {k} at actuator {name}, along its force")
        for a, value in m["sens"].items():
            unit = "rad/m" if a in _ROTATIONAL else "1"
            p[f"mode{k}_sens_{a}"] = (value, unit, f"Shape of mode {k} seen by the measured {a}")
    p["cogging_enable"] = (1.0, "1", "1 to include the cogging force, 0 to switch it off")
    p["cogging_pitch_m"] = (0.030, "m", "Magnet pitch: spatial period of the cogging force")
    p["cogging_amp1_N"] = (5.0, "N", "Amplitude of the cogging fundamental")
    p["cogging_amp2_N"] = (1.5, "N", "Amplitude of the 2nd cogging harmonic")
    p["cogging_amp3_N"] = (0.6, "N", "Amplitude of the 3rd cogging harmonic")
    p["cogging_phase1_rad"] = (0.0, "rad", "Phase of the cogging fundamental")
    p["cogging_phase2_rad"] = (0.7, "rad", "Phase of the 2nd cogging harmonic")
    p["cogging_phase3_rad"] = (1.9, "rad", "Phase of the 3rd cogging harmonic")
    return p


#: name -> (nominal value, unit, description) of every physical constant of the model.
DEFAULT_PARAMETERS: dict[str, tuple[float, str, str]] = _default_parameters()

#: name -> (unit, description) of the inputs, in declaration order.
INPUT_INFO: dict[str, tuple[str, str]] = {
    "F_x": ("N", "Logical force command along x (about the nominal CoG)"),
    "F_y": ("N", "Logical force command along y"),
    "T_z": ("N.m", "Logical torque command about z"),
    "F_z": ("N", "Logical force command along z"),
    "T_x": ("N.m", "Logical torque command about x"),
    "T_y": ("N.m", "Logical torque command about y"),
    "floor_acc_x": ("m/s2", "Floor (metrology frame) acceleration along x"),
    "floor_acc_y": ("m/s2", "Floor (metrology frame) acceleration along y"),
    "floor_acc_z": ("m/s2", "Floor (metrology frame) acceleration along z"),
    "d_F_x": ("N", "Disturbance force along x at the CoG"),
    "d_F_y": ("N", "Disturbance force along y at the CoG"),
    "d_F_z": ("N", "Disturbance force along z at the CoG"),
}
#: name -> (unit, description) of the measured outputs, in declaration order.
OUTPUT_INFO: dict[str, tuple[str, str]] = {
    a: (_UNITS_POS[a], f"Measured {a} of the point of interest, relative to the metrology frame")
    for a in AXES
}
#: name -> (unit, description) of the states, in order.
STATE_INFO: dict[str, tuple[str, str]] = {
    **{f"pos_{a}": (_UNITS_POS[a], f"CoG {a} relative to the frame") for a in AXES},
    **{f"vel_{a}": (_UNITS_POS[a] + "/s", f"CoG {a} rate") for a in AXES},
    "mode1_q": ("m", "Modal coordinate of flexible mode 1"),
    "mode1_dq": ("m/s", "Modal velocity of flexible mode 1"),
    "mode2_q": ("m", "Modal coordinate of flexible mode 2"),
    "mode2_dq": ("m/s", "Modal velocity of flexible mode 2"),
}


def control_inputs() -> list[str]:
    """Names of the six logical force/torque commands, in the paper's axis order."""
    return list(CONTROL_INPUTS)


def disturbance_inputs() -> list[str]:
    """Names of the disturbance inputs (floor acceleration, then forces at the CoG)."""
    return list(DISTURBANCE_INPUTS)


def measured_outputs() -> list[str]:
    """Names of the six measured positions, in the paper's axis order."""
    return list(OUTPUTS)


def state_names() -> list[str]:
    """Names of the 16 states in the order of :func:`linear_model`'s ``A``."""
    return list(STATES)


def parameter_names() -> list[str]:
    """Names of every model parameter, in declaration order."""
    return list(DEFAULT_PARAMETERS)


def _skew_times(theta, r):
    """Small-angle displacement ``theta x r`` (3-vectors as lists of scalars)."""
    tx, ty, tz = theta
    rx, ry, rz = r
    return [ty * rz - tz * ry, tz * rx - tx * rz, tx * ry - ty * rx]


def stage_equations(s: Mapping[str, object]) -> tuple[list, list]:
    """The model equations in any CasADi scalar type (SX, MX) or plain floats.

    Parameters
    ----------
    s : mapping
        Symbol or value for every name in :data:`STATES`, :data:`INPUTS` and
        :data:`DEFAULT_PARAMETERS`.

    Returns
    -------
    xdot : list, length 16
        Time derivatives of the states, in :data:`STATES` order.
    y : list, length 6
        Measured outputs, in :data:`OUTPUTS` order (m and rad).
    """
    pos = [s[f"pos_{a}"] for a in AXES]
    vel = [s[f"vel_{a}"] for a in AXES]
    u = [s[n] for n in CONTROL_INPUTS]
    a_xy = s["act_arm_xy_m"]
    b_z = s["act_arm_z_m"]

    # Nominal gain-scheduling matrix G = pinv(T_nom) in closed form: the rows of T_nom are
    # orthogonal, T_nom T_nom^T = diag(2, 2, 4a^2, 4, 4b^2, 4b^2), so G = T_nom^T diag(...)^-1.
    fx, fy, tz_cmd, fz, tx_cmd, ty_cmd = u
    act_force = {
        "X1": fx / 2 - tz_cmd / (4 * a_xy),
        "X2": fx / 2 + tz_cmd / (4 * a_xy),
        "Y1": fy / 2 + tz_cmd / (4 * a_xy),
        "Y2": fy / 2 - tz_cmd / (4 * a_xy),
        "Z1": fz / 4 + tx_cmd / (4 * b_z) - ty_cmd / (4 * b_z),
        "Z2": fz / 4 + tx_cmd / (4 * b_z) + ty_cmd / (4 * b_z),
        "Z3": fz / 4 - tx_cmd / (4 * b_z) + ty_cmd / (4 * b_z),
        "Z4": fz / 4 - tx_cmd / (4 * b_z) - ty_cmd / (4 * b_z),
    }
    cog = [s["cog_offset_x_m"], s["cog_offset_y_m"], s["cog_offset_z_m"]]

    # Real wrench about the real CoG: force f (1 + g) along the line of action at the real
    # actuator point r (nominal point + placement error - CoG offset); torque r x F.
    force = [0, 0, 0]
    torque = [0, 0, 0]
    modal_force = [0] * N_MODES
    for name, (direction, (cx, cy)) in ACTUATORS.items():
        arm = a_xy if direction in ("x", "y") else b_z
        r = [cx * arm, cy * arm, 0]
        for e_axis in _ERROR_AXES[direction]:
            r["xyz".index(e_axis)] = r["xyz".index(e_axis)] + s[f"act_{name}_err_{e_axis}_m"]
        r = [r[i] - cog[i] for i in range(3)]
        f = act_force[name] * (1 + s[f"act_{name}_gain_err"])
        fvec = [0, 0, 0]
        fvec["xyz".index(direction)] = f
        t = [r[1] * fvec[2] - r[2] * fvec[1], r[2] * fvec[0] - r[0] * fvec[2], r[0] * fvec[1] - r[1] * fvec[0]]
        force = [force[i] + fvec[i] for i in range(3)]
        torque = [torque[i] + t[i] for i in range(3)]
        for k in range(N_MODES):
            modal_force[k] = modal_force[k] + s[f"mode{k + 1}_act_{name}"] * f

    # Cogging along x, periodic in x with the magnet pitch.
    kx = 2 * math.pi / s["cogging_pitch_m"]
    f_cog = 0
    for n in (1, 2, 3):
        f_cog = f_cog - s[f"cogging_amp{n}_N"] * ca.sin(n * kx * pos[0] + s[f"cogging_phase{n}_rad"])
    f_cog = s["cogging_enable"] * f_cog

    mass = s["mass_kg"]
    inertia = {"x": mass, "y": mass, "theta_z": s["Jzz_kg_m2"], "z": mass,
               "theta_x": s["Jxx_kg_m2"], "theta_y": s["Jyy_kg_m2"]}
    gen_force = {
        "x": force[0] + f_cog + s["d_F_x"] - mass * s["floor_acc_x"],
        "y": force[1] + s["d_F_y"] - mass * s["floor_acc_y"],
        "theta_z": torque[2],
        "z": force[2] + s["d_F_z"] - mass * s["floor_acc_z"],
        "theta_x": torque[0],
        "theta_y": torque[1],
    }
    acc = []
    for i, a in enumerate(AXES):
        if a in _ROTATIONAL:
            k_s, c_s = s[f"susp_k_{a}_N_m_per_rad"], s[f"susp_c_{a}_N_m_s_per_rad"]
        else:
            k_s, c_s = s[f"susp_k_{a}_N_per_m"], s[f"susp_c_{a}_N_s_per_m"]
        acc.append((gen_force[a] - k_s * pos[i] - c_s * vel[i]) / inertia[a])

    xdot = list(vel) + acc
    eta = []
    for k in range(N_MODES):
        q, dq = s[f"mode{k + 1}_q"], s[f"mode{k + 1}_dq"]
        w = 2 * math.pi * s[f"mode{k + 1}_freq_hz"]
        zeta = s[f"mode{k + 1}_damping"]
        ddq = modal_force[k] / s[f"mode{k + 1}_mass_kg"] - 2 * zeta * w * dq - w * w * q
        xdot += [dq, ddq]
        eta.append(q)

    # Sensors. Translations at the point of interest (Abbe arms from the real CoG).
    theta = [pos[4], pos[5], pos[2]]  # (theta_x, theta_y, theta_z)
    r_m = [s["meas_point_x_m"] - cog[0], s["meas_point_y_m"] - cog[1], s["meas_point_z_m"] - cog[2]]
    disp = _skew_times(theta, r_m)
    two_s = 2 * s["sensor_half_baseline_m"]
    y = {
        "x": pos[0] + disp[0],
        "y": pos[1] + disp[1],
        "z": pos[3] + disp[2],
        # Paired sensors with a relative gain difference delta read a translation into the
        # rotation they compute: theta_m = theta -/+ delta * translation / (2 s).
        "theta_z": pos[2] - s["sensor_mismatch_theta_z"] * pos[0] / two_s,
        "theta_x": pos[4] + s["sensor_mismatch_theta_x"] * pos[3] / two_s,
        "theta_y": pos[5] - s["sensor_mismatch_theta_y"] * pos[3] / two_s,
    }
    for k in range(N_MODES):
        for a in AXES:
            y[a] = y[a] + s[f"mode{k + 1}_sens_{a}"] * eta[k]
    return xdot, [y[a] for a in AXES]


def _resolve_parameters(parameters: Mapping[str, float] | None) -> dict[str, float]:
    values = {name: v[0] for name, v in DEFAULT_PARAMETERS.items()}
    if parameters:
        import difflib

        for name, value in parameters.items():
            if name not in values:
                close = difflib.get_close_matches(name, list(values), n=5)
                raise UnknownVariableError(
                    f"stage model has no parameter {name!r}; close matches: {close or 'none'} "
                    f"(see fmus.stage_model.parameter_names())")
            values[name] = float(value)
    return values


def linear_model(parameters: Mapping[str, float] | None = None,
                 x_op: float | Sequence[float] | np.ndarray | None = None,
                 u_op: Sequence[float] | np.ndarray | None = None) -> dict:
    """Exact linearisation of the stage equations by CasADi jacobians.

    Parameters
    ----------
    parameters : mapping name -> float, optional
        Overrides of :data:`DEFAULT_PARAMETERS` (unknown names raise
        :class:`~casapeak.exceptions.UnknownVariableError`).
    x_op : float or array_like (16,), optional
        Operating point: a float is the x position in m with everything else at rest; an array
        is the full state in :data:`STATES` order. Default: at rest at x = 0.
    u_op : array_like (12,), optional
        Inputs at the operating point (the model is affine in them, so they do not change the
        matrices; accepted for completeness). Default zeros.

    Returns
    -------
    dict
        ``A`` (16, 16), ``B`` (16, 12), ``C`` (6, 16), ``D`` (6, 12) as float ndarrays, and
        ``states``, ``inputs``, ``outputs`` (name lists), ``x_op`` (16,), ``parameters`` (dict).
    """
    n_x, n_u = len(STATES), len(INPUTS)
    if x_op is None:
        x0 = np.zeros(n_x)
    elif np.ndim(x_op) == 0:
        x0 = np.zeros(n_x)
        x0[0] = float(x_op)
    else:
        x0 = np.asarray(x_op, dtype=float).reshape(-1)
        if x0.shape != (n_x,):
            raise DimensionError(
                f"x_op must be a float (x position in m) or {n_x} states {list(STATES)}; got shape {np.shape(x_op)}")
    u0 = np.zeros(n_u) if u_op is None else np.asarray(u_op, dtype=float).reshape(-1)
    if u0.shape != (n_u,):
        raise DimensionError(f"u_op must have {n_u} entries {list(INPUTS)}; got shape {np.shape(u_op)}")
    values = _resolve_parameters(parameters)

    x = ca.SX.sym("x", n_x)
    u = ca.SX.sym("u", n_u)
    s: dict[str, object] = {n: x[i] for i, n in enumerate(STATES)}
    s.update({n: u[i] for i, n in enumerate(INPUTS)})
    s.update(values)  # parameters enter as numbers: the jacobians are then purely numeric
    xdot, y = stage_equations(s)
    f = ca.vertcat(*xdot)
    g = ca.vertcat(*y)
    jac = ca.Function("stage_jac", [x, u],
                      [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(g, x), ca.jacobian(g, u)])
    A, B, C, D = (np.array(m, dtype=float) for m in jac(x0, u0))
    return dict(A=A, B=B, C=C, D=D, states=list(STATES), inputs=list(INPUTS), outputs=list(OUTPUTS),
                x_op=x0, parameters=values)
