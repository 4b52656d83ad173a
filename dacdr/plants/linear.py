"""The ``linear`` plant: the continuous-time reference of :mod:`dacdr.reference`."""

from __future__ import annotations

import numpy as np

from dacdr.reference import ClosedLoop, simulate_reference
from dacdr.assembly import Setup, initial_q, log_sample, split_initial_x, stack_samples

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
    pr = setup.protocol
    samples = []
    for t, y in zip(res.t, res.y):  # one sample at a time, each vectorised over agents
        xF, xL, q = loop.unpack(y)
        xi, eo = loop.signals(xF, xL, q, t)
        samples.append(log_sample(setup, t, xF, xL, pr.control(q, xi, eo, t), xi, q, pr.outputs(q, xi, eo, t)))
    out = stack_samples(samples)
    info = {"solver": e.method, "rtol": e.rtol, "atol": e.atol, "nfev": int(res.nfev), "njev": int(res.njev),
            "nlu": int(res.nlu), "integration_wall_time_s": res.wall_time_s}
    return out, info
