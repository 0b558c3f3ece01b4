"""casapeak: peak-filter tuning for multi-axis precision motion stages from FMU plants.

The data flows one way: FMU -> linearisation / closed-loop experiments -> FRD -> design
problem (CasADi) -> IPOPT and CCCP -> cross-check -> evaluation -> report.
"""

from importlib.metadata import PackageNotFoundError, version

from casapeak.frd import FRD, paper_grid_rad_s

try:
    __version__ = version("casapeak")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+source"

__all__ = ["FRD", "paper_grid_rad_s", "__version__"]
