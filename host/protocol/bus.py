"""Opening links: every CAN link is a python-can Bus; the serial link is one too.

Link specs (``--link``):

``slcan``, ``serial``, ``serial-socket``, ``socketcan:IFACE``
    the emulator (fw_emu) is started on that transport (slcan and serial on a pty, serial-socket
    on a Unix-domain socket, the fastest for lockstep); see :mod:`host.target.emulator`
``serial:PATH``
    an existing board on the SoftLoop serial framing (protocol/SERIAL.md)
``can:INTERFACE:CHANNEL``
    an existing CAN device through any python-can interface: ``can:slcan:/dev/ttyACM0``,
    ``can:socketcan:can0``, ``can:pcan:PCAN_USBBUS1``, ``can:kvaser:0``, ``can:gs_usb:0``,
    ``can:vector:0``, ``can:virtual:NAME`` (python-can's in-process bus), ... -- no list of
    names is kept here: python-can opens the interface, and one it does not have (or whose
    driver or hardware is missing) fails with python-can's own message in a LinkError. A
    channel of digits is passed as an integer (``kvaser:0``, ``gs_usb:0``). Options follow the
    channel as ``,KEY=VALUE`` (``can:pcan:PCAN_USBBUS1,bitrate=500000``); the bit rate defaults
    to the board's :data:`CAN_BITRATE` (socketcan's is the interface's own, set with ``ip link``).

:func:`open_bus` opens one; with ``can_log`` every frame both ways is recorded in a trace file
(:mod:`host.protocol.trace`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from dataclasses import dataclass

import can

from host.errors import LinkError

EMULATED = ("slcan", "serial", "serial-socket")
#: the board's CAN bit rate (firmware/src/hal/stm32f4/hal_stm32f4.h SL_CAN_BITRATE)
CAN_BITRATE = 1_000_000
#: the interfaces this module opens itself: slcan through :class:`BufferedSlcanBus`, socketcan
#: after checking the interface exists, virtual as it is; any other is ``can:NAME`` for python-can
_OWN = ("slcan", "socketcan", "virtual")
_IFACE = re.compile(r"[A-Za-z0-9_]+")
_FORMS = ("slcan, serial, serial-socket or socketcan:IFACE (emulator), or serial:PATH or "
          "can:INTERFACE:CHANNEL with any python-can interface (can:slcan:PATH, can:socketcan:IFACE, "
          "can:pcan:PCAN_USBBUS1, can:kvaser:0, can:gs_usb:0, can:virtual:NAME, ...) for a device")


@dataclass(frozen=True)
class LinkSpec:
    """A parsed ``--link`` value."""

    #: "slcan", "serial", "serial-socket", "socketcan", "virtual", or "can:INTERFACE" for any
    #: other python-can interface
    transport: str
    target: str | None  # device path / interface / channel[,options]; None: the emulator makes one
    emulated: bool  # start fw_emu for it

    @property
    def label(self) -> str:
        return self.transport if self.target is None else f"{self.transport}:{self.target}"


def parse_link(spec: str) -> LinkSpec:
    """Parse a ``--link`` value; raises LinkError with the accepted forms.

    Only the form is checked: whether python-can has the interface of ``can:INTERFACE:CHANNEL``
    is known when :func:`open_bus` opens it.
    """
    if spec in EMULATED:
        return LinkSpec(spec, None, True)
    if spec.startswith("socketcan:") and len(spec) > len("socketcan:"):
        return LinkSpec("socketcan", spec.split(":", 1)[1], True)
    if spec.startswith("serial:") and len(spec) > len("serial:"):
        return LinkSpec("serial", spec.split(":", 1)[1], False)
    if spec.startswith("can:"):
        parts = spec.split(":", 2)
        if len(parts) == 3 and _IFACE.fullmatch(parts[1]) and parts[2] and not parts[2].startswith(","):
            iface = parts[1]
            return LinkSpec(iface if iface in _OWN else f"can:{iface}", parts[2], False)
        raise LinkError(f"link '{spec}': a CAN device is can:INTERFACE:CHANNEL (a python-can interface "
                        "name and its channel, e.g. can:pcan:PCAN_USBBUS1, can:kvaser:0, can:socketcan:can0)")
    raise LinkError(f"unknown link '{spec}': use {_FORMS}")


def socketcan_available(iface: str) -> bool:
    """True if the kernel has SocketCAN and ``iface`` exists."""
    return os.path.exists(f"/sys/class/net/{iface}")


def open_bus(transport: str, target: str, *, can_log=None, clock=None, baudrate: int | None = None) -> can.BusABC:
    """Open a python-can Bus for ``transport`` on ``target``; LinkError if it cannot.

    Parameters
    ----------
    transport, target : str
        A :class:`LinkSpec`'s transport and target (for an emulated link: the emulator's path).
    can_log : str or Path, optional
        Record every frame both ways in this file (``.asc``, ``.blf`` or ``.log`` by suffix;
        :mod:`host.protocol.trace`), closed by the bus's ``shutdown()``; the bus's ``can_trace``
        is the trace. None (default): nothing recorded, the bus is left as it is.
    clock : callable, optional
        Seconds for the trace's timestamps (simulated time in lockstep); default the wall clock.
    baudrate : int, optional
        The line rate of a ``serial`` link (default the framed serial bus's 1,000,000; a pty
        ignores it); refused for the other transports.

    Raises
    ------
    LinkError
        The link cannot be opened (python-can's message for a python-can interface).
    OutputError
        ``can_log`` has no trace suffix, or cannot be written (the bus is closed again).
    """
    if can_log is not None:
        from host.protocol.trace import check_path

        check_path(can_log)  # before any device is opened
    if baudrate is not None and transport != "serial":
        raise LinkError(f"a baud rate is a serial link's (serial:PATH), not {transport}'s")
    bus = _open(transport, target, baudrate)
    if can_log is None:
        return bus
    from host.protocol.trace import CanTrace, attach

    try:
        trace = CanTrace(can_log, clock=clock, channel=target if transport == "socketcan" else "can0")
    except BaseException:
        bus.shutdown()
        raise
    return attach(bus, trace)


def _open(transport: str, target: str, baudrate: int | None = None) -> can.BusABC:
    if transport == "serial":
        from host.protocol.serial_bus import FramedSerialBus

        return FramedSerialBus(target) if baudrate is None else FramedSerialBus(target, baudrate=int(baudrate))
    if transport == "serial-socket":
        from host.protocol.serial_bus import FramedSerialBus

        return FramedSerialBus(f"unix:{target}")
    if transport == "slcan":
        if not os.path.exists(target):
            raise LinkError(f"slcan device {target} does not exist")
        from host.protocol.slcan_bus import BufferedSlcanBus

        try:
            return BufferedSlcanBus(target, bitrate=CAN_BITRATE)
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
    if transport.startswith("can:") and _IFACE.fullmatch(transport[4:]):
        return open_python_can(transport[4:], target)
    raise LinkError(f"unknown transport {transport}")


def _value(text: str):
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def open_python_can(interface: str, target: str) -> can.BusABC:
    """``can.Bus(interface=interface, channel=...)`` for a ``CHANNEL[,KEY=VALUE...]`` target.

    A channel of digits is passed as an int; ``bitrate`` defaults to :data:`CAN_BITRATE`. Any
    failure of python-can or of the interface's driver (not installed, no hardware, a bad
    channel) is a LinkError that carries python-can's message and the warnings python-can
    logged while trying.
    """
    channel, *opts = target.split(",")
    kwargs: dict = {"bitrate": CAN_BITRATE}
    for opt in opts:
        key, eq, val = opt.partition("=")
        if not eq or not _IFACE.fullmatch(key):
            raise LinkError(f"link can:{interface}:{target}: options after the channel are ,KEY=VALUE, got {opt!r}")
        kwargs[key] = _value(val)
    chan = int(channel) if channel.isdigit() else channel
    with _python_can_log() as logged:
        try:
            return can.Bus(interface=interface, channel=chan, **kwargs)
        except Exception as e:  # noqa: BLE001 - a driver may fail any way (OSError, NameError, ...)
            err = e
    said = "; ".join(dict.fromkeys(logged))  # python-can's warnings, each once, in order
    raise LinkError(f"cannot open CAN interface {interface!r} channel {channel!r} with python-can: "
                    f"{type(err).__name__}: {err}" + (f" (python-can: {said})" if said else "")) from None


@contextlib.contextmanager
def _python_can_log():
    """Collect what python-can logs at WARNING and above while opening a bus (a missing driver
    library is often only a warning before the error); it is kept off the terminal."""
    lines: list[str] = []

    class _Collect(logging.Handler):
        def emit(self, record):
            lines.append(record.getMessage())

    log = logging.getLogger("can")
    handler = _Collect(logging.WARNING)
    propagate = log.propagate
    log.addHandler(handler)
    log.propagate = False
    try:
        yield lines
    finally:
        log.removeHandler(handler)
        log.propagate = propagate
