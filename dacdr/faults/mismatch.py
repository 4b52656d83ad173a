"""Model mismatch: the plant that is, against the model the controllers were designed on.

``[mismatch]`` keys, each 0 by default (the plant is the design model):

* ``mass``, ``inertia``: relative spread; each agent's factor is drawn once, uniform in
  [1 - x, 1 + x] (its own stream, :mod:`dacdr.faults.streams`), and scales its mass and its
  three principal moments (one factor, so the inertia stays a rigid body's).  The controllers
  keep the nominal values: the thrust allocation asks ``m_nominal u`` (so the acceleration
  is ``m_nominal / m_i u``), and the attitude gains follow the nominal inertia.
* ``omega``: the plant's disturbance is ``d' = (1 + omega) S_i d``: every frequency off by that
  relative amount from the observer's S_i.
* ``eta0``: the plant's orbit rate is ``(1 + eta0)`` times the design's (hill model).

On ``linear-sampled`` the mass enters as ``B m_nominal / m_i`` and the inertia has no effect
(no attitude), which is said in one warning line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dacdr.disturbance import HarmonicDisturbance
from dacdr.faults import streams
from dacdr.models import LinearModel, hill

__all__ = ["PlantTruth", "plant_truth"]


@dataclass(frozen=True)
class PlantTruth:
    """The plant's own parameters: its model (A, B, E), its disturbance, and per agent (ascending
    id) its mass (kg) and principal inertia (kg m^2), with the factors drawn."""

    model: LinearModel
    disturbance: HarmonicDisturbance
    mass: np.ndarray
    inertia: np.ndarray
    mass_factor: np.ndarray
    inertia_factor: np.ndarray
    eta0: float | None

    @property
    def exact(self) -> bool:
        return bool(np.all(self.mass_factor == 1.0) and np.all(self.inertia_factor == 1.0))


def plant_truth(exp, graph, model: LinearModel, S: np.ndarray, d0: np.ndarray) -> PlantTruth:
    """The plant of an experiment: the design's model and exosystems with ``[mismatch]`` applied."""
    mm = exp.conditions.mismatch
    agents = graph.agents
    sc = exp.spacecraft
    mf, jf = np.ones(len(agents)), np.ones(len(agents))
    eta0 = exp.dynamics.eta0
    if mm is not None:
        for r, a in enumerate(agents):
            if mm.mass > 0:
                mf[r] = streams.generator(exp.experiment.seed, "mismatch.mass", a).uniform(1.0 - mm.mass, 1.0 + mm.mass)
            if mm.inertia > 0:
                jf[r] = streams.generator(exp.experiment.seed, "mismatch.inertia", a).uniform(1.0 - mm.inertia,
                                                                                            1.0 + mm.inertia)
        if mm.eta0 != 0.0:
            eta0 = eta0 * (1.0 + mm.eta0)
            model = hill(eta0)
        if mm.omega != 0.0:
            S = (1.0 + mm.omega) * np.asarray(S, float)
    return PlantTruth(model=model, disturbance=HarmonicDisturbance(S, d0), mass=sc.mass * mf,
                      inertia=np.asarray(sc.inertia, float)[None, :] * jf[:, None], mass_factor=mf, inertia_factor=jf,
                      eta0=eta0)
