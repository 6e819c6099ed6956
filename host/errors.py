"""The package's exceptions: each message tells the user what to fix."""


class SoftLoopError(Exception):
    """Base class of every error softloop raises on purpose."""


class LinkError(SoftLoopError):
    """A link could not be opened, or it stopped answering."""


class EmulatorError(SoftLoopError):
    """fw_emu could not be found or started."""


class LockstepTimeout(LinkError):
    """The firmware did not answer a HIL tick in time."""


class FirmwareRebooted(LinkError):
    """The firmware rebooted under a running host (its BOOT_ID changed, or its UPTIME_MS went
    back): it is back in IDLE on default parameters, so the run must stop. ``old`` and ``new``
    are ``(boot_id, uptime_ms)`` of the last heartbeat before and the first after the reboot."""

    def __init__(self, message: str, old: tuple, new: tuple):
        super().__init__(message)
        self.old = old
        self.new = new


class OutputError(SoftLoopError):
    """A result could not be written (full or read-only disk, a path under a regular file, a
    target that is not a regular file). ``path`` is the file or folder; ``rescued``, where set,
    the folder the results were written to instead."""

    def __init__(self, message: str, path=None, rescued=None):
        super().__init__(message)
        self.path = path
        self.rescued = rescued


class BoardSilent(LinkError):
    """On the wall clock the board sent nothing for longer than the silence limit (or its link
    failed): the run was stopped and a vent sent where the board is still reachable."""
