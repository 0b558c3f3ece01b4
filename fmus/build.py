"""Build every FMU in ``fmus/`` from its sources: ``python -m fmus.build`` (or ``python fmus/build.py``).

* ``stage6dof.fmu``: FMI 3.0 Model Exchange, exported by casadi's DaeBuilder from
  :mod:`fmus.stage_model` (see :mod:`fmus.build_stage` for the export workarounds).
* ``twomass_fmi2.fmu`` / ``twomass_fmi2_cs.fmu``: FMI 2.0 ME + CS / CS only, hand-written C
  compiled with gcc (see :mod:`fmus.build_twomass`).

``--out-dir DIR`` builds somewhere else (the test suite rebuilds into a temporary folder and
compares with the committed FMUs); ``--check`` only reports whether the committed FMUs' build
records match the current sources.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fmus import build_stage, build_twomass  # noqa: E402
from fmus._buildtools import FMUS_DIR, read_build_record, sources_sha256  # noqa: E402


def current_source_hashes() -> dict[str, str]:
    """The source hash each FMU's build record must carry, from the sources as they are now."""
    from fmus import stage_model, twomass

    stage_params = {n: v[0] for n, v in stage_model.DEFAULT_PARAMETERS.items()}
    twomass_params = {n: v[1] for n, v in twomass.PARAMETERS.items()}
    stage_hash, _ = sources_sha256(build_stage.SOURCES, extra={"parameters": stage_params})
    twomass_hash, _ = sources_sha256(build_twomass.SOURCES, extra={"parameters": twomass_params})
    return {"stage6dof.fmu": stage_hash, "twomass_fmi2.fmu": twomass_hash, "twomass_fmi2_cs.fmu": twomass_hash}


def check(fmu_dir: Path = FMUS_DIR) -> dict[str, bool]:
    """For each FMU: does its embedded source hash equal the hash of the current sources?"""
    result = {}
    for name, expected in current_source_hashes().items():
        path = Path(fmu_dir) / name
        result[name] = path.is_file() and read_build_record(path)["source_sha256"] == expected
    return result


def build_all(out_dir: Path = FMUS_DIR) -> dict[str, dict]:
    """Build all FMUs into ``out_dir``; returns {file name: {'path', 'seconds', 'bytes'}}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {}
    t0 = time.perf_counter()
    path = build_stage.build(out_dir / "stage6dof.fmu")
    report[path.name] = dict(path=path, seconds=time.perf_counter() - t0, bytes=path.stat().st_size)
    t0 = time.perf_counter()
    paths = build_twomass.build(out_dir)
    seconds = time.perf_counter() - t0
    for path in paths.values():
        report[path.name] = dict(path=path, seconds=seconds, bytes=path.stat().st_size)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fmus.build", description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=FMUS_DIR, help="folder for the .fmu files (default fmus/)")
    parser.add_argument("--check", action="store_true",
                        help="do not build; exit 1 if a committed FMU was not built from the current sources")
    args = parser.parse_args(argv)
    if args.check:
        status = check(args.out_dir)
        for name, ok in status.items():
            print(f"{name}: {'up to date' if ok else 'STALE or missing (run python -m fmus.build)'}")
        return 0 if all(status.values()) else 1
    for name, info in build_all(args.out_dir).items():
        print(f"built {info['path']} ({info['bytes'] / 1024:.1f} KiB, {info['seconds']:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
