"""dacdr: distributed adaptive consensus disturbance rejection, theory and testbed.

The theory layer (graphs, models, design, protocols, the continuous-time reference)
imports no MuJoCo; ``import dacdr`` never imports mujoco.
"""

from dacdr.config import Experiment, load_experiment
from dacdr.design import Design, design
from dacdr.errors import ConfigError, DacdrError, DesignError, GraphError, RunError
from dacdr.graphs import Digraph, lemma2
from dacdr.models import LinearModel, hill
from dacdr.runlog import Run, load_run

__version__ = "0.1.0"

__all__ = ["Experiment", "load_experiment", "Design", "design", "Digraph", "lemma2", "LinearModel", "hill",
           "Run", "load_run", "DacdrError", "ConfigError", "DesignError", "GraphError", "RunError"]
