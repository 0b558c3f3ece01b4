"""The baseline of the benchmarks: another git ref of this repository, checked out beside the working
tree with ``git worktree`` in a temporary folder, and each measurement run once per tree.

A measurement is a probe of :mod:`_probe` (this tree's copy, so both sides are timed by the same
code) run as a child process whose ``PYTHONPATH`` and working folder are the tree measured: the
package imported is that tree's own. The two runs of a probe follow each other, and the load
average is read before each, so that a ratio compares like with like on a shared machine.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).resolve().with_name("_probe.py")

#: The baseline when the repository has no tag: the last commit before the report went back to
#: plain matplotlib and the sample loop to one engine.
DEFAULT_COMMIT = "94fed3d"


def default_ref() -> str:
    """The newest tag (by creation date), else :data:`DEFAULT_COMMIT`."""
    tags = subprocess.run(["git", "tag", "--sort=-creatordate"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.split()
    return tags[0] if tags else DEFAULT_COMMIT


@contextlib.contextmanager
def checked_out(ref: str) -> Iterator[Path]:
    """``ref`` checked out (detached) in a temporary folder by ``git worktree``; removed afterwards."""
    sha = subprocess.run(["git", "rev-parse", "--verify", f"{ref}^{{commit}}"], cwd=ROOT, capture_output=True,
                         text=True)
    if sha.returncode != 0:
        raise SystemExit(f"--baseline {ref!r} is not a commit of {ROOT}: {sha.stderr.strip()}")
    with tempfile.TemporaryDirectory(prefix="casapeak-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(tree), sha.stdout.strip()], cwd=ROOT,
                       check=True)
        try:
            yield tree
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False)


def load() -> str:
    """The 1- and 5-minute load averages, e.g. ``'load 0.4/0.6'``."""
    one, five, _ = os.getloadavg()
    return f"load {one:.1f}/{five:.1f}"


def probe(tree: Path, what: str, *args: str) -> dict:
    """Run probe ``what`` of :mod:`_probe` against the package of ``tree``; its JSON result, with the
    load average before it as ``load``."""
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    before = load()
    done = subprocess.run([sys.executable, str(PROBE), what, *args], cwd=tree, env=env, capture_output=True,
                          text=True)
    if done.returncode != 0:
        raise SystemExit(f"probe {what} on {tree} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["load"] = before
    return result


def add_baseline_option(parser) -> None:
    """``--baseline REF`` (default :func:`default_ref`)."""
    parser.add_argument("--baseline", default=None, metavar="REF",
                        help=f"git ref to compare against (default: the newest tag, else {DEFAULT_COMMIT})")


def table(rows: list[tuple[str, str, str, float | None, str]], ref: str) -> str:
    """The rows ``(what, baseline, this tree, baseline / this tree, notes)`` as a text table."""
    lines = [f"{'measurement':42s} {ref[:16]:>16s} {'this tree':>16s} {'ratio':>7s}  load / notes"]
    for what, base, ours, ratio, note in rows:
        r = f"{ratio:7.2f}" if ratio is not None else " " * 7
        lines.append(f"{what:42s} {base:>16s} {ours:>16s} {r}  {note}")
    return "\n".join(lines)


def dumps(obj) -> str:
    """One JSON line (what a probe prints last)."""
    return json.dumps(obj)
