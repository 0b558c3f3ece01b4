"""The fixed controllers in the export: ``controllers.json`` (blocks, transfer function, state space).

Per axis, from the controllers stage's block description (``controllers.json["description"]`` of
the results folder, the controllers the run used; every preset with blocks, "designed" included):

    {"format": "casapeak-controllers", "format_version": 1, "preset",
     "axes": {AXIS: {"blocks": [...], "transfer_function": {"num": [...], "den": [...]},
                     "state_space": {"A", "B", "C", "D"}, "tuning": {...}}}}

``num`` / ``den`` are the continuous controller's polynomials in ``s`` (highest power first, exact
products of the blocks' polynomials, :meth:`casapeak.controllers.AxisController.coefficients`);
``A, B, C, D`` its continuous realisation (:meth:`casapeak.controllers.AxisController.state_space`),
input the axis's error, output its command, SI units of the plant. ``tuning`` (preset "designed"
only) is the chosen answer, its objective and margins from the tuning record.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.strict_json import dumps

__all__ = ["controllers_document", "write_controllers"]

#: The tuning record's entries copied into the export (preset "designed").
TUNING_KEYS = ("chosen", "crossover_hz", "phase_margin_deg", "gain_margin_db", "notches_hz", "structure",
               "window_reference")


def controllers_document(controllers, preset: str | None = None, tuning: dict | None = None) -> dict:
    """The export's controllers document (module docstring).

    Parameters
    ----------
    controllers : casapeak.controllers.ControllerSet
        The run's fixed controllers (rebuilt from its block description).
    preset : str, optional
        The run's ``controllers.preset``.
    tuning : dict, optional
        ``controllers.json["tuning"]`` (axis -> record), preset "designed".
    """
    axes = {}
    for a in controllers.axis_order:
        c = controllers.controllers[a]
        num, den = c.coefficients()
        A, B, C, D = c.state_space()
        row = {"blocks": c.describe()["blocks"],
               "transfer_function": {"num": np.asarray(num, dtype=float).tolist(),
                                     "den": np.asarray(den, dtype=float).tolist()},
               "state_space": {k: np.atleast_2d(np.asarray(v, dtype=float)).tolist()
                               for k, v in zip("ABCD", (A, B, C, D))}}
        t = (tuning or {}).get(a)
        if isinstance(t, dict):
            row["tuning"] = {k: t[k] for k in TUNING_KEYS if k in t}
        axes[a] = row
    return {"format": "casapeak-controllers", "format_version": 1, "preset": preset, "axes": axes}


def write_controllers(out, controllers, preset: str | None = None, tuning: dict | None = None) -> Path:
    """Write :func:`controllers_document` as ``out/controllers.json``; returns its path.

    Parameters
    ----------
    out : path
        The export folder.
    controllers : casapeak.controllers.ControllerSet
        The run's fixed controllers.
    preset : str, optional
        The run's ``controllers.preset``.
    tuning : dict, optional
        ``controllers.json["tuning"]``.
    """
    return atomic_write_text(Path(out) / "controllers.json",
                             dumps(controllers_document(controllers, preset, tuning), indent=1))
