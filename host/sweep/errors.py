"""The sweep's refusals."""

from host.errors import SoftLoopError

__all__ = ["SweepError"]


class SweepError(SoftLoopError):
    """A sweep that cannot start: an unknown target, a bad point list or spec, a folder in the
    way; a point's parameters its target refuses."""
