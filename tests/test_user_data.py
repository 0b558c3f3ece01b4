"""Bad data is the user's: a measured file or a coefficient table that cannot be used ends with exit 2
(never 1, "internal error"), the message naming the file and the line, column or key to change, both
from ``casapeak check`` (which reads the files) and from ``casapeak design``."""

from __future__ import annotations

import shutil
import tomllib

import numpy as np
import pytest
import tomli_w

from casapeak.cli import main
from casapeak.config import REPO_ROOT

DATA = REPO_ROOT / "studies" / "data"


@pytest.fixture()
def measured_study(tmp_path):
    """A copy of studies/measured_data.toml and its data files, in ``tmp_path``."""
    shutil.copytree(DATA, tmp_path / "data")
    raw = tomllib.loads((REPO_ROOT / "studies" / "measured_data.toml").read_text())
    raw["output"]["folder"] = str(tmp_path / "run")

    def write(edit=None):
        doc = tomllib.loads(tomli_w.dumps(raw))
        if edit is not None:
            edit(doc)
        path = tmp_path / "study.toml"
        path.write_text(tomli_w.dumps(doc))
        return path

    return tmp_path, write


def _nan_in_csv(folder):
    csv = folder / "data" / "stage_plant.csv"
    lines = csv.read_text().splitlines()
    first_data = next(k for k, line in enumerate(lines) if not line.startswith("#")) + 1   # 0-based row after header
    cells = lines[first_data + 3].split(",")
    cells[2] = "nan"                                     # column 2 = x/F_x_im
    lines[first_data + 3] = ",".join(cells)
    csv.write_text("\n".join(lines) + "\n")
    return first_data + 3 + 1                            # the 1-based line number


def _gap_in_t(folder):
    path = folder / "data" / "stage_scan_errors.npz"
    d = dict(np.load(path))
    d["t_s"] = d["t_s"].copy()
    d["t_s"][100:] += 0.01                               # a 10 ms gap after sample 99
    np.savez(path, **d)


def test_check_reads_the_data_files_and_names_file_line_and_column(measured_study, capsys):
    folder, write = measured_study
    study = write()
    assert main(["check", str(study)]) == 0
    line = _nan_in_csv(folder)
    _gap_in_t(folder)
    assert main(["check", str(study)]) == 2
    err = capsys.readouterr().err
    assert "stage_plant.csv" in err and f"line {line}" in err and "'x/F_x_im'" in err
    assert "stage_scan_errors.npz" in err and "index 99 to index 100" in err and "not uniform" in err


@pytest.mark.parametrize("edit, expected", [
    (lambda d: d["controllers"]["coefficients"]["x"].update(numerator=[1.0]),
     "controllers.coefficients.x: keys ['den', 'num', 'numerator']"),
    (lambda d: d["controllers"]["coefficients"]["y"]["den"].__setitem__(1, "a"), "controllers.coefficients.y.den[1]"),
    (lambda d: d["plant"].update(outputs=["x", "y", "theta_z", "z", "theta_x", "yaw"]), "yaw"),
])
def test_check_lists_coefficient_and_column_problems_with_their_key(measured_study, capsys, edit, expected):
    _, write = measured_study
    assert main(["check", str(write(edit))]) == 2
    assert expected in capsys.readouterr().err


def test_design_on_bad_data_exits_2_not_internal_error(measured_study, capsys):
    folder, write = measured_study
    study = write(lambda d: d["scan"].update(constant_velocity_window_s=[]))
    # the records' own window taken out: no window to use, the key to set named
    d = dict(np.load(folder / "data" / "stage_scan_errors.npz"))
    d.pop("t_window_s")
    np.savez(folder / "data" / "stage_scan_errors.npz", **d)
    assert main(["check", str(study)]) == 2
    assert "scan.constant_velocity_window_s" in capsys.readouterr().err
    line = _nan_in_csv(folder)
    assert main(["design", str(study), "--no-progress", "--no-report"]) == 2
    err = capsys.readouterr().err
    assert "internal error" not in err and str(study) in err and f"line {line}" in err


def test_records_are_carried_to_the_presets_controllers(measured_study, capsys):
    """The shipped records were measured with controllers.coefficients (the hand-tuned stage loop);
    with preset = "auto" the study's loop is another, so the scan stage carries the records to it
    (casapeak.carried_records) and says so: x 13.37 um as measured, 12.35 um carried (the FMU
    scanned with those controllers measured 11.95 um); the design then rests on the carried
    records. Without the records' controllers the run stops with exit 2 and names the key."""
    import json

    folder, write = measured_study
    study = write(lambda d: d["controllers"].update(preset="auto"))
    assert main(["design", str(study), "--no-progress", "--no-report"]) == 0
    scan = json.loads((folder / "run" / "scan.json").read_text())
    carried = scan["carried_to_controllers"]
    assert (carried["from"], carried["to"]) == ("controllers.coefficients", "auto")
    assert scan["peak_to_peak_as_measured"]["x"] == pytest.approx(1.337e-5, rel=1e-3)
    assert scan["peak_to_peak"]["x"] == pytest.approx(1.2347e-5, rel=2e-3)
    assert carried["wraparound"]["x"] < 1e-3 * scan["peak_to_peak"]["x"]
    capsys.readouterr()
    # (closed_loop_stable given: without the records' controllers the stability count has no reference)
    bare = write(lambda d: (d["controllers"].update(preset="auto", closed_loop_stable=True),
                            d["controllers"].pop("coefficients"),
                            d["output"].update(folder=str(folder / "run2"))))
    assert main(["design", str(bare), "--no-progress", "--no-report"]) == 2
    assert "controllers.coefficients" in capsys.readouterr().err
