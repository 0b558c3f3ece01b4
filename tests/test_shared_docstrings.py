"""casapeak.docstrings.shared_parameters: a block written once stands in every docstring that names
it, indented as its token line, and a misspelt or forgotten name is an error at import.

The expected docstrings are written out by hand here (what the docstring would be, typed in
place), so the substitution is checked against text, not against itself.
"""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
import textwrap

import pytest

from casapeak.docstrings import shared_parameters
from casapeak.exceptions import CasapeakError, DocstringError

PLANT = """\
plant : tuple
    ``(A, B, C, D)`` of the plant.
    More words, at the entry's own indentation."""

GAIN = """
gain : float
    Loop gain, 1.

"""


def test_a_block_takes_its_token_lines_place_indented_as_that_line():
    @shared_parameters(plant=PLANT, gain=GAIN)
    def f(plant, gain, extra):
        """Summary.

        Parameters
        ----------
        {{plant}}
        {{ gain }}
        extra : int
            Written in place.

        Notes
        -----
        Text after.
        """

    expected = """Summary.

        Parameters
        ----------
        plant : tuple
            ``(A, B, C, D)`` of the plant.
            More words, at the entry's own indentation.
        gain : float
            Loop gain, 1.
        extra : int
            Written in place.

        Notes
        -----
        Text after.
        """
    assert f.__doc__ == expected


def test_the_same_block_in_two_docstrings_at_two_indentations_and_on_a_class():
    @shared_parameters(gain=GAIN)
    class Loop:
        """A loop.

        Parameters
        ----------
        {{gain}}
        """

        @shared_parameters(gain=GAIN)
        def retune(self, gain):
            """Set the gain.

            Parameters
            ----------
            {{gain}}
            """

    assert "\n        gain : float\n            Loop gain, 1.\n" in Loop.__doc__
    assert "\n            gain : float\n                Loop gain, 1.\n" in Loop.retune.__doc__
    assert inspect.getdoc(Loop) == inspect.getdoc(Loop.retune).replace("Set the gain.", "A loop.")


def test_the_decorated_object_is_returned_itself():
    def g(gain):
        """G.

        Parameters
        ----------
        {{gain}}
        """

    assert shared_parameters(gain=GAIN)(g) is g


def _problems(blocks, doc):
    def f():
        pass

    f.__doc__ = textwrap.dedent(doc)
    with pytest.raises(DocstringError) as err:
        shared_parameters(**blocks)(f)
    assert isinstance(err.value, CasapeakError) and isinstance(err.value, ValueError)
    assert "f" in str(err.value).splitlines()[0]
    return err.value.problems


def test_a_misspelt_token_is_an_error_naming_both_sides():
    problems = _problems({"plant": PLANT}, """S.

    Parameters
    ----------
    {{plnat}}
    """)
    assert len(problems) == 2
    assert "names {{plnat}}" in problems[0] and "'plant'" in problems[0]
    assert "block 'plant' is given but the docstring has no line {{plant}}" == problems[1]


def test_a_block_with_no_token_is_an_error():
    problems = _problems({"plant": PLANT, "gain": GAIN}, """S.

    Parameters
    ----------
    {{plant}}
    gain : float
    """)
    assert problems == ["block 'gain' is given but the docstring has no line {{gain}}"]


def test_a_token_left_without_any_block_is_an_error():
    problems = _problems({}, """S.

    {{plant}}
    """)
    assert len(problems) == 1 and "no block 'plant' is given (given: none)" in problems[0]


def test_a_token_inside_a_line_is_an_error_not_a_silent_leftover():
    problems = _problems({"plant": PLANT}, """S.

    See {{plant}} here.
    {{plant}} {{plant}}
    {{plant}}
    """)
    assert len(problems) == 2
    assert all("a token must stand alone on its line" in p for p in problems)
    assert "line 3 'See {{plant}} here.'" in problems[0]


def test_bad_blocks_are_all_reported_at_once():
    problems = _problems({"a": 3, "b": "  \n ", "c": "x : int\n    {{a}}"}, """S.

    {{a}}
    {{b}}
    {{c}}
    """)
    assert problems == ["block 'a' must be a str; got int",
                        "block 'b' is empty; expected the text of one or more numpydoc entries",
                        "block 'c' holds the token(s) ['a']; blocks are substituted once, not nested"]


def test_no_docstring_is_an_error_unless_python_stripped_them():
    def f():
        pass

    with pytest.raises(DocstringError, match="has no docstring"):
        shared_parameters(gain=GAIN)(f)
    # under -OO every docstring is None; importing the package must still work
    code = ("import casapeak.loop, casapeak.fleet.report, casapeak.fmu.session, casapeak.fmu.simulation, "
            "casapeak.report.plots, casapeak.report.study_figures; "
            "assert casapeak.loop.closed_loop.__doc__ is None and casapeak.report.plots.nyquist_margins.__doc__ is None")
    done = subprocess.run([sys.executable, "-OO", "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
