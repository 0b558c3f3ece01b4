"""FMU import: archive checks, model description, linearisation, worker-process isolation.

::

    from casapeak.fmu import check_archive, load_fmu
    info = check_archive("plant.fmu")            # no code loaded; raises on any problem
    with load_fmu("plant.fmu") as model:         # isolated in a worker process by default
        print(model.describe())
        lin = model.linearise(inputs=["F_x"], outputs=["x"])
        frd = lin.to_frd(omega)
"""

from casapeak.fmu.archive import ArchiveInfo, check_archive
from casapeak.fmu.conformance import check_channels, default_channels
from casapeak.fmu.description import VariableInfo
from casapeak.fmu.linearise import LinearModel
from casapeak.fmu.model import FMUModel, load_fmu

__all__ = ["ArchiveInfo", "FMUModel", "LinearModel", "VariableInfo", "check_archive", "check_channels",
           "default_channels", "load_fmu"]
