"""A fleet end to end: every variant's study as a Dask task, the robust design, the held-out scans.

::

    variants --(Dask: run_study per variant)--> DIR/variants/NAME   (resumable study folders)
    training variants' plants, controllers, |d| --> robust design (IPOPT + CCCP, cross-checked)
    held-out variants --(Dask: scan with the robust filter)--> DIR/variants/NAME/robust_verification.json
    --> DIR/fleet.json, DIR/fleet_report.html

A failing variant is recorded with its error and the fleet goes on; a worker lost mid-task makes
the variant run once more (its completed stages are kept), and a second loss records it as
failed. A re-run of the same fleet into the same folder resumes every study where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from casapeak.atomic import atomic_write_text
from casapeak.exceptions import ResultsError
from casapeak.fleet.config import FleetConfig, robust_design_config, variant_study_config
from casapeak.fleet.robust import RobustDesign, design_robust, filter_margins
from casapeak.fleet.tasks import remove_stale_temporaries, run_variant, verify_held_out
from casapeak.results import dumps_json

__all__ = ["run_fleet", "FleetResult", "FLEET_FILE", "MAX_ATTEMPTS"]

logger = logging.getLogger(__name__)

FLEET_FILE = "fleet.json"
#: Attempts of a variant's task when its worker is lost (the first and one retry).
MAX_ATTEMPTS = 2


@dataclass
class FleetResult:
    """What :func:`run_fleet` wrote: the folder, the fleet summary (``fleet.json``) and the report.

    Attributes
    ----------
    folder : Path
        The fleet results folder.
    summary : dict
        The fleet summary as written to ``fleet.json``: variants, robust design, held-out scans,
        cluster and timings.
    report : Path or None
        The fleet report (``fleet_report.html``), None when no report was asked for.
    """

    folder: Path
    summary: dict
    report: Path | None

    @property
    def variants(self) -> list[dict]:
        return self.summary["variants"]

    @property
    def robust(self) -> dict:
        return self.summary["robust"]

    def summary_text(self) -> str:
        """The fleet table, the robust result and the report's path, as the CLI prints them."""
        from casapeak.fleet.report import fleet_table_text

        return fleet_table_text(self.summary) + (f"\nreport: {self.report}" if self.report else "")


def _task_key(kind: str, name: str, attempt: int, token: str) -> str:
    # Keys name the variant (visible on the dashboard, and how a test finds the worker of a task).
    return f"fleet-{kind}-{name}-{token}-try{attempt}"


def _run_tasks(client, jobs: dict[str, tuple], kind: str, progress: bool, desc: str,
               folders: dict[str, Path] | None = None) -> dict[str, dict]:
    """Submit ``jobs`` (name -> (function, args)) and collect their records, retrying lost workers once.

    ``folders`` (name -> the variant's folder): where a task lost its worker for the last time, the
    temporary files the killed writer left there are removed (a task removes them when it starts;
    after the last attempt none will), and the record says how many."""
    from distributed import as_completed
    from tqdm import tqdm

    token = hashlib.sha256(f"{time.time_ns()}".encode()).hexdigest()[:8]
    futures = {}      # key -> (future, name, attempt); the futures are held here so they stay alive
    for name, (func, args) in jobs.items():
        f = client.submit(func, *args, key=_task_key(kind, name, 1, token), pure=False)
        futures[f.key] = (f, name, 1)
    records: dict[str, dict] = {}
    bar = tqdm(total=len(jobs), desc=desc, unit="variant", disable=not progress, leave=False, file=sys.stderr)
    pending = as_completed([f for f, _, _ in futures.values()])
    try:
        for future in pending:
            _, name, attempt = futures[future.key]
            try:
                record = future.result()
            except Exception as err:  # noqa: BLE001 - a lost worker (KilledWorker) or a task error
                lost = type(err).__name__ in ("KilledWorker", "CommClosedError")
                if lost and attempt < MAX_ATTEMPTS:
                    logger.warning("%s %s: worker lost (%s); running it once more", kind, name, type(err).__name__)
                    func, args = jobs[name]
                    retry = client.submit(func, *args, key=_task_key(kind, name, attempt + 1, token), pure=False)
                    futures[retry.key] = (retry, name, attempt + 1)
                    pending.add(retry)
                    continue
                why = "worker lost twice" if lost else "task error"
                record = {"name": name, "status": "failed", "error_type": type(err).__name__,
                          "error": f"{why}: {err}" if str(err) else why}
                if lost and folders and name in folders:
                    record["stale_temporaries_removed"] = len(remove_stale_temporaries(folders[name]))
            record["attempts"] = attempt
            records[name] = record
            bar.update()
            bar.set_postfix_str(f"{name} {record['status']}")
    except BaseException:
        for f, _, _ in futures.values():
            f.cancel()
        raise
    finally:
        bar.close()
    return records


def _fmu_payloads(fleet: FleetConfig, client) -> dict[str, object]:
    """FMU bytes per path, scattered once to every worker, when ``fleet.ship_fmu``."""
    if not fleet.ship_fmu:
        return {}
    return {path: client.scatter(Path(path).read_bytes(), broadcast=True)
            for path in sorted({v.fmu for v in fleet.variants})}


def run_fleet(fleet: FleetConfig, out_dir, client=None, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, report: bool = True, connect_timeout_s: float | None = None) -> FleetResult:
    """Run (or resume) a fleet into ``out_dir`` and write ``fleet.json`` and the fleet report.

    Parameters
    ----------
    fleet : FleetConfig
        :func:`casapeak.fleet.load_fleet`.
    out_dir : path
        Results folder; every variant's study goes to ``out_dir/variants/NAME``. It must be
        reachable by the same path from every worker (a shared file system on a multi-machine
        cluster).
    client : distributed.Client, optional
        Use this client; otherwise a local cluster of ``workers`` processes is started, or the
        scheduler at ``scheduler`` is used (see :func:`casapeak.fleet.cluster.fleet_client`).
    workers : int, optional
        Worker processes of the local cluster (default: the CPU count); not with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler, e.g. ``tcp://host:8786``.
    progress : bool
        Progress bars over the variants on a terminal.
    report : bool
        Write the fleet report (``fleet_report.html``).
    connect_timeout_s : float, optional
        Time limit to reach the scheduler, s (default
        :data:`casapeak.fleet.cluster.DEFAULT_CONNECT_TIMEOUT_S`).

    Returns
    -------
    FleetResult

    Raises
    ------
    ResultsError
        If the fleet folder cannot be created.
    ClusterError
        If the cluster cannot be started or reached (:func:`casapeak.fleet.cluster.fleet_client`).
    """
    from casapeak.fleet.cluster import DEFAULT_CONNECT_TIMEOUT_S, fleet_client

    out = Path(out_dir)
    try:
        (out / "variants").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ResultsError(f"cannot create fleet folder {out}: {err.strerror or err}") from err
    progress = progress and sys.stderr.isatty()
    if client is None:
        with fleet_client(workers, scheduler, connect_timeout_s or DEFAULT_CONNECT_TIMEOUT_S) as own:
            return _run(fleet, out, own, progress, report)
    return _run(fleet, out, client, progress, report)


def _run(fleet: FleetConfig, out: Path, client, progress: bool, report: bool) -> FleetResult:
    t0 = time.perf_counter()
    configs = {v.name: variant_study_config(fleet, v, out) for v in fleet.variants}
    payload = _fmu_payloads(fleet, client)
    jobs = {v.name: (run_variant, (v.name, configs[v.name], fleet.variant_reports, payload.get(v.fmu)))
            for v in fleet.variants}
    n_workers = len(client.scheduler_info().get("workers", {}))
    logger.info("fleet: %d variants (%d training, %d held out) on %d Dask worker(s)", len(jobs),
                len(fleet.training), len(fleet.held_out), n_workers)
    folders = {name: Path(c.output.folder) for name, c in configs.items()}
    studies = _run_tasks(client, jobs, "study", progress, "fleet studies", folders)
    t_studies = time.perf_counter() - t0

    inputs = {v.name: studies[v.name]["design_inputs"] for v in fleet.variants
              if studies[v.name]["status"] == "complete"}
    training = {v.name: inputs[v.name] for v in fleet.training if v.name in inputs}
    robust = _robust(fleet, training, out)
    t_robust = time.perf_counter() - t0 - t_studies

    held: dict[str, dict] = {}
    if robust.status == "designed":
        digest = hashlib.sha256(json.dumps(robust.filters, sort_keys=True).encode()).hexdigest()
        held_jobs = {v.name: (verify_held_out, (v.name, configs[v.name], robust.filters, digest, payload.get(v.fmu)))
                     for v in fleet.held_out if v.name in inputs}
        held = _run_tasks(client, held_jobs, "heldout", progress, "held-out scans", folders) if held_jobs else {}
        for v in fleet.held_out:
            if v.name not in inputs:
                held[v.name] = {"name": v.name, "status": "failed",
                                "error": f"its study failed: {studies[v.name].get('error')}"}
    t_held = time.perf_counter() - t0 - t_studies - t_robust

    summary = _summary(fleet, studies, inputs, robust, held, n_workers,
                       {"studies_s": t_studies, "robust_design_s": t_robust, "held_out_s": t_held,
                        "total_s": time.perf_counter() - t0})
    atomic_write_text(out / FLEET_FILE, dumps_json(summary))
    path = None
    if report:
        from casapeak.fleet.report import write_fleet_report

        path = write_fleet_report(out, summary)
    return FleetResult(out, summary, path)


def _robust(fleet: FleetConfig, training: dict, out: Path) -> RobustDesign:
    names = [v.name for v in fleet.training]
    if not fleet.robust_enabled:
        return RobustDesign(status="skipped", training=names, error="robust.enabled = false")
    missing = [n for n in names if n not in training]
    if not training:
        return RobustDesign(status="failed", training=names, error=f"no training variant completed its study "
                                                                   f"(failed: {missing})")
    design = design_robust(training, robust_design_config(fleet), fleet.robust_peak_frequency_hz,
                           export_to=out / "robust_design")
    if missing:
        design.error = ((design.error + "; ") if design.error else "") + \
            f"designed without the training variants whose study failed: {missing}"
    return design


def _variant_row(fleet: FleetConfig, v, record: dict, inp: dict | None, robust: RobustDesign) -> dict:
    axes = list(fleet.base.design.axes)
    row = {"name": v.name, "role": v.role, "status": record["status"], "parameters": v.parameters,
           "fmu": v.fmu, "folder": record.get("folder"), "attempts": record.get("attempts", 1),
           "wall_time_s": record.get("wall_time_s"), "worker": record.get("worker"),
           "axis": axes[0], "alpha": None, "rho": None, "eta": None, "freq_hz": None, "axes": {}}
    if record["status"] != "complete":
        row.update(error=record.get("error"), error_type=record.get("error_type"))
        if "stale_temporaries_removed" in record:   # lost its worker on the last attempt
            row["stale_temporaries_removed"] = record["stale_temporaries_removed"]
        return row
    s = record["summaries"]
    design, evaluation = s["design"], s["evaluation"]
    for axis in axes:
        chosen = design["axes"][axis]["chosen"]
        steady = evaluation["steady_state"]
        entry = {"alpha": float(chosen["alpha"]), "filters": chosen["params"],
                 "p2p_without": steady["without"][axis], "p2p_with": steady["with"][axis],
                 "change_percent": steady["change_percent"][axis], "change_source": "eq. (30)",
                 "eq30_change_percent": steady["change_percent"][axis],
                 "margins_without_filter": s["controllers"]["margins"][axis]}
        measured = (s.get("verification") or {})
        if measured.get("source") == "fmu" and measured["axes"][axis].get("change_percent") is not None:
            # The study's own verification stage: its filter on the nonlinear FMU (what a machine measures).
            m = measured["axes"][axis]
            entry.update(p2p_without=m["p2p_without"], p2p_with=m["p2p_with"], change_percent=m["change_percent"],
                         change_source="FMU scan (verification stage)")
        try:
            entry["margins"] = filter_margins(inp, fleet.base, {axis: chosen["params"]}, {axis: chosen["alpha"]})[axis]
            if robust.status == "designed":
                entry["margins_robust_filter"] = filter_margins(inp, fleet.base, {axis: robust.filters[axis]})[axis]
                entry["price_of_robustness"] = robust.alpha[axis] / float(chosen["alpha"])
        except Exception as err:  # noqa: BLE001 - margins are reported, never block the fleet summary
            entry["margins_error"] = f"{type(err).__name__}: {err}"
        row["axes"][axis] = entry
    first = row["axes"][axes[0]]
    row.update(alpha=first["alpha"], rho=first["filters"][0]["rho"], eta=first["filters"][0]["eta"],
               freq_hz=first["filters"][0]["freq_hz"], change_percent=first["change_percent"],
               margins=first.get("margins"), closed_loop_stable=evaluation["closed_loop_stable"])
    return row


def _summary(fleet, studies, inputs, robust: RobustDesign, held, n_workers, timings) -> dict:
    from casapeak import __version__

    variants = [_variant_row(fleet, v, studies[v.name], inputs.get(v.name), robust) for v in fleet.variants]
    held_rows = []
    for v in fleet.held_out:
        r = held.get(v.name)
        if r is None:
            continue
        held_rows.append({k: r.get(k) for k in ("name", "status", "axis", "change_percent", "p2p_without", "p2p_with",
                                                "axes", "error", "error_type", "attempts", "wall_time_s", "worker")})
    rob = robust.to_dict()
    rob["held_out"] = held_rows
    rob["held_out_all_lowered"] = bool(held_rows) and all(
        r["status"] == "complete" and r["change_percent"] < 0 for r in held_rows)
    times = [r["wall_time_s"] for r in variants if r["status"] == "complete" and r["wall_time_s"]]
    return {"format_version": 1, "casapeak_version": __version__, "source": fleet.source,
            "training": [v.name for v in fleet.training], "held_out": [v.name for v in fleet.held_out],
            "variants": variants, "robust": rob,
            "cluster": {"workers": n_workers},
            "timings_s": {**timings, "variant_mean_s": (sum(times) / len(times)) if times else None},
            "failed": [r["name"] for r in variants if r["status"] != "complete"]}
