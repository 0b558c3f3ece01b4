"""Figures and comparison reports of a peak-filter design.

:mod:`casapeak.report.plots` draws the paper's figures (Nyquist with margin circle and Gershgorin
bands, sensitivity against weight, error in time and frequency, the filter's Bode) and the solver
diagnostics, each returning the figure and the data it plots (:class:`Plotted`; :func:`save_png`
writes it); :mod:`casapeak.report.document` assembles them with tables into a Markdown or
self-contained HTML report; :mod:`casapeak.report.study_report` writes the report of a results
folder; :func:`number` is the one number formatter of every table and caption.
"""

from casapeak.report.document import PAPER_FIGURES, PAPER_TABLE1, Report
from casapeak.report.numbers import number
from casapeak.report.plots import (
    Plotted,
    alpha_profile,
    bode_matrix,
    cccp_history,
    error_spectrum,
    error_time,
    filter_bode,
    margin_map,
    nyquist_margins,
    save_png,
    sensitivity_vs_weight,
    si_scale,
)

__all__ = [
    "PAPER_FIGURES",
    "PAPER_TABLE1",
    "Report",
    "alpha_profile",
    "bode_matrix",
    "cccp_history",
    "error_spectrum",
    "error_time",
    "filter_bode",
    "margin_map",
    "nyquist_margins",
    "number",
    "Plotted",
    "save_png",
    "sensitivity_vs_weight",
    "si_scale",
]
