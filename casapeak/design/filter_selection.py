"""How many peak filters, and where: chosen from the error spectrum and judged by the scan window.

The paper designs one filter at the error spectrum's largest line and leaves the number of
filters open (section 5). ``design.filters = "auto"`` answers it per designed axis:

1. **Candidate lines** (:func:`candidate_lines`): the bins of the axis's error spectrum that stand
   more than ``floor_db`` above the spectrum's local floor (a running median over
   :data:`FLOOR_BINS` bins) and are local maxima, plus the harmonics ``k f_e`` of the expected
   frequency (the cogging's ``v / pitch``) that stand above the floor; each refined to sub-bin
   frequency by a parabola through the log-magnitudes (:func:`casapeak.spectrum.peak_frequency_hz`),
   largest first.
2. **Forward selection** (:func:`select_filters`): filters are added one at a time in that order;
   each set is designed in full (both solvers, the cross-check, the window judgement of
   :mod:`casapeak.design.window_choice`), and a line is kept only when it lowers the predicted
   peak-to-peak of the window by more than ``threshold`` (a fraction of the error without filters)
   while (20)-(22) hold and the window condition holds (the set is offered). Every trial is a row
   of the selection table, the chosen set marked.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from casapeak.exceptions import InfeasibleError, SolverError, SpecificationError

__all__ = ["FLOOR_BINS", "candidate_lines", "select_filters"]

#: Width of the running median that estimates the spectrum's floor, bins.
FLOOR_BINS = 31


def candidate_lines(e_spec, axis: str, band_hz: tuple[float, float], expected_hz: float | None = None,
                    floor_db: float = 20.0, max_lines: int = 6) -> list[dict]:
    """The lines of one axis's error spectrum a peak filter could be put on (module docstring).

    Parameters
    ----------
    e_spec : casapeak.spectrum.Spectrum
        The scan's error spectrum.
    axis : str
        The axis.
    band_hz : (float, float)
        Frequencies searched, Hz.
    expected_hz : float, optional
        The disturbance's expected frequency (its harmonics are candidates too).
    floor_db : float
        How far above the local floor a line must stand, dB.
    max_lines : int
        At most this many lines, the largest.

    Returns
    -------
    list of dict
        ``{"freq_hz", "amplitude", "above_floor_db", "source": "peak" | "harmonic k"}``, largest first.
    """
    from scipy.ndimage import median_filter

    from casapeak.spectrum import peak_frequency_hz

    if max_lines < 1:
        raise SpecificationError(f"max_lines must be >= 1; got {max_lines!r}")
    i = e_spec.axis_index(axis)
    f = e_spec.freq_hz
    mag = np.abs(e_spec.value[i])
    df = float(f[1] - f[0])
    floor = np.maximum(median_filter(mag, size=FLOOR_BINS, mode="nearest"), 1e-300)
    above = 20 * np.log10(np.maximum(mag, 1e-300) / floor)
    inside = (f >= band_hz[0]) & (f <= band_hz[1])
    k = np.arange(1, f.size - 1)
    local_max = np.zeros(f.size, dtype=bool)
    local_max[k] = (mag[k] >= mag[k - 1]) & (mag[k] >= mag[k + 1])
    picks = {int(j): "peak" for j in np.nonzero(inside & local_max & (above > floor_db))[0]}
    if expected_hz and expected_hz > 0:
        for h in range(1, int(band_hz[1] / expected_hz) + 1):
            j = int(np.argmin(np.abs(f - h * expected_hz)))
            lo, hi = max(j - 1, 0), min(j + 2, f.size)
            j = lo + int(np.argmax(mag[lo:hi]))          # the bin of that harmonic's line
            if inside[j] and above[j] > floor_db:
                picks.setdefault(j, f"harmonic {h}")
    lines = []
    for j in sorted(picks, key=lambda j: -mag[j]):
        if any(abs(f[j] - x["freq_hz"]) < 1.5 * df for x in lines):
            continue
        fr = peak_frequency_hz(e_spec, axis, band=(f[j] - 1.01 * df, f[j] + 1.01 * df))
        lines.append({"freq_hz": float(fr), "amplitude": float(mag[j]), "above_floor_db": float(above[j]),
                      "source": picks[j]})
        if len(lines) == max_lines:
            break
    return lines


def select_filters(candidates: Sequence[float], design_set: Callable[[list[float]], tuple], threshold: float = 0.02,
                   max_filters: int = 4) -> tuple[list[float], object, list[dict]]:
    """Forward selection of the filter frequencies (module docstring).

    Parameters
    ----------
    candidates : sequence of float
        Candidate frequencies, Hz, in the order they are tried (largest line first).
    design_set : callable(list of float) -> (result, window record)
        Designs one axis with filters at those frequencies; the window record is
        :func:`casapeak.design.window_choice.choose_in_window`'s (``ratio``, ``offered``), the result
        anything the caller keeps (its ``chosen["alpha"]`` is reported).
    threshold : float
        Least fall of the predicted window peak-to-peak a kept line must bring, a fraction of the
        peak-to-peak without filters.
    max_filters : int
        At most this many filters.

    Returns
    -------
    (frequencies, result, rows)
        The chosen frequencies and their design result (None when no set was kept), and one row per
        trial: ``{"filters_hz", "alpha", "predicted_ratio", "params", "offered", "kept", "why", "chosen"}``
        (``params`` the trial's chosen filters, as :class:`casapeak.design.solution.DesignSolution` gives them).
    """
    if max_filters < 1:
        raise SpecificationError(f"design.max_filters must be >= 1; got {max_filters!r}")
    chosen: list[float] = []
    best, best_ratio = None, 1.0
    rows = []
    for f in candidates:
        if len(chosen) >= max_filters:
            break
        trial = chosen + [float(f)]
        try:
            result, window = design_set(trial)
        except (InfeasibleError, SolverError, SpecificationError) as err:
            rows.append({"filters_hz": trial, "alpha": None, "predicted_ratio": None, "offered": False, "kept": False,
                         "why": f"{type(err).__name__}: {err}"})
            continue
        ratio = float(window["ratio"])
        gain = best_ratio - ratio
        kept = bool(window["offered"]) and gain > threshold
        why = (f"lowers the predicted window peak-to-peak by {100 * gain:.3g} points" if kept else
               "the set is not offered: " + window.get("reason", "") if not window["offered"] else
               f"lowers the predicted window peak-to-peak by {100 * gain:.3g} points, not more than "
               f"{100 * threshold:.3g}")
        rows.append({"filters_hz": trial, "alpha": float(result.chosen["alpha"]), "predicted_ratio": ratio,
                     "params": result.chosen["params"], "offered": bool(window["offered"]), "kept": kept,
                     "why": why})
        if kept:
            chosen, best, best_ratio = trial, result, ratio
    for r in rows:
        r["chosen"] = r["filters_hz"] == chosen
    return chosen, best, rows
