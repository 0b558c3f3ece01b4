"""Drawing a report's figures on several cores: forked children that each draw and save figure k.

A figure is specified by a closure over the run's arrays, which cannot be pickled; a child forked
from the process that holds the closures inherits them, so a child is told only an index. It
draws that figure, writes its PNG (atomically, as a serial save does) and sends back what the
figure index records (the drawn size and the smallest text) or the error it met, with its
traceback. Children ignore Ctrl-C and end on SIGTERM, so an interrupt is the parent's alone: it
stops waiting, and each child ends after the figure it is drawing.

Forking is used only where it is safe (:func:`fork_is_safe`): on Linux, from the main thread,
with no other thread but daemons that hold nothing the drawing needs. Anywhere else, and for a single figure or worker, the figures are drawn one after the other in
the calling process, by the same function.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from casapeak.exceptions import ConfigError
from casapeak.report import plots

__all__ = ["FigureJob", "FigureResult", "draw_and_save", "draw_all", "fork_is_safe", "default_workers",
           "WORKERS_ENV"]

log = logging.getLogger(__name__)

#: Environment variable with the number of processes that draw a report's figures (default: one per core).
WORKERS_ENV = "CASAPEAK_REPORT_WORKERS"


@dataclass
class FigureJob:
    """One figure to draw.

    Attributes
    ----------
    name : str
        The figure's name (its PNG's stem), used in messages.
    draw : callable
        ``draw() -> Plotted``, builds the figure.
    path : Path
        The PNG to write.
    dpi : float
        Resolution of the PNG, pixels per inch.
    """

    name: str
    draw: Callable[[], plots.Plotted]
    path: Path
    dpi: float


@dataclass
class FigureResult:
    """What drawing a figure gave.

    Attributes
    ----------
    name : str
        The figure's name.
    width_in, height_in : float
        Its drawn size, inches (NaN if it failed).
    min_text_pt : float
        Its smallest text, points (NaN if it failed).
    error : Exception or None
        The error met while drawing or saving it.
    traceback : str
        That error's traceback, as text ('' without error).
    cpu_s : float
        CPU time drawing and saving took, s.
    pid : int
        The process that drew it.
    """

    name: str
    width_in: float = float("nan")
    height_in: float = float("nan")
    min_text_pt: float = float("nan")
    error: Exception | None = None
    traceback: str = ""
    cpu_s: float = float("nan")
    pid: int = 0


def draw_and_save(job: FigureJob) -> FigureResult:
    """Draw ``job``'s figure and write its PNG; an error is returned in the result, not raised.

    Parameters
    ----------
    job : FigureJob
        The figure to draw and where to write it.
    """
    start = time.process_time()
    try:
        drawn = job.draw()
        plots.save_png(drawn, job.path, job.dpi)
        w, h = drawn.size_in
        result = FigureResult(job.name, w, h, drawn.smallest_text_pt(draw=False))
    except Exception as err:  # noqa: BLE001 - reported by the caller with the figure's name
        result = FigureResult(job.name, error=err, traceback=traceback.format_exc())
    result.cpu_s, result.pid = time.process_time() - start, os.getpid()
    return result


def fork_is_safe() -> bool:
    """True where a fork-based pool may be used: Linux, from the main thread, and every other thread
    a daemon (before CPython 3.12; from 3.12 on, none at all).

    A fork copies only the calling thread; a lock another thread holds at that moment stays held in
    the child. The children only draw and write files: they take no lock of the program's daemon
    threads (pipe drains, progress monitors, which wait in ``read`` or on their own events), and
    the locks they do take (the import lock, logging's) are re-created after a fork by CPython
    and by ``logging``. CPython 3.12 deprecates forking a process with threads (with a warning), so
    there any other thread means drawing serially.
    """
    if not (sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()):
        return False
    if threading.current_thread() is not threading.main_thread():
        return False
    others = [t for t in threading.enumerate() if t is not threading.current_thread()]
    return not others or (sys.version_info < (3, 12) and all(t.daemon for t in others))


def default_workers() -> int:
    """How many children draw figures when the caller does not say.

    ``CASAPEAK_REPORT_WORKERS`` if set (1: one figure after the other, in this process). Else the
    cores this process may run on, unless the machine is busy: when the 1-minute load average,
    less this process's own 1, leaves less than one core idle, the figures are drawn in this
    process (measured on the shared 2-core machine, the paper study's 9 figures: at a load of 2
    to 3 two children took 10-20 % longer than one process, as they only compete with the other
    work and pay for the fork's copied pages; at a load of 1.4 they took 40 % less).

    Raises
    ------
    ConfigError
        When ``CASAPEAK_REPORT_WORKERS`` is not a whole number of at least 1.
    """
    given = os.environ.get(WORKERS_ENV, "").strip()
    if given:
        try:
            n = int(given)
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(f"{WORKERS_ENV} must be a whole number of at least 1 (1: draw the report's figures "
                              f"one after the other); got {given!r}")
        return n
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    try:
        others = os.getloadavg()[0] - 1.0
    except OSError:  # no load average on this platform
        others = 0.0
    return cores if cores - others >= 1.0 else 1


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
    _collect_figure()  # the collector is paused in the child too (forked from a paused parent)
    if result.error is not None:
        try:
            pickle.dumps(result.error)
        except Exception:  # noqa: BLE001 - an exception that cannot travel back is sent as text
            result.error = RuntimeError(f"{type(result.error).__name__}: {result.error}")
    return k, result


def draw_all(jobs: Sequence[FigureJob], workers: int | None = None) -> list[FigureResult]:
    """Draw and save every job, on up to ``workers`` forked children.

    Parameters
    ----------
    jobs : sequence of FigureJob
        The figures, costliest first (they are handed out in this order).
    workers : int, optional
        Largest number of children; None: :func:`default_workers`.

    Returns
    -------
    list of FigureResult
        One per job, in the order of ``jobs``; errors are in the results (a figure that fails, or
        whose child dies, does not stop the others).

    Serial in this process when forking is not safe (:func:`fork_is_safe`), or for fewer than two
    jobs or workers.
    """
    jobs = list(jobs)
    n = min(default_workers() if workers is None else int(workers), len(jobs))
    with _collector_paused():
        if n < 2 or not fork_is_safe():
            results = []
            for job in jobs:
                results.append(draw_and_save(job))
                _collect_figure()
            return results
        return _draw_forked(jobs, n)


@contextlib.contextmanager
def _collector_paused():
    """The cyclic garbage collector paused meanwhile, and the objects that exist now left out of it.

    Drawing allocates enough to trigger many collections, and each full one would walk every object
    of the process (the whole study's heap) for the figures' own cycles; in a forked child that walk
    also writes to every inherited page, which the kernel then copies. Instead the garbage of each
    figure is collected once it is saved (:func:`_collect_figure`), a pass over the objects made
    since. Frozen objects are left alone when someone else froze them (their ``gc.unfreeze``
    stays theirs), and a collector that was off stays off.
    """
    freeze = gc.get_freeze_count() == 0
    was_enabled = gc.isenabled()
    if freeze:
        gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        if freeze:
            gc.unfreeze()


def _collect_figure() -> None:
    """Free a drawn figure's reference cycles (its canvas holds the rendered pixels)."""
    gc.collect()


def _draw_forked(jobs: list[FigureJob], n: int) -> list[FigureResult]:
    log.debug("drawing %d figures on %d forked workers", len(jobs), n)
    _JOBS[:] = jobs
    results: list[FigureResult] = []
    pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork"), initializer=_child_start)
    try:
        # submitted in the given order: the costliest figure (the plant's Bode matrix) first
        futures = [pool.submit(_child_draw, k) for k in range(len(jobs))]
        for k, future in enumerate(futures):
            try:
                results.append(future.result()[1])
            except BrokenProcessPool as err:
                results.append(FigureResult(jobs[k].name, error=RuntimeError(
                    f"not drawn: a drawing process ended unexpectedly ({err})")))
    except BaseException:
        # an interrupt: the figures not started are dropped, those being drawn end on their own
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        _JOBS.clear()
    for pid in sorted({r.pid for r in results}):
        mine = [r for r in results if r.pid == pid]
        log.debug("worker %d drew %s in %.2f s of CPU", pid, ", ".join(r.name for r in mine),
                  sum(r.cpu_s for r in mine))
    return results
