"""Former name of :mod:`casapeak.strict_json`, kept while casapeak/scan/simulate.py (being
restructured on another branch) still imports it; delete with it."""

from casapeak.strict_json import *  # noqa: F401,F403
from casapeak.strict_json import __all__  # noqa: F401
