"""Figures and comparison reports of a peak-filter design.

:mod:`casapeak.report.plots` draws the paper's figures (Nyquist with margin circle and Gershgorin
bands, sensitivity against weight, error in time and frequency) and the solver diagnostics;
:mod:`casapeak.report.document` assembles them with tables into a Markdown or self-contained
HTML report.
"""

from casapeak.report.document import PAPER_FIGURES, PAPER_TABLE1, Report, comparison_report
from casapeak.report.plots import (
    alpha_profile,
    bode_matrix,
    cccp_history,
    error_spectrum,
    error_time,
    margin_map,
    nyquist_margins,
    sensitivity_vs_weight,
    si_scale,
)

__all__ = [
    "PAPER_FIGURES",
    "PAPER_TABLE1",
    "Report",
    "comparison_report",
    "alpha_profile",
    "bode_matrix",
    "cccp_history",
    "error_spectrum",
    "error_time",
    "margin_map",
    "nyquist_margins",
    "sensitivity_vs_weight",
    "si_scale",
]
