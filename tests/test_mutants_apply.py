"""The mutant list of ``tests/mutation/mutants.py`` applies to the current code (every snippet found
exactly once, every mutated file compiles, every mutant changes something), so it cannot rot."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _runner():
    spec = importlib.util.spec_from_file_location("casapeak_run_mutants", ROOT / "tests" / "mutation" / "run_mutants.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


RUNNER = _runner()
MUTANTS, MODULE_TESTS = RUNNER.load_mutants()


def test_the_list_covers_the_four_modules_with_enough_mutants():
    assert set(MODULE_TESTS) == {m.file for m in MUTANTS}
    assert len(MUTANTS) >= 40
    for tests in MODULE_TESTS.values():
        assert all((ROOT / t).is_file() for t in tests)


@pytest.mark.parametrize("i", range(len(MUTANTS)))
def test_every_mutant_applies_once_and_compiles(i):
    m = MUTANTS[i]
    source = (ROOT / m.file).read_text()
    assert source.count(m.original) == 1, f"mutant {m.what!r}: snippet not found exactly once in {m.file}"
    mutated = RUNNER.apply(source, m.original, m.replacement)
    assert mutated != source
    compile(mutated, m.file, "exec")


def test_apply_refuses_a_missing_or_repeated_snippet():
    with pytest.raises(ValueError, match="0 times"):
        RUNNER.apply("a = 1\n", "b = 2", "b = 3")
    with pytest.raises(ValueError, match="2 times"):
        RUNNER.apply("a = 1\na = 1\n", "a = 1", "a = 2")
