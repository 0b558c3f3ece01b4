"""Conditions (20) and (21) and the classical margins of the designed loops, on a dense grid.

The design imposes (20)-(22) at the design grid's points only (the paper's 1-500 Hz). A plant's
modes, the loop delay and a phase crossover can lie outside it (a phase crossover at 973 Hz shows
as "GM inf" on a 500 Hz grid), and a narrow filter can slip between grid points. After the
design, each designed axis's loop ``L_i = P_ii C_i F_i`` is evaluated from the plant's state
space (with the loop delay) on a log grid from a decade below the design grid's lowest frequency
(or below the plant's lowest mode, whichever is lower) to the sampled loop's Nyquist frequency,
and there

- (20): ``|L + sigma| >= r_m`` everywhere (the margin circle, eqs. 2-3);
- (21): ``|1 + L| >= lambda |L|`` in the Gershgorin band ``[f_c / 2, 2 f_c)`` (eqs. 9-11);
- the classical margins (:func:`casapeak.margins.loop_margins`), the upper and the lower gain
  margin named apart.

The conditions are the registry's stability conditions (:mod:`casapeak.design.conditions`), their
margins evaluated with ``G = L`` and ``Fn = Fd = 1``; (22) needs ``|d|``, known on the design grid only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from casapeak.frd import FRD

__all__ = ["DENSE_POINTS", "dense_check"]

#: Points of the dense log grid.
DENSE_POINTS = 20_000
#: At most this many frequencies where a condition breaks are returned (the worst).
MAX_BROKEN = 200


def dense_grid_hz(f_min_hz: float, sample_rate_hz: float, plant_A: np.ndarray | None = None) -> tuple[float, float]:
    """``(lowest, highest)`` frequency of the dense grid, Hz (module docstring).

    Parameters
    ----------
    f_min_hz : float
        The design grid's lowest frequency, Hz.
    sample_rate_hz : float
        The loop's sample rate, Hz (the grid ends at its Nyquist frequency).
    plant_A : ndarray, optional
        The plant's state matrix: its lowest nonzero mode sets the low end too.
    """
    lo = f_min_hz / 10.0
    if plant_A is not None and plant_A.size:
        modes = np.abs(np.linalg.eigvals(plant_A)) / (2 * np.pi)
        modes = modes[modes > 1e-9]
        if modes.size:
            lo = min(lo, float(modes.min()) / 10.0)
    return lo, sample_rate_hz / 2.0


def dense_check(plant_abcd: Mapping, controllers, filters: Mapping[str, Sequence], axes_designed: Sequence[str],
                sigma: float, r_m: float, band_factors: tuple[float, float], crossover_hz: Mapping[str, float],
                f_range_hz: tuple[float, float], delay_s: float, n: int = DENSE_POINTS, conditions=None) -> dict:
    """(20), (21) and the margins of each designed axis on the dense grid (module docstring).

    Parameters
    ----------
    plant_abcd : dict with A, B, C, D
        Linear plant; its first n inputs and outputs are the axes, in ``controllers.axis_order``.
    controllers : ControllerSet
        The fixed controllers.
    filters : {axis: [PeakFilter, ...]}
        The designed filters.
    axes_designed : sequence of str
        The axes to check.
    sigma, r_m : float
        The margin circle (eqs. 2-3).
    band_factors : (float, float)
        The Gershgorin band ``[lo f_c, hi f_c)`` (``design.gershgorin_band``).
    crossover_hz : {axis: float}
        ``f_c`` of each axis's loop without filter (the band's centre, as in the design).
    f_range_hz : (float, float)
        The dense grid's ends, Hz (:func:`dense_grid_hz`).
    delay_s : float
        The loop delay, s.
    n : int
        Grid points.
    conditions : sequence of Condition, optional
        The registry whose stability conditions are checked (default
        :data:`casapeak.design.conditions.CONDITIONS`: (20) and (21)).

    Returns
    -------
    dict
        ``{"f_min_hz", "f_max_hz", "n", "holds", "axes": {AXIS: {"circle": {"margin", "at_hz"},
        "gershgorin": {"margin", "at_hz"}, "holds", "broken_hz", "margins": Margins.as_dict() without
        arrays}}}`` (one entry per stability condition, by name; ``None`` where it has no point),
        each margin ``1 - lhs / rhs`` (>= 0: holds); ``broken_hz`` the dense grid's
        frequencies where (20) or (21) breaks, worst first (at most :data:`MAX_BROKEN`).
    """
    from casapeak.design.conditions import LoopData, margins, stability_conditions
    from casapeak.evaluate import filter_parts
    from casapeak.margins import interaction_index, loop_margins

    conds = stability_conditions(conditions)

    axes = list(controllers.axis_order)
    w = 2 * np.pi * np.logspace(np.log10(f_range_hz[0]), np.log10(f_range_hz[1]), int(n))
    k = len(axes)
    A, B, C, D = (np.asarray(plant_abcd[x], dtype=float) for x in ("A", "B", "C", "D"))
    P = FRD.from_state_space(A, B[:, :k], C[:k], D[:k, :k], w, input_delay_s=delay_s).response
    Cd = np.asarray(controllers.frequency_responses(w))
    Fn, Fd = filter_parts(filters, axes, w)
    lam = interaction_index(P)
    out = {"f_min_hz": float(f_range_hz[0]), "f_max_hz": float(f_range_hz[1]), "n": int(n), "axes": {}}
    for a in axes_designed:
        i = axes.index(a)
        L = P[i, i] * Cd[i] * Fn[i] / Fd[i]
        ok = np.isfinite(L)        # a filter pole (eta = 0) exactly on a grid point
        f = w / (2 * np.pi)
        band = (f >= band_factors[0] * crossover_hz[a]) & (f < band_factors[1] * crossover_hz[a])
        # the loop with its filters as G, Fn = Fd = 1; lambda carries the band mask as in the design
        data = LoopData(omega=w[ok], G=L[ok], lam=np.where(band, lam, 0.0)[ok], d=None, sigma=sigma, r_m=r_m)
        one = np.ones(int(ok.sum()), dtype=complex)
        cond_m = margins(data, one, one, 0.0, conds)
        m = loop_margins(L[ok], w[ok]).as_dict()
        row = {}
        for c in conds:
            mc, fin = cond_m[c.name], np.isfinite(cond_m[c.name])
            j = int(np.flatnonzero(fin)[np.argmin(mc[fin])]) if fin.any() else None
            row[c.name] = ({"margin": float(mc[j]), "at_hz": float(f[ok][j])} if j is not None
                           else {"margin": None, "at_hz": None})
        row["margins"] = {key: v for key, v in m.items() if not isinstance(v, list)}
        row["holds"] = bool(all(row[c.name]["margin"] is None or row[c.name]["margin"] >= 0 for c in conds))
        # where any condition breaks: the frequencies a design grid would have to hold (worst first)
        bad = np.concatenate([f[ok][cond_m[c.name] < 0] for c in conds])
        worst = np.concatenate([cond_m[c.name][cond_m[c.name] < 0] for c in conds])
        row["broken_hz"] = bad[np.argsort(worst)][:MAX_BROKEN].tolist()
        out["axes"][a] = row
    out["holds"] = all(r["holds"] for r in out["axes"].values())
    return out
