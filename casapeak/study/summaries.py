"""Typed summaries of the design, evaluation and verification stages, each the exact document of its
JSON file.

A stage still returns its summary as the JSON dict it saves (``design.json``,
``evaluation.json``, ``verification.json``; the report and the export read those files): it builds one of these frozen
dataclasses and returns :meth:`to_json`, and a stage that reads another's summary takes it back
with :meth:`from_json`, which says what is wrong with a document that is not one. The runner adds
``wall_time_s`` (s) to every saved summary, and the results writer a note of the non-finite
numbers it wrote as null (:data:`casapeak.strict_json.NON_FINITE_KEY`); both are kept when present.

``design.json`` has three forms: :class:`DesignSummary` (one plant's design),
:class:`RobustDesignSummary` (the design on every plant of a ``[robust] plants`` study) and
:class:`RobustFilterSummary` (a further plant's copy of that design's filters);
:func:`design_summary_from_json` tells them apart. Their nested records (each axis's design, the
dense check, the settings) stay plain dicts, as :meth:`casapeak.design.AxisDesign.to_dict` writes
them: frozen applies to the fields, not to what the dicts hold.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from casapeak.exceptions import ResultsError

__all__ = ["DesignSummary", "RobustDesignSummary", "RobustFilterSummary", "EvaluationSummary", "VerifiedAxis",
           "VerificationSummary", "design_summary_from_json"]

#: What every designed filter is, ``{"freq_hz" (Hz), "rho", "eta"}`` (dimensionless).
FILTER_KEYS = ("freq_hz", "rho", "eta")


def _fields(cls) -> tuple[list[str], list[str]]:
    """The names of ``cls``'s fields without a default (required keys) and with one (optional keys)."""
    required, optional = [], []
    for f in dataclasses.fields(cls):
        no_default = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        (required if no_default else optional).append(f.name)
    return required, optional


def _checked(cls, doc: Any, what: str) -> dict:
    """``doc`` as keyword arguments of ``cls``; ResultsError naming missing and unknown keys."""
    if not isinstance(doc, Mapping):
        raise ResultsError(f"{what}: expected a JSON object, got {type(doc).__name__}")
    required, optional = _fields(cls)
    missing = [k for k in required if k not in doc]
    unknown = sorted(set(doc) - set(required) - set(optional))
    if missing or unknown:
        raise ResultsError(f"{what}: not a {cls.__name__} document ({'missing ' + str(missing) if missing else ''}"
                           f"{'; ' if missing and unknown else ''}{'unknown ' + str(unknown) if unknown else ''}); "
                           f"expected the keys {required} and optionally {optional}")
    return dict(doc)


def _check_filters(filters: Any, what: str) -> None:
    """Filters are ``{axis: [{"freq_hz", "rho", "eta"}, ...]}`` with real numbers."""
    if not isinstance(filters, Mapping):
        raise ResultsError(f"{what}.filters: expected {{axis: [filter, ...]}}, got {type(filters).__name__}")
    for axis, plist in filters.items():
        if not isinstance(plist, list):
            raise ResultsError(f"{what}.filters[{axis!r}]: expected a list of filters, got {plist!r}")
        for i, p in enumerate(plist):
            bad = [k for k in FILTER_KEYS if not isinstance((p or {}).get(k), numbers.Real)]
            if not isinstance(p, Mapping) or bad:
                raise ResultsError(f"{what}.filters[{axis!r}][{i}]: expected numbers {list(FILTER_KEYS)} "
                                   f"(Hz, dimensionless); {bad} missing or not numbers in {p!r}")


def _json(obj) -> dict:
    """The fields of ``obj`` as its JSON document: optional fields left at None are not written."""
    _, optional = _fields(type(obj))
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)
            if not (f.name in optional and getattr(obj, f.name) is None)}


class _Document:
    """The JSON round trip of a stage summary: :meth:`to_json` writes its fields (optional ones left at
    None are not written), :meth:`from_json` reads a document back through the keys check and the
    class's own :meth:`_check` of what the keys hold, and says what is wrong with another document.
    ``DOCUMENT`` names the file in the messages."""

    DOCUMENT = "document"

    def to_json(self) -> dict:
        """The stage's JSON document."""
        return _json(self)

    @classmethod
    def from_json(cls, doc: Mapping):
        """Read a document back; ResultsError saying what is wrong with another.

        Parameters
        ----------
        doc : mapping
            The document (:meth:`casapeak.results.RunFolder.load_stage`'s summary).
        """
        kwargs = _checked(cls, doc, cls.DOCUMENT)
        cls._check(kwargs)
        return cls(**kwargs)

    @classmethod
    def _check(cls, kwargs: dict) -> None:
        """What the keys hold, checked (and converted in place) before the summary is built."""
        _check_filters(kwargs["filters"], cls.DOCUMENT)


@dataclass(frozen=True)
class DesignSummary(_Document):
    """``design.json`` of one plant's design (:func:`casapeak.study.design.stage_design`).

    Attributes
    ----------
    axes : dict of str to dict
        Per designed axis, :meth:`casapeak.design.AxisDesign.to_dict` (both solvers, their
        agreement, the chosen design, its check and the scan window's judgement).
    filters : dict of str to list of dict
        Per axis, the chosen filters ``[{"freq_hz", "rho", "eta"}, ...]`` (Hz, dimensionless).
    sigma, r_m : float
        Centre ``-sigma`` and radius of the margin circle (eqs. 2-3).
    settings : dict
        :meth:`casapeak.design.DesignSettings.to_dict`.
    dense_check : dict or None
        (20), (21) and the margins on a dense grid to Nyquist; None without a state space.
    grid_refined_hz : list of float
        Frequencies the design grid took from the dense check, Hz.
    wall_time_s : float, optional
        The stage's wall time, s (written by the runner).
    non_finite_as_null : dict, optional
        The results writer's note of the non-finite numbers it wrote as null
        (:data:`casapeak.strict_json.NON_FINITE_KEY`).
    """

    axes: dict
    filters: dict
    sigma: float
    r_m: float
    settings: dict
    dense_check: dict | None
    grid_refined_hz: list
    wall_time_s: float | None = None
    non_finite_as_null: Any = None

    DOCUMENT = "design.json"


@dataclass(frozen=True)
class RobustDesignSummary(_Document):
    """``design.json`` of a robust study's [plant]: one design on every plant
    (:func:`casapeak.study.robust.stage_robust_design`).

    Attributes
    ----------
    axes : dict of str to dict
        Per designed axis, :meth:`casapeak.design.AxisDesign.to_dict` of the common design.
    filters : dict of str to list of dict
        Per axis, the common filters ``[{"freq_hz", "rho", "eta"}, ...]`` (Hz, dimensionless).
    sigma, r_m : float
        Centre ``-sigma`` and radius of the margin circle (eqs. 2-3).
    settings : dict
        :meth:`casapeak.design.DesignSettings.to_dict`.
    robust : dict
        ``plants``, ``base``, ``disturbance``, ``peak_frequency_hz``, ``alpha`` per axis and
        ``per_plant`` (:func:`casapeak.design.robust.price_of_robustness`).
    wall_time_s : float, optional
        The stage's wall time, s (written by the runner).
    non_finite_as_null : dict, optional
        The results writer's note of the non-finite numbers it wrote as null
        (:data:`casapeak.strict_json.NON_FINITE_KEY`).
    """

    axes: dict
    filters: dict
    sigma: float
    r_m: float
    settings: dict
    robust: dict
    wall_time_s: float | None = None
    non_finite_as_null: Any = None

    DOCUMENT = "design.json (robust)"

    @classmethod
    def _check(cls, kwargs: dict) -> None:
        super()._check(kwargs)
        missing = [k for k in ("plants", "alpha") if k not in (kwargs["robust"] or {})]
        if missing:
            raise ResultsError(f"design.json (robust): the 'robust' record lacks {missing}")


@dataclass(frozen=True)
class RobustFilterSummary(_Document):
    """``design.json`` of a further plant of a robust study: the robust design's filters, no design
    of its own (:func:`casapeak.study.robust.stage_robust_filter`).

    Attributes
    ----------
    source : str
        Where the filters come from (the [plant]'s results folder).
    filters : dict of str to list of dict
        Per axis, the robust filters ``[{"freq_hz", "rho", "eta"}, ...]`` (Hz, dimensionless).
    robust_alpha : dict of str to float
        Per axis, the robust design's alpha.
    plants : list of str
        Every plant of the robust design.
    wall_time_s : float, optional
        The stage's wall time, s (written by the runner).
    non_finite_as_null : dict, optional
        The results writer's note of the non-finite numbers it wrote as null
        (:data:`casapeak.strict_json.NON_FINITE_KEY`).
    """

    source: str
    filters: dict
    robust_alpha: dict
    plants: list
    wall_time_s: float | None = None
    non_finite_as_null: Any = None

    DOCUMENT = "design.json (robust filter)"


def design_summary_from_json(doc: Mapping) -> DesignSummary | RobustDesignSummary | RobustFilterSummary:
    """Any ``design.json`` document as its typed summary: a robust design has ``robust``, a further
    plant's copy ``source``, one plant's design neither.

    Parameters
    ----------
    doc : mapping
        The document.
    """
    if isinstance(doc, Mapping) and "robust" in doc:
        return RobustDesignSummary.from_json(doc)
    if isinstance(doc, Mapping) and "source" in doc:
        return RobustFilterSummary.from_json(doc)
    return DesignSummary.from_json(doc)


#: The keys of an estimate's row in ``evaluation.json`` (Table 1): its label, the peak-to-peak error
#: without and with the filters per axis (m or rad) and the change per axis (%).
ROW_KEYS = ("label", "without", "with", "change_percent")


@dataclass(frozen=True)
class EvaluationSummary(_Document):
    """``evaluation.json`` (:func:`casapeak.study.evaluation.stage_evaluation`): eq. (30) and the
    time-domain estimate with the filters in the loop (Table 1), the closed-loop poles.

    Attributes
    ----------
    steady_state : dict
        Eq. (30)'s row, ``{"label", "without", "with", "change_percent"}`` (per axis: m or rad, %).
    time_domain : dict or None
        The linear time-domain estimate's row (the same keys); None without a state space.
    closed_loop_stable : bool or None
        The filtered closed loop's stability (None without a state space).
    max_real_part_1_s : float or None
        Largest real part of its poles, 1/s.
    least_damped_poles : list
        Its least damped poles, ``(freq_hz, zeta, real_1_s)`` each (Hz, dimensionless, 1/s).
    build_up_time_s : dict of str to float
        Per axis, the filters' build-up time ``1 / (rho w0)``, s.
    text : str
        The evaluation as printed (Table 1).
    wall_time_s : float, optional
        The stage's wall time, s (written by the runner).
    non_finite_as_null : dict, optional
        The results writer's note of the non-finite numbers it wrote as null
        (:data:`casapeak.strict_json.NON_FINITE_KEY`).
    """

    steady_state: dict
    time_domain: dict | None
    closed_loop_stable: bool | None
    max_real_part_1_s: float | None
    least_damped_poles: list
    build_up_time_s: dict
    text: str
    wall_time_s: float | None = None
    non_finite_as_null: Any = None

    DOCUMENT = "evaluation.json"

    @classmethod
    def _check(cls, kwargs: dict) -> None:
        for name in ("steady_state", "time_domain"):
            row = kwargs[name]
            if row is None and name == "time_domain":
                continue
            missing = [k for k in ROW_KEYS if not isinstance(row, Mapping) or k not in row]
            if missing:
                raise ResultsError(f"evaluation.json: the {name!r} row lacks {missing}; expected {list(ROW_KEYS)}")


@dataclass(frozen=True)
class VerifiedAxis:
    """One axis of ``verification.json``: the peak-to-peak error without and with the filters.

    Attributes
    ----------
    p2p_without, p2p_with : float
        Peak-to-peak error in the compared window, the axis's unit (m or rad).
    change_percent : float or None
        The measured change, %.
    eq30_change_percent : float or None
        Eq. (30)'s change, %.
    time_domain_change_percent : float or None
        The linear time-domain estimate's change, % (None without a state space).
    explanation : str or None
        Why the measured change differs from eq. (30)'s (None when they agree).
    """

    p2p_without: float
    p2p_with: float
    change_percent: float | None
    eq30_change_percent: float | None
    time_domain_change_percent: float | None
    explanation: str | None

    def to_json(self) -> dict:
        """The axis's entry of ``verification.json`` (every key written, None as null)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_json(cls, doc: Mapping, axis: str = "?") -> VerifiedAxis:
        """Read an axis entry back; ResultsError naming missing and unknown keys.

        Parameters
        ----------
        doc : mapping
            The axis's entry.
        axis : str
            Its name (for the message).
        """
        return cls(**_checked(cls, doc, f"verification.json axes[{axis!r}]"))


@dataclass(frozen=True)
class VerificationSummary(_Document):
    """``verification.json`` (:func:`casapeak.study.verification.stage_verification`; its keys are
    described in :mod:`casapeak.verification`).

    Attributes
    ----------
    axes : dict of str to VerifiedAxis
        Per axis of the loop, the changes measured and predicted.
    source : str
        ``"fmu"`` (scanned on the FMU) or ``"from data"`` (no plant to run: eq. (30)'s values).
    fmu : dict or None
        The FMU scanned (path, sha256, interface, solver, FMI version); None from data.
    seed : int or None
        The scan's seed.
    filters : dict of str to list of dict
        The filters verified, ``[{"freq_hz", "rho", "eta"}, ...]`` (Hz, dimensionless).
    note : str
        What was done, in words.
    filter_selection : dict, optional
        Per axis, the change measured for each filter set tried by ``design.filters = "auto"``
        (written for an FMU scan only).
    joint_filters : dict, optional
        Per axis whose controllers were tuned with their peak filters in one problem
        (``controllers.designed_window_lines = "joint"``): those filters scanned on the FMU next to
        the design stage's (``filters``, ``p2p_with``, ``change_percent``, ``design_stage_p2p_with``,
        ``lower``), or why they were not (FMU scan only).
    t_window_s : list of float, optional
        The compared window, s (FMU scan only).
    sample_rate_hz : float, optional
        The loop's sample rate, Hz (FMU scan only).
    wall_time_s : float, optional
        The stage's wall time, s (written by the runner).
    non_finite_as_null : dict, optional
        The results writer's note of the non-finite numbers it wrote as null
        (:data:`casapeak.strict_json.NON_FINITE_KEY`).
    """

    axes: dict
    source: str
    fmu: dict | None
    seed: int | None
    filters: dict
    note: str
    filter_selection: dict | None = None
    joint_filters: dict | None = None
    t_window_s: list | None = None
    sample_rate_hz: float | None = None
    wall_time_s: float | None = None
    non_finite_as_null: Any = None

    def to_json(self) -> dict:
        """The ``verification.json`` document."""
        doc = _json(self)
        doc["axes"] = {a: v.to_json() for a, v in self.axes.items()}
        return doc

    DOCUMENT = "verification.json"

    @classmethod
    def _check(cls, kwargs: dict) -> None:
        if not isinstance(kwargs["axes"], Mapping):
            raise ResultsError(f"verification.json: 'axes' must map each axis to its entry, got {kwargs['axes']!r}")
        super()._check(kwargs)
        kwargs["axes"] = {a: VerifiedAxis.from_json(v, a) for a, v in kwargs["axes"].items()}
