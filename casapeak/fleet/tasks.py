"""The work a Dask worker does for the fleet: one variant's study, one held-out verification scan.

Both are module-level functions of plain, picklable arguments (a study config dict, filter
parameters), so any worker that has casapeak installed can run them. FMU work stays in the
study's own FMU worker process (``plant.isolated``), one per variant, so a crashing FMU ends
that process, not the Dask worker. Every file is written atomically (``casapeak.atomic``) and
a study's stages are vouched for by its manifest, so a worker killed mid-task leaves completed
stages and no half-written file; the retry resumes from them.
"""

from __future__ import annotations

import hashlib
import logging
import os
import socket
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from casapeak.config import as_study_config
from casapeak.frd import FRD

__all__ = ["run_variant", "verify_held_out", "verification_scan", "design_inputs", "materialise_fmu",
           "remove_stale_temporaries", "VERIFICATION_FILE"]

logger = logging.getLogger(__name__)

#: Written into a held-out variant's folder: its scan with the robust filter in the loop.
VERIFICATION_FILE = "robust_verification.json"


def materialise_fmu(config, fmu_bytes: bytes | None):
    """Use FMU bytes shipped with the task: write them once per content to this machine's temp folder.

    The path depends only on the content (``casapeak-fleet-fmus/<sha256>.fmu``), so a re-run on
    the same machine resumes the same study folder.

    Parameters
    ----------
    config : StudyConfig
        A variant's study configuration (not changed).
    fmu_bytes : bytes or None
        The FMU file's content; None: the config's own ``plant.fmu`` is used.

    Returns
    -------
    StudyConfig
        ``config``, or a derived one whose ``plant.fmu`` is the written file.
    """
    config = as_study_config(config)
    if fmu_bytes is None:
        return config
    digest = hashlib.sha256(fmu_bytes).hexdigest()
    target = Path(tempfile.gettempdir()) / "casapeak-fleet-fmus" / f"{digest}.fmu"
    if not target.is_file() or hashlib.sha256(target.read_bytes()).hexdigest() != digest:
        from casapeak.atomic import atomic_write_bytes

        atomic_write_bytes(target, fmu_bytes)
    return config.with_values({"plant.fmu": str(target)})


def design_inputs(folder) -> dict:
    """What the robust design needs from a completed variant study, read from its folder.

    Parameters
    ----------
    folder : str or Path
        The variant's study folder (its ``config.toml`` and stage files, checked against the
        manifest).

    Returns
    -------
    dict
        ``plant`` (FRD the design used: linearised or identified, on its grid), ``controllers``
        (FRD on the same grid), ``d_abs`` ``{axis: (n_freq,)}`` (``|d|`` of eq. 15 on that grid),
        ``peak_frequency_hz`` ``{axis: Hz}``, ``fmu_sha256``.

    Raises
    ------
    ResultsError
        If a stage is not complete or a file does not match its manifest entry.
    """
    import tomllib

    from casapeak import config as config_io

    folder = Path(folder)
    run = _ReadOnlyRun(folder)
    config = config_io.validate(tomllib.loads((folder / "config.toml").read_text()))
    plant_summary, plant = run.load("plant")
    if config.design.frd_source == "identified":
        P = FRD.from_arrays(run.load("identification")[1], "P_grid", {"source": "identified"})
    else:
        P = FRD.from_arrays(plant, "P", {"source": "linearised"})
    C_full = FRD.from_arrays(run.load("controllers")[1], "C")
    inside = np.isin(C_full.omega, P.omega)
    C = FRD(C_full.omega[inside], C_full.response[:, :, inside], C_full.inputs, C_full.outputs)
    spec_summary, spec = run.load("spectrum")
    d_abs = spec["d_abs"]
    if d_abs.shape[1] != P.n_freq:
        d_abs = np.vstack([np.interp(np.log(P.omega), np.log(spec["d_omega"]), row) for row in d_abs])
    axes = list(P.outputs)
    return {"plant": P, "controllers": C, "d_abs": {a: d_abs[i] for i, a in enumerate(axes)},
            "peak_frequency_hz": dict(spec_summary["peak_frequency_hz"]), "fmu_sha256": plant_summary["fmu_sha256"]}


class _ReadOnlyRun:
    """Read a completed stage's files (checked against the manifest) without re-opening the run."""

    def __init__(self, folder: Path):
        from casapeak.results import read_manifest

        self.path = folder
        self.manifest = read_manifest(folder)

    def load(self, stage: str) -> tuple[dict, dict]:
        import json

        from casapeak.exceptions import ResultsError

        entry = self.manifest["stages"].get(stage)
        if not entry:
            raise ResultsError(f"stage {stage!r} is not complete in {self.path}")
        for filename, digest in entry["files"].items():
            data = (self.path / filename).read_bytes()
            if hashlib.sha256(data).hexdigest() != digest:
                raise ResultsError(f"{self.path / filename} does not match its manifest entry; re-run the fleet")
        summary = json.loads((self.path / f"{stage}.json").read_text())
        arrays = {}
        npz = self.path / f"{stage}.npz"
        if npz.exists():
            with np.load(npz, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        return summary, arrays

    load_stage = load  # what casapeak.study.study.Study reads a stage with


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Delete temporary files a killed writer left behind (``.<name>.<random>.tmp``, see
    ``casapeak.atomic``); the files they were to replace are intact. Only one task works on a
    variant's folder at a time, so any such file is stale when a task starts.

    Parameters
    ----------
    folder : Path
        A variant's study folder, searched recursively (nothing happens if it does not exist).

    Returns
    -------
    list of Path
        The files removed.
    """
    removed = []
    if folder.is_dir():
        for tmp in folder.rglob(".*.tmp"):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    if removed:
        logger.info("removed %d temporary file(s) of an interrupted writer in %s", len(removed), folder)
    return removed


def _where() -> dict:
    return {"host": socket.gethostname(), "pid": os.getpid()}


def run_variant(name: str, config: dict, report: bool = False, fmu_bytes: bytes | None = None) -> dict:
    """Run (or resume) one variant's study; never raises for a failing study.

    Parameters
    ----------
    name : str
        Variant name (for the record).
    config : StudyConfig or dict
        The variant's validated study config (:func:`casapeak.fleet.config.variant_study_config`).
    report : bool
        Also write the study's HTML report.
    fmu_bytes : bytes, optional
        The FMU file's content, when it is shipped with the task instead of reachable by path.

    Returns
    -------
    dict
        ``{"name", "status": "complete" | "failed", "error", "error_type", "folder", "summaries",
        "design_inputs", "wall_time_s", "worker"}``; ``design_inputs`` (:func:`design_inputs`) only
        when complete.
    """
    from casapeak.study.runner import run_study

    t0 = time.perf_counter()
    config = as_study_config(config)  # a dict is validated here
    record = {"name": name, "folder": config.output.folder, "worker": _where()}
    record["stale_temporaries_removed"] = len(remove_stale_temporaries(Path(config.output.folder)))
    try:
        config = materialise_fmu(config, fmu_bytes)
        result = run_study(config, report=report, log=logger.info)
        record.update(status="complete", summaries=result.summaries, design_inputs=design_inputs(result.folder))
    except Exception as err:  # noqa: BLE001 - a failing variant is recorded and the fleet goes on
        logger.warning("variant %s failed: %s: %s", name, type(err).__name__, err)
        record.update(status="failed", error=str(err) or repr(err), error_type=type(err).__name__,
                      traceback=traceback.format_exc(limit=8))
    record["wall_time_s"] = time.perf_counter() - t0
    return record


def verify_held_out(name: str, config: dict, filter_params: dict, filters_sha256: str,
                    fmu_bytes: bytes | None = None) -> dict:
    """Scan a held-out variant's FMU again with the robust filters in the loop.

    The scan repeats the variant's own ``scan`` stage (same setpoint, seed, controllers and
    parameters, read from its folder) with ``filters=`` the robust design, so the change of the
    peak-to-peak error is the filter's alone. The result is written atomically to
    ``<variant folder>/robust_verification.json`` and reused by a re-run with the same filters
    (``filters_sha256``). Never raises for a failing scan: the record says ``"failed"``.

    Parameters
    ----------
    name : str
        Variant name (for the record).
    config : StudyConfig or dict
        The variant's validated study configuration; its ``output.folder`` holds the completed study.
    filter_params : dict
        The robust filters, ``{axis: [{"freq_hz", "rho", "eta"}, ...]}`` (Hz, dimensionless).
    filters_sha256 : str
        Digest of ``filter_params``: a kept result with the same digest is reused.
    fmu_bytes : bytes, optional
        The FMU file's content, when it is shipped with the task instead of reachable by path.

    Returns
    -------
    dict
        ``{"name", "status", "axes": {axis: {"p2p_without", "p2p_with", "change_percent"}},
        "change_percent" (first designed axis), "filters_sha256", "wall_time_s", "worker"}`` and
        the rest of :func:`verification_scan`'s record (``"error"``, ``"error_type"`` when
        failed; ``"resumed"`` when reused).
    """
    import json

    from casapeak.atomic import atomic_write_text
    from casapeak.results import dumps_json

    t0 = time.perf_counter()
    config = as_study_config(config)  # a dict is validated here
    folder = Path(config.output.folder)
    remove_stale_temporaries(folder)
    out = folder / VERIFICATION_FILE
    if out.is_file():
        try:
            kept = json.loads(out.read_text())
            if kept.get("filters_sha256") == filters_sha256 and kept.get("status") == "complete":
                kept["resumed"] = True
                return kept
        except (OSError, json.JSONDecodeError):
            pass   # damaged: scan again
    record = {"name": name, "folder": str(folder), "filters_sha256": filters_sha256, "worker": _where(),
              "filters": filter_params}
    try:
        config = materialise_fmu(config, fmu_bytes)
        record.update(verification_scan(config, filter_params, folder))
        record["status"] = "complete"
    except Exception as err:  # noqa: BLE001 - recorded, the fleet goes on
        logger.warning("held-out verification of %s failed: %s: %s", name, type(err).__name__, err)
        record.update(status="failed", error=str(err) or repr(err), error_type=type(err).__name__)
    record["wall_time_s"] = time.perf_counter() - t0
    if record["status"] == "complete":
        atomic_write_text(out, dumps_json(record))
    return record


def verification_scan(config: dict, filter_params: dict, folder: Path) -> dict:
    """The nonlinear scan of a completed study's FMU with ``filter_params`` in the loop, against the
    study's own scan without them, as the study's ``verification`` stage does with its own filters.

    :func:`casapeak.verification.verify_on_plant` with the study's own experiment: the setpoint,
    names, actuators, stroke, feedforward, disturbance and seed of :func:`casapeak.study.context.scan_call`
    (the scan stage's), the controllers from the study's recipe, that scan's records as the
    baseline, and the ``evaluation`` stage's window (whole periods of ``f0``). With the study's own
    filters it gives its ``verification`` stage's numbers.

    Parameters
    ----------
    config : StudyConfig or dict
        The study's validated configuration (its FMU, parameters, isolation and time limit).
    filter_params : dict
        ``{axis: [{"freq_hz", "rho", "eta"}, ...]}`` (Hz, dimensionless).
    folder : Path
        The completed study's folder.

    Returns
    -------
    dict
        ``{"axes": {axis: {"p2p_without", "p2p_with", "change_percent"}}, "axis",
        "change_percent", "p2p_without", "p2p_with", "t_window_s"}`` (m or rad, %, s), the
        unnamed entries those of the first axis of ``filter_params``.
    """
    from casapeak.evaluate import peak_filters_from_params
    from casapeak.study.context import fmu_work, scan_call
    from casapeak.study.study import Study
    from casapeak.verification import verify_on_plant

    study = Study(config, _ReadOnlyRun(folder), progress=False, log=logger.debug)
    try:
        _, scan_arrays = study.load("scan")
        _, ev_arrays = study.load("evaluation")
        t_win = np.asarray(ev_arrays["t_window"], dtype=float)
        window = (float(t_win[0]), float(t_win[-1]))
        setpoint, kwargs = scan_call(study)
        res = fmu_work(study, verify_on_plant, study.fmu_path, study.controllers(), setpoint,
                       peak_filters_from_params(filter_params), window, baseline_t_s=scan_arrays["t_s"],
                       baseline_error=scan_arrays["error"], **kwargs)
    finally:
        study.close()
    change = res.change_percent
    axes = {a: {"p2p_without": float(res.p2p_without[a]), "p2p_with": float(res.p2p_with[a]),
                "change_percent": float("nan") if change[a] is None else float(change[a])} for a in res.axes}
    primary = next(iter(filter_params))
    return {"axes": axes, "axis": primary, "change_percent": axes[primary]["change_percent"],
            "p2p_without": axes[primary]["p2p_without"], "p2p_with": axes[primary]["p2p_with"],
            "t_window_s": list(window)}
