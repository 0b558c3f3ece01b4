"""The design study end to end, as resumable stages of a results folder: the public names.

::

    plant --> controllers --> scan --> identification --> spectrum --> design --> evaluation --> verification
          --> verdict --> report

The study lives in :mod:`casapeak.study`: the context (:mod:`casapeak.study.study`), one module
per stage, and the runner (:mod:`casapeak.study.runner`), which this module re-exports.
"""

from __future__ import annotations

from casapeak.study.runner import (STAGE_FUNCTIONS, STAGES, StudyResult, run_robust_study, run_study,
                                   write_report)
from casapeak.study.study import Study

__all__ = ["STAGES", "STAGE_FUNCTIONS", "Study", "StudyResult", "run_study", "run_robust_study", "write_report"]
