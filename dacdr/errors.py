"""Exceptions raised by dacdr.

They subclass Python's built-ins (as python-control does) so callers can catch
``ValueError`` without knowing dacdr; the command line turns any of them into one
line on stderr and exit code 2.
"""

__all__ = ["DacdrError", "ConfigError", "GraphError", "DesignError", "ModelError", "RunError", "StorageError",
           "DivergedError", "RunTimeout"]


class DacdrError(Exception):
    """Base class of every error dacdr raises on purpose (bad input, failed checks)."""


class ConfigError(DacdrError, ValueError):
    """An experiment file or argument is malformed: names the key, expected vs got."""


class GraphError(DacdrError, ValueError):
    """The communication graph violates an assumption: names the agents involved."""


class UnreachableError(GraphError):
    """Followers no leader reaches (Assumption 1, or 4 with several leaders): names them."""


class DesignError(DacdrError, ValueError):
    """The gain design cannot be done (matching, stabilizability, LMI, bounds)."""


class ModelError(DesignError):
    """The model (A, B, E) fails an assumption of the design: (A, B) stabilizable (Remark 3), E = B F
    (Assumption 3), E of full column rank (Lemma 3)."""


class RunError(DacdrError, RuntimeError):
    """A run could not be carried out or its output could not be read."""


class DivergedError(RunError):
    """A simulation became unstable: a plant state that is not finite (or that MuJoCo reset),
    or a controller step that does not converge.  Sampled runs stop at the last sample before
    it and keep their log."""


class RunTimeout(RunError):
    """A run took longer than the wall time it was given (a campaign's ``[sweep] timeout``)."""


class StorageError(RunError):
    """A file could not be written (the disk full, a file size limit, no permission): says what,
    where and why.  Nothing half-written is left: a run's directory is removed, a table or record
    keeps its last whole version.  A campaign stops at it (its runs are not failed rows) and
    ``--resume`` completes it once the cause is gone."""
