"""Former name of :mod:`casapeak.atomic`, kept while casapeak/cli.py, casapeak/scan/simulate.py and
studies/plant_swapping.py (being restructured on another branch) still import it; delete with them."""

from casapeak.atomic import *  # noqa: F401,F403
from casapeak.atomic import __all__  # noqa: F401
