"""Every public function and method documents each of its parameters in a numpydoc ``Parameters``
section (as python-control's ``docstrings_test.py``), so that docs and signatures stay in step.

The public API is what each module lists in ``__all__``: its functions, the public methods its
classes define themselves (properties, and dunder methods, excluded), and the classes'
constructors (documented in the class docstring's ``Parameters``, or, for dataclasses, in its
``Attributes``). ``*args`` / ``**kwargs`` are not required.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import casapeak

# casapeak.__main__ is ``python -m casapeak``: importing it runs the command line (and exits), and
# it has no public names of its own (``main`` is casapeak.cli's).
EXCLUDED = {"casapeak.__main__"}

# Modules whose docstrings are not yet in step (none now); remove an entry when its module passes.
# Everything else must pass now.
PENDING: set[str] = set()

_SECTION = re.compile(r"^\s*(Parameters|Attributes)\s*\n\s*-{3,}\s*\n", re.M)
_NEXT = re.compile(r"^\s*[A-Z][A-Za-z ]+\s*\n\s*-{3,}\s*$", re.M)


def documented_names(doc: str | None, sections=("Parameters",)) -> set[str]:
    """Names listed in the given numpydoc sections (``a : type``, ``a, b : type`` or a bare ``a``)."""
    names: set[str] = set()
    if not doc:
        return names
    doc = inspect.cleandoc(doc)
    for m in _SECTION.finditer(doc):
        if m.group(1) not in sections:
            continue
        body = doc[m.end():]
        stop = _NEXT.search(body)
        body = body[:stop.start()] if stop else body
        for line in body.splitlines():
            if not line or line[0].isspace():
                continue
            head = line.split(" : ")[0].split(":")[0] if " : " in line or line.rstrip().endswith(":") else line
            for part in head.split(","):
                part = part.strip().lstrip("*")
                if part.isidentifier():
                    names.add(part)
    return names


def _required(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def _public_api():
    for info in pkgutil.walk_packages(casapeak.__path__, "casapeak."):
        if info.name in EXCLUDED or info.name in PENDING:
            continue
        mod = importlib.import_module(info.name)
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name)
            if getattr(obj, "__module__", None) != mod.__name__:
                continue          # re-exported: checked in its own module
            if inspect.isfunction(obj):
                yield f"{mod.__name__}.{name}", obj, obj.__doc__, ("Parameters",)
            elif inspect.isclass(obj):
                sections = ("Parameters", "Attributes") if dataclasses.is_dataclass(obj) else ("Parameters",)
                init = obj.__dict__.get("__init__")
                if init is not None or dataclasses.is_dataclass(obj):
                    yield f"{mod.__name__}.{name}", (init or obj), obj.__doc__, sections
                for meth_name, meth in vars(obj).items():
                    if meth_name.startswith("_") or not inspect.isfunction(meth):
                        continue
                    yield f"{mod.__name__}.{name}.{meth_name}", meth, meth.__doc__, ("Parameters",)


API = sorted({(q, f, d, s) for q, f, d, s in _public_api() if _required(f)}, key=lambda t: t[0])


def test_the_lists_name_real_modules_and_something_is_checked():
    known = {m.name for m in pkgutil.walk_packages(casapeak.__path__, "casapeak.")}
    assert (EXCLUDED | PENDING) <= known | {"casapeak.scan", "casapeak.report", "casapeak.design"}
    assert len(API) > 80


def test_the_check_reads_numpydoc():
    doc = """Summary.

    Parameters
    ----------
    a : float
        Words.
    b, c : int
    d
        A bare name.

    Returns
    -------
    e : float
    """
    assert documented_names(doc) == {"a", "b", "c", "d"}


@pytest.mark.parametrize("qualname, func, doc, sections", API, ids=[a[0] for a in API])
def test_every_parameter_is_documented(qualname, func, doc, sections):
    missing = [p for p in _required(func) if p not in documented_names(doc, sections)]
    assert not missing, f"{qualname}: parameters {missing} are not in its numpydoc {' / '.join(sections)}"


def test_the_check_reads_parameters_put_in_by_shared_parameters():
    # casapeak.docstrings fills {{name}} lines at import; this check reads __doc__, so it sees the filled text
    from casapeak.docstrings import shared_parameters

    doc = """Summary.

    Parameters
    ----------
    {{plant}}
    gain : float
    """
    assert documented_names(doc) == {"gain"}
    f = shared_parameters(plant="plant : tuple\n    ``(A, B, C, D)``.")(type("F", (), {"__doc__": doc}))
    assert documented_names(f.__doc__) == {"plant", "gain"}


def test_no_public_docstring_keeps_a_shared_parameter_token():
    kept = [q for q, _, doc, _ in API if doc and "{{" in doc]
    assert not kept, f"docstrings with a {{{{name}}}} line left in: {kept}"
    from casapeak.loop import error_filter
    assert {"plant_abcd", "controllers", "filters", "delay_s", "pade_order", "control_inputs",
            "measured_outputs"} <= documented_names(error_filter.__doc__)
