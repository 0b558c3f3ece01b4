"""Result of one solver on one axis problem, with its provenance."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from casapeak.design.problem import ConstraintCheck
from casapeak.provenance import package_versions

__all__ = ["DesignSolution", "recorded_versions"]


@functools.cache
def _versions_of_this_process() -> tuple[tuple[str, str | None], ...]:
    return tuple(package_versions().items())


def recorded_versions() -> dict[str, str | None]:
    """The package versions every design result records (``casapeak.provenance.package_versions``).

    Read once per process: the installed distributions do not change while it runs, and reading
    their metadata costs about 8 ms, once per solver answer and axis otherwise.
    """
    return dict(_versions_of_this_process())


@dataclass
class DesignSolution:
    """One solver's answer for one axis.

    Attributes
    ----------
    axis, solver : str
        Axis name; ``"ipopt"`` or ``"cccp"``.
    alpha : float
        The solver's alpha: IPOPT's optimum, or the CCCP bisection's last feasible alpha (``alpha_ok``).
    alpha_certified : float
        ``alpha_star(q)``: the largest alpha for which the returned parameters satisfy the exact
        constraints on the full grid (closed form, eq. 28 solved for alpha); 0 if (20)/(21) fail.
    params : list of dict
        Per peak filter ``{'freq_hz', 'rho', 'eta'}``.
    q : ndarray
        Problem coordinates (see ``AxisProblem``).
    success : bool
        The solver reported success AND the exact check passed at ``alpha``.
    status : str
        Status in the vocabulary of :mod:`casapeak.design.status`: for IPOPT its ``return_status``
        mapped (``"optimal"``, ...; the raw one in ``stats["return_status"]``), for the CCCP the
        bisection's outcome (``"converged"``, ``"upper_bound_feasible"``, ...).
    check : ConstraintCheck
        Exact constraints on the full grid at ``(q, alpha)``.
    wall_time_s : float
    iterates : list of dict
        CCCP: every iterate of every bisection step; IPOPT: one entry per start.
    bracket : dict
        CCCP bracket history: initial bounds, widenings, final ``alpha_ok``/``alpha_ng``.
    notes : list of str
        Anything a reader must know (bracket capped the optimum, start failed, ...).
    settings, versions, stats : dict
        Provenance.
    """

    axis: str
    solver: str
    alpha: float
    alpha_certified: float
    params: list[dict]
    q: np.ndarray
    success: bool
    status: str
    check: ConstraintCheck
    wall_time_s: float
    iterates: list[dict] = field(default_factory=list)
    bracket: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    versions: dict = field(default_factory=recorded_versions)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["q"] = np.asarray(self.q).tolist()
        return d

    def summary(self) -> str:
        p = ", ".join(f"f0={x['freq_hz']:.4g} Hz rho={x['rho']:.4g} eta={x['eta']:.3g}" for x in self.params)
        worst = ", ".join(f"{k.kind} {k.worst_margin:+.3g} @ {k.worst_freq_hz:.4g} Hz" for k in self.check.kinds)
        return (f"{self.solver} [{self.axis}] alpha={self.alpha:.6g} (certified {self.alpha_certified:.6g}) {p}; "
                f"status={self.status} success={self.success}; worst margins: {worst}; {self.wall_time_s * 1e3:.1f} ms")
