"""The ``verdict`` stage: did the filter lower the error the machine measures?"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_verdict"]


def stage_verdict(study: Study) -> tuple[dict, dict]:
    """Did the filter lower the error the machine measures? (:func:`casapeak.verdict.judge`).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.verdict import judge

    return judge(study.recipe.scan.axis, study.load("design")[0], study.load("evaluation")[0],
                 study.load("verification")[0], study.config.design.min_improvement_percent,
                 bool(study.config.disturbance.placeholder)), {}
