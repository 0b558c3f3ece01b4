"""Former name of :mod:`casapeak.atomic`, kept while casapeak/cli.py, casapeak/scan/simulate.py,
studies/plant_swapping.py (being restructured on another branch) and fmus/_buildtools.py (whose
import is part of the shipped FMUs' source hash: changing it means rebuilding them, python -m fmus.build)
still import it; delete with them."""

from casapeak.atomic import *  # noqa: F401,F403
from casapeak.atomic import __all__  # noqa: F401
