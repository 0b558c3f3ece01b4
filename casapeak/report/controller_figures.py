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

import matplotlib
import numpy as np

from casapeak.controllers.axis import AxisController
from casapeak.controllers.blocks import PID, LowPass, Notch
from casapeak.exceptions import DataError
from casapeak.margins import circle
from casapeak.report import plots

__all__ = ["designed_controller_specs", "draw_controller_bode", "rule_controller"]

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


def draw_controller_bode(freq_hz, responses: dict, axis_name: str = "x", *, title=None,
                         figsize_in=(7.2, 4.6)) -> plots.Plotted:
    """Bode diagram of one axis's fixed controllers (magnitude in dB, phase in degrees).

    Parameters
    ----------
    freq_hz : real array, shape (n_freq,)
        Grid in Hz, strictly increasing (log axis).
    responses : dict of str to complex array (n_freq,)
        ``label -> C(j omega)``, finite, drawn in order (the first dashed grey).
    axis_name : str
        The axis, for the title.
    title : str, optional
        Instead of the default title.
    figsize_in : (float, float)
        Width and height, inches.

    Returns
    -------
    Plotted
        gids ``C<k>_db``, ``C<k>_deg`` (``k`` the position in ``responses``); ``data`` holds
        ``freq_hz`` and each response under its label.
    """
    f = np.asarray(freq_hz, dtype=float)
    if f.ndim != 1 or f.size < 2 or not np.all(np.diff(f) > 0):
        raise DataError("freq_hz must be a strictly increasing 1-D grid of >= 2 points (Hz)")
    if not responses:
        raise DataError("responses is empty; expected at least one controller's response")
    data = {"freq_hz": f}
    with matplotlib.rc_context(plots._RC):
        fig = plots._new_figure(figsize_in)
        ax_db, ax_deg = fig.subplots(2, 1, sharex=True)
        for k, (label, H) in enumerate(responses.items()):
            H = np.asarray(H, dtype=complex)
            if H.shape != f.shape or not np.all(np.isfinite(H)) or np.any(H == 0):
                raise DataError(f"response {label!r} must be finite and nonzero on the grid's {f.size} points")
            data[label] = H
            colour, ls = (plots._BEFORE, "--") if k == 0 else (plots._AFTER[(k - 1) % len(plots._AFTER)], "-")
            ax_db.plot(f, 20 * np.log10(np.abs(H)), color=colour, ls=ls, gid=f"C{k}_db", label=label)
            ax_deg.plot(f, np.degrees(np.angle(H)), color=colour, ls=ls, gid=f"C{k}_deg", label=label)
        ax_db.set_xscale("log")
        ax_db.set_ylabel("magnitude [dB]")
        ax_deg.set_ylabel("phase [deg]")
        ax_deg.set_xlabel("frequency [Hz]")
        ax_deg.set_yticks([-180, -90, 0, 90, 180])
        plots._log_x_limits(ax_db, f)
        plots._legend_below(fig, ax_deg, ncol=max(1, len(responses)))
        fig.suptitle(title or f"fixed controller of axis {axis_name}: rule start and designed")
        plots._finish(fig)
    return plots.Plotted(fig, data)


def designed_controller_specs(run) -> list:
    """The controllers' figures of a run with preset "designed" (module docstring); none otherwise.

    Parameters
    ----------
    run : casapeak.report.run_files.RunFiles
        The results folder's files.

    Returns
    -------
    list of casapeak.report.study_figures.FigureSpec
    """
    from casapeak.report.study_figures import FigureSpec, _plant_frd

    ctrl = run.summaries.get("controllers") or {}
    tuning = ctrl.get("tuning")
    if ctrl.get("preset") != "designed" or not isinstance(tuning, dict) or "plant" not in run.arrays:
        return []
    P = _plant_frd(run)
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
            return draw_controller_bode(f, {"rule start": c0, "designed": c1}, a)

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
