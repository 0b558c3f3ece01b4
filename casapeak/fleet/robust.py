"""One peak filter per designed axis for a whole fleet: (20)-(22) for every training variant at once.

:class:`casapeak.design.DesignProblem` takes several plants: every constraint row of (24), (26)
and (28) is written once per variant, each with its own ``G = P_ii C_i`` and Gershgorin index
``lambda``. The disturbance magnitude of (22) is one per axis; for the fleet it is the envelope
``|d_i|(w) = max_v |d_i,v|(w)`` over the training variants' scans (eq. 15 per variant). A machine
not designed on has an unknown plant *and* an unknown disturbance, so the filter is asked to
give the bound ``alpha`` for every training plant against the largest disturbance seen; the
robust alpha is therefore at most each variant's own (the price of robustness).

The problem is built by the study's robust builder (:func:`casapeak.design.robust.robust_problem`,
what a study with ``[robust] plants`` designs on). Both solvers (IPOPT and the CCCP) run and are
cross-checked by :func:`casapeak.design.design`, as for one machine. When no filter is feasible for all training variants, the variants that
make it so are named: at the best common filter (largest ``min_v alpha_v`` over a dense scan),
the variants whose own ``alpha_v`` is below ``alpha_min``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from casapeak.config import as_study_config
from casapeak.docstrings import shared_parameters
from casapeak.exceptions import InfeasibleError, SolverError
from casapeak.design.robust import axis_filters, design_settings, diagnose_infeasible, disturbance_envelope, solver_names
from casapeak.design.robust import robust_problem as _study_robust_problem

__all__ = ["RobustDesign", "design_settings", "axis_filters", "robust_problem", "design_robust",
           "diagnose_infeasible", "filter_margins", "disturbance_envelope"]

logger = logging.getLogger(__name__)

# Parameter texts shared by the fleet design functions' docstrings (casapeak.docstrings), written once.
_TRAINING_INPUTS = """\
inputs : dict of str to dict
    Each training variant's design inputs by name (:func:`casapeak.fleet.tasks.design_inputs`):
    ``plant``, ``controllers``, ``d_abs``, ``peak_frequency_hz``, ``fmu_sha256``.
config : StudyConfig or dict
    The fleet's base study configuration (design settings, axes, solvers); a dict is validated."""
_PEAK_FREQUENCY = """\
peak_frequency_hz : 'auto' or float, optional
    Filter frequency, Hz; 'auto' takes the median of the variants' error-spectrum peaks."""


@dataclass
class RobustDesign:
    """The fleet's filter: per axis the cross-checked design on all training variants.

    Attributes
    ----------
    status : str
        ``"designed"``, ``"infeasible"`` (no common filter) or ``"failed"`` (every solver failed).
    training : list of str
        The training variants designed on.
    alpha : dict of str to float
        Per axis, the chosen alpha.
    filters : dict of str to list of dict
        Per axis, the filters ``[{"freq_hz", "rho", "eta"}, ...]`` (Hz, dimensionless).
    axes : dict of str to dict
        Per axis, both solvers' summaries, their agreement, the chosen design and its check.
    peak_frequency_hz : dict of str to float
        Per axis, the filter frequency designed at, Hz.
    error : str or None
        Why there is no design (infeasible or failed).
    culprits : list of str
        The variants that make the common design infeasible.
    diagnosis : dict
        Per axis, :func:`diagnose_infeasible`'s findings.
    """

    status: str                       # "designed", "infeasible", "failed"
    training: list[str]
    alpha: dict = field(default_factory=dict)          # axis -> chosen alpha
    filters: dict = field(default_factory=dict)        # axis -> [{"freq_hz", "rho", "eta"}, ...]
    axes: dict = field(default_factory=dict)           # axis -> solver summaries and agreement
    peak_frequency_hz: dict = field(default_factory=dict)
    error: str | None = None
    culprits: list[str] = field(default_factory=list)
    diagnosis: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The fields as a plain dict (for JSON), with a note of the disturbance used."""
        return {"status": self.status, "training": self.training, "alpha": self.alpha, "filters": self.filters,
                "axes": self.axes, "peak_frequency_hz": self.peak_frequency_hz, "error": self.error,
                "culprits": self.culprits, "diagnosis": self.diagnosis,
                "disturbance": "envelope: max over the training variants of |d_i| (eq. 15)"}


@shared_parameters(training_inputs=_TRAINING_INPUTS, peak_frequency=_PEAK_FREQUENCY)
def robust_problem(inputs: dict[str, dict], config: dict, peak_frequency_hz="auto", d_abs=None):
    """The design problem on every training variant of ``inputs`` at once: the study's robust
    builder (:func:`casapeak.design.robust.robust_problem`) with the training names recorded.

    Parameters
    ----------
    {{training_inputs}}
    {{peak_frequency}}
    d_abs : dict of str to ndarray, optional
        Disturbance magnitude per axis; default the envelope over the variants.

    Returns
    -------
    (DesignProblem, dict of str to float)
        The problem and each axis's filter frequency, Hz.
    """
    return _study_robust_problem(inputs, as_study_config(config), peak_frequency_hz, d_abs,
                                 metadata={"fleet_training": list(inputs)})


@shared_parameters(training_inputs=_TRAINING_INPUTS, peak_frequency=_PEAK_FREQUENCY)
def design_robust(inputs: dict[str, dict], config: dict, peak_frequency_hz="auto",
                  export_to: Path | None = None) -> RobustDesign:
    """Design the fleet's filter on the training variants' inputs; infeasibility is a status, not an error
    (unless its culprits cannot be named, see Raises).

    Returns a :class:`RobustDesign` with status ``"infeasible"`` (and the culprit variants) when
    no common filter exists, ``"failed"`` when every solver failed.

    Parameters
    ----------
    {{training_inputs}}
    {{peak_frequency}}
    export_to : Path, optional
        Folder to write the design export to (:func:`casapeak.design.save_design`), when designed.

    Raises
    ------
    casapeak.exceptions.RobustInfeasibleError
        When the design is infeasible but the scan of :func:`diagnose_infeasible` cannot name
        the variants that make it so.
    """
    from casapeak.design import design, save_design

    config = as_study_config(config)  # a dict is validated here
    names = list(inputs)
    problem, f0 = robust_problem(inputs, config, peak_frequency_hz)
    solvers = solver_names(config)
    result = RobustDesign(status="designed", training=names, peak_frequency_hz=f0)
    try:
        designs = design(problem, tie_break=config.design.tie_break, solvers=solvers,
                         nlp_fallback_starts=config.solvers.multistart)
    except InfeasibleError as err:
        diag = diagnose_infeasible(inputs, config, problem)
        culprits = sorted({v for d in diag.values() for v in d["culprits"]})
        result.status, result.culprits, result.diagnosis = "infeasible", culprits, diag
        result.error = (f"no one filter satisfies (20)-(22) for all {len(names)} training variants: {err}; "
                        + "; ".join(d["explanation"] for d in diag.values()))
        logger.warning("%s", result.error)
        return result
    except SolverError as err:
        result.status, result.error = "failed", str(err)
        return result
    for axis, d in designs.items():
        logger.info("robust design:\n%s", d.summary())
        result.alpha[axis] = float(d.chosen["alpha"])
        result.filters[axis] = [dict(p) for p in d.chosen["params"]]
        full = d.to_dict()
        result.axes[axis] = {"nlp": _solver_brief(full["nlp"]), "cccp": _solver_brief(full["cccp"]),
                             "agreement": full["agreement"], "chosen": full["chosen"],
                             "chosen_check": full["chosen_check"], "near_optimal": full["near_optimal"],
                             "notes": full["notes"]}
    if export_to is not None:
        save_design(Path(export_to), problem, designs)
    return result


def _solver_brief(s: dict | None) -> dict | None:
    if s is None:
        return None
    return {k: s.get(k) for k in ("solver", "alpha", "alpha_certified", "params", "status", "success", "wall_time_s")}


def filter_margins(inp: dict, config: dict, params: dict, alpha: dict | None = None, d_abs=None) -> dict:
    """Margins of one variant's loops with given filters, per designed axis.

    Parameters
    ----------
    inp : dict
        The variant's design inputs (:func:`casapeak.fleet.tasks.design_inputs`).
    config : StudyConfig
        The fleet's base study configuration (its ``[design]`` settings).
    params : dict axis -> [{"freq_hz", "rho", "eta"}, ...]
        The filters.
    alpha : dict axis -> float, optional
        For the margin of (22); an axis without one uses ``design.alpha_min``.
    d_abs : dict axis -> ndarray, optional
        Disturbance magnitude for (22) and ``alpha_star``; default the variant's own ``|d|``.

    Returns
    -------
    dict axis -> dict
        ``gain_margin_db``, ``phase_margin_deg``, ``modulus_margin`` of ``P_ii C_i F_i`` on the
        grid; ``circle``, ``gershgorin``, ``sensitivity``: worst ``1 - W|U|/|V|`` of (24),
        (26), (28) (>= 0: satisfied); ``alpha_star``: the largest alpha these filters certify
        for this variant against ``d_abs`` (0 when (20) or (21) fails).
    """
    from casapeak.design import DesignProblem
    from casapeak.margins import loop_margins

    config = as_study_config(config)  # a dict is validated here
    P = inp["plant"]
    out = {}
    for axis, plist in params.items():
        specs = [dict(p) for p in plist]
        filters = [f for s in specs for f in config.filter_specs(s["freq_hz"], float(P.freq_hz[-1]), harmonics=1)]
        d = (d_abs or inp["d_abs"])[axis]
        ap = DesignProblem(P, inp["controllers"], {axis: d}, {axis: filters}, config.design_settings()).axis(axis)
        q = ap.q_from_params(specs)
        m = loop_margins(ap.loop_with_filters(q), P.omega)
        check = ap.check(q, float((alpha or {}).get(axis, 0.0)) or config.design.alpha_min)
        a_star, stable = ap.alpha_star(q)
        row = {"gain_margin_db": float(m.gain_margin_db), "phase_margin_deg": float(m.phase_margin_deg),
               "modulus_margin": float(m.modulus_margin),
               "alpha_star": float(a_star) if stable else 0.0}
        for k in check.kinds:
            row[k.kind] = float(k.worst_margin)
        out[axis] = row
    return out
