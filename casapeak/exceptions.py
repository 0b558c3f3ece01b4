"""Every error casapeak raises on purpose.

Each class subclasses the builtin a caller would otherwise catch (as python-control's
``ControlDimension(ValueError)`` does), so ``except ValueError`` keeps working, and the message
always says what was wrong and what was expected. Errors that carry several problems at once
(a model description, a configuration) keep them in ``.problems``.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["interrupted", "CasapeakError", "ProblemListMixin", "DimensionError", "GridError", "DataError",
           "MeasuredDataError", "PreconditionError", "FMUError",
           "FMUArchiveError", "ModelDescriptionError", "UnknownVariableError", "CapabilityError",
           "FMUCallError", "FMUCrashError", "FMUProtocolError", "FMUTimeoutError", "InstabilityError",
           "ExperimentError", "SpecificationError", "InfeasibleError", "RobustInfeasibleError", "SolverError", "ConfigError",
           "ResultsError", "DocstringError"]


class CasapeakError(Exception):
    """Base class of every error raised by casapeak."""


class ProblemListMixin:
    """An error that reports several problems at once (one per line).

    Parameters
    ----------
    headline : str
        What failed, the message's first line.
    problems : iterable of str, optional
        Each problem, kept in ``.problems`` and listed below the headline as ``  - <problem>``.
    """

    def __init__(self, headline: str, problems: Iterable[str] = ()):
        self.problems = list(problems)
        text = headline
        if self.problems:
            text += "\n" + "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(text)


# --- data: grids, shapes, values ---------------------------------------------------------------
class DimensionError(CasapeakError, ValueError):
    """Arrays whose shapes do not fit together (FRD products, operating points, weights)."""


class GridError(CasapeakError, ValueError):
    """A frequency grid that is not 1-D, not strictly increasing or not positive."""


class DataError(CasapeakError, ValueError):
    """Values that cannot be used: NaN or inf, negative where positive is required."""


class MeasuredDataError(ProblemListMixin, DataError):
    """A measured-data file (plant FRD, error records, controller coefficients) that cannot be used;
    the message names the file and where in it, ``.problems`` lists every problem found."""


# --- FMUs --------------------------------------------------------------------------------------
class FMUError(CasapeakError):
    """Anything wrong with an FMU; the message names the FMU file."""


class FMUArchiveError(FMUError, ValueError):
    """The file is not a usable FMU archive (not a zip, unsafe paths, too large, no binary)."""


class ModelDescriptionError(ProblemListMixin, FMUError, ValueError):
    """modelDescription.xml is missing or invalid; ``.problems`` lists every problem found."""


class UnknownVariableError(FMUError, KeyError):
    """A variable name that the model does not have; the message lists close matches."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class CapabilityError(FMUError, ValueError):
    """The FMU cannot do what was asked (e.g. linearise a Co-Simulation-only FMU)."""


class FMUCallError(FMUError, RuntimeError):
    """An FMI call returned an error status, or NaN/inf; the message names the call."""


class FMUCrashError(FMUError, RuntimeError):
    """The worker process running the FMU died (segfault, abort, out of memory)."""


class FMUProtocolError(FMUError, RuntimeError):
    """The worker process running the FMU sent a reply that breaks the protocol; it was killed."""


class FMUTimeoutError(FMUError, TimeoutError):
    """The FMU did not finish within its time limit; the worker was killed."""


# --- loop and simulation -----------------------------------------------------------------------
class InstabilityError(CasapeakError, RuntimeError):
    """A closed loop that is unstable where stability is required."""


class ExperimentError(CasapeakError, ValueError):
    """A scan or identification experiment that cannot be run as specified."""


# --- design ------------------------------------------------------------------------------------
class SpecificationError(CasapeakError, ValueError):
    """A design specification that makes no sense (margins without a circle, bad bounds)."""


class InfeasibleError(CasapeakError, RuntimeError):
    """No feasible design exists for the specification (e.g. even alpha_min fails)."""


class RobustInfeasibleError(InfeasibleError):
    """No one filter satisfies (20)-(22) for every training variant; ``.variants`` names the culprits.

    Parameters
    ----------
    message : str
        What failed.
    variants : list of str
        The culprit variants (empty where they could not be named), kept in ``.variants``.
    details : dict, optional
        Per-axis findings of the diagnosis, kept in ``.details``.
    """

    def __init__(self, message: str, variants: list[str], details: dict | None = None):
        super().__init__(message)
        self.variants = list(variants)
        self.details = dict(details or {})


class PreconditionError(ProblemListMixin, InfeasibleError):
    """The fixed controllers miss the paper's pre-condition before any design: an unfiltered loop
    inside the margin circle, a Gershgorin band over -1, or an unstable closed loop. ``.problems``
    names every failing axis with its frequency, margins and what to change; ``.report`` holds the
    numbers (``casapeak.precondition.PreconditionReport``).

    Parameters
    ----------
    headline : str
        What failed, the message's first line.
    problems : iterable of str, optional
        One per failing axis, kept in ``.problems``.
    report : PreconditionReport, optional
        The numbers of the check, kept in ``.report``.
    """

    def __init__(self, headline: str, problems=(), report=None):
        super().__init__(headline, problems)
        self.report = report


class SolverError(CasapeakError, RuntimeError):
    """A numerical solver failed; the message carries its status. Never a silent result."""


# --- user surface ------------------------------------------------------------------------------
class ConfigError(ProblemListMixin, CasapeakError, ValueError):
    """A study configuration with problems; ``.problems`` lists each with its location."""


class ResultsError(CasapeakError, OSError):
    """A results folder that cannot be written or read back."""


# --- the package's own source ------------------------------------------------------------------
class DocstringError(ProblemListMixin, CasapeakError, ValueError):
    """A docstring whose shared parameter texts cannot be put in place
    (:func:`casapeak.docstrings.shared_parameters`); raised at import, ``.problems`` lists each."""


def interrupted(error: BaseException) -> bool:
    """True where ``error`` is, or was caused by, an interrupt (Ctrl-C, or SIGTERM handled as one).

    An interrupt that arrives while a compiled extension initialises comes back as that import's
    error (pybind11: ``ImportError: initialization failed``, raised from the interrupt); the run was
    still interrupted, not broken.

    Parameters
    ----------
    error : BaseException or None
        The error; its chain of ``__cause__`` / ``__context__`` is followed (each error once).

    Returns
    -------
    bool
        Whether a KeyboardInterrupt (or subclass) is in the chain.
    """
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False
