"""CiA 402 drives over CANopen: the master side, for maxon EPOS4 drives in profile-position mode.

The Neural-ODE paper's tendon arm moves its four rods with maxon motors on EPOS4 drives; the drive
closes the motor's position loop itself, the host only sends targets. This module is the host's
CANopen master for such drives, written on the ``canopen`` package (its ``Network``,
``RemoteNode``, SDO client, PDO maps, NMT master and EMCY consumer) over any python-can bus:
python-can's ``virtual`` bus against the simulated drives of :mod:`host.loop.cia402_sim`, or a
real adapter (``socketcan``, ``pcan``, ``kvaser``, ...) against real drives.

What :class:`Cia402Master` does, per drive (node ids 1..n, the object dictionary subset in
``protocol/epos4.eds``, maxon's CiA 301 / 402 indices):

- **NMT**: every node to PRE-OPERATIONAL for its configuration, OPERATIONAL for the run,
  PRE-OPERATIONAL again when the master closes.
- **SDO configuration** (each value read back and compared; a drive that keeps another value,
  aborts or does not answer is a :class:`DriveConfigError` naming the node and the object):
  device type 0x1000 must be a CiA 402 drive; modes of operation 0x6060 = 1 (profile position);
  motion profile type 0x6086 = 0 (trapezoidal); profile velocity / acceleration / deceleration
  0x6081 / 0x6083 / 0x6084, quick-stop deceleration 0x6085, max profile velocity 0x607F;
  following error window 0x6065; position window 0x6067 / 0x6068 (the "target reached" rule);
  software position limits 0x607D (the robot file's lead-screw travel); quick stop option code
  0x605A = 6 (stop on the quick-stop ramp and hold, Quick stop active); producer heartbeat
  0x1017 and the drive's consumer of the master's heartbeat 0x1016 (it faults when the host
  goes silent).
- **PDOs**: RPDO1 = controlword 0x6040 + target position 0x607A (asynchronous, acted on at
  once); TPDO1 = statusword 0x6041 + position actual 0x6064 on every SYNC; TPDO2 = velocity
  actual 0x606C + following error actual 0x60F4 on every 10th SYNC.
- **State machine** (CiA 402): fault reset (controlword bit 7) where a drive is in Fault,
  Shutdown (0x06) -> Ready to switch on, Switch on (0x07) -> Switched on, Enable operation
  (0x0F) -> Operation enabled, each confirmed on the statusword (:attr:`Cia402Master.sequence`
  keeps what each drive answered). Set-points go with the profile-position handshake: a new
  target with controlword bits 4 (new set-point) and 5 (change set immediately), bit 4 cleared
  once the drive acknowledges (statusword bit 12).
- **Safety**: the master consumes every drive's heartbeat; a drive whose heartbeat is older than
  the consumer time (:attr:`DriveSettings.consumer_ms`), or whose TPDO1 stopped coming, is a
  :class:`DriveSilent`; an EMCY (other than an error reset) or a statusword with its fault bit
  is a :class:`DriveFault`. Either way, every other drive is first sent Quick stop (controlword
  0x02, confirmed by SDO) and the error names the node, its rod and the cause in one line.

Time: in lockstep (the simulated drives) the master's clock is the session's simulated time
(:attr:`Cia402Master.now_s`), every tick is one SYNC, and the master waits for the simulator's
end-of-tick marker (:data:`SIM_TICK_COB_ID`, sent only by the simulated drives, never a drive's
frame) so that a run is reproducible. On the wall clock (real drives) SYNC goes every
:attr:`DriveSettings.sync_period_s` and the heartbeat ages are wall seconds.

Units on the wire are the EPOS4's defaults: positions in increments (encoder quadcounts),
velocities in rpm of the motor shaft, accelerations in rpm/s. :class:`DriveSettings` converts
rod metres with the robot file's encoder, gear and lead.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can

from host.errors import SoftLoopError

__all__ = ["EDS_PATH", "SIM_TICK_COB_ID", "MASTER_NODE_ID", "DriveError", "DriveConfigError", "DriveFault",
           "DriveSilent", "DriveSettings", "Cia402Master", "state_name", "CW", "SW", "EMCY_TEXT"]

#: the object dictionary subset of the EPOS4 that the master and the simulated drives use
EDS_PATH = Path(__file__).resolve().parents[2] / "protocol" / "epos4.eds"
#: the simulated drives' end-of-tick marker in lockstep (a simulator frame: no real drive sends it;
#: 0x7F0 is outside CANopen's predefined connection set)
SIM_TICK_COB_ID = 0x7F0
_TPDO1 = struct.Struct("<Hi")   # statusword, position actual
_TPDO2 = struct.Struct("<ii")   # velocity actual, following error actual
#: how long a notifier thread blocks in one read (s): the longest a stop of it waits
NOTIFIER_CYCLE_S = 0.05
#: the master's own node id: its heartbeat is 0x700 + this, which the drives consume (0x1016)
MASTER_NODE_ID = 0x7F


class DriveError(SoftLoopError):
    """A CiA 402 drive could not be configured, faulted, or stopped answering."""


class DriveConfigError(DriveError):
    """A drive refused, aborted or did not answer its SDO configuration, or is not a CiA 402 drive."""


class DriveFault(DriveError):
    """A drive sent an EMCY or reported a fault (statusword bit 3). ``node`` its node id, ``code``
    the EMCY error code (None: the statusword's fault bit alone)."""

    def __init__(self, message: str, node: int, code: int | None = None):
        super().__init__(message)
        self.node = node
        self.code = code


class DriveSilent(DriveError):
    """A drive stopped answering: no heartbeat within the consumer time, or no PDO."""

    def __init__(self, message: str, node: int | None = None):
        super().__init__(message)
        self.node = node


class CW:
    """Controlword 0x6040 commands and bits (CiA 402)."""
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    FAULT_RESET = 0x0080
    NEW_SETPOINT = 0x0010
    CHANGE_IMMEDIATELY = 0x0020
    HALT = 0x0100


class SW:
    """Statusword 0x6041 bits (CiA 402; bits 10, 12, 13 as in profile-position mode)."""
    FAULT = 0x0008
    VOLTAGE_ENABLED = 0x0010
    QUICK_STOP = 0x0020         # 1: no quick stop
    WARNING = 0x0080
    REMOTE = 0x0200
    TARGET_REACHED = 0x0400
    INTERNAL_LIMIT = 0x0800
    SETPOINT_ACK = 0x1000
    FOLLOWING_ERROR = 0x2000


def pump_frames(network) -> None:
    """Hand every frame waiting on a canopen Network's bus to its handlers, in this thread (in
    lockstep both the master and the simulated drives run their frames here, not in a Notifier)."""
    bus, notify = network.bus, network.notify
    while True:
        msg = bus.recv(0)
        if msg is None:
            return
        if not (msg.is_error_frame or msg.is_remote_frame):
            notify(msg.arbitration_id, msg.data, msg.timestamp)


def state_name(sw: int) -> str:
    """The CiA 402 state a statusword shows."""
    if sw & 0x4F == 0x00:
        return "NOT_READY_TO_SWITCH_ON"
    if sw & 0x4F == 0x40:
        return "SWITCH_ON_DISABLED"
    if sw & 0x6F == 0x21:
        return "READY_TO_SWITCH_ON"
    if sw & 0x6F == 0x23:
        return "SWITCHED_ON"
    if sw & 0x6F == 0x27:
        return "OPERATION_ENABLED"
    if sw & 0x6F == 0x07:
        return "QUICK_STOP_ACTIVE"
    if sw & 0x4F == 0x0F:
        return "FAULT_REACTION_ACTIVE"
    if sw & 0x4F == 0x08:
        return "FAULT"
    return f"UNKNOWN(0x{sw:04X})"


#: EMCY error codes a drive of this kind sends, in words (CiA 301 / 402, maxon's EPOS4 list)
EMCY_TEXT = {
    0x1000: "generic error",
    0x2310: "overcurrent",
    0x3210: "overvoltage",
    0x3220: "undervoltage",
    0x4210: "thermal overload",
    0x5113: "supply voltage (+5 V) too low",
    0x7320: "position sensor error",
    0x8130: "CANopen heartbeat error (the drive stopped hearing the master)",
    0x8611: "following error",
    0xFF00: "device specific error",
}


def _emcy_text(code: int) -> str:
    if code in EMCY_TEXT:
        return EMCY_TEXT[code]
    from canopen.emcy import EmcyError

    return EmcyError(code, 0, b"", 0.0).get_desc() or "unknown error"


@dataclass
class DriveSettings:
    """What the master configures on every drive, in SI (rod metres) and the conversions to the
    drive's units. :meth:`from_robot` fills it from a motor robot's file."""

    node_ids: list
    names: list
    m_per_inc: float                 # rod metres per encoder increment (quadcount)
    rpm_per_m_s: float               # motor rpm per rod m/s (gear / lead * 60)
    travel_m: float                  # software position limits: +- this
    profile_velocity_m_s: float = 2.0e-3
    profile_acceleration_m_s2: float = 2.0e-2
    profile_deceleration_m_s2: float = 2.0e-2
    quick_stop_deceleration_m_s2: float = 5.0e-2
    max_profile_velocity_m_s: float = 2.4e-3
    following_error_window_m: float = 0.5e-3
    position_window_m: float = 2.0e-6
    position_window_ms: int = 10
    heartbeat_ms: int = 100          # each drive's producer heartbeat (0x1017)
    consumer_ms: int = 300           # the master's consumer time of a drive's heartbeat
    master_heartbeat_consumer_ms: int = 300   # the drive's consumer time of the master's (0x1016)
    tpdo2_every: int = 10            # TPDO2 (velocity, following error) every n-th SYNC
    sync_period_s: float = 0.01      # the wall clock's SYNC period (real drives)
    answer_timeout_s: float = 2.0    # lockstep: wall seconds the simulated drives may take per SYNC
    sdo_timeout_s: float = 0.3       # an SDO answer (canopen's default; one retry after it)

    @classmethod
    def from_robot(cls, cfg, **over) -> "DriveSettings":
        """One drive per rod (node ids 1..n), conversions from ``[motor]``, the profile velocity at
        98 % of the rod's no-load speed at the supply (the max profile velocity at 100 %); the
        consumer times from ``[board] heartbeat_timeout_ms`` (the time the board gives a silent
        host), at least 300 ms. ``over``: fields to set instead."""
        m = cfg.motor
        hb = int(getattr(cfg.board, "heartbeat_timeout_ms", 300))
        # the rod's no-load speed at the supply (the motor model of host.hil_sim.chain): the most a
        # drive can hold; the profile runs at 98 % of it (the firmware's saturated P loop: ~100 %)
        ratio = 2.0 * math.pi * m.gear_ratio / m.lead_m
        f_per_v = m.force_per_torque * m.torque_constant_nm_per_a / m.resistance_ohm
        b = m.viscous_n_s_per_m + m.force_per_torque * m.torque_constant_nm_per_a ** 2 * ratio / m.resistance_ohm
        v_max = m.supply_v * f_per_v / b
        kw = dict(node_ids=list(range(1, len(cfg.rods) + 1)), names=[r.name for r in cfg.rods],
                  m_per_inc=float(m.m_per_count), rpm_per_m_s=60.0 * m.gear_ratio / m.lead_m,
                  travel_m=float(m.travel_m), profile_velocity_m_s=0.98 * v_max, max_profile_velocity_m_s=v_max,
                  # at least three of the 100 ms heartbeat periods, either way
                  consumer_ms=max(hb, 300), master_heartbeat_consumer_ms=max(hb, 300))
        kw.update(over)
        return cls(**kw)

    # ------------------------------------------------------------------ units
    def inc(self, metres: float) -> int:
        return int(math.floor(metres / self.m_per_inc + 0.5))

    def metres(self, inc: int) -> float:
        return inc * self.m_per_inc

    def rpm(self, m_s: float) -> int:
        return int(round(m_s * self.rpm_per_m_s))

    def objects(self) -> list:
        """(index, subindex, name, value) the master writes by SDO, in order."""
        lim = self.inc(self.travel_m)
        return [
            (0x6060, 0, "modes of operation (1 = profile position)", 1),
            (0x6086, 0, "motion profile type (0 = trapezoidal)", 0),
            (0x607F, 0, "max profile velocity (rpm)", self.rpm(self.max_profile_velocity_m_s)),
            (0x6081, 0, "profile velocity (rpm)", self.rpm(self.profile_velocity_m_s)),
            (0x6083, 0, "profile acceleration (rpm/s)", self.rpm(self.profile_acceleration_m_s2)),
            (0x6084, 0, "profile deceleration (rpm/s)", self.rpm(self.profile_deceleration_m_s2)),
            (0x6085, 0, "quick stop deceleration (rpm/s)", self.rpm(self.quick_stop_deceleration_m_s2)),
            (0x605A, 0, "quick stop option code (6 = stop on the quick-stop ramp and hold)", 6),
            (0x6065, 0, "following error window (inc)", self.inc(self.following_error_window_m)),
            (0x6067, 0, "position window (inc)", max(1, self.inc(self.position_window_m))),
            (0x6068, 0, "position window time (ms)", int(self.position_window_ms)),
            (0x607D, 1, "software position limit min (inc)", -lim),
            (0x607D, 2, "software position limit max (inc)", lim),
            (0x1017, 0, "producer heartbeat time (ms)", int(self.heartbeat_ms)),
            (0x1016, 1, "consumer heartbeat time of the master (node << 16 | ms)",
             (MASTER_NODE_ID << 16) | int(self.master_heartbeat_consumer_ms)),
        ]


class Cia402Master:
    """The CANopen master of a set of CiA 402 drives on one python-can bus (see the module's text).

    ``bus``: an open python-can bus (the master's network takes it over and shuts it down on
    :meth:`close`); ``settings``: :class:`DriveSettings`; ``lockstep``: one SYNC per
    :meth:`cycle`, waited for (the simulated drives), else SYNC on the wall clock; ``link``: the
    name of the link in messages.

    After :meth:`configure` and :meth:`enable`: :meth:`set_targets` (rod metres),
    :meth:`cycle` (once per tick: the set-point handshake, SYNC, the safety checks), the
    drives' last TPDO values in :attr:`statusword`, :attr:`position_inc`, :attr:`velocity_rpm`,
    :attr:`following_error_inc`; :attr:`config_readback` the configured values as read back,
    :attr:`sequence` the statusword after each state-machine command."""

    def __init__(self, bus: can.BusABC, settings: DriveSettings, *, lockstep: bool = True,
                 link: str = "epos4:virtual"):
        import canopen

        self.settings = st = settings
        self.lockstep = lockstep
        self.link = link
        self.n = len(st.node_ids)
        self.now_s = 0.0
        self._wall0 = time.monotonic()
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        self.network.connect()   # the notifier thread on the given bus
        #: lockstep with simulated drives: their ``pump()`` / ``threaded(on)`` (see :meth:`cycle`)
        self.pump = None
        self._pumping = False
        self.nodes = []
        for i, nid in enumerate(st.node_ids):
            node = self.network.add_node(nid, str(EDS_PATH))
            node.sdo.RESPONSE_TIMEOUT = st.sdo_timeout_s
            node.emcy.add_callback(lambda e, i=i: self._on_emcy(i, e))
            node.nmt.add_heartbeat_callback(lambda state, i=i: self._on_heartbeat(i, state))
            self.nodes.append(node)
        self.statusword = [None] * self.n
        self.position_inc = [None] * self.n
        self.velocity_rpm = [0] * self.n
        self.following_error_inc = [0] * self.n
        self.following_error_max_inc = [0] * self.n   # the largest |0x60F4| a TPDO2 carried
        self.tpdo1_count = [0] * self.n
        self.heartbeats = [0] * self.n
        self.nmt_state = [None] * self.n
        self._last_hb = [None] * self.n
        self._last_tpdo_sync = [0] * self.n
        self.emcy_log: list = []          # (node index, code, register, t) of every EMCY
        self._emcy_new: list = []
        self.sequence: dict = {}
        self.config_readback: dict = {}
        self.syncs = 0
        self.setpoints_sent = 0
        self._target = [None] * self.n    # wanted (inc)
        self._sent = [None] * self.n      # last sent with a new set-point
        self._ack_wait = [False] * self.n
        self._rpdo = []
        self._tick = threading.Event()
        self.network.subscribe(SIM_TICK_COB_ID, lambda *_: self._tick.set())
        self._running = False
        self._closed = False
        #: quick stop commanded (no set-points sent until :meth:`resume`)
        self.halted = False
        self.stopped: dict = {}           # node index -> state after the quick stop of a failure
        self.failure: DriveError | None = None

    # ------------------------------------------------------------------ time
    def now(self) -> float:
        return self.now_s if self.lockstep else time.monotonic() - self._wall0

    def label(self, i: int) -> str:
        st = self.settings
        return f"EPOS4 node {st.node_ids[i]} (rod {st.names[i]})"

    # ------------------------------------------------------------------ callbacks (notifier thread)
    def _on_heartbeat(self, i: int, state: int) -> None:
        self.heartbeats[i] += 1
        self.nmt_state[i] = state
        self._last_hb[i] = self.now()

    def _on_emcy(self, i: int, e) -> None:
        self.emcy_log.append((i, e.code, e.register, self.now()))
        if e.code & 0xFF00:
            self._emcy_new.append((i, e.code, e.register))

    def _on_tpdo1(self, i: int, m) -> None:
        # the mapping the master wrote (_map_pdos): statusword (UNSIGNED16), position actual (INTEGER32)
        self.statusword[i], self.position_inc[i] = _TPDO1.unpack_from(m.data)
        self.tpdo1_count[i] += 1
        self._last_tpdo_sync[i] = self.syncs

    def _on_tpdo2(self, i: int, m) -> None:
        # velocity actual (INTEGER32, rpm), following error actual (INTEGER32, inc)
        self.velocity_rpm[i], fe = _TPDO2.unpack_from(m.data)
        self.following_error_inc[i] = fe
        if abs(fe) > self.following_error_max_inc[i]:
            self.following_error_max_inc[i] = abs(fe)

    # ------------------------------------------------------------------ SDO helpers
    def _sdo(self, i: int, index: int, sub: int):
        node = self.nodes[i]
        obj = node.sdo[index]
        return obj[sub] if sub or not hasattr(obj, "raw") else obj

    def write(self, i: int, index: int, sub: int, value, what: str = "") -> None:
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        self._set_pumping(False)
        try:
            self._sdo(i, index, sub).raw = value
        except SdoAbortedError as exc:
            raise DriveConfigError(f"{self.label(i)} refused 0x{index:04X}:{sub:02X} {what} = {value}: "
                                   f"SDO abort 0x{exc.code:08X}") from None
        except SdoCommunicationError as exc:
            raise DriveConfigError(f"{self.label(i)} did not answer the SDO write of 0x{index:04X}:{sub:02X} "
                                   f"{what} on {self.link} ({exc}): check its power, node id and the bus") from None

    def read(self, i: int, index: int, sub: int = 0, what: str = ""):
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        self._set_pumping(False)
        try:
            return self._sdo(i, index, sub).raw
        except SdoAbortedError as exc:
            raise DriveConfigError(f"{self.label(i)} refused to read 0x{index:04X}:{sub:02X} {what}: "
                                   f"SDO abort 0x{exc.code:08X}") from None
        except SdoCommunicationError as exc:
            raise DriveConfigError(f"{self.label(i)} did not answer the SDO read of 0x{index:04X}:{sub:02X} "
                                   f"{what} on {self.link} ({exc}): check its power, node id and the bus") from None

    # ------------------------------------------------------------------ configuration
    def configure(self) -> None:
        """NMT pre-operational, the SDO configuration (read back), the PDO maps, NMT operational."""
        st = self.settings
        for i, node in enumerate(self.nodes):
            node.nmt.state = "PRE-OPERATIONAL"
        for i, node in enumerate(self.nodes):
            dev = self.read(i, 0x1000, 0, "device type")
            if dev & 0xFFFF != 402:
                raise DriveConfigError(f"{self.label(i)} is not a CiA 402 drive (device type 0x{dev:08X}, "
                                       f"profile {dev & 0xFFFF})")
            back = {}
            for index, sub, what, value in st.objects():
                self.write(i, index, sub, value, what)
                got = self.read(i, index, sub, what)
                if got != value:
                    raise DriveConfigError(f"{self.label(i)} kept 0x{index:04X}:{sub:02X} {what} = {got} "
                                           f"after the master wrote {value}")
                back[(index, sub)] = got
            self._map_pdos(i, node)
            back[(0x1400, 1)] = self.read(i, 0x1400, 1, "RPDO1 COB-ID")
            back[(0x1A00, 0)] = self.read(i, 0x1A00, 0, "TPDO1 mapped objects")
            back[(0x1800, 2)] = self.read(i, 0x1800, 2, "TPDO1 transmission type")
            back[(0x1801, 2)] = self.read(i, 0x1801, 2, "TPDO2 transmission type")
            self.config_readback[st.node_ids[i]] = back
        for node in self.nodes:
            node.nmt.state = "OPERATIONAL"

    def _map_pdos(self, i: int, node) -> None:
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        nid = self.settings.node_ids[i]
        try:
            rp = node.rpdo[1]
            rp.clear()
            rp.add_variable(0x6040)
            rp.add_variable(0x607A)
            rp.cob_id, rp.trans_type, rp.enabled = 0x200 + nid, 255, True
            node.rpdo[2].cob_id, node.rpdo[2].enabled = 0x300 + nid, False
            node.rpdo[2].clear()
            t1 = node.tpdo[1]
            t1.clear()
            sw = t1.add_variable(0x6041)
            pos = t1.add_variable(0x6064)
            t1.cob_id, t1.trans_type, t1.enabled = 0x180 + nid, 1, True
            t2 = node.tpdo[2]
            t2.clear()
            vel = t2.add_variable(0x606C)
            fe = t2.add_variable(0x60F4)
            t2.cob_id, t2.trans_type, t2.enabled = 0x280 + nid, int(self.settings.tpdo2_every), True
            node.rpdo.save()
            node.tpdo.save()
        except SdoAbortedError as exc:
            raise DriveConfigError(f"{self.label(i)} refused its PDO mapping: SDO abort 0x{exc.code:08X}") from None
        except SdoCommunicationError as exc:
            raise DriveConfigError(f"{self.label(i)} did not answer while its PDOs were mapped ({exc})") from None
        if [v.length for v in (sw, pos, vel, fe)] != [16, 32, 32, 32]:
            raise DriveConfigError(f"{self.label(i)}: the object dictionary's sizes differ from the PDO layout "
                                   f"the master decodes ({EDS_PATH.name})")
        t1.add_callback(lambda m, i=i: self._on_tpdo1(i, m))
        t2.add_callback(lambda m, i=i: self._on_tpdo2(i, m))
        while len(self._rpdo) <= i:
            self._rpdo.append(None)
        self._rpdo[i] = (rp, rp[0x6040], rp[0x607A])

    # ------------------------------------------------------------------ state machine
    def _command(self, i: int, cw: int, want: tuple, timeout_s: float = 0.5) -> int:
        """Controlword ``cw`` by SDO, then the statusword until it shows one of ``want``."""
        self.write(i, 0x6040, 0, cw, "controlword")
        deadline = time.monotonic() + timeout_s
        while True:
            sw = self.read(i, 0x6041, 0, "statusword")
            self.sequence.setdefault(self.settings.node_ids[i], []).append((cw, sw, state_name(sw)))
            if state_name(sw) in want:
                return sw
            if time.monotonic() > deadline:
                raise DriveConfigError(f"{self.label(i)} did not reach {' or '.join(want)} after controlword "
                                       f"0x{cw:04X}: statusword 0x{sw:04X} ({state_name(sw)})")
            time.sleep(0.005)

    def enable(self) -> None:
        """Every drive to Operation enabled (fault reset first where one is in Fault), its target
        set to where it stands (no jump)."""
        for i in range(self.n):
            sw = self.read(i, 0x6041, 0, "statusword")
            self.sequence.setdefault(self.settings.node_ids[i], []).append((None, sw, state_name(sw)))
            if state_name(sw) in ("FAULT", "FAULT_REACTION_ACTIVE"):
                self.write(i, 0x6040, 0, 0, "controlword")
                self._command(i, CW.FAULT_RESET, ("SWITCH_ON_DISABLED",))
            pos = self.read(i, 0x6064, 0, "position actual")
            self.write(i, 0x607A, 0, pos, "target position")
            self._target[i] = self._sent[i] = pos
            self.position_inc[i] = pos
            self._command(i, CW.SHUTDOWN, ("READY_TO_SWITCH_ON",))
            self._command(i, CW.SWITCH_ON, ("SWITCHED_ON",))
            sw = self._command(i, CW.ENABLE_OPERATION, ("OPERATION_ENABLED",))
            self.statusword[i] = sw
        self._running = True
        t = self.now()
        self._last_hb = [t] * self.n   # the consumer watches from the start of the run

    def quick_stop_all(self) -> None:
        """Quick stop on every drive (by SDO); no set-point is sent until :meth:`resume`."""
        self.halted = True
        for i in range(self.n):
            self.write(i, 0x6040, 0, CW.QUICK_STOP, "controlword (quick stop)")
            self.statusword[i] = self.read(i, 0x6041, 0, "statusword")

    def resume(self) -> None:
        """After a quick stop (or a fault, reset): every drive to Operation enabled again."""
        for i in range(self.n):
            sw = self.read(i, 0x6041, 0, "statusword")
            if state_name(sw) == "FAULT":
                self.write(i, 0x6040, 0, 0, "controlword")
                self._command(i, CW.FAULT_RESET, ("SWITCH_ON_DISABLED",))
                sw = self.read(i, 0x6041, 0, "statusword")
            if state_name(sw) != "OPERATION_ENABLED":
                if state_name(sw) != "QUICK_STOP_ACTIVE":
                    self._command(i, CW.SHUTDOWN, ("READY_TO_SWITCH_ON",))
                    self._command(i, CW.SWITCH_ON, ("SWITCHED_ON",))
                sw = self._command(i, CW.ENABLE_OPERATION, ("OPERATION_ENABLED",))
            self.statusword[i] = sw
            self._sent[i] = None
            self._ack_wait[i] = False
        self.halted = False

    # ------------------------------------------------------------------ the run
    def set_targets(self, metres) -> None:
        st = self.settings
        for i, x in enumerate(metres):
            self._target[i] = st.inc(x)

    def _send_rpdo(self, i: int, cw: int, target: int) -> None:
        rp, cw_var, tg_var = self._rpdo[i]
        cw_var.raw = cw
        tg_var.raw = target
        rp.transmit()

    def cycle(self) -> None:
        """One tick: the set-point handshake, SYNC (lockstep: waited for), the safety checks."""
        if self.failure is not None:
            raise self.failure
        for i in range(self.n if not self.halted else 0):
            sw = self.statusword[i] or 0
            if self._ack_wait[i]:
                if sw & SW.SETPOINT_ACK:
                    self._send_rpdo(i, CW.ENABLE_OPERATION, self._sent[i])
                    self._ack_wait[i] = False
            elif self._target[i] is not None and self._target[i] != self._sent[i] and not sw & SW.SETPOINT_ACK:
                tgt = self._target[i]
                self._send_rpdo(i, CW.ENABLE_OPERATION | CW.NEW_SETPOINT | CW.CHANGE_IMMEDIATELY, tgt)
                self._sent[i] = tgt
                self._ack_wait[i] = True
                self.setpoints_sent += 1
        if self.lockstep and self.pump is not None:
            # the simulated drives: every frame handled in this thread, in order (no thread
            # hand-offs per tick: the loop's speed no longer depends on the scheduler)
            self._set_pumping(True)
            self._tick.clear()
            self.syncs += 1
            self.network.sync.transmit()
            self.pump.pump()
            pump_frames(self.network)
            if not self._tick.is_set():
                self._fail(DriveSilent(f"the simulated EPOS4 drives on {self.link} did not answer SYNC: "
                                       f"the drive simulator stopped"))
        elif self.lockstep:
            self._tick.clear()
            self.syncs += 1
            self.network.sync.transmit()
            if not self._tick.wait(self.settings.answer_timeout_s):
                self._fail(DriveSilent(f"the simulated EPOS4 drives on {self.link} did not answer SYNC within "
                                       f"{self.settings.answer_timeout_s:g} s (wall): the drive simulator stopped"))
        else:
            t = self.now()
            if t >= getattr(self, "_next_sync", 0.0):
                self._next_sync = t + self.settings.sync_period_s
                self.syncs += 1
                self.network.sync.transmit()
        self.check()

    def _set_pumping(self, on: bool) -> None:
        """Frames handled in the caller's thread (on) or by the networks' notifier threads (off:
        an SDO needs its answer while the caller waits)."""
        if on == self._pumping or self.pump is None:
            return
        if on:
            self.network.notifier.stop(1.0)
            self.pump.threaded(False)
        else:
            self.pump.threaded(True)
            self.network.notifier = can.Notifier(self.network.bus, self.network.listeners, NOTIFIER_CYCLE_S)
        self._pumping = on

    def check(self) -> None:
        """The safety checks (the module's text); raises after the other drives' quick stop."""
        if not self._running:
            return
        if self._emcy_new:
            i, code, reg = self._emcy_new[0]
            self._fail(DriveFault(f"{self.label(i)} sent EMCY 0x{code:04X} ({_emcy_text(code)}, error register "
                                  f"0x{reg:02X}) at t = {self.now():.3f} s", self.settings.node_ids[i], code), i)
        for i in range(self.n):
            sw = self.statusword[i]
            if sw is not None and sw & SW.FAULT:
                self._fail(DriveFault(f"{self.label(i)} reports a fault (statusword 0x{sw:04X}, "
                                      f"{state_name(sw)}) at t = {self.now():.3f} s", self.settings.node_ids[i]), i)
        t = self.now()
        lim = self.settings.consumer_ms / 1000.0
        for i in range(self.n):
            age = t - self._last_hb[i]
            if age > lim + 1e-9:
                self._fail(DriveSilent(f"{self.label(i)} stopped answering: no heartbeat for {age:.3f} s "
                                       f"(consumer time {lim:g} s) at t = {t:.3f} s", self.settings.node_ids[i]), i)
        dt = self.sync_dt if self.lockstep else self.settings.sync_period_s
        for i in range(self.n):
            missed = self.syncs - self._last_tpdo_sync[i]
            if missed * dt > lim + 1e-9:
                self._fail(DriveSilent(f"{self.label(i)} stopped answering: no TPDO1 for {missed} SYNCs "
                                       f"({missed * dt:.3f} s, consumer time {lim:g} s) at t = {t:.3f} s",
                                       self.settings.node_ids[i]), i)

    #: seconds per SYNC in lockstep (the session's tick; set by whoever runs the clock)
    sync_dt = 0.001

    def _fail(self, err: DriveError, bad: int | None = None) -> None:
        """Quick stop every drive but ``bad`` (confirmed by SDO), then raise ``err`` with what they did."""
        self._running = False
        said = []
        if bad is not None and isinstance(err, DriveSilent) and self._rpdo[bad:bad + 1] != [None]:
            try:   # it may still hear: quick stop by its RPDO too (no answer expected)
                self._send_rpdo(bad, CW.QUICK_STOP, self._sent[bad] or 0)
                self.stopped[self.settings.node_ids[bad]] = "QUICK_STOP_SENT_UNCONFIRMED"
            except (can.CanError, OSError):
                pass
        for i in range(self.n):
            if i == bad:
                continue
            try:
                self.write(i, 0x6040, 0, CW.QUICK_STOP, "controlword (quick stop)")
                s = state_name(self.read(i, 0x6041, 0, "statusword"))
            except DriveError:
                s = "no answer"
            self.stopped[self.settings.node_ids[i]] = s
            said.append(f"{self.settings.node_ids[i]} {s.lower().replace('_', ' ')}")
        if said:
            err.args = (f"{err.args[0]}; the run was stopped, quick stop sent to the other drives "
                        f"(node {', '.join(said)})",)
        self.failure = err
        raise err

    # ------------------------------------------------------------------ teardown
    def disable(self) -> None:
        """Disable voltage on every drive that answers (best effort), NMT pre-operational."""
        for i in range(self.n):
            try:
                self.write(i, 0x6040, 0, CW.DISABLE_VOLTAGE, "controlword (disable voltage)")
            except DriveError:
                pass
        try:
            for node in self.nodes:
                node.nmt.state = "PRE-OPERATIONAL"
        except (can.CanError, OSError):
            pass

    def heartbeat(self) -> None:
        """The master's heartbeat (NMT operational), which the drives consume (0x1016)."""
        self.network.send_message(0x700 + MASTER_NODE_ID, bytes([5]))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._running or self.failure is not None or self.sequence:
                self.disable()
        finally:
            self._running = False
            self._set_pumping(False)
            self.network.disconnect()
