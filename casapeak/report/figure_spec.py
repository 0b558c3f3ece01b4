"""What the report knows of one figure before drawing it (:class:`FigureSpec`): shared by the study
figures (:mod:`casapeak.report.study_figures`) and the controllers' figures
(:mod:`casapeak.report.controller_figures`), which the study figures list."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from casapeak.report import plots

__all__ = ["FigureSpec"]


@dataclass
class FigureSpec:
    """One figure of the report: its file name, caption, source stages and drawing function.

    Attributes
    ----------
    name : str
        File name without ``.png``, e.g. ``'nyquist_x'``; also the figure's key in the index.
    caption : str
        The caption, citing the paper's equations its panels show.
    stages : tuple of str
        The stages whose files it is drawn from (their sha256 enter the figure's key).
    draw : callable
        ``draw() -> Plotted``: draws the figure (:mod:`casapeak.report.plots`).
    """

    name: str
    caption: str
    stages: tuple[str, ...]
    draw: Callable[[], plots.Plotted]
