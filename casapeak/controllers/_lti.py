"""Former name of :mod:`casapeak.controllers.statespace`, kept while casapeak/scan/simulate.py (being
restructured on another branch) still imports it; delete with it."""

from casapeak.controllers.statespace import *  # noqa: F401,F403
from casapeak.controllers.statespace import __all__  # noqa: F401
