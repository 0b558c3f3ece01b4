"""The fleet report: spread of alpha, rho and margins over the variants, and the held-out results.

Figure functions draw on a given matplotlib axes and return the arrays they plotted (so tests
check the data); :func:`write_fleet_report` saves them as PNG files in ``DIR/fleet_figures`` and
embeds them in one self-contained ``DIR/fleet_report.html`` (:class:`casapeak.report.Report`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from casapeak.docstrings import shared_parameters
from casapeak.report import plots
from casapeak.report.numbers import NO_VALUE, number

__all__ = ["plot_alpha_spread", "plot_rho_spread", "plot_margins", "plot_held_out", "decade_limits", "fleet_table_rows",
           "fleet_table_text", "write_fleet_report", "REPORT_FILE"]

REPORT_FILE = "fleet_report.html"
_TRAINING, _HELD, _ROBUST = "tab:blue", "tab:orange", "tab:red"

# Parameter texts of the figure and table functions' docstrings (casapeak.docstrings), written once.
_AXES = """\
ax : matplotlib.axes.Axes
    The axes to draw on."""
_SUMMARY = """\
summary : dict
    The fleet summary (``fleet.json``, :attr:`casapeak.fleet.run.FleetResult.summary`)."""
# The whole Parameters section of a figure function that takes only the axes and the summary.
_FIGURE_PARAMETERS = "Parameters\n----------\n" + _AXES + "\n" + _SUMMARY


def _complete(summary: dict) -> list[dict]:
    return [v for v in summary["variants"] if v["status"] == "complete"]


def _colours(rows) -> list[str]:
    return [_HELD if r["role"] == "held_out" else _TRAINING for r in rows]


def _legend_beside(ax) -> None:
    """The legend right of the axes, outside them: it never hides a bar or a point (the constrained
    layout of :func:`casapeak.report.plots.draw_on_axes` makes room for it)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def decade_limits(values) -> tuple[float, float]:
    """Limits of a log axis that shows ``values`` with at least a quarter decade of room on each side,
    at whole decades.

    Values that differ by rounding only (a rho of 0.99999999997 beside 1) share one view instead of
    an axis zoomed into the difference, whose every tick would read the same.

    Parameters
    ----------
    values : sequence of float
        The positive values shown (others are ignored).

    Returns
    -------
    (float, float)
        ``10**floor(log10(min) - 0.25)`` and ``10**ceil(log10(max) + 0.25)``; ``(0.1, 10)``
        without a positive finite value.

    Examples
    --------
    >>> decade_limits([1.0]), decade_limits([0.99999999997, 1.0]), decade_limits([2e-3, 0.5])
    ((0.1, 10.0), (0.1, 10.0), (0.001, 1.0))
    """
    v = np.asarray([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return 0.1, 10.0
    lo, hi = np.log10(v.min()), np.log10(v.max())
    return float(10.0 ** np.floor(lo - 0.25)), float(10.0 ** np.ceil(hi + 0.25))


@shared_parameters(figure_parameters=_FIGURE_PARAMETERS)
def plot_alpha_spread(ax, summary: dict) -> dict:
    """Each variant's own alpha (bars from 0) and the robust alpha (line), first designed axis.

    {{figure_parameters}}

    Returns
    -------
    dict
        ``names``, ``alpha`` (complete variants) and ``robust_alpha`` (None without a design).
    """
    rows = _complete(summary)
    names = [r["name"] for r in rows]
    alpha = np.array([r["alpha"] for r in rows], dtype=float)
    ax.bar(names, alpha, color=_colours(rows), gid="alpha")
    robust = summary["robust"].get("alpha") or {}
    axis = rows[0]["axis"] if rows else None
    line = robust.get(axis) if axis else None
    if line is not None:
        ax.axhline(line, color=_ROBUST, linestyle="--", label=f"robust alpha {number(line)}")
        _legend_beside(ax)
    top = np.nanmax(np.append(alpha, line if line is not None else np.nan)) if alpha.size else 1.0
    ax.set_ylim(0.0, 1.08 * top)  # bars start at 0: their heights compare
    ax.set_ylabel("alpha (own design)")
    ax.set_title(f"alpha per variant, axis {axis} (blue: training, orange: held out)")
    ax.tick_params(axis="x", rotation=45)
    return {"names": names, "alpha": alpha, "robust_alpha": line}


# Alike to plot_alpha_spread in layout only (the same inputs and a dict of what was drawn); it draws rho.
@shared_parameters(figure_parameters=_FIGURE_PARAMETERS)
def plot_rho_spread(ax, summary: dict) -> dict:
    """Each variant's own rho and the robust filter's rho (first filter of the first axis).

    The log axis spans whole decades around the values (:func:`decade_limits`).

    {{figure_parameters}}

    Returns
    -------
    dict
        ``names``, ``rho`` (complete variants, dimensionless) and ``robust_rho`` (None without a
        design).
    """
    rows = _complete(summary)
    names = [r["name"] for r in rows]
    rho = np.array([r["rho"] for r in rows], dtype=float)
    ax.scatter(names, rho, c=_colours(rows), zorder=3, gid="rho")
    filters = summary["robust"].get("filters") or {}
    axis = rows[0]["axis"] if rows else None
    robust_rho = filters[axis][0]["rho"] if axis in filters else None
    if robust_rho is not None:
        ax.axhline(robust_rho, color=_ROBUST, linestyle="--", label=f"robust rho {number(robust_rho)}")
        _legend_beside(ax)
    ax.set_yscale("log")
    ax.set_ylim(*decade_limits([*rho, robust_rho]))
    ax.set_ylabel("rho")
    ax.set_title("peak-filter width rho per variant")
    ax.tick_params(axis="x", rotation=45)
    return {"names": names, "rho": rho, "robust_rho": robust_rho}


@shared_parameters(ax=_AXES, summary=_SUMMARY)
def plot_margins(ax, summary: dict, key: str = "phase_margin_deg") -> dict:
    """A margin of each variant's loop with its own filter and with the robust filter.

    Parameters
    ----------
    {{ax}}
    {{summary}}
    key : str, optional
        The margin: ``"phase_margin_deg"`` (deg), ``"gain_margin_db"`` (dB) or
        ``"modulus_margin"``.

    Returns
    -------
    dict
        ``names`` (complete variants with margins), ``own`` and ``robust`` (NaN where the robust
        filter's margins are missing).
    """
    rows = [r for r in _complete(summary) if r["axes"].get(r["axis"], {}).get("margins")]
    names = [r["name"] for r in rows]
    own = np.array([r["axes"][r["axis"]]["margins"][key] for r in rows], dtype=float)
    robust = np.array([r["axes"][r["axis"]].get("margins_robust_filter", {}).get(key, np.nan) for r in rows],
                      dtype=float)
    x = np.arange(len(rows))
    ax.bar(x - 0.2, own, 0.4, label="own filter", color=_TRAINING)
    ax.bar(x + 0.2, robust, 0.4, label="robust filter", color=_ROBUST)
    ax.set_xticks(x, names, rotation=45)
    ax.set_ylabel(key.replace("_", " "))
    ax.set_title(f"{key.replace('_', ' ')} with the filter in the loop")
    _legend_beside(ax)
    return {"names": names, "own": own, "robust": robust}


@shared_parameters(figure_parameters=_FIGURE_PARAMETERS)
def plot_held_out(ax, summary: dict) -> dict:
    """Peak-to-peak error of each held-out variant's scan without and with the robust filter.

    Drawn in µm (µrad for a rotation axis).

    {{figure_parameters}}

    Returns
    -------
    dict
        ``names``, ``p2p_without`` and ``p2p_with`` of the complete held-out scans, in SI units
        (m or rad).
    """
    rows = [r for r in summary["robust"].get("held_out", []) if r["status"] == "complete"]
    names = [r["name"] for r in rows]
    without = np.array([r["p2p_without"] for r in rows], dtype=float)
    with_ = np.array([r["p2p_with"] for r in rows], dtype=float)
    x = np.arange(len(rows))
    ax.bar(x - 0.2, without * 1e6, 0.4, label="without filter", color="tab:gray")
    ax.bar(x + 0.2, with_ * 1e6, 0.4, label="robust filter", color=_ROBUST)
    ax.set_xticks(x, names)
    axis = rows[0]["axis"] if rows else "x"
    ax.set_ylabel(f"peak-to-peak error {axis} ({'µrad' if str(axis).startswith('theta') else 'µm'})")
    ax.set_title("held-out variants: nonlinear scan with the robust filter")
    _legend_beside(ax)
    return {"names": names, "p2p_without": without, "p2p_with": with_}


def _save(rep, draw, summary: dict, path: Path, caption: str) -> None:
    """Draw ``draw(ax, summary)`` as the study report's figures are drawn, save it, add it to ``rep``."""
    drawn = plots.draw_on_axes(lambda ax: draw(ax, summary))
    plots.save_png(drawn, path)
    rep.figure(path, caption, width_in=drawn.size_in[0], min_text_pt=drawn.smallest_text_pt(draw=False))


def _num(x, digits: int = 4, unit: str = "") -> str:
    """:func:`casapeak.report.numbers.number`, NaN as a missing value."""
    return NO_VALUE if x is None or (isinstance(x, float) and not np.isfinite(x)) else number(x, unit, digits)


def _unit(axis) -> str:
    """SI unit of an axis's error: rad for a rotation (``theta_*``), else m."""
    return "rad" if str(axis).startswith("theta") else "m"


@shared_parameters(summary=_SUMMARY)
def fleet_table_rows(summary: dict) -> list[list[str]]:
    """One row per variant: name, role, status, own alpha, robust alpha / own alpha, the alpha the
    robust filter certifies on the variant's own plant and |d|, own rho, gain and phase margins
    with the own and with the robust filter, p2p change by the own filter (measured on the FMU by
    the study's verification stage, else eq. 30), and the error of a failed variant.

    Parameters
    ----------
    {{summary}}

    Returns
    -------
    list of list of str
        The rows, in the columns of ``TABLE_HEADERS``, numbers written by
        :func:`casapeak.report.numbers.number` (:data:`~casapeak.report.numbers.NO_VALUE` for a
        missing one).
    """
    rows = []
    for r in summary["variants"]:
        m = r.get("margins") or {}
        mr = (r["axes"].get(r["axis"], {}) if r["status"] == "complete" else {}).get("margins_robust_filter") or {}
        price = (r["axes"].get(r["axis"], {}) if r["status"] == "complete" else {}).get("price_of_robustness")
        rows.append([r["name"], r["role"], r["status"], _num(r["alpha"]), _num(price, 3),
                     _num(mr.get("alpha_star")), _num(r["rho"]),
                     _num(m.get("gain_margin_db"), 3), _num(m.get("phase_margin_deg"), 3),
                     _num(mr.get("gain_margin_db"), 3), _num(mr.get("phase_margin_deg"), 3),
                     _num(r.get("change_percent"), 3), r.get("error") or ""])
    return rows


TABLE_HEADERS = ["variant", "role", "status", "own alpha", "robust/own alpha", "alpha* robust filter", "own rho",
                 "GM own [dB]", "PM own [deg]", "GM robust [dB]", "PM robust [deg]", "p2p change own [%]",
                 "error"]


@shared_parameters(summary=_SUMMARY)
def fleet_table_text(summary: dict) -> str:
    """The fleet table and the robust result as plain text (the CLI prints it).

    Parameters
    ----------
    {{summary}}
    """
    rows = [TABLE_HEADERS] + fleet_table_rows(summary)
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(TABLE_HEADERS) - 1)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r[:-1], widths)) + (f"  {r[-1]}" if r[-1] else "")
             for r in rows]
    rob = summary["robust"]
    lines.append("")
    if rob["status"] == "designed":
        for axis, alpha in rob["alpha"].items():
            f = "; ".join(f"f0={_num(p['freq_hz'], unit='Hz')} rho={_num(p['rho'])} eta={_num(p['eta'], 3)}"
                          for p in rob["filters"][axis])
            ag = rob["axes"][axis]["agreement"]
            lines.append(f"robust filter {axis}: alpha={_num(alpha, 6)} {f} (NLP {_num(ag.get('alpha_nlp'), 6)}, "
                         f"CCCP {_num(ag.get('alpha_cccp'), 6)}: {ag.get('explanation')})")
        for h in rob["held_out"]:
            if h["status"] == "complete":
                unit = _unit(h["axis"])
                lines.append(f"held out {h['name']}: {h['axis']} p2p {_num(h['p2p_without'], unit=unit)} -> "
                             f"{_num(h['p2p_with'], unit=unit)} ({_num(h['change_percent'], 3, '%')})")
            else:
                lines.append(f"held out {h['name']}: failed: {h.get('error')}")
    else:
        lines.append(f"robust design {rob['status']}: {rob.get('error')}")
    t = summary["timings_s"]
    lines.append(f"time: studies {_num(t['studies_s'], 3, 's')}, robust design {_num(t['robust_design_s'], 3, 's')}, "
                 f"held-out scans {_num(t['held_out_s'], 3, 's')} on {summary['cluster']['workers']} worker(s)")
    return "\n".join(lines)


@shared_parameters(summary=_SUMMARY)
def write_fleet_report(folder, summary: dict) -> Path:
    """Write ``fleet_report.html`` (figures embedded) into the fleet folder and return its path.

    Parameters
    ----------
    folder : str or Path
        The fleet results folder; the figures go to ``folder/fleet_figures``.
    {{summary}}
    """
    from casapeak.report import Report

    folder = Path(folder)
    figs = folder / "fleet_figures"
    rep = Report("Fleet peak-filter design")
    rob = summary["robust"]
    rep.paragraph(f"{len(summary['variants'])} variants: training {', '.join(summary['training'])}; held out "
                  f"{', '.join(summary['held_out']) or 'none'}. The robust filter satisfies (20)-(22) for every "
                  "training variant at once, against the envelope of their disturbance spectra; the held-out "
                  "variants' nonlinear scans are repeated with it in the loop.")
    rep.heading("Variants", 2)
    rep.table(TABLE_HEADERS, fleet_table_rows(summary))
    rep.heading("Robust design", 2)
    if rob["status"] == "designed":
        rows = []
        for axis, alpha in rob["alpha"].items():
            ag = rob["axes"][axis]["agreement"]
            for p in rob["filters"][axis]:
                rows.append([axis, _num(alpha, 6), _num(p["freq_hz"]), _num(p["rho"]), _num(p["eta"], 3),
                             _num(ag.get("alpha_nlp"), 6), _num(ag.get("alpha_cccp"), 6),
                             ag.get("explanation", "")])
        rep.table(["axis", "alpha", "f0 [Hz]", "rho", "eta", "alpha NLP", "alpha CCCP", "cross-check"], rows)
        rep.table(["held-out variant", "status", "p2p without", "p2p with robust filter", "change [%]"],
                  [[h["name"], h["status"], _num(h.get("p2p_without"), unit=_unit(h.get("axis"))),
                    _num(h.get("p2p_with"), unit=_unit(h.get("axis"))),
                    _num(h.get("change_percent"), 3)] for h in rob["held_out"]])
    else:
        rep.paragraph(f"Robust design {rob['status']}: {rob.get('error')}")
        if rob.get("culprits"):
            rep.paragraph(f"Variants that make it infeasible: {', '.join(rob['culprits'])}.")
    if _complete(summary):
        rep.heading("Spread over the fleet", 2)
        _save(rep, plot_alpha_spread, summary, figs / "alpha.png", "Own alpha per variant; dashed: robust alpha")
        _save(rep, plot_rho_spread, summary, figs / "rho.png", "Own rho per variant; dashed: robust rho")
        _save(rep, lambda ax, s: plot_margins(ax, s, "phase_margin_deg"), summary, figs / "phase_margin.png",
              "Phase margin with the own and with the robust filter")
        _save(rep, lambda ax, s: plot_margins(ax, s, "gain_margin_db"), summary, figs / "gain_margin.png",
              "Gain margin with the own and with the robust filter")
    if any(h["status"] == "complete" for h in rob.get("held_out", [])):
        _save(rep, plot_held_out, summary, figs / "held_out.png",
              "Held-out variants: peak-to-peak error without and with the robust filter")
    t = summary["timings_s"]
    rep.key_values({"workers": summary["cluster"]["workers"], "studies": _num(t["studies_s"], 3, "s"),
                    "robust design": _num(t["robust_design_s"], 3, "s"),
                    "held-out scans": _num(t["held_out_s"], 3, "s"),
                    "mean time per variant study": _num(t["variant_mean_s"], 3, "s")}, caption="Timings")
    return rep.write_html(folder / REPORT_FILE)
