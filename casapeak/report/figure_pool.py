"""Drawing a report's figures on several cores: forked children that each draw and save figure k.

A figure is specified by a closure over the run's arrays, which cannot be pickled; a child forked
from the process that holds the closures inherits them, so a child is told only an index. It
draws that figure, writes its PNG (atomically, as a serial save does) and sends back what the
figure index records (the drawn size and the smallest text) or the error it met, with its
traceback. Children ignore Ctrl-C and end on SIGTERM, so an interrupt is the parent's alone: it
stops waiting, and each child ends after the figure it is drawing.

Forking is used only where it is safe: on Linux, from a process with no other thread (a fork
copies only the calling thread, and a lock held by another would stay locked in the child).
Anywhere else, and for a single figure or worker, the figures are drawn one after the other in
the calling process, by the same function.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from casapeak.report import plots

__all__ = ["FigureJob", "FigureResult", "draw_and_save", "draw_all", "fork_is_safe", "default_workers"]

log = logging.getLogger(__name__)


@dataclass
class FigureJob:
    """One figure to draw: its name, the function that draws it, the PNG to write and the resolution."""

    name: str
    draw: Callable[[], plots.Plotted]
    path: Path
    dpi: float


@dataclass
class FigureResult:
    """What drawing a figure gave: its size (inches) and smallest text (points), or the error met."""

    name: str
    width_in: float = float("nan")
    height_in: float = float("nan")
    min_text_pt: float = float("nan")
    error: Exception | None = None
    traceback: str = ""


def draw_and_save(job: FigureJob) -> FigureResult:
    """Draw ``job``'s figure and write its PNG; an error is returned in the result, not raised."""
    try:
        drawn = job.draw()
        plots.save_png(drawn, job.path, job.dpi)
        w, h = drawn.size_in
        return FigureResult(job.name, w, h, drawn.smallest_text_pt(draw=False))
    except Exception as err:  # noqa: BLE001 - reported by the caller with the figure's name
        return FigureResult(job.name, error=err, traceback=traceback.format_exc())


def fork_is_safe() -> bool:
    """True where a fork-based pool may be used: Linux, and no thread but the calling one."""
    return (sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
            and threading.active_count() == 1)


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


# The jobs of the running pool: set before the children are forked, so that each inherits them.
_JOBS: list[FigureJob] = []


def _child_start() -> None:
    """In a child: Ctrl-C (sent to the whole process group) is the parent's to handle, and SIGTERM
    ends the child without running a handler inherited from the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _child_draw(k: int) -> tuple[int, FigureResult]:
    """In a child: draw and save figure ``k`` of :data:`_JOBS`; its error as one that can be pickled."""
    result = draw_and_save(_JOBS[k])
    if result.error is not None:
        try:
            pickle.dumps(result.error)
        except Exception:  # noqa: BLE001 - an exception that cannot travel back is sent as text
            result.error = RuntimeError(f"{type(result.error).__name__}: {result.error}")
    return k, result


def draw_all(jobs: Sequence[FigureJob], workers: int | None = None) -> list[FigureResult]:
    """Draw and save every job, on up to ``workers`` forked children (None: one per core).

    Returns one result per job, in the order of ``jobs``; errors are in the results (a figure
    that fails, or whose child dies, does not stop the others). Serial in this process when
    forking is not safe (:func:`fork_is_safe`), or for fewer than two jobs or workers.
    """
    jobs = list(jobs)
    n = min(default_workers() if workers is None else int(workers), len(jobs))
    if n < 2 or not fork_is_safe():
        return [draw_and_save(job) for job in jobs]
    log.debug("drawing %d figures on %d forked workers", len(jobs), n)
    _JOBS[:] = jobs
    results: list[FigureResult] = []
    try:
        with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork"),
                                 initializer=_child_start) as pool:
            # submitted in the given order: the costliest figure (the plant's Bode matrix) first
            futures = [pool.submit(_child_draw, k) for k in range(len(jobs))]
            for k, future in enumerate(futures):
                try:
                    results.append(future.result()[1])
                except BrokenProcessPool as err:
                    results.append(FigureResult(jobs[k].name, error=RuntimeError(
                        f"the process drawing figure {jobs[k].name} ended before it was drawn ({err})")))
    finally:
        _JOBS.clear()
    return results
