"""Every export verified: conditions (20)-(22) with the exported response, and the plant scanned with it.

**Conditions.** The design export (``design_export/``, :mod:`casapeak.design.export`) holds per
designed axis ``G = P_ii C_i``, the Gershgorin ratio ``lambda`` and ``|d|`` on the design grid.
With the exported filter's response ``F_x(exp(j omega T))`` (for the whole controller,
``(C_i F_i)_x / C_i``), ``L = G F_x`` and the margins ``1 - lhs/rhs`` of

    (20) r_m <= |L + sigma|,   (21) lambda |L| <= |1 + L|,   (22) alpha |d| <= |1 + L|

(the design's alpha) are computed as :func:`casapeak.design.export.recheck` computes them for
the continuous filter, and set beside its numbers.

**Plant.** The study's nonlinear FMU is scanned again as its ``verification`` stage does
(:func:`casapeak.verification.verify_on_plant`: the scan stage's experiment and seed, its records as
the baseline, the evaluation's window), with the exported coefficients in the loop: each section
as stored in the asked precision (:class:`ExportedSections`, the realisation's own state space; the
arithmetic of the scan is double, the precision's rounding of the signals is the separately stated
time-domain bound). The scanned axis's change is compared with the ``verification`` stage's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from casapeak.exceptions import ExperimentError, ResultsError
from casapeak.export.realisation import Realisation

__all__ = ["ExportedSections", "split_loop", "recheck_exported", "verify_exported_on_plant"]

logger = logging.getLogger(__name__)


class ExportedSections:
    """A realisation as a discrete block of the scan's loop: ``discretise(fs)`` gives its state space.

    The state space is the realisation's own (per section: transposed direct form II,
    ``A = [[-a1, 1], [-a2, 0]]``, ``B = [b1 - a1 b0, b2 - a2 b0]``, ``C = [1, 0]``, ``D = b0``; delta
    operator: ``A = I + Delta [[-alpha1, 1], [-alpha0, 0]]``, ``B = Delta [gamma1, gamma0]``,
    ``C = [1, 0]``, ``D = beta2``), built from the stored coefficients, the gain on the input.

    Parameters
    ----------
    realisation : Realisation
        The sections as exported.
    label : str
        What they are, for the scan's metadata.
    """

    def __init__(self, realisation: Realisation, label: str = "exported sections"):
        self.realisation = realisation
        self.label = label

    def __repr__(self) -> str:
        r = self.realisation
        return (f"ExportedSections({self.label}: {r.coefficients.shape[0]} section(s), {r.structure}/{r.precision} at "
                f"{r.sample_rate_hz:g} Hz)")

    def discretise(self, sample_rate_hz: float):
        """``(A, B, C, D)`` of the sections in series at ``sample_rate_hz`` (the export's rate only).

        Parameters
        ----------
        sample_rate_hz : float
            The loop's rate, Hz; another rate than the export's is an ExperimentError.
        """
        from casapeak.controllers.statespace import series

        r = self.realisation
        if abs(float(sample_rate_hz) - r.sample_rate_hz) > 1e-9 * r.sample_rate_hz:
            raise ExperimentError(f"{self!r} runs at {r.sample_rate_hz:g} Hz; the loop runs at {sample_rate_hz:g} Hz")
        sys = None
        for i, row in enumerate(r.values):
            if r.structure == "df2t":
                b0, b1, b2, a1, a2 = row
                blk = (np.array([[-a1, 1.0], [-a2, 0.0]]), np.array([[b1 - a1 * b0], [b2 - a2 * b0]]),
                       np.array([[1.0, 0.0]]), np.array([[b0]]))
            else:
                beta2, g1, g0, a1, a0 = row
                dl = r.delta
                blk = (np.eye(2) + dl * np.array([[-a1, 1.0], [-a0, 0.0]]), dl * np.array([[g1], [g0]]),
                       np.array([[1.0, 0.0]]), np.array([[beta2]]))
            if i == 0:
                blk = (blk[0], blk[1] * r.gain, blk[2], blk[3] * r.gain)
            sys = blk if sys is None else series(sys, blk)
        return sys


def split_loop(realisation: Realisation, filter_sections: int) -> tuple[Realisation, Realisation]:
    """``(controller part, filter part)`` of a realisation of ``C_i F_i`` (the filters are its last sections).

    Parameters
    ----------
    realisation : Realisation
        The whole controller's sections.
    filter_sections : int
        How many of the last sections are the peak filters.
    """
    c = np.asarray(realisation.coefficients)
    k = c.shape[0] - int(filter_sections)
    one = type(realisation.gain)(1.0)
    return (dataclasses.replace(realisation, coefficients=c[:k]),
            dataclasses.replace(realisation, coefficients=c[k:], gain=one))


def recheck_exported(design_folder, responses: dict, continuous_controller: dict | None = None,
                     conditions=None) -> dict:
    """Margins of (20)-(22) with the exported responses, beside the continuous filter's.

    Parameters
    ----------
    design_folder : path
        The study's ``design_export`` folder.
    responses : dict axis -> callable(omega) -> complex ndarray
        The exported filter's (or ``C_i F_i``'s) response on the design grid.
    continuous_controller : dict axis -> bool, optional
        True where the response is the whole ``C_i F_i`` (divided by the design's ``C_i`` here).
    conditions : sequence of Condition, optional
        The conditions checked (default :data:`casapeak.design.conditions.CONDITIONS`): their margins
        with ``Fn`` the exported response and ``Fd = 1`` (:func:`casapeak.design.conditions.margins`).

    Returns
    -------
    dict axis -> {"alpha", "alpha_certified", "alpha_ratio", "worst": {kind: [margin, freq_hz]}, "feasible",
    "designed": {...}}
        ``alpha`` is the design's; ``alpha_certified`` the largest alpha (22) allows with the exported
        response (the design sits on (22), so a discretisation that lowers ``|1 + L|`` there by a
        part in 1e6 makes ``feasible`` false at the design's alpha by that much).
    """
    from casapeak.design.conditions import LoopData, alpha_limit, margins, worst_margins
    from casapeak.design.export import load_design, recheck

    doc, arr = load_design(design_folder)
    designed = recheck(design_folder, conditions=conditions)
    names = [str(n) for n in arr["axis_names"]]
    w = arr["omega_rad_s"]
    sigma, r_m = doc["sigma"], doc["r_m"]
    out = {}
    for k, ax in enumerate(doc["axes"]):
        a = ax["axis"]
        if a not in responses:
            continue
        alpha = ax["chosen"]["alpha"]
        h = responses[a](w)
        if (continuous_controller or {}).get(a):
            i = names.index(a)
            h = h / (arr["controllers0_re"][i, i] + 1j * arr["controllers0_im"][i, i])
        worst = None
        d = arr["disturbance_abs"][k]
        alpha_x = np.inf
        one = np.ones(w.size, dtype=complex)
        for v in range(len(ax["variants"])):
            G = arr[f"{a}_loop{v}_re"] + 1j * arr[f"{a}_loop{v}_im"]
            loop = LoopData(omega=w, G=G, lam=arr[f"{a}_lambda{v}"], d=d, sigma=sigma, r_m=r_m)
            # the exported response as Fn over Fd = 1: L = G h
            worst = worst_margins(margins(loop, h, one, alpha, conditions), w / (2 * np.pi), worst)
            # the largest alpha for which (22) holds with the exported response
            lim = alpha_limit(loop, h, one, conditions)
            pos = ~np.isnan(lim)
            if pos.any():
                alpha_x = min(alpha_x, float(np.min(lim[pos])))
        out[a] = {"alpha": alpha, "alpha_certified": alpha_x, "alpha_ratio": alpha_x / alpha, "worst": worst,
                  "feasible": all(m >= -1e-9 for m, _ in worst.values()),
                  "designed": {"worst": {kk: list(vv) for kk, vv in designed[a]["worst"].items()},
                               "feasible": designed[a]["feasible"]}}
    return out


class _ReadOnlyRun:
    """A finished results folder read stage by stage (files checked against the manifest), never written."""

    def __init__(self, folder: Path):
        from casapeak.results import read_manifest

        self.path = Path(folder)
        self.manifest = read_manifest(self.path)

    def load_stage(self, stage: str) -> tuple[dict, dict]:
        entry = self.manifest["stages"].get(stage)
        if not entry:
            raise ResultsError(f"stage {stage!r} is not complete in {self.path}; run 'casapeak design' there first")
        for filename, digest in entry["files"].items():
            if hashlib.sha256((self.path / filename).read_bytes()).hexdigest() != digest:
                raise ResultsError(f"{self.path / filename} does not match its manifest entry; run the study again")
        summary = json.loads((self.path / f"{stage}.json").read_text())
        npz = self.path / f"{stage}.npz"
        arrays = {}
        if npz.exists():
            with np.load(npz, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        return summary, arrays

    load = load_stage


def verify_exported_on_plant(folder, config, filters: dict, controllers: dict | None = None) -> dict:
    """The study's nonlinear scan with the exported sections in the loop, against its ``verification`` stage.

    Parameters
    ----------
    folder : path
        The finished results folder.
    config : StudyConfig
        Its validated configuration (``config.toml``).
    filters : dict axis -> list of ExportedSections
        The exported peak filters, in series after the controllers.
    controllers : dict axis -> ExportedSections, optional
        Exported controllers replacing the study's for those axes (``--what loop``).

    Returns
    -------
    dict
        ``{"axes": {axis: {"p2p_without", "p2p_with", "change_percent", "design_change_percent",
        "difference_points"}}, "t_window_s", "note"}`` (m or rad, %, percentage points, s).
    """
    from casapeak.study.context import fmu_work, scan_call
    from casapeak.study.study import Study
    from casapeak.verification import verify_on_plant

    folder = Path(folder)
    study = Study(config, _ReadOnlyRun(folder), progress=False, log=logger.debug)
    try:
        _, scan_arrays = study.load("scan")
        _, ev_arrays = study.load("evaluation")
        design_ver, _ = study.load("verification")
        t_win = np.asarray(ev_arrays["t_window"], dtype=float)
        window = (float(t_win[0]), float(t_win[-1]))
        setpoint, kwargs = scan_call(study)
        # the controllers the run used, from its block description: the preset's factory again would
        # re-tune "designed" (minutes, and its window objective scans the FMU once more)
        desc = json.loads((folder / "controllers.json").read_text()).get("description")
        if desc:
            from casapeak.controllers import ControllerSet

            base = ControllerSet.from_description(desc)
        else:
            base = study.controllers()
        ctrl = {a: (controllers or {}).get(a, base[a]) for a in base.axis_order}
        res = fmu_work(study, verify_on_plant, study.fmu_path, ctrl, setpoint, filters, window,
                       baseline_t_s=scan_arrays["t_s"], baseline_error=scan_arrays["error"], **kwargs)
    finally:
        study.close()
    change = res.change_percent
    axes = {}
    for a in res.axes:
        before = design_ver["axes"].get(a, {}).get("change_percent")
        axes[a] = {"p2p_without": float(res.p2p_without[a]), "p2p_with": float(res.p2p_with[a]),
                   "change_percent": change[a], "design_change_percent": before,
                   "difference_points": (None if change[a] is None or before is None else float(change[a] - before))}
    return {"axes": axes, "t_window_s": list(window), "seed": config.scan.seed,
            "note": "the study's nonlinear FMU scanned again with its scan stage's experiment and seed, the exported "
                    "coefficients in the loop; change of the peak-to-peak error in the evaluation's window, beside the "
                    "verification stage's (the continuous design, Tustin prewarped at f0, in double)"}
