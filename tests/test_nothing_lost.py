"""Nothing lost: an interrupted or failed design run keeps every completed stage, says so
in its manifest, and a re-run resumes from the stages it kept; atomic writes never leave a half
file; a stage file damaged later is computed again instead of trusted.

Known answers: which stage functions run is counted by wrapping ``casapeak.pipeline.STAGE_FUNCTIONS``
(a resumed run must call none of the completed ones again); the files of completed stages are
compared byte for byte; the manifest states are those documented in ``casapeak/results.py``
("running", "complete", "failed", "interrupted"); exit codes are those of ``casapeak/cli.py``.
Real stages (plant, controllers, scan, identification off, spectrum, design) run at a reduced size
(60 grid points, 0.3 s constant-velocity window, about 2 s); the evaluation stage is replaced by a
small function that reads the design and scan stages back from the folder, because its real
computation is not the point here.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from casapeak import atomic, pipeline
from casapeak.cli import main
from casapeak.config import default_config, dumps
from casapeak.exceptions import InfeasibleError, ResultsError
from casapeak.results import RunFolder, read_manifest

ROOT = Path(__file__).resolve().parents[1]
STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"
BEFORE_DESIGN = ("plant", "controllers", "scan", "identification", "spectrum")


def small_config(folder: Path, **design) -> dict:
    cfg = default_config()
    cfg["plant"]["fmu"] = str(STAGE_FMU)
    cfg["grid"]["n"] = 60
    cfg["scan"]["constant_velocity_s"] = 0.45   # two periods of the 6.67 Hz line after the settling
    cfg["identification"]["enabled"] = False
    cfg["output"]["folder"] = str(folder)
    cfg["output"]["progress"] = False
    cfg["design"].update(design)
    return cfg


def write_toml(path: Path, cfg: dict) -> Path:
    path.write_text(dumps(cfg))
    return path


def stage_files(folder: Path, stages) -> dict[str, bytes]:
    out = {}
    for s in stages:
        for suffix in (".json", ".npz"):
            p = folder / f"{s}{suffix}"
            if p.exists():
                out[p.name] = p.read_bytes()
    return out


def fake_evaluation(study):
    """Stands in for the evaluation stage: reads the design and the scan back from the folder."""
    design, _ = study.run.load_stage("design")
    _, scan = study.run.load_stage("scan")
    ptp = float(np.ptp(scan["error"][0]))
    return ({"filters": design["filters"], "x_peak_to_peak_m": ptp, "text": f"x peak-to-peak {ptp:.3g} m",
             "steady_state": {"change_percent": {"x": -50.0}}, "time_domain": None}, {"ptp": np.array([ptp])})


def fake_verification(study):
    """Stands in for the verification stage (a second FMU scan): reads the evaluation back."""
    evaluation, _ = study.run.load_stage("evaluation")
    return {"source": "fmu", "filters": evaluation["filters"], "axes": {"x": {"change_percent": -50.0}}}, {}


class Stages:
    """Wraps every stage function so that its calls are counted; ``replace`` swaps one in."""

    def __init__(self, monkeypatch):
        self.calls = Counter()
        self._mp = monkeypatch
        self.original = dict(pipeline.STAGE_FUNCTIONS)
        for name, f in self.original.items():
            self.replace(name, f)
        self.replace("evaluation", fake_evaluation)
        self.replace("verification", fake_verification)

    def replace(self, name, func):
        def counted(study, func=func, name=name):
            self.calls[name] += 1
            return func(study)

        self._mp.setitem(pipeline.STAGE_FUNCTIONS, name, counted)

    def interrupt_at(self, name):
        def stop(study):
            raise KeyboardInterrupt
        self.replace(name, stop)

    def restore(self, name):
        fakes = {"evaluation": fake_evaluation, "verification": fake_verification}
        self.replace(name, fakes.get(name, self.original.get(name)))


@pytest.fixture
def stages(monkeypatch):
    return Stages(monkeypatch)


def quiet(_):
    pass


# --- interruption and resume -----------------------------------------------------------------
def test_interrupted_run_keeps_its_stages_and_resumes(tmp_path, stages):
    folder = tmp_path / "run"
    cfg = small_config(folder)
    stages.interrupt_at("design")
    with pytest.raises(KeyboardInterrupt):
        pipeline.run_study(cfg, report=False, log=quiet)
    manifest = read_manifest(folder)
    assert manifest["status"] == "interrupted" and manifest["error"].startswith("KeyboardInterrupt")
    assert sorted(manifest["stages"]) == sorted(BEFORE_DESIGN)
    assert all(stages.calls[s] == 1 for s in BEFORE_DESIGN) and stages.calls["design"] == 1
    kept = stage_files(folder, BEFORE_DESIGN)
    assert {"plant.npz", "scan.npz", "spectrum.npz"} <= set(kept)

    stages.restore("design")
    stages.calls.clear()
    result = pipeline.run_study(cfg, report=False, log=quiet)
    # resumed: none of the completed stage functions ran again, the rest ran once
    assert all(stages.calls[s] == 0 for s in BEFORE_DESIGN), stages.calls
    assert stages.calls["design"] == 1 and stages.calls["evaluation"] == 1
    assert stage_files(folder, BEFORE_DESIGN) == kept
    assert read_manifest(folder)["status"] == "complete"
    # the design used the kept spectrum: its filter sits at the spectrum's peak frequency
    spectrum = json.loads((folder / "spectrum.json").read_text())
    f0 = result.summaries["design"]["filters"]["x"][0]["freq_hz"]
    assert f0 == pytest.approx(spectrum["peak_frequency_hz"]["x"], rel=1e-12)
    assert result.summaries["evaluation"]["filters"] == result.summaries["design"]["filters"]


def test_cli_exit_130_on_interrupt_then_resume(tmp_path, stages, capsys):
    folder = tmp_path / "run"
    toml = write_toml(tmp_path / "study.toml", small_config(folder))
    stages.interrupt_at("spectrum")
    code = main(["design", str(toml), "--no-report", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 130 and "casapeak: interrupted" in err
    assert read_manifest(folder)["status"] == "interrupted"
    done = ("plant", "controllers", "scan", "identification")
    run = RunFolder.__new__(RunFolder)   # read-only look: do not re-open (that would mark it running)
    run.path, run.manifest = folder, read_manifest(folder)
    assert all(run.has_stage(s) for s in done) and not run.has_stage("spectrum")
    kept = stage_files(folder, done)

    stages.restore("spectrum")
    stages.calls.clear()
    code = main(["design", str(toml), "--no-report", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert f"results: {folder} (complete)" in captured.out
    assert all(stages.calls[s] == 0 for s in done), stages.calls
    assert stages.calls["spectrum"] == 1 and stages.calls["design"] == 1
    assert stage_files(folder, done) == kept


def test_cli_exit_4_for_an_infeasible_design_keeps_earlier_stages(tmp_path, stages, capsys):
    # 10 dB / 60 deg asks more than the loop without peak filter has: the unfiltered loop already
    # violates the circle (20), the pre-condition fails in the controllers stage, before any design
    # -> PreconditionError (an InfeasibleError) -> exit 4, nothing designed
    from casapeak.exceptions import PreconditionError

    folder = tmp_path / "run"
    toml = write_toml(tmp_path / "strict.toml", small_config(folder, gain_margin_db=10.0, phase_margin_deg=60.0))
    code = main(["design", str(toml), "--no-report", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 4, err
    assert "error (PreconditionError)" in err and "axis 'x'" in err and "phase" in err
    manifest = read_manifest(folder)
    assert manifest["status"] == "failed" and manifest["error"].startswith("PreconditionError")
    assert sorted(manifest["stages"]) == ["plant"]
    assert stages.calls["design"] == 0 and not (folder / "design_export").exists()
    kept = stage_files(folder, ("plant",))

    stages.calls.clear()   # the same spec again: the plant stage is reused, the answer is the same
    assert main(["design", str(toml), "--no-report", "--no-progress"]) == 4
    assert "error (PreconditionError)" in capsys.readouterr().err
    assert stages.calls["plant"] == 0 and stages.calls["design"] == 0
    assert stage_files(folder, ("plant",)) == kept
    with pytest.raises(InfeasibleError) as info:   # and from the API, the same error type
        pipeline.run_study(small_config(folder, gain_margin_db=10.0, phase_margin_deg=60.0), report=False, log=quiet)
    assert isinstance(info.value, PreconditionError)


# --- atomic writes ---------------------------------------------------------------------------
@pytest.mark.parametrize("where", ["replace", "fsync"])
@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_crash_inside_an_atomic_write_keeps_the_old_file(tmp_path, monkeypatch, where, error):
    target = tmp_path / "result.json"
    atomic.atomic_write_text(target, '{"alpha": 1.0}')

    def crash(*args, **kwargs):
        raise error

    monkeypatch.setattr(atomic.os, where, crash)
    expected = ResultsError if isinstance(error, OSError) else KeyboardInterrupt
    with pytest.raises(expected) as info:
        atomic.atomic_write_text(target, '{"alpha": 2.0, "half": "writ')
    if expected is ResultsError:
        assert f"cannot write {target}" in str(info.value) and "No space left on device" in str(info.value)
    monkeypatch.undo()
    assert target.read_text() == '{"alpha": 1.0}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]   # no temporary file left


def test_crash_while_saving_a_stage_keeps_the_previous_stage(tmp_path, monkeypatch):
    run = RunFolder(tmp_path, default_config())
    run.save_stage("scan", {"version": 1}, {"e": np.ones(3)})
    real_replace = os.replace

    def crash_on_npz(src, dst):
        if str(dst).endswith(".npz"):
            raise OSError(5, "Input/output error")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", crash_on_npz)
    with pytest.raises(ResultsError, match="scan.npz: Input/output error"):
        run.save_stage("scan", {"version": 2}, {"e": np.zeros(3)})
    monkeypatch.undo()
    again = RunFolder(tmp_path, default_config())
    assert again.has_stage("scan")
    summary, arrays = again.load_stage("scan")
    assert summary == {"version": 1} and arrays["e"].tolist() == [1.0, 1.0, 1.0]
    assert not list(tmp_path.glob(".*.tmp"))


def test_interrupt_inside_a_stage_write_during_a_run(tmp_path, monkeypatch, stages):
    # Ctrl-C lands while scan.npz is being renamed into place: the run is "interrupted", the
    # stages before it are kept, no temporary file is left, and the re-run starts at the scan.
    folder = tmp_path / "run"
    cfg = small_config(folder)
    real_replace = os.replace

    def interrupt_scan(src, dst):
        if Path(dst).name == "scan.npz":
            raise KeyboardInterrupt
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", interrupt_scan)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run_study(cfg, stages=("plant", "controllers", "scan"), report=False, log=quiet)
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    manifest = read_manifest(folder)
    assert manifest["status"] == "interrupted" and sorted(manifest["stages"]) == ["controllers", "plant"]
    assert not (folder / "scan.npz").exists() and not list(folder.glob(".*.tmp"))
    stages.calls.clear()
    pipeline.run_study(cfg, stages=("plant", "controllers", "scan"), report=False, log=quiet)
    assert stages.calls == Counter({"scan": 1})
    assert "scan" in read_manifest(folder)["stages"]


# --- damaged stage files are not trusted -------------------------------------------------------
def _fake(name):
    def compute(study):
        if name != "plant":   # each stage reads the one before it, as the real ones do
            study.run.load_stage(pipeline.STAGES[pipeline.STAGES.index(name) - 1])
        summary = {"stage": name, "text": f"{name} done"}   # "text": what summary_text prints of evaluation
        if name == "verdict":     # a success, so that the command exits 0 (casapeak.verdict's fields)
            summary.update(status="improved", scanned_axis="x", reason="fake",
                           change_percent={"eq30": -50.0, "time_domain": None, "plant": -50.0})
        return summary, {"value": np.arange(4.0) * (1 + pipeline.STAGES.index(name))}
    return compute


def use_fakes(stages):
    for name in pipeline.STAGES:
        stages.replace(name, _fake(name))


@pytest.mark.parametrize("damage", ["flip_byte", "truncate", "delete", "rewrite_json"])
def test_damaged_stage_file_is_computed_again(tmp_path, stages, damage):
    use_fakes(stages)
    cfg = small_config(tmp_path / "run")
    folder = tmp_path / "run"
    pipeline.run_study(cfg, report=False, log=quiet)
    assert read_manifest(folder)["status"] == "complete"
    npz, js = folder / "scan.npz", folder / "scan.json"
    if damage == "flip_byte":
        data = bytearray(npz.read_bytes())
        data[len(data) // 2] ^= 0xFF
        npz.write_bytes(bytes(data))
    elif damage == "truncate":
        npz.write_bytes(npz.read_bytes()[:100])
    elif damage == "delete":
        npz.unlink()
    else:
        js.write_text('{"stage": "scan", "edited": true}')
    stages.calls.clear()
    result = pipeline.run_study(cfg, report=False, log=quiet)
    assert stages.calls == Counter({"scan": 1}), stages.calls   # only the damaged stage ran again
    assert "edited" not in result.summaries["scan"]
    assert read_manifest(folder)["status"] == "complete"
    _, arrays = RunFolder(folder, cfg).load_stage("scan")
    np.testing.assert_array_equal(arrays["value"], np.arange(4.0) * 3)


# --- what a resume may and may not trust -------------------------------------------------------------
@pytest.mark.parametrize("change", ["progress_flag", "folder_spelling"])
def test_resume_does_not_depend_on_display_options(tmp_path, stages, capsys, change):
    use_fakes(stages)
    stages.interrupt_at("design")
    folder = tmp_path / "run"
    cfg = small_config(folder)
    cfg["output"]["progress"] = True        # the file asks for progress bars; the first run turned them off
    toml = write_toml(tmp_path / "study.toml", cfg)
    assert main(["design", str(toml), "--out", str(folder), "--no-report", "--no-progress"]) == 130
    stages.replace("design", _fake("design"))
    stages.calls.clear()
    again = ["design", str(toml), "--no-report"]
    again += ["--out", str(folder)] if change == "progress_flag" else ["--out", f"{tmp_path}/./run", "--no-progress"]
    code = main(again)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert all(stages.calls[s] == 0 for s in BEFORE_DESIGN), stages.calls   # resumed, not refused


def test_fmu_replaced_at_the_same_path_is_not_trusted(tmp_path, stages):
    use_fakes(stages)
    plant = tmp_path / "plant.fmu"
    plant.write_bytes(STAGE_FMU.read_bytes())
    cfg = small_config(tmp_path / "run")
    cfg["plant"]["fmu"] = str(plant)
    pipeline.run_study(cfg, report=False, log=quiet)
    plant.write_bytes((ROOT / "fmus" / "twomass_fmi2.fmu").read_bytes())   # the user swaps the plant
    stages.calls.clear()
    try:
        pipeline.run_study(cfg, report=False, log=quiet)
    except ResultsError as err:   # refusing to resume is an acceptable answer too
        assert "FMU" in str(err) or "fmu" in str(err)
    else:
        assert stages.calls["plant"] == 1, "the plant stage of the old FMU was reused"


def test_an_interrupt_inside_an_import_is_an_interrupt(tmp_path):
    # SIGTERM handled as Ctrl-C can arrive while a compiled extension initialises; pybind11 then
    # raises ImportError("initialization failed") from the interrupt. The run was interrupted: the
    # manifest and the exit code must say so, not "failed" / internal error.
    from casapeak.cli import EXIT_INTERRUPTED, _error_code
    from casapeak.exceptions import interrupted
    from casapeak.config import default_config
    from casapeak.results import RunFolder, read_manifest

    try:
        try:
            raise KeyboardInterrupt("terminated by SIGTERM")
        except KeyboardInterrupt as stop:
            raise ImportError("initialization failed") from stop
    except ImportError as err:
        wrapped = err
    assert interrupted(wrapped) and not interrupted(ImportError("initialization failed"))
    assert _error_code(wrapped, "design") == EXIT_INTERRUPTED
    run = RunFolder(tmp_path / "run", default_config())
    run.mark_failed(wrapped)
    assert read_manifest(tmp_path / "run")["status"] == "interrupted"
