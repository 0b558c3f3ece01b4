"""The package as a user gets it: ``pip install .`` (not editable) into a fresh environment, then
``casapeak init`` and ``casapeak design`` from an empty folder, with nothing of the source tree.

The fresh environment sees the site-packages of the environment running this test, where the
project's dependencies are installed (a ``.pth`` file lists them; never the base interpreter's
system site-packages, which need not hold them), and installs only casapeak itself
(``--no-deps``), so the test needs no network beyond the build backend pip fetches (setuptools,
from ``pyproject.toml``'s ``build-system``). Every dependency ``pyproject.toml`` declares is
checked to be found there before anything runs.
"""

import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ("pyproject.toml", "README.md", "casapeak", "fmus", "studies")


def _copy_source(dest: Path) -> None:
    # pip builds in the source tree (build/, *.egg-info): a copy keeps the checkout clean
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "*.pyc")
    for name in SOURCE:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        else:
            shutil.copy2(src, dest / name)


def _environment_with_this_sites_packages(env_dir: Path) -> Path:
    """A venv (no system site-packages) whose ``sys.path`` ends with this environment's site-packages."""
    venv.EnvBuilder(system_site_packages=False, with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    ours = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()]
    ours = list(dict.fromkeys(str(Path(p).resolve()) for p in ours if Path(p).is_dir()))
    (Path(purelib) / "casapeak_test_environment.pth").write_text("\n".join(ours) + "\n")
    return python


def _declared_dependencies() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return [re.split(r"[\[<>=!~; ]", d, maxsplit=1)[0] for d in deps]


@pytest.mark.slow
def test_pip_install_then_init_and_design_from_an_empty_folder(tmp_path):
    source, env_dir, work = tmp_path / "source", tmp_path / "env", tmp_path / "empty"
    source.mkdir()
    work.mkdir()
    _copy_source(source)
    python = _environment_with_this_sites_packages(env_dir)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["MPLBACKEND"] = "Agg"
    missing = subprocess.run([str(python), "-c", "import importlib.metadata as m, sys\n"
                              "for d in sys.argv[1:]:\n"
                              "    try: m.distribution(d)\n"
                              "    except m.PackageNotFoundError: print(d)", *_declared_dependencies()],
                             check=True, env=env, cwd=work, capture_output=True, text=True).stdout.split()
    assert missing == [], f"declared dependencies not installed in the test environment: {missing}"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    "--disable-pip-version-check", str(source)], check=True, env=env, cwd=work,
                   capture_output=True, text=True)
    where = subprocess.run([str(python), "-c", "import casapeak, studies, fmus; print(casapeak.__file__); "
                            "print(fmus.__file__)"], check=True, env=env, cwd=work, capture_output=True,
                           text=True).stdout.split()
    site = env_dir.resolve()
    assert all(Path(p).resolve().is_relative_to(site) for p in where), where  # not the source tree

    casapeak = str(env_dir / "bin" / "casapeak")
    done = subprocess.run([casapeak, "init", "my.toml"], env=env, cwd=work, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    fmu_line = next(line for line in (work / "my.toml").read_text().splitlines() if line.startswith("fmu"))
    fmu = Path(fmu_line.split("=", 1)[1].strip().strip('"'))
    assert fmu.is_file() and fmu.resolve().is_relative_to(site)  # the FMU shipped as package data

    done = subprocess.run([casapeak, "design", "my.toml", "--no-progress"], env=env, cwd=work,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    results = next(p.parent for p in work.rglob("manifest.json"))
    assert json.loads((results / "manifest.json").read_text())["status"] == "complete"
    assert (results / "report.html").is_file()
    x = json.loads((results / "design.json").read_text())["axes"]["x"]
    # the paper study (studies/paper.toml, which init writes): alpha 810597 with rho = 1 on the
    # editable install (README's main job, (22) certified at every FFT bin too); the installed
    # package must give the same design
    assert x["nlp"]["alpha"] == pytest.approx(810596.8, rel=1e-6)
    assert x["agreement"]["verdict"] == "agree" and x["agreement"]["global_check_passed"] is True
