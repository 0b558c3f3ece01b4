"""What a report reads from a results folder, read once and defensively.

A results folder (:mod:`casapeak.results`) holds one ``<stage>.json`` / ``<stage>.npz`` pair per
completed stage, the design export (``design_export/``), a ``manifest.json`` with the run's
status and the sha256 of every stage file, and optionally ``verification.json`` (the
peak-to-peak errors measured again on the FMU with the designed filter).

:func:`read_run` loads all of it into a :class:`RunFiles`; :func:`run_status` says what state
the run is in from the manifest *and* the stages it lists (a report written by the study
itself is written before the manifest says "complete"); :func:`design_facts` and
:func:`verification_facts` are the one place that knows the key names of the optional
design and verification results, so that a renamed key is fixed here only.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.design.export import load_design
from casapeak.exceptions import ResultsError
from casapeak.report.numbers import plain_exponents
from casapeak.results import read_inside, read_manifest, verify_files

__all__ = ["RunFiles", "read_run", "run_status", "design_facts", "verification_facts", "REPORT_STAGES",
           "CCCP_START_STATUSES"]

#: The stages a report needs, in the order the study runs them (identification is optional).
REPORT_STAGES = ("plant", "controllers", "scan", "identification", "spectrum", "design", "evaluation")
_OPTIONAL = ("identification",)

#: What the CCCP started from the paper's initial filter can end in, and how a reader says it.
CCCP_START_STATUSES = {
    "converged": "converged",
    "stalled": "stalled before the bracket closed",
    "never_iterated": "never iterated (the start was already decided)",
    "bracket_top_feasible": "found the top of the alpha bracket feasible (the bracket is too narrow)",
    "infeasible": "found no feasible alpha (not even alpha_min)",
}


@dataclass
class RunFiles:
    """Everything a report reads from one results folder.

    Attributes
    ----------
    folder : Path
        The results folder.
    manifest : dict
        Its ``manifest.json`` (status, stages and the sha256 of their files).
    summaries : dict of str to dict
        Each stage's ``<stage>.json``, by stage name (empty for an optional stage not run).
    arrays : dict of str to dict of str to ndarray
        Each stage's ``<stage>.npz`` arrays, by stage name then array name (empty without one).
    design_doc : dict
        ``design_export/design.json``: the designed filters and their solver records.
    design_arrays : dict of str to ndarray
        The design export's arrays.
    verification : dict or None
        ``verification.json`` (peak-to-peak errors measured again on the FMU), None when absent.
    verdict : dict or None
        ``verdict.json`` (:mod:`casapeak.verdict`), None when absent.
    export_digests : dict of str to str
        sha256 (hex) of each ``design_export/design*`` file, by file name.
    """

    folder: Path
    manifest: dict
    summaries: dict[str, dict] = field(default_factory=dict)       # stage -> <stage>.json
    arrays: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # stage -> <stage>.npz
    design_doc: dict = field(default_factory=dict)                   # design_export/design.json
    design_arrays: dict[str, np.ndarray] = field(default_factory=dict)
    verification: dict | None = None                                  # verification.json, when present
    verdict: dict | None = None                                       # verdict.json, when present
    export_digests: dict[str, str] = field(default_factory=dict)      # sha256 of design_export's files

    def stage_digests(self, stages) -> dict[str, dict[str, str]]:
        """sha256 of every file of ``stages`` as the manifest lists them (missing stages: empty).

        Parameters
        ----------
        stages : iterable of str
            Stage names.

        Returns
        -------
        dict of str to dict of str to str
            For each stage, file name to sha256 (hex); the design stage's entry also lists the
            design export's files (``design_export/<name>``), from which the figures are drawn.
        """
        listed = self.manifest.get("stages") or {}
        out = {s: dict((listed.get(s) or {}).get("files") or {}) for s in stages}
        if "design" in out and out["design"]:
            # the figures are drawn from the design export, which the design stage writes beside its files
            out["design"].update({f"design_export/{k}": v for k, v in self.export_digests.items()})
        return out


def load_stage(folder: Path, stage: str) -> tuple[dict, dict]:
    """A completed stage's summary (``STAGE.json``) and arrays (``STAGE.npz``, empty if none).

    Parameters
    ----------
    folder : Path
        The results folder.
    stage : str
        The stage name, e.g. ``'plant'``.

    Raises
    ------
    ResultsError
        When the stage has no summary or a file is unreadable.
    """
    js = folder / f"{stage}.json"
    if not js.exists():
        raise ResultsError(f"{folder} has no completed {stage!r} stage; run 'casapeak design' first")
    try:
        summary = json.loads(read_inside(folder, js.name).decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ResultsError(f"{js} is unreadable ({err}); re-run the study to rewrite it") from err
    arrays = {}
    npz = folder / f"{stage}.npz"
    if npz.exists():
        try:
            with io.BytesIO(read_inside(folder, npz.name)) as stream, np.load(stream, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise ResultsError(f"{npz} is not a readable array file ({type(err).__name__}: {err}); re-run the "
                               f"study to rewrite it") from err
    return summary, arrays


def read_run(folder) -> RunFiles:
    """Read the manifest, every stage the report needs, the design export and the verification.

    Parameters
    ----------
    folder : str or Path
        A results folder written by ``casapeak design``.

    Returns
    -------
    RunFiles
        Its files, the stages of :data:`REPORT_STAGES` (``identification`` empty when not run).

    Raises
    ------
    ResultsError
        When the folder is not a run, a file the manifest lists differs from its sha256 (naming
        it; the design export included), a stage the report needs is missing (naming the first),
        or a stage's or the verification's JSON cannot be read.
    """
    folder = Path(folder).resolve()
    run = RunFiles(folder, read_manifest(folder))
    verify_files(folder, run.manifest)  # nothing is reported from a file the run did not write
    for stage in REPORT_STAGES:
        if stage in _OPTIONAL and not (folder / f"{stage}.json").exists():
            run.summaries[stage], run.arrays[stage] = {}, {}
            continue
        run.summaries[stage], run.arrays[stage] = load_stage(folder, stage)
    run.design_doc, run.design_arrays = load_design(folder / "design_export")
    run.export_digests = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                          for p in sorted((folder / "design_export").glob("design*")) if p.is_file()}
    run.verdict = _optional_json(folder, "verdict")
    run.verification = _optional_json(folder, "verification")
    return run


def _optional_json(folder: Path, stage: str) -> dict | None:
    """``folder/<stage>.json`` when present (None otherwise); ResultsError when it cannot be read."""
    path = folder / f"{stage}.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ResultsError(f"{path} is unreadable ({err}); re-run the {stage} stage") from err


def run_status(manifest: dict, stages=REPORT_STAGES) -> str:
    """The run's state in words: ``complete``, ``failed: ...``, ``interrupted``, or ``running``.

    The study writes its report before it marks the run complete, and an older study never did:
    a manifest that says ``running`` while listing every stage as done is a finished run.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json`` (:func:`casapeak.results.read_manifest`).
    stages : sequence of str, optional
        The stages a finished run has (default :data:`REPORT_STAGES`; optional stages such as
        ``identification`` need not be done).

    Returns
    -------
    str
        ``"complete"``, ``"failed"`` or ``"failed: <error>"``, ``"running (stages not yet done:
        ...)"``, or the manifest's own status otherwise (e.g. ``"interrupted"``).
    """
    status = str(manifest.get("status", "unknown"))
    done = set((manifest.get("stages") or {}).keys())
    needed = {s for s in stages if s not in _OPTIONAL}
    if status == "running" and needed <= done:
        return "complete"
    if status == "failed":
        err = manifest.get("error")
        return f"failed: {err}" if err else "failed"
    if status == "running":
        missing = [s for s in stages if s not in done and s not in _OPTIONAL]
        return f"running (stages not yet done: {', '.join(missing)})"
    return status


def _finite(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def design_facts(axis_result: dict) -> dict[str, Any]:
    """The optional parts of one axis of ``design.json``, under stable names.

    Parameters
    ----------
    axis_result : dict
        One axis's entry of the design export's results.

    Returns
    -------
    dict
        With these keys, each None when the design did not record it:

        - ``regime``: ``{"binding", "frequency_hz", "rho_interior", "text", "rows_hz"}``, which
          constraint binds the optimum and where (``rows_hz``: every binding row of (22), may be empty);
        - ``agreement_ok`` (bool) and ``agreement_text`` (str): the NLP-against-CCCP cross-check;
        - ``paper_start``: ``{"status", "status_text", "alpha", "why"}``, the CCCP started from
          the paper's initial filter (rho = 1e-6, eta = 0);
        - ``near_optimal_rho``: ``(rho_lo, rho_hi)``, the rho range whose alpha is within the
          tolerance of the best, and ``near_optimal_tol`` (a fraction).
    """
    ag = axis_result.get("agreement") or {}
    regime = axis_result.get("regime")
    if isinstance(regime, dict):
        regime = {"binding": regime.get("binding"), "frequency_hz": _finite(regime.get("frequency_hz")),
                  "rho_interior": regime.get("rho_interior"), "text": plain_exponents(regime.get("text")),
                  "rows_hz": [f for f in (_finite(v) for v in regime.get("sensitivity_rows_hz") or []) if f is not None]}
    else:
        regime = None
    # The CCCP from the paper's start: its judged outcome (converged / stalled / never iterated /
    # bracket top feasible) where the design recorded one, else the run's own solver status.
    outcome = axis_result.get("cccp_paper_start_outcome")
    start = axis_result.get("cccp_paper_start")
    paper_start = None
    if isinstance(outcome, dict) or isinstance(start, dict):
        source = outcome if isinstance(outcome, dict) else start
        status = str(source.get("status", "unknown"))
        # a prefix, not a lookup: results folders record suffixed forms (e.g. "stalled_at_step_3"),
        # and the report reads every recorded form
        key = next((k for k in CCCP_START_STATUSES if status.startswith(k)), None)
        alpha = source.get("final_alpha", source.get("alpha_certified", source.get("alpha")))
        paper_start = {"status": status, "status_text": CCCP_START_STATUSES.get(key, status),
                       "alpha": _finite(alpha), "why": plain_exponents(source.get("why"))}
    near = axis_result.get("near_optimal") or {}
    rng = near.get("rho_range")
    near_rho = None
    if rng:
        first = rng[0] if isinstance(rng[0], (list, tuple)) else rng
        if len(first) == 2 and all(_finite(v) is not None for v in first):
            near_rho = (float(first[0]), float(first[1]))
    ok = ag.get("within_tolerance")
    if ok is None and "verdict" in ag:
        v = ag["verdict"]
        ok = v.strip().lower().startswith(("agree", "pass", "ok")) if isinstance(v, str) else bool(v)
    return {"regime": regime,
            "agreement_ok": ok,
            "agreement_text": plain_exponents(ag.get("explanation")),
            "paper_start": paper_start,
            "near_optimal_rho": near_rho,
            "near_optimal_tol": _finite(near.get("tol"))}


def verification_facts(verification: dict | None, axis: str) -> dict[str, Any] | None:
    """The FMU verification of one axis, or None when it was not run.

    Parameters
    ----------
    verification : dict or None
        The run's ``verification.json`` (:attr:`RunFiles.verification`).
    axis : str
        The axis (output name).

    Returns
    -------
    dict or None
        ``{"without", "with", "change_percent", "eq30_change_percent",
        "time_domain_change_percent", "explanation", "source", "note"}``: the peak-to-peak errors
        without and with the filter (SI units of the axis: m or rad) and their changes in percent
        (non-finite numbers as None); None when there is no verification or no row for ``axis``.
    """
    if not verification:
        return None
    row = (verification.get("axes") or {}).get(axis)
    if not isinstance(row, dict):
        return None
    return {"without": _finite(row.get("p2p_without")), "with": _finite(row.get("p2p_with")),
            "change_percent": _finite(row.get("change_percent")),
            "eq30_change_percent": _finite(row.get("eq30_change_percent")),
            "time_domain_change_percent": _finite(row.get("time_domain_change_percent")),
            "explanation": plain_exponents(row.get("explanation")) or None,
            "source": verification.get("source"), "note": verification.get("note")}
