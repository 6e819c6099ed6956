"""Opening links: every CAN link is a python-can Bus; the serial link is one too.

Link specs (``--link``):

``slcan``, ``serial``, ``serial-socket``, ``socketcan:IFACE``
    the emulator (fw_emu) is started on that transport (slcan and serial on a pty, serial-socket
    on a Unix-domain socket, the fastest for lockstep); see :mod:`host.target.emulator`
``can:slcan:PATH``, ``can:socketcan:IFACE``, ``can:virtual:CHANNEL``, ``serial:PATH``
    an existing device: a board, a USB-CAN adapter, or a python-can virtual bus
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import can

from host.errors import LinkError

EMULATED = ("slcan", "serial", "serial-socket")


@dataclass(frozen=True)
class LinkSpec:
    """A parsed ``--link`` value."""

    transport: str  # "slcan", "serial", "socketcan" or "virtual"
    target: str | None  # device path / interface / channel; None: the emulator makes one
    emulated: bool  # start fw_emu for it

    @property
    def label(self) -> str:
        return self.transport if self.target is None else f"{self.transport}:{self.target}"


def parse_link(spec: str) -> LinkSpec:
    """Parse a ``--link`` value; raises LinkError with the accepted forms."""
    if spec in EMULATED:
        return LinkSpec(spec, None, True)
    if spec.startswith("socketcan:") and len(spec) > len("socketcan:"):
        return LinkSpec("socketcan", spec.split(":", 1)[1], True)
    if spec.startswith("serial:") and len(spec) > len("serial:"):
        return LinkSpec("serial", spec.split(":", 1)[1], False)
    if spec.startswith("can:"):
        parts = spec.split(":", 2)
        if len(parts) == 3 and parts[1] in ("slcan", "socketcan", "virtual") and parts[2]:
            return LinkSpec(parts[1], parts[2], False)
    raise LinkError(
        f"unknown link '{spec}': use slcan, serial, serial-socket or socketcan:IFACE (emulator), or "
        "can:slcan:PATH, can:socketcan:IFACE, can:virtual:NAME, serial:PATH (a device)"
    )


def socketcan_available(iface: str) -> bool:
    """True if the kernel has SocketCAN and ``iface`` exists."""
    return os.path.exists(f"/sys/class/net/{iface}")


def open_bus(transport: str, target: str) -> can.BusABC:
    """Open a python-can Bus for ``transport`` on ``target``; LinkError if it cannot."""
    if transport == "serial":
        from host.protocol.serial_bus import FramedSerialBus

        return FramedSerialBus(target)
    if transport == "serial-socket":
        from host.protocol.serial_bus import FramedSerialBus

        return FramedSerialBus(f"unix:{target}")
    if transport == "slcan":
        if not os.path.exists(target):
            raise LinkError(f"slcan device {target} does not exist")
        from host.protocol.slcan_bus import BufferedSlcanBus

        try:
            return BufferedSlcanBus(target, bitrate=1_000_000)
        except (can.CanError, OSError, ValueError) as e:
            raise LinkError(f"cannot open slcan device {target}: {e}") from None
    if transport == "socketcan":
        if not socketcan_available(target):
            raise LinkError(f"CAN interface {target} does not exist (SocketCAN)")
        try:
            return can.Bus(interface="socketcan", channel=target)
        except (can.CanError, OSError) as e:
            raise LinkError(f"cannot open SocketCAN interface {target}: {e}") from None
    if transport == "virtual":
        return can.Bus(interface="virtual", channel=target)
    raise LinkError(f"unknown transport {transport}")
