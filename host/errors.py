"""The package's exceptions: each message tells the user what to fix."""


class SoftLoopError(Exception):
    """Base class of every error softloop raises on purpose."""


class LinkError(SoftLoopError):
    """A link could not be opened, or it stopped answering."""


class EmulatorError(SoftLoopError):
    """fw_emu could not be found or started."""


class LockstepTimeout(LinkError):
    """The firmware did not answer a HIL tick in time."""
