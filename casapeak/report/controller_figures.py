"""The report's figures of the designed fixed controllers (preset "designed").

For a run whose controllers stage holds the tuning (``controllers.json``, key ``"tuning"``, written
by :func:`casapeak.controllers.designed.designed_controllers`), per axis:

- the Bode diagram of ``C_i``: the rule's start point (the classical PID rule of
  :func:`casapeak.controllers.designed.start_point`, the same low-pass and notches) beside the
  designed controller (the chosen answer, rebuilt from the stage's block description);
- the Nyquist diagram of ``L_i = P_ii C_i`` (plant stage's FRD, loop delay included) for both,
  with the margin circle of eqs. (2)-(3) and (20) the tuning held (the design's
  ``gain_margin_db`` / ``phase_margin_deg``).

Both figures return the data they plot (:class:`casapeak.report.plots.Plotted`).
"""

from __future__ import annotations

import math

from casapeak.controllers.axis import AxisController
from casapeak.controllers.blocks import PID, LowPass, Notch
from casapeak.exceptions import DataError
from casapeak.frd import FRD
from casapeak.margins import circle
from casapeak.report import plots
from casapeak.report.figure_spec import FigureSpec

__all__ = ["designed_controller_specs", "rule_controller"]

TWO_PI = 2.0 * math.pi


def rule_controller(axis: str, tuning: dict) -> AxisController:
    """The rule's start point of one designed axis as a controller (PID, low-pass, the axis's notches).

    Parameters
    ----------
    axis : str
        The axis name.
    tuning : dict
        The axis's row of ``controllers.json["tuning"]``: ``start`` (``gains``, ``corners_hz``),
        ``notches_hz`` and ``parameters`` (the designed controller's blocks: the low-pass damping
        and the notches' widths are taken from them).
    """
    try:
        st = tuning["start"]
        g, corners = st["gains"], st["corners_hz"]
        blocks = tuning["parameters"]["blocks"]
    except (KeyError, TypeError) as err:
        raise DataError(f"axis {axis!r}: the tuning row has no start point or block description ({err}); expected "
                        "the 'designed' preset's controllers.json") from None
    lp = next(b for b in blocks if b["kind"] == "LowPass")
    pid = PID(g["kp"], g["ki"], g["kd"], corners["derivative_filter"] if g["kd"] > 0 else None)
    notches = [Notch(b["freq_hz"], b["zeta_zero"], b["zeta_pole"]) for b in blocks if b["kind"] == "Notch"]
    return AxisController(axis, [pid, LowPass(corners["lowpass"], lp.get("order", 2), lp["damping"]), *notches])




def designed_controller_specs(run) -> list:
    """The controllers' figures of a run with preset "designed" (module docstring); none otherwise.

    Parameters
    ----------
    run : casapeak.report.run_files.RunFiles
        The results folder's files.

    Returns
    -------
    list of casapeak.report.figure_spec.FigureSpec
    """
    ctrl = run.summaries.get("controllers") or {}
    tuning = ctrl.get("tuning")
    if ctrl.get("preset") != "designed" or not isinstance(tuning, dict) or "plant" not in run.arrays:
        return []
    P = FRD.from_arrays(run.arrays["plant"], "P")
    cfg = (run.design_doc or {}).get("settings") or {}
    gm, pm = float(cfg.get("gm_db", 4.0)), float(cfg.get("pm_deg", 20.0))
    sigma, r_m = circle(gm, pm)
    specs = []
    for i, axis in enumerate(P.outputs):
        row = tuning.get(axis)
        if not isinstance(row, dict) or "parameters" not in row:
            continue
        rule = rule_controller(axis, row)
        designed = AxisController.from_description(row["parameters"])
        w = P.omega
        C_rule, C_des = rule.frequency_response(w), designed.frequency_response(w)
        h = P.response[i, i]

        def bode(a=axis, f=w / TWO_PI, c0=C_rule, c1=C_des):
            return plots.draw_controller_bode(f, {"rule start": c0, "designed": c1}, a)

        def nyquist(a=axis, f=w / TWO_PI, L0=h * C_rule, L1=h * C_des):
            return plots.draw_nyquist_margins(L0, L1, sigma, r_m, axis_name=a, freq_hz=f,
                                              title=f"Nyquist diagram of L_{a} without peak filter: rule start and "
                                                    "designed controller",
                                              curve_labels=("with the rule's start", "with the designed controller"))

        specs.append(FigureSpec(
            f"controller_bode_{axis}",
            f"Bode diagram of the fixed controller C_{axis}: the rule's start point (PID rule, the same low-pass and "
            f"notches) and the designed controller ({row.get('chosen', '?')} answer, objective "
            f"{'window' if 'window_reference' in row else 'integral gain or crossover'}).",
            ("plant", "controllers"), bode))
        specs.append(FigureSpec(
            f"controller_nyquist_{axis}",
            f"Nyquist diagram of L_{axis} = P_ii C_i without peak filter, rule start and designed, with the margin "
            f"circle of eqs. (2)-(3) and (20) ({gm:g} dB / {pm:g} deg) the tuning keeps L outside of.",
            ("plant", "controllers", "design"), nyquist))
    return specs
