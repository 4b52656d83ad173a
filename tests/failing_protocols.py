"""Protocols of your own that fail once a run is under way (not in the checks before it: those
evaluate them at states within [-1, 1], a run's relative states are tens of metres): for the
campaign tests."""

import os

import numpy as np

from controllers import AdaptiveObserver


class Fine(AdaptiveObserver):
    """The built-in law, run on the numpy path."""


class Raises(AdaptiveObserver):
    def rates(self, q, xi, e, w=None):
        if np.max(np.abs(xi)) > 5.0:
            raise RuntimeError("this protocol gives up at large errors")
        return super().rates(q, xi, e, w)


class Exits(AdaptiveObserver):
    def rates(self, q, xi, e, w=None):
        if np.max(np.abs(xi)) > 5.0:
            os._exit(3)                                   # kills the process that runs it
        return super().rates(q, xi, e, w)
