"""The simulator's errors (importable without PyBullet)."""

from host.errors import SoftLoopError

__all__ = ["SimulationUnstableError"]


class SimulationUnstableError(SoftLoopError, RuntimeError):
    """The simulated state became non-finite or left its sanity limits. A HIL run that raises it
    carries ``result``: the run's log and metrics up to the moment it stopped."""
