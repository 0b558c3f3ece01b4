"""Attacks on what the main (unsandboxed) process writes: names from an FMU as paths, an FMU
swapped during a study, and a results folder handed over with planted links or edited files.

One study runs for the whole module (a one-mass FMI 2.0 chain, tests/plant_factory.py, whose
output is named ``x/../../../../elsewhere/TRAVERSAL`` and is paired by ``casapeak init --fmu``
without the user typing it); its FMU file is swapped for another (a heavier mass) while the
scan stage starts. The other tests work on copies of its folder. Known answers: exit code 5
for a results-folder problem (README, "Exit codes"); a file's sha256 as the manifest lists it.
"""

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

from casapeak.cli import main

try:
    from tests.plant_factory import MassChain, build_mass_chain_fmi2
except ImportError:
    from plant_factory import MassChain, build_mass_chain_fmi2

TRAVERSAL = "x/../../../../elsewhere/TRAVERSAL"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The study's folders: ``base`` (four levels deep, so the name's ``..`` reach ``base``'s
    parent), the results folder ``run``, the FMU path and its two sha256 (original, swapped in)."""
    from casapeak.config import load_config
    from casapeak.pipeline import run_study
    from casapeak.study.scan import stage_scan

    base = tmp_path_factory.mktemp("names_as_paths")
    deep = base / "a" / "b" / "c" / "d"
    deep.mkdir(parents=True)
    fmu = build_mass_chain_fmi2(base, "plant", MassChain(masses_kg=(2.0,), input_names=("F",),
                                                         output_names=(TRAVERSAL,)))
    other = build_mass_chain_fmi2(base / "other", "plant", MassChain(masses_kg=(3.0,), input_names=("F",),
                                                                     output_names=(TRAVERSAL,)))
    pristine = shutil.copyfile(fmu, base / "pristine.fmu")
    digests = {"original": hashlib.sha256(fmu.read_bytes()).hexdigest(),
               "swapped": hashlib.sha256(other.read_bytes()).hexdigest()}
    cfg_path = deep / "study.toml"
    assert main(["init", str(cfg_path), "--fmu", str(fmu)]) == 0
    cfg_path.write_text(cfg_path.read_text().replace("n = 1000", "n = 200")
                        .replace("constant_velocity_s = 1.5", "constant_velocity_s = 0.5"))
    config = load_config(cfg_path).with_values({"output": {"folder": str(deep / "R"), "progress": False}})

    def swap_then_scan(s):
        shutil.copyfile(other, fmu)  # another FMU at the study's path, after the plant stage
        return stage_scan(s)

    cwd = os.getcwd()
    os.chdir(deep)
    try:
        run_study(config, overrides={"scan": swap_then_scan}, log=lambda s: None)
    finally:
        os.chdir(cwd)
        shutil.copyfile(pristine, fmu)  # the study's own FMU back, for the resumes below
    return {"base": base, "run": deep / "R", "fmu": fmu, **digests}


def copy_of(study, tmp_path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(study["run"], folder, symlinks=True)
    return folder


def test_an_fmu_output_name_never_becomes_a_path(study):
    assert [p for p in study["base"].rglob("*TRAVERSAL*") if study["run"] not in p.parents] == []
    figures = study["run"] / "figures"
    assert all(p.parent == figures for p in study["run"].rglob("*.png"))
    assert {p.is_dir() for p in figures.iterdir()} == {False}
    assert (figures / "plant_bode.png").is_file() and len(list(figures.glob("nyquist_x_*-*.png"))) == 1


def test_every_stage_records_the_hash_of_the_fmu_it_ran(study):
    run = study["run"]
    plant = json.loads((run / "plant.json").read_text())["fmu_sha256"]
    scan = json.loads((run / "scan.json").read_text())["metadata"]["fmu_sha256"]
    verification = json.loads((run / "verification.json").read_text())["fmu"]["sha256"]
    manifest = json.loads((run / "manifest.json").read_text())["identity"]["fmu_sha256"]
    assert plant == scan == verification == manifest == study["original"] != study["swapped"]


def test_the_manifest_lists_the_design_export(study):
    files = json.loads((study["run"] / "manifest.json").read_text())["stages"]["design"]["files"]
    for name in ("design_export/design.json", "design_export/design_data.npz"):
        assert files[name] == hashlib.sha256((study["run"] / name).read_bytes()).hexdigest()


def test_an_edited_export_is_refused_by_the_report(study, tmp_path, capsys):
    folder = copy_of(study, tmp_path)
    export = folder / "design_export" / "design.json"
    doc = json.loads(export.read_text())
    doc["axes"][0]["chosen"]["alpha"] = 123456.7
    export.write_text(json.dumps(doc))
    assert main(["report", str(folder)]) == 5
    assert "design_export/design.json" in capsys.readouterr().err


def test_a_swapped_stage_file_is_refused_by_the_report(study, tmp_path, capsys):
    folder = copy_of(study, tmp_path)
    shutil.copyfile(folder / "plant.npz", folder / "evaluation.npz")
    assert main(["report", str(folder)]) == 5
    err = capsys.readouterr().err
    assert "evaluation.npz" in err and "KeyError" not in err


def test_an_edited_export_is_computed_again_on_resume(study, tmp_path):
    folder = copy_of(study, tmp_path)
    export = folder / "design_export" / "design.json"
    written = export.read_text()
    export.write_text(written.replace('"alpha":', '"alpha": 123456.7, "was":', 1))
    cfg = folder / "config.toml"
    assert main(["design", str(cfg), "--out", str(folder), "--no-progress", "--no-report"]) == 0
    again, before = json.loads(export.read_text()), json.loads(written)
    assert "123456.7" not in export.read_text()
    assert again["axes"][0]["chosen"]["alpha"] == before["axes"][0]["chosen"]["alpha"]


@pytest.mark.parametrize("link", ["symbolic", "hard"])
def test_a_planted_lock_link_empties_no_file_elsewhere(study, tmp_path, capsys, link):
    folder = copy_of(study, tmp_path)
    victim = tmp_path / "victim.txt"
    victim.write_text("a file outside the results folder\n")
    (os.symlink if link == "symbolic" else os.link)(victim, folder / ".lock")
    assert main(["design", str(folder / "config.toml"), "--out", str(folder), "--no-progress"]) == 5
    assert ".lock" in capsys.readouterr().err
    assert victim.read_text() == "a file outside the results folder\n"


def test_a_foreign_folder_is_refused_without_overwrite(study, tmp_path, capsys):
    folder = tmp_path / "mine"
    (folder / "figures").mkdir(parents=True)
    mine = {"config.toml": "# the user's own\n", "report.html": "<p>the user's own</p>\n",
            "figures/plant_bode.png": "not a casapeak figure\n"}
    for name, text in mine.items():
        (folder / name).write_text(text)
    assert main(["design", str(study["run"] / "config.toml"), "--out", str(folder), "--no-progress"]) == 5
    assert "not a casapeak results folder" in capsys.readouterr().err
    assert {n: (folder / n).read_text() for n in mine} == mine and not (folder / "manifest.json").exists()


def test_a_dangling_results_link_is_named(study, tmp_path, capsys):
    link = tmp_path / "results"
    link.symlink_to(tmp_path / "gone")
    assert main(["design", str(study["run"] / "config.toml"), "--out", str(link), "--no-progress"]) == 5
    err = capsys.readouterr().err
    assert "symbolic link" in err and "does not exist" in err and "File exists" not in err


def test_the_run_is_complete_only_once_the_report_exists(study, tmp_path, monkeypatch):
    from casapeak.study import runner

    folder = copy_of(study, tmp_path)
    (folder / "report.html").unlink()
    seen = []
    real = runner.write_report

    def watching(path, fmt="html"):
        seen.append(json.loads((Path(path) / "manifest.json").read_text())["status"])
        return real(path, fmt=fmt)

    monkeypatch.setattr(runner, "write_report", watching)
    assert main(["design", str(folder / "config.toml"), "--out", str(folder), "--no-progress"]) == 0
    assert seen == ["running"]
    assert json.loads((folder / "manifest.json").read_text())["status"] == "complete"


@pytest.mark.parametrize("sub", ["design_export", "figures"])
def test_a_planted_folder_link_is_not_written_through(study, tmp_path, capsys, sub):
    folder = copy_of(study, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(folder / sub, elsewhere)
    shutil.rmtree(folder / sub)
    (folder / sub).symlink_to(elsewhere, target_is_directory=True)
    if sub == "design_export":  # the stage no longer matches its manifest: computed again, and written
        export = elsewhere / "design.json"
        export.write_text(export.read_text().replace('"alpha":', '"alpha": 123456.7, "was":', 1))
    before = {p.name: p.read_bytes() for p in elsewhere.iterdir()}
    (folder / "report.html").unlink()
    assert main(["design", str(folder / "config.toml"), "--out", str(folder), "--no-progress"]) == 5
    assert "symbolic link" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in elsewhere.iterdir()} == before


def test_file_stems_keep_safe_names_and_never_collide_on_unsafe_ones():
    from casapeak.safe_names import MAX_STEM_CHARS, file_stem

    assert file_stem("nyquist_x") == "nyquist_x" and file_stem("theta_z.2") == "theta_z.2"
    stems = {n: file_stem(n) for n in ("x/y", "x_y", "x y", "x\\y", "..", ".hidden", "x" * 300, "é", "")}
    assert len(set(stems.values())) == len(stems)  # x_y is kept; the others get their hash suffix
    for name, stem in stems.items():
        assert "/" not in stem and "\\" not in stem and ".." not in stem and not stem.startswith(".")
        assert 0 < len(stem) <= MAX_STEM_CHARS and stem.isascii(), (name, stem)
    assert file_stem("x/y") == file_stem("x/y")  # the same name, the same file
