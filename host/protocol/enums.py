"""Every enum of the protocol, read from the value tables (``VAL_``) of ``protocol/softloop.dbc``.

Nothing here is written by hand: each class is built at import from the choices cantools parsed
out of the DBC, so a value added to or renamed in the DBC is a value here (and a name the host
uses that the DBC lost fails at import, with the table named). ``tests/test_protocol_enums.py``
ties every class to the DBC and to the firmware's C enums.

- :class:`State` -- ``FW_HEARTBEAT.STATE``, the supervisor's state;
- :class:`Mode` -- ``MODE_CMD.MODE``, the mode the host commands;
- :class:`ModelKind` -- ``MODEL_INFO.KIND``, the predictive model built into the image;
- :class:`Fault` -- ``FAULT.CODE``, a latched fault (``FAULT_BITS`` bit ``CODE - 1``);
- :class:`SolverStatus` -- ``SOLVER_STATUS.STATUS``, why a predictive step gave its input;
- :class:`FwError` -- ``SOLVER_STATUS.ERROR``, the firmware's ``sl_err_t`` codes;
- :class:`ParamStatus` -- ``PARAM_VALUE.STATUS``, why a PARAM_SET was refused (OK: it was not);
- :class:`ParamId` -- ``PARAM_SET.ID``, the firmware parameter ids (PARAM_GET.ID and
  PARAM_VALUE.ID carry the same table; the test checks it);
- :class:`ImuKind` -- ``HIL_IMU.KIND`` (and ``IMU_TELEMETRY.KIND``), which half of an IMU
  sample a frame holds;
- :class:`ImuStatus` -- ``IMU_TELEMETRY.STATUS``, how the firmware found an IMU sample.

Each is an :class:`enum.IntEnum`: members compare equal to the integers on the wire, and
``State(4).name == "FAULT"``. :func:`name_of` gives the name of a value that may lie outside the
table (a newer firmware's), without raising.
"""

from __future__ import annotations

import enum

from host.protocol.dbc import load_db

#: class name -> (message, signal) whose value table it is
TABLES: dict[str, tuple[str, str]] = {
    "State": ("FW_HEARTBEAT", "STATE"),
    "Mode": ("MODE_CMD", "MODE"),
    "ModelKind": ("MODEL_INFO", "KIND"),
    "Fault": ("FAULT", "CODE"),
    "SolverStatus": ("SOLVER_STATUS", "STATUS"),
    "FwError": ("SOLVER_STATUS", "ERROR"),
    "ParamStatus": ("PARAM_VALUE", "STATUS"),
    "ParamId": ("PARAM_SET", "ID"),
    "ImuKind": ("HIL_IMU", "KIND"),
    "ImuStatus": ("IMU_TELEMETRY", "STATUS"),
}
#: signals that carry the value table of another: (message, signal) -> the class whose table
#: it is (tests/test_protocol_enums.py checks that they are equal, and that every value table
#: of the DBC is in TABLES or here)
SAME_AS: dict[tuple[str, str], str] = {
    ("PARAM_GET", "ID"): "ParamId",
    ("PARAM_VALUE", "ID"): "ParamId",
    ("IMU_TELEMETRY", "KIND"): "ImuKind",
}


def value_table(message: str, signal: str, db=None) -> dict[int, str]:
    """``{value: name}`` of one signal's value table in the DBC, in value order.

    Raises
    ------
    KeyError
        The DBC has no such message or signal, or the signal has no value table.
    """
    db = db if db is not None else load_db()
    try:
        sig = db.get_message_by_name(message).get_signal_by_name(signal)
    except KeyError:
        raise KeyError(f"protocol/softloop.dbc has no signal {message}.{signal}") from None
    if not sig.choices:
        raise KeyError(f"protocol/softloop.dbc: {message}.{signal} has no value table (VAL_)")
    return {int(v): str(n) for v, n in sorted(sig.choices.items())}


def _build(cls_name: str) -> type[enum.IntEnum]:
    message, signal = TABLES[cls_name]
    members = [(name, value) for value, name in value_table(message, signal).items()]
    e = enum.IntEnum(cls_name, members, module=__name__, qualname=cls_name)
    e.__doc__ = f"``{message}.{signal}``: the DBC's value table (protocol/softloop.dbc)."
    return e


State = _build("State")
Mode = _build("Mode")
ModelKind = _build("ModelKind")
Fault = _build("Fault")
SolverStatus = _build("SolverStatus")
FwError = _build("FwError")
ParamStatus = _build("ParamStatus")
ParamId = _build("ParamId")
ImuKind = _build("ImuKind")
ImuStatus = _build("ImuStatus")


def name_of(enum_cls: type[enum.IntEnum], value: int, default: str | None = None) -> str:
    """The member name of ``value``, or ``default`` (``"<CLASS>_<value>"`` if None) for a value
    outside the table; never raises."""
    try:
        return enum_cls(int(value)).name
    except ValueError:
        return default if default is not None else f"{enum_cls.__name__.upper()}_{int(value)}"


def names(enum_cls: type[enum.IntEnum]) -> tuple[str, ...]:
    """The member names in value order (for a dense table from 0: indexable by value)."""
    return tuple(m.name for m in sorted(enum_cls, key=int))


def fault_bit(code: int) -> int:
    """The ``FAULT_BITS`` bit of a fault code (bit ``CODE - 1``, as the firmware's SL_FAULT_BIT)."""
    return 1 << (int(code) - 1)


def faults_in(bits: int) -> list:
    """The :class:`Fault` members whose bit is set in a ``FAULT_BITS`` value, in code order."""
    return [f for f in sorted(Fault, key=int) if bits & fault_bit(f)]


__all__ = ["TABLES", "SAME_AS", "State", "Mode", "ModelKind", "Fault", "SolverStatus", "FwError",
           "ParamStatus", "ParamId", "ImuKind", "ImuStatus", "value_table", "name_of", "names", "fault_bit",
           "faults_in"]
