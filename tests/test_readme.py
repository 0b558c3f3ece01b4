"""README.md stays true: its API tour runs, and the commands it names exist."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_api_tour_runs_and_designs_the_x_axis(monkeypatch, capsys):
    code = re.search(r"## A short tour of the API\n\n```python\n(.*?)```", README, re.S).group(1)
    monkeypatch.chdir(ROOT)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.axis == "x" and result.chosen["alpha"] > 0
    assert "agreement" in capsys.readouterr().out


def test_main_job_config_and_test_command_exist():
    assert "casapeak design studies/paper.toml --out results/paper" in README
    assert (ROOT / "studies" / "paper.toml").is_file()
    assert "python -m pytest -q" in README
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python -m pytest -q" in ci and "pip install" in ci
