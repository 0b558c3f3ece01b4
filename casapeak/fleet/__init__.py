"""Fleet tuning: many machines of one type, one robust peak filter, verified on held-out machines.

- :mod:`casapeak.fleet.config`: the fleet file (base study, variants, distributions, split).
- :mod:`casapeak.fleet.cluster`: the Dask cluster (local processes or a scheduler by address).
- :mod:`casapeak.fleet.tasks`: what a worker runs: one variant's study, one held-out scan.
- :mod:`casapeak.fleet.robust`: the design on all training variants at once, and why it may fail.
- :mod:`casapeak.fleet.run`: the whole fleet, ``fleet.json``.
- :mod:`casapeak.fleet.report`: the fleet table and the HTML report.
- :mod:`casapeak.fleet.shipped`: the shipped stage's example fleet (``casapeak init --fleet``).
"""

from casapeak.fleet.cluster import fleet_client
from casapeak.fleet.config import FleetConfig, VariantSpec, fleet_from_dict, load_fleet, variant_study_config
from casapeak.fleet.errors import ClusterError, RobustInfeasibleError
from casapeak.fleet.robust import RobustDesign, design_robust
from casapeak.fleet.run import FLEET_FILE, FleetResult, run_fleet

__all__ = ["ClusterError", "FLEET_FILE", "FleetConfig", "FleetResult", "RobustDesign", "RobustInfeasibleError",
           "VariantSpec", "design_robust", "fleet_client", "fleet_from_dict", "load_fleet", "run_fleet",
           "variant_study_config"]
