"""Errors of the learning stack: each names the trial, field or number, and what to change."""

from host.errors import SoftLoopError


class DataError(SoftLoopError):
    """A dataset is malformed: non-finite samples, mismatched lengths, missing fields."""


class NotPersistentlyExcitingError(DataError):
    """The inputs do not excite the system enough for the model order / horizon asked for."""


class ModelError(SoftLoopError):
    """A model is unusable: wrong sizes, non-finite or unstable where stability is required."""
