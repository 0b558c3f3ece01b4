"""Run the hand-made mutants of ``tests/mutation/mutants.py`` against the tests of their module.

Each mutant is applied to a temporary copy of the repository (``casapeak/`` and ``tests/`` copied,
``fmus/`` and ``studies/`` linked), and the module's test files (``MODULE_TESTS``) run on that copy
in a subprocess with a time limit. A mutant is *killed* when the tests fail (or time out), and
*survives* when they pass. The unmutated copy is run first and must pass. Not part of the default
pytest run (a minute or more per module); run it as

    python tests/mutation/run_mutants.py [--module casapeak/margins.py] [--timeout 300] [--json out.json]

and read the kill rate per module (equivalent mutants, marked in the list, are counted apart).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load_mutants():
    """``(MUTANTS, MODULE_TESTS)`` from ``mutants.py`` beside this script."""
    spec = importlib.util.spec_from_file_location("casapeak_mutants", Path(__file__).with_name("mutants.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod   # dataclasses look their module up while building the class
    spec.loader.exec_module(mod)
    return mod.MUTANTS, mod.MODULE_TESTS


def apply(source: str, original: str, replacement: str) -> str:
    """``source`` with its one occurrence of ``original`` replaced; ValueError unless exactly one."""
    n = source.count(original)
    if n != 1:
        raise ValueError(f"snippet found {n} times (expected exactly once): {original!r}")
    return source.replace(original, replacement)


def _copy_repo(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    shutil.copytree(ROOT / "casapeak", dest / "casapeak", ignore=ignore)
    shutil.copytree(ROOT / "tests", dest / "tests", ignore=ignore)
    for name in ("fmus", "studies"):
        (dest / name).symlink_to(ROOT / name)
    shutil.copy2(ROOT / "pyproject.toml", dest / "pyproject.toml")


def _run_tests(copy: Path, tests: list[str], timeout_s: float) -> tuple[str, float, str]:
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1", MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-n", "0", "-p", "no:cacheprovider", "-p", "no:randomly", *tests]
    t0 = time.perf_counter()
    try:
        res = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0, ""
    tail = (res.stdout.strip().splitlines() or [""])[-1]
    return ("passed" if res.returncode == 0 else "failed"), time.perf_counter() - t0, tail


def _check_import_location(copy: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    out = subprocess.run([sys.executable, "-c", "import casapeak; print(casapeak.__file__)"], cwd=copy, env=env,
                         capture_output=True, text=True, check=True).stdout.strip()
    if not Path(out).resolve().is_relative_to(copy.resolve()):
        raise SystemExit(f"the copy's casapeak is not the one imported ({out}); the mutants would not be tested")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--module", action="append", help="only the mutants of this file (repeatable)")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per test run (a timeout kills)")
    parser.add_argument("--json", type=Path, help="write the per-mutant outcomes here")
    args = parser.parse_args(argv)
    mutants, module_tests = load_mutants()
    modules = args.module or list(module_tests)
    results = []
    with tempfile.TemporaryDirectory(prefix="casapeak_mutants_") as tmp:
        copy = Path(tmp) / "repo"
        copy.mkdir()
        _copy_repo(copy)
        _check_import_location(copy)
        for module in modules:
            tests = module_tests[module]
            target = copy / module
            pristine = target.read_text()
            status, dt, tail = _run_tests(copy, tests, args.timeout)
            if status != "passed":
                raise SystemExit(f"{module}: the unmutated tests do not pass ({status}: {tail})")
            print(f"{module}: baseline passed in {dt:.1f} s", flush=True)
            for i, m in enumerate(mt for mt in mutants if mt.file == module):
                target.write_text(apply(pristine, m.original, m.replacement))
                try:
                    status, dt, tail = _run_tests(copy, tests, args.timeout)
                finally:
                    target.write_text(pristine)
                killed = status != "passed"
                tag = "killed" if killed else ("EQUIVALENT" if m.equivalent else "SURVIVED")
                print(f"  [{tag:10s}] {i:2d} {m.what} ({dt:.1f} s)", flush=True)
                results.append({"file": module, "what": m.what, "status": status, "killed": killed,
                                "equivalent": m.equivalent, "seconds": round(dt, 1)})
    print("\nkill rate per module (equivalent mutants excluded from the denominator):")
    total_k = total_n = 0
    for module in modules:
        rows = [r for r in results if r["file"] == module]
        counted = [r for r in rows if not (r["equivalent"] and not r["killed"])]
        k = sum(r["killed"] for r in counted)
        total_k, total_n = total_k + k, total_n + len(counted)
        eq = len(rows) - len(counted)
        print(f"  {module:30s} {k:3d}/{len(counted):3d} = {100 * k / max(len(counted), 1):5.1f} %"
              f"  ({eq} equivalent)")
        for r in rows:
            if not r["killed"]:
                print(f"      survived: {r['what']}" + (f"  [equivalent: {r['equivalent']}]" if r["equivalent"] else ""))
    print(f"  {'all':30s} {total_k:3d}/{total_n:3d} = {100 * total_k / max(total_n, 1):5.1f} %")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
