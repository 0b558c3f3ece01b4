"""One peak filter per designed axis for several plants of one study (``[robust] plants``): the
public names.

The stages are :mod:`casapeak.study.robust`'s, the multi-plant problem is
:mod:`casapeak.design.robust`'s (shared with the fleet), and the study is run by
:func:`casapeak.study.runner.run_robust_study`; this module re-exports them.
"""

from __future__ import annotations

from casapeak.design.robust import axis_filters, design_settings, diagnose_infeasible, disturbance_envelope, robust_problem
from casapeak.study.robust import ROBUSTNESS_FILE, VARIANTS_FOLDER, RobustStudyResult, variant_config
from casapeak.study.runner import run_robust_study

__all__ = ["VARIANTS_FOLDER", "ROBUSTNESS_FILE", "RobustStudyResult", "run_robust_study", "variant_config",
           "robust_problem", "diagnose_infeasible", "disturbance_envelope", "design_settings", "axis_filters"]
