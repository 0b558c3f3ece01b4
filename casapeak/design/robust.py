"""The multi-plant design problem: one peak filter per designed axis for several plants at once.

:class:`casapeak.design.DesignProblem` takes several plants: every constraint row of (24), (26)
and (28) is written once per plant, each with its own ``G = P_ii C_i`` and Gershgorin index
``lambda``, so the filter satisfies (20)-(22) on every plant at once. ``|d_i|`` of (22) is one per
axis: :func:`disturbance_envelope` takes ``max_v |d_i,v|(w)`` over the plants' own error spectra
(eq. 15 each). With the envelope each plant's own problem (its own ``|d|``, the same filter
frequency) contains the common one, so the common alpha is at most each plant's own: their ratio
is the price of robustness (:func:`price_of_robustness`).

Shared by a study with ``[robust] plants`` (:mod:`casapeak.study.robust`) and a fleet
(:mod:`casapeak.fleet.robust`); the plants' design inputs are plain dicts (``plant``,
``controllers``, ``d_abs``, ``peak_frequency_hz``, ``fmu_sha256``), whoever measured them.
"""

from __future__ import annotations

import numpy as np

from casapeak.exceptions import InfeasibleError, RobustInfeasibleError
from casapeak.frd import FRD

__all__ = ["design_settings", "solver_names", "axis_filters", "disturbance_envelope", "named_plant", "robust_problem",
           "diagnose_infeasible", "price_of_robustness"]


def design_settings(config):
    """:class:`casapeak.design.DesignSettings` from a study config's ``[design]``
    (:meth:`casapeak.config.StudyConfig.design_settings`).

    Parameters
    ----------
    config : StudyConfig
        A validated study configuration.
    """
    return config.design_settings()


def axis_filters(config, freq_hz: float, f_max_hz: float):
    """The axis's filter specifications (harmonics, bounds, start values) at ``freq_hz`` (Hz)
    (:meth:`casapeak.config.StudyConfig.filter_specs`).

    Parameters
    ----------
    config : StudyConfig
        A validated study configuration.
    freq_hz : float
        The fundamental, Hz.
    f_max_hz : float
        The design grid's highest frequency, Hz.
    """
    return config.filter_specs(freq_hz, f_max_hz)


def disturbance_envelope(inputs: dict[str, dict], axes) -> dict[str, np.ndarray]:
    """``max_v |d_i,v|`` per axis over the plants' design inputs, on their common grid.

    Parameters
    ----------
    inputs : dict of str to dict
        Each plant's design inputs (:func:`casapeak.study.robust.study_design_inputs`); their ``d_abs`` ``{axis:
        (n_freq,)}`` is used.
    axes : iterable of str
        The designed axes.

    Returns
    -------
    dict of str to ndarray
        Per axis, the largest ``|d|`` over the plants at each frequency (the axis's units).
    """
    return {a: np.max(np.vstack([inp["d_abs"][a] for inp in inputs.values()]), axis=0) for a in axes}


def named_plant(P: FRD, name: str) -> FRD:
    """``P`` with ``name`` as its variant name (the design's rows and messages name it).

    Parameters
    ----------
    P : FRD
        A plant FRD.
    name : str
        Its variant (plant) name, stored as ``metadata["variant"]``.
    """
    return FRD(P.omega, P.response, P.inputs, P.outputs, {**(P.metadata or {}), "variant": name})


def _peak_frequencies(inputs: dict[str, dict], axes, peak) -> dict[str, float]:
    if peak != "auto":
        return {a: float(peak) for a in axes}
    return {a: float(np.median([inp["peak_frequency_hz"][a] for inp in inputs.values()])) for a in axes}


def robust_problem(inputs: dict[str, dict], config: dict, peak_frequency_hz="auto", d_abs=None,
                   metadata: dict | None = None):
    """The design problem on every plant of ``inputs`` at once.

    Parameters
    ----------
    inputs : dict name -> design inputs
        ``plant`` (FRD the design uses), ``controllers`` (FRD on its grid), ``d_abs`` ``{axis:
        (n_freq,)}``, ``peak_frequency_hz`` ``{axis: Hz}``, ``fmu_sha256`` of each plant (same
        grid, same axes): :func:`casapeak.study.robust.study_design_inputs` or :func:`casapeak.fleet.tasks.design_inputs`.
    config : dict
        The base study config (design settings, axes, harmonics).
    peak_frequency_hz : 'auto' or float
        Filter frequency, Hz: 'auto' takes the median of the plants' error-spectrum peaks.
    d_abs : dict axis -> ndarray, optional
        Disturbance magnitude; default :func:`disturbance_envelope` of ``inputs``.
    metadata : dict, optional
        Added to the problem's metadata (which names the plants and their FMU hashes).

    Returns
    -------
    (DesignProblem, dict axis -> float)
        The problem and each axis's filter frequency, Hz.
    """
    from casapeak.design import DesignProblem

    axes = list(config.design.axes)
    names = list(inputs)
    plants = [named_plant(inputs[n]["plant"], n) for n in names]
    f_max_hz = float(plants[0].freq_hz[-1])
    f0 = _peak_frequencies(inputs, axes, peak_frequency_hz)
    filters = {a: axis_filters(config, f0[a], f_max_hz) for a in axes}
    d = d_abs if d_abs is not None else disturbance_envelope(inputs, axes)
    meta = {"plants": names, "fmu_sha256": sorted({inputs[n]["fmu_sha256"] for n in names}), **(metadata or {})}
    problem = DesignProblem(plants, [inputs[n]["controllers"] for n in names], d, filters, design_settings(config),
                            metadata=meta)
    return problem, f0


def solver_names(config: dict) -> tuple[str, ...]:
    """The solvers a configuration switches on, in the order they run (``"ipopt"``, ``"cccp"``).

    Parameters
    ----------
    config : dict
        A validated study configuration (its ``[solvers]`` ``nlp`` and ``cccp``).
    """
    return tuple(s for s, on in (("ipopt", config.solvers.nlp), ("cccp", config.solvers.cccp)) if on)


def diagnose_infeasible(inputs: dict[str, dict], config: dict, problem) -> dict[str, dict]:
    """Which training variants make the common problem infeasible, per axis.

    A dense scan of the filter parameters (:func:`casapeak.design.scan` on the common problem)
    gives each variant's ``alpha_v(q)`` on its own rows (same filter, same disturbance envelope);
    the common ``alpha(q) = min_v alpha_v(q)``. At the point where it is largest, the variants
    with ``alpha_v < alpha_min`` are the culprits; ``alone_feasible`` says whether a variant
    would be feasible by itself.

    Parameters
    ----------
    inputs : dict of str to dict
        Each plant's design inputs by name (:func:`casapeak.study.robust.study_design_inputs`, or a fleet's
        :func:`casapeak.fleet.tasks.design_inputs`): ``plant``, ``controllers``, ``d_abs``, ...
    config : dict
        The base study configuration (design settings, axes, solvers).
    problem : DesignProblem
        The common problem (:func:`robust_problem`), whose disturbance and filters each
        variant's own rows use.

    Returns
    -------
    dict of str to dict
        Per axis: ``culprits``, ``alpha_common_best``, ``params`` (the best common filter),
        ``alpha_at_best`` per variant, ``alone_feasible`` per variant and ``explanation``.

    Raises
    ------
    RobustInfeasibleError
        When no variant is below ``alpha_min`` at the scan's best point (the scan is too coarse
        to name culprits); ``.details`` holds the per-axis findings.
    """
    from casapeak.design import DesignProblem, scan

    names = list(inputs)
    alpha_min = problem.settings.alpha_bounds[0]
    out = {}
    for axis in problem.design_axes:
        common = problem.axis(axis)
        sc = scan(common)
        per = np.vstack([
            DesignProblem([named_plant(inputs[n]["plant"], n)], [inputs[n]["controllers"]],
                          {axis: problem.disturbance_abs[axis]}, {axis: problem.filters[axis]},
                          problem.settings).axis(axis).batch_alpha_star(sc.Q)
            for n in names])
        worst = per.min(axis=0)
        b = int(np.argmax(worst))
        params = common.params_from_q(sc.Q[b])
        culprits = [n for n, a in zip(names, per[:, b]) if a < alpha_min]
        alone = {n: bool(per[i].max() >= alpha_min) for i, n in enumerate(names)}
        at = ", ".join(f"{n}: alpha {per[names.index(n), b]:.4g}" for n in culprits)
        explanation = (f"axis {axis}: at the best common filter (rho={params[0]['rho']:.3g}, "
                       f"f0={params[0]['freq_hz']:.4g} Hz) the largest common alpha is {worst[b]:.4g} "
                       f"< alpha_min {alpha_min:.4g}; held back by {at}")
        lone = [n for n, ok in alone.items() if not ok]
        if lone:
            explanation += f"; infeasible even alone: {lone}"
        out[axis] = {"culprits": culprits, "alpha_common_best": float(worst[b]), "params": params,
                     "alpha_at_best": {n: float(per[i, b]) for i, n in enumerate(names)},
                     "alone_feasible": alone, "explanation": explanation}
    if not any(d["culprits"] for d in out.values()):
        raise RobustInfeasibleError("the common design is infeasible but no variant is below alpha_min at the "
                                    "scan's best point; the scan is too coarse to name culprits", [], out)
    return out


def price_of_robustness(config: dict, inputs: dict, filters: dict, designs: dict, f0: dict) -> dict:
    """Per plant and axis: the alpha the robust filter certifies on that plant with its own ``|d|``,
    and (``robust.own_designs``) the plant's own design at the same filter frequency.

    Parameters
    ----------
    config : dict
        The base study configuration (design settings, axes, harmonics, ``robust.own_designs``).
    inputs : dict of str to dict
        Each plant's design inputs by name (as for :func:`robust_problem`).
    filters : dict of str to list of dict
        The common filters per axis, ``[{"freq_hz", "rho", "eta"}, ...]`` (Hz, dimensionless).
    designs : dict of str to AxisDesign
        The common design per axis (its chosen alpha).
    f0 : dict of str to float
        Each axis's filter frequency, Hz.

    Returns
    -------
    dict of str to dict
        Plant name -> axis -> ``robust_alpha``, ``robust_filter_alpha_own_d`` and, with
        ``robust.own_designs``, ``own_alpha``, ``own_filters``, ``price_of_robustness`` (or ``own_error``).
    """
    from casapeak.design import DesignProblem, design

    settings = design_settings(config)
    out = {}
    for name, inp in inputs.items():
        row = {}
        for axis in config.design.axes:
            specs = axis_filters(config, f0[axis], float(inp["plant"].freq_hz[-1]))
            problem = DesignProblem(named_plant(inp["plant"], name), inp["controllers"], {axis: inp["d_abs"][axis]},
                                    {axis: specs}, settings)
            ap = problem.axis(axis)
            a_star, stable = ap.alpha_star(ap.q_from_params(filters[axis]))
            entry = {"robust_alpha": float(designs[axis].chosen["alpha"]),
                     "robust_filter_alpha_own_d": float(a_star) if stable else 0.0}
            if config.robust.own_designs:
                try:
                    own = design(problem, tie_break=config.design.tie_break, solvers=solver_names(config),
                                 nlp_fallback_starts=config.solvers.multistart)[axis]
                    entry["own_alpha"] = float(own.chosen["alpha"])
                    entry["own_filters"] = own.chosen["params"]
                    entry["price_of_robustness"] = entry["robust_alpha"] / entry["own_alpha"]
                except InfeasibleError as err:
                    entry["own_alpha"], entry["own_error"] = None, str(err)
            row[axis] = entry
        out[name] = row
    return out
