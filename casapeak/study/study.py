"""The study in progress: :class:`Study` (its configuration, its results folder, the objects rebuilt
from them) and the stage names, :data:`STAGES`.

::

    plant --> controllers --> scan --> identification --> spectrum --> design --> evaluation --> verification
          --> verdict

Each stage is a function ``(study) -> (summary, arrays)`` in a module of its own
(:mod:`casapeak.study.plant` ... :mod:`casapeak.study.verdict`) and reads what it needs from the
stages before it *through the results folder* (:class:`casapeak.results.RunFolder`), so a run that
is interrupted or fails keeps every completed stage, and a re-run with the same configuration
starts where it stopped. Objects that are cheap and deterministic to rebuild (the FMU handle, the
controllers) are rebuilt from the configuration; everything measured or optimised is stored.

This module knows no stage function: the table of them is handed in (``stage_functions``, the
runner's :data:`casapeak.study.runner.STAGE_FUNCTIONS`), so that the stage modules can import it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.exceptions import SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.plant_recipe import PlantRecipe, recipe_from_config
from casapeak.results import RunFolder

__all__ = ["STAGES", "PROGRESS_LOGGER", "Study", "check_same_fmu"]

#: The logger of the stages' progress lines (``[stage] ...``), which the command line shows on stdout.
PROGRESS_LOGGER = "casapeak.pipeline"

logger = logging.getLogger(PROGRESS_LOGGER)

STAGES = ("plant", "controllers", "scan", "identification", "spectrum", "design", "evaluation", "verification",
          "verdict")


@dataclass
class Study:
    """A design study in progress: its configuration, its folder, and the objects rebuilt from them.

    Extension points (instead of subclassing): ``recipe`` (:class:`casapeak.plant_recipe.PlantRecipe`:
    names, scan set-up, disturbance, controller factory; default from the configuration) and
    ``overrides`` (stage name -> function(study) -> (summary, arrays), replacing that stage of
    ``stage_functions``, the table of every stage's function).

    Attributes
    ----------
    config : dict
        The validated configuration (:func:`casapeak.config.load_config`).
    run : casapeak.results.RunFolder
        The results folder the stages read from and write to.
    progress : bool
        Draw the scan's and the identification's progress bars (a terminal only).
    log : callable(str)
        Receives the progress lines (default: the ``casapeak.pipeline`` logger at INFO).
    timings_s : dict
        Free for callers' own timings, s (the stages record theirs in their summaries).
    recipe : casapeak.plant_recipe.PlantRecipe, optional
        The plant's names, scan set-up, disturbance and controller factory.
    overrides : dict
        Stage name -> function(study) -> (summary, arrays), used instead of
        ``stage_functions``' entry.
    stage_functions : mapping, optional
        Stage name -> function(study) -> (summary, arrays): the stages this study runs
        (:data:`casapeak.study.runner.STAGE_FUNCTIONS`); None for a study that only reads its
        folder or runs stage functions itself.
    tuning_details : dict, optional
        What the controller factory reported about its tuning (the "auto" preset's numbers).
    """

    config: dict
    run: RunFolder
    progress: bool = True
    log: Callable[[str], None] = logger.info
    timings_s: dict = field(default_factory=dict)
    recipe: PlantRecipe | None = None
    overrides: dict[str, Callable] = field(default_factory=dict)
    stage_functions: Mapping[str, Callable] | None = field(default=None, repr=False)

    _loaded: dict = field(default_factory=dict, repr=False, init=False)
    _fmu_model: Any = field(default=None, repr=False, init=False)
    _controllers: Any = field(default=None, repr=False, init=False)
    tuning_details: dict | None = field(default=None, repr=False)

    def __post_init__(self):
        from casapeak.config import as_study_config

        self.config = as_study_config(self.config)  # a dict is validated here
        if self.recipe is None:
            self.recipe = recipe_from_config(self.config)
        unknown = sorted(set(self.overrides) - set(STAGES))
        if unknown:
            raise SpecificationError(f"stage overrides for unknown stages {unknown}; the stages are {list(STAGES)}")

    def fmu_model(self):
        """The study's FMU, loaded once for all its FMU stages (one worker when ``plant.isolated``).

        The worker's start (an interpreter, numpy, fmpy, the sandbox) is paid once per study, not
        once per stage; :meth:`close` ends it. A worker that crashed is restarted by its session.
        The worker reads a private copy of the FMU made as it starts; its SHA-256 must be the one
        the results folder's manifest recorded (FMUArchiveError otherwise), so that every stage
        of a run, a resumed one too, works on the same file.
        """
        from casapeak.fmu import load_fmu

        cfg = self.config.plant
        if self._fmu_model is None:
            model = load_fmu(self.fmu_path, isolated=cfg.isolated, timeout_s=cfg.timeout_s)
            # the file the run folder was opened for (its manifest's identity), and no other
            expected = (getattr(self.run, "manifest", {}).get("identity") or {}).get("fmu_sha256")
            if expected is not None and model.file_sha256 != expected:
                model.close()
                check_same_fmu(self, expected, model.file_sha256)
            self._fmu_model = model
        return self._fmu_model

    def close(self) -> None:
        """End the study's FMU worker (if one runs)."""
        model, self._fmu_model = self._fmu_model, None
        if model is not None:
            model.close()

    def load(self, stage: str) -> tuple[dict, dict]:
        """A completed stage's (summary, arrays), read from the folder once per study.

        Parameters
        ----------
        stage : str
            One of :data:`STAGES`; ResultsError when it is not complete in the folder.
        """
        if stage not in self._loaded:
            self._loaded[stage] = self.run.load_stage(stage)
        return self._loaded[stage]

    def stage_function(self, name: str) -> Callable:
        """The function that computes stage ``name``: the override if one is given, else the
        study's table's (``stage_functions``).

        Parameters
        ----------
        name : str
            One of :data:`STAGES`.
        """
        if name in self.overrides:
            return self.overrides[name]
        if self.stage_functions is None:
            raise SpecificationError(f"stage {name!r}: this study was given no stage functions (stage_functions=None) "
                                     "and no override for it; pass casapeak.study.runner.STAGE_FUNCTIONS")
        return self.stage_functions[name]

    # --- rebuilt objects -------------------------------------------------------------------------
    @property
    def fmu_path(self) -> Path:
        return Path(self.config.plant.fmu)

    @property
    def parameters(self) -> dict[str, float]:
        return dict(self.config.plant.parameters)

    @property
    def axes(self) -> list[str]:
        return list(self.recipe.outputs)

    @property
    def from_data(self) -> bool:
        """True for a study from measured data (no FMU)."""
        return self.config.plant.source == "measured"

    @property
    def omega(self) -> np.ndarray:
        """The design grid, rad/s: the config's, or the measured FRD's."""
        if self.from_data:
            return self.load("plant")[1]["P_omega"]
        g = self.config.grid
        return paper_grid_rad_s(g.n, g.f_min_hz, g.f_max_hz)

    def controllers(self):
        """The fixed controllers, from the recipe's factory (built once per study)."""
        if self._controllers is None:
            self._controllers = self.recipe.controllers(self)
            got = list(self._controllers.axis_order)
            if got != list(self.recipe.outputs):
                raise SpecificationError(f"the controller factory {self.recipe.controller_label!r} returned "
                                         f"controllers for {got}; expected one per plant output, in the order "
                                         f"{list(self.recipe.outputs)}")
        return self._controllers

    def model_parameters(self) -> dict[str, float]:
        """The FMU's parameter values (start values overridden by the config), for tuning C."""
        summary, _ = self.load("plant")
        return dict(summary["parameter_values"])

    _model_parameters = model_parameters

    @property
    def has_state_space(self) -> bool:
        return "A" in self.load("plant")[1]

    def plant_abcd(self) -> dict[str, Any]:
        summary, arrays = self.load("plant")
        if "A" not in arrays:
            raise SpecificationError(f"{self.fmu_path.name}: the plant stage has no state-space model "
                                     f"({summary['method']}); this step needs one")
        return {"A": arrays["A"], "B": arrays["B"], "C": arrays["C"], "D": arrays["D"],
                "inputs": summary["inputs"], "outputs": summary["outputs"], "states": summary["states"]}

    def tuning_plant_frd(self) -> FRD:
        """The plant FRD the fixed controllers are tuned from: the plant stage's (with the loop delay)."""
        _, arrays = self.load("plant")
        return FRD.from_arrays(arrays, "P", {"source": self.load("plant")[0].get("method", "linearised")})

    def design_plant_frd(self) -> FRD:
        """The plant FRD the design uses (linearised or identified, with the loop delay)."""
        _, arrays = self.load("plant")
        if self.config.design.frd_source == "measured":
            return FRD.from_arrays(arrays, "P", {"source": "measured"})
        if self.config.design.frd_source == "identified":
            _, ident = self.load("identification")
            return FRD.from_arrays(ident, "P_grid", {"source": "identified"})
        return FRD.from_arrays(arrays, "P", {"source": "linearised"})

    # --- stage machinery -------------------------------------------------------------------------
    def stage(self, name: str, compute: Callable[[], tuple[dict, dict]]) -> dict:
        """Stage ``name``'s summary: kept from the folder when it is complete there, else computed
        and saved (with its wall time, ``wall_time_s``).

        Parameters
        ----------
        name : str
            One of :data:`STAGES`.
        compute : callable() -> (dict, dict)
            Computes the stage's (summary, arrays) when it has to run.
        """
        if self.run.has_stage(name):
            self.log(f"[{name}] done earlier, kept ({self.run.path / (name + '.json')})")
            return self.load(name)[0]
        self.log(f"[{name}] ...")
        t0 = time.perf_counter()
        summary, arrays = compute()
        summary["wall_time_s"] = time.perf_counter() - t0
        self.run.save_stage(name, summary, arrays)
        self.log(f"[{name}] done in {summary['wall_time_s']:.2f} s")
        return summary


def check_same_fmu(study: Study, checked: str, loaded: str) -> None:
    """FMUArchiveError where the FMU the stage checked is not the one its worker loaded (the file
    at the study's path was replaced in between): a stage never mixes two files.

    Parameters
    ----------
    study : Study
        The running study (its FMU path, for the message).
    checked, loaded : str
        SHA-256 of the file the stage checked and of the one its worker loaded (hex).
    """
    from casapeak.exceptions import FMUArchiveError

    if checked != loaded:
        raise FMUArchiveError(f"FMU {str(study.fmu_path)!r} changed while the study opened it (SHA-256 {checked[:16]}... "
                              f"checked, {loaded[:16]}... loaded); leave the file alone while a study runs")
