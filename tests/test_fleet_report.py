"""The fleet report's figures and tables, drawn from a fleet summary written by a real run.

``tests/data/fleet_summary.json`` is the ``fleet.json`` of a run of four variants of the shipped
stage (tests/test_fleet.py's ``light``, ``heavy`` and held-out ``spare``, and ``mid`` at 25 kg) at
the reduced study sizes of tests/test_fleet.py, its folders made relative. References: the
summary's own numbers; a log axis's decades are the powers of ten between its limits.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from casapeak.fleet.report import (decade_limits, fleet_table_text, plot_alpha_spread, plot_held_out, plot_margins,
                                   plot_rho_spread, write_fleet_report)
from casapeak.report import plots

SUMMARY = Path(__file__).parent / "data" / "fleet_summary.json"


@pytest.fixture()
def summary():
    return json.loads(SUMMARY.read_text())


def _drawn(draw, summary):
    drawn = plots.draw_on_axes(lambda ax: draw(ax, summary))
    canvas = FigureCanvasAgg(drawn.figure)
    canvas.draw()
    return drawn, canvas.get_renderer()


def test_decade_limits_known_answers():
    assert decade_limits([1.0]) == (0.1, 10.0)
    assert decade_limits([0.99999999997, 1.0]) == (0.1, 10.0)   # rounding apart: the same view as 1
    assert decade_limits([2e-3, 0.5]) == (1e-3, 1.0)    # 0.3 decades of room each side
    assert decade_limits([1.2e-3, 0.9]) == (1e-4, 10.0)  # less than a quarter decade: one more
    assert decade_limits([None, float("nan"), -1.0]) == (0.1, 10.0)


def test_rho_figure_does_not_zoom_into_rounding(summary):
    summary["variants"][1]["rho"] = 0.99999999997  # a rho that differs from 1 by float noise only
    drawn, _ = _drawn(plot_rho_spread, summary)
    ax = drawn.figure.axes[0]
    lo, hi = ax.get_ylim()
    assert (lo, hi) == (0.1, 10.0)
    shown = [t.get_text() for x, t in zip(ax.yaxis.get_majorticklocs(), ax.yaxis.get_ticklabels()) if lo <= x <= hi]
    assert shown == ["0.1", "1", "10"]  # distinct labels: no axis whose every tick reads the same


@pytest.mark.parametrize("draw", [plot_alpha_spread, plot_rho_spread, plot_held_out,
                                  lambda ax, s: plot_margins(ax, s, "phase_margin_deg")])
def test_legends_cover_no_bar_or_point_and_bars_are_whole(summary, draw):
    drawn, renderer = _drawn(draw, summary)
    ax = drawn.figure.axes[0]
    legend = ax.get_legend().get_window_extent(renderer)
    box = ax.get_window_extent(renderer)
    assert legend.x0 >= box.x1  # beside the axes, not over them
    for patch in ax.patches:  # bars: whole, from their base to their top, inside the axes
        b = patch.get_window_extent(renderer)
        assert box.y0 - 0.5 <= b.y0 and b.y1 <= box.y1 + 0.5, (patch.get_height(), ax.get_ylim())
    if draw is plot_alpha_spread:
        assert ax.get_ylim()[0] == 0.0 and np.isclose(max(p.get_height() for p in ax.patches),
                                                      max(v["alpha"] for v in summary["variants"]))


def test_tables_and_timings_are_rounded(summary, tmp_path):
    t = summary["timings_s"]
    assert t["studies_s"] == pytest.approx(36.278720197999974)  # the summary's own, unrounded
    text = fleet_table_text(summary)
    assert "time: studies 36.3 s, robust design 7.78 s, held-out scans 6.43 s" in text
    assert "held out spare: x p2p 13.44 µm -> 3.521 µm (-73.8 %)" in text
    html = write_fleet_report(tmp_path, summary).read_text()
    assert "36.3 s" in html and "17.7 s" in html
    # no number in the page carries more than 6 significant digits (as 11.9066 or 1.96712 would pass,
    # 36.278720197999974 would not)
    body = re.sub(r"<img[^>]*>", "", html)
    assert not re.findall(r"\d\.\d{7,}", body)


def test_report_of_a_fleet_without_a_design(summary, tmp_path):
    broken = copy.deepcopy(summary)
    broken["robust"] = {"status": "infeasible", "error": "no alpha > 0 meets (20)-(22) on every plant",
                        "culprits": ["heavy"], "held_out": []}
    html = write_fleet_report(tmp_path, broken).read_text()
    assert "infeasible" in html and "heavy" in html
