"""dacdr: distributed adaptive consensus disturbance rejection, theory and testbed.

The theory layer (graphs, models, design, protocols, the continuous-time reference)
imports no MuJoCo; ``import dacdr`` never imports mujoco.
"""

from controllers import numba_cache

numba_cache.configure()                 # before any compiled function is defined (see numba_cache)

from dacdr.config import Experiment, load_experiment  # noqa: E402
from dacdr.design import Design, design  # noqa: E402
from dacdr.errors import ConfigError, DacdrError, DesignError, GraphError, RunError  # noqa: E402
from dacdr.graphs import Digraph, lemma2  # noqa: E402
from dacdr.models import LinearModel, hill  # noqa: E402
from dacdr.runlog import Run, load_run  # noqa: E402
from dacdr.campaigns.results import load_campaign  # noqa: E402

__version__ = "0.1.0"

__all__ = ["Experiment", "load_experiment", "Design", "design", "Digraph", "lemma2", "LinearModel", "hill",
           "Run", "load_run", "load_campaign", "DacdrError", "ConfigError", "DesignError", "GraphError", "RunError"]
