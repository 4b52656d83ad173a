"""The ``linear`` plant: the continuous-time reference of :mod:`dacdr.reference`."""

from __future__ import annotations

import numpy as np

from dacdr.reference import ClosedLoop, simulate_reference
from dacdr.setup import Setup, initial_q, split_initial_x

__all__ = ["run_linear", "closed_loop"]


def closed_loop(setup: Setup) -> tuple[ClosedLoop, np.ndarray]:
    """The closed loop of a setup and its initial state y0."""
    loop = ClosedLoop(setup.model, setup.graph, setup.protocol, setup.disturbance)
    xF, xL = split_initial_x(setup)
    return loop, loop.pack(xF, xL, initial_q(setup))


def run_linear(setup: Setup, t_log: np.ndarray, *, progress=None):
    """Integrate the reference and return (outputs dict, info dict)."""
    e = setup.experiment.experiment
    loop, y0 = closed_loop(setup)
    res = simulate_reference(loop, y0, t_log, rtol=e.rtol, atol=e.atol, method=e.method, progress=progress)
    out = loop.outputs(res.t, res.y)
    out["t"] = res.t
    info = {"solver": e.method, "rtol": e.rtol, "atol": e.atol, "nfev": int(res.nfev), "njev": int(res.njev),
            "nlu": int(res.nlu), "integration_wall_time_s": res.wall_time_s}
    return out, info
