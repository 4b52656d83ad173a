"""The three plants that run a :class:`~dacdr.assembly.Setup`, behind one interface.

* ``linear`` (:mod:`dacdr.plants.linear`): the continuous-time closed loop, solved whole by
  the reference (:mod:`dacdr.reference`); the one everything is compared with.
* ``linear-sampled`` (:mod:`dacdr.plants.linear_sampled`): the linear model discretised
  exactly under held input.
* ``mujoco`` (:mod:`dacdr.plants.mujoco`): rigid spacecraft in MuJoCo moved by thrusters; its
  internals (scene, forces, thrusters, callbacks, the compiled loop) are in :mod:`dacdr.testbed`.

The two sampled plants run in the sampled-data loop (:func:`dacdr.sampled.run_sampled`) and
are objects of the shape of :class:`SampledPlant`.  Importing this package imports no MuJoCo.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["PLANTS", "SampledPlant"]

#: the values of ``experiment.plant``
PLANTS = ("linear", "linear-sampled", "mujoco")


class SampledPlant(Protocol):
    """What the sampled-data loop asks of a plant.

    Optional, for speed: ``native_step(dt) -> (fn, a, b, n) | None`` with ``stepped()`` (a C
    function stepping the period without Python, run on one of the controllers' threads), and
    ``periods_runner(ctrl, layers)`` (whole control periods in one compiled call).
    """

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """The followers' and the leaders' states, (N, n) and (M, n), ascending id."""

    def apply(self, uF: np.ndarray, *, period: int = 0) -> None:
        """The followers' inputs u (N, m), held over control period ``period``."""

    def advance(self, dt: float) -> None:
        """Step one control period with the input held."""

    def extras(self) -> dict:
        """What the plant logs beside the states at a log sample (arrays by field name)."""

    def info(self) -> dict:
        """What the run's summary says of the plant."""
