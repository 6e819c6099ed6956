"""Starting and stopping fw_emu, the firmware built for the host."""

from __future__ import annotations

import logging
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

from host.errors import EmulatorError
from host.protocol.dbc import REPO_ROOT

log = logging.getLogger(__name__)

#: Where ``make firmware`` builds the emulator.
DEFAULT_FW_EMU = REPO_ROOT / "build" / "host" / "fw_emu"


def find_fw_emu() -> Path:
    """The fw_emu binary: $SOFTLOOP_FW_EMU, else build/host/fw_emu of this checkout."""
    env = os.environ.get("SOFTLOOP_FW_EMU")
    path = Path(env) if env else DEFAULT_FW_EMU
    if not path.is_file() or not os.access(path, os.X_OK):
        raise EmulatorError(
            f"fw_emu not found at {path}: build it with `make firmware` "
            "(or point SOFTLOOP_FW_EMU at a built fw_emu)"
        )
    return path


def read_first_line(stream, timeout: float) -> str | None:
    """The first line a started process prints on ``stream`` (its stdout pipe), stripped; None
    when it closes the stream first (it exited); TimeoutError when no whole line comes within
    ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    buf = b""
    fd = stream.fileno()
    while b"\n" not in buf:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        r, _, _ = select.select([fd], [], [], remaining)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                return None
            buf += chunk
    return buf.split(b"\n", 1)[0].decode().strip()


class Emulator:
    """A running fw_emu process.

    Parameters
    ----------
    transport : {"slcan", "serial", "serial-socket", "socketcan"}
    iface : str, optional
        SocketCAN interface for ``socketcan``.
    lockstep : bool
        Start in HIL lockstep (the simulator owns the clock).
    binary : path, optional
        Default :func:`find_fw_emu`.
    """

    def __init__(self, transport: str, iface: str | None = None, lockstep: bool = True,
                 binary: str | os.PathLike | None = None, start_timeout: float = 10.0):
        exe = Path(binary) if binary else find_fw_emu()
        if transport == "slcan":
            args = ["--can", "slcan-pty"]
        elif transport == "serial":
            args = ["--serial", "pty"]
        elif transport == "serial-socket":
            args = ["--serial", "socket"]
        elif transport == "socketcan":
            args = ["--can", f"socketcan:{iface}"]
        else:
            raise EmulatorError(f"fw_emu has no transport '{transport}'")
        if lockstep:
            args.append("--lockstep")
        self.argv = [str(exe), *args]
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL)
        self.path = self._first_line(start_timeout)
        log.debug("fw_emu pid %d: %s -> %s", self.proc.pid, " ".join(self.argv), self.path)

    def _first_line(self, timeout: float) -> str:
        try:
            line = read_first_line(self.proc.stdout, timeout)
        except TimeoutError:
            self.stop()
            raise EmulatorError(f"fw_emu printed nothing within {timeout:.0f} s: {' '.join(self.argv)}") from None
        if line is None:
            err = self.proc.stderr.read().decode(errors="replace").strip()
            self.proc.wait()
            raise EmulatorError(f"fw_emu exited ({self.proc.returncode}): {err}")
        return line

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        """Terminate fw_emu and return its exit code."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            log.debug("fw_emu pid %d stopped (exit status %s)", self.proc.pid, self.proc.returncode)
        for f in (self.proc.stdout, self.proc.stderr):
            if f:
                f.close()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def have_tool(name: str) -> bool:
    return shutil.which(name) is not None
