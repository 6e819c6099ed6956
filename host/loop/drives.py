"""CiA 402 drives (maxon EPOS4) in a :class:`~host.loop.session.Session`, instead of the firmware's motor loop.

A session whose link is a drives link (``epos4``, ``epos4:virtual[:NAME]``,
``epos4:INTERFACE:CHANNEL[,KEY=VALUE...]``; the CLI's ``--drives``) starts no firmware: the
motors of a motor robot (the tendon arm) are run by CiA 402 drives in profile-position mode,
commanded by the CANopen master of :mod:`host.target.cia402`:

- ``epos4`` / ``epos4:virtual`` / ``epos4:virtual:NAME``: simulated drives
  (:mod:`host.loop.cia402_sim`, one ``canopen.LocalNode`` per rod) on python-can's virtual bus
  (a channel unique to the session unless NAME is given), moving the simulated arm in lockstep:
  each tick is one SYNC; the drives' TPDOs come back before the simulator steps.
- ``epos4:INTERFACE:CHANNEL``: real drives on a python-can interface (``epos4:socketcan:can0``,
  ``epos4:pcan:PCAN_USBBUS1,bitrate=1000000``, as ``--link can:...`` opens a board), on the
  wall clock, with a real robot's plant (its measurements from ``--sensor``). This path cannot
  be tested without the hardware.

:class:`DriveLink` stands where the session has its :class:`~host.target.firmware.FirmwareLink`:
``set_positions`` sends the rods' targets (the profile-position handshake), ``heartbeat`` is the
master's heartbeat (which the drives consume), ``lockstep_tick`` is the tick's SYNC and the
master's safety checks, and ``tm`` holds what the runs read of a board's telemetry: the rod
positions the drives report (TPDO1, ``position_m``), ``state`` (``PRESSURE`` -- the firmware's
name for its closed loop -- while every drive is in Operation enabled, ``FAULT`` after a
failure, ``VENT`` after a quick stop), ``faults``. A drive that faults (EMCY, statusword) or
stops answering (heartbeat, PDO) raises :class:`~host.target.cia402.DriveFault` /
:class:`~host.target.cia402.DriveSilent` from the tick, after the other drives were sent quick
stop; closing the session disables every drive and puts it back in NMT pre-operational.
"""

from __future__ import annotations

import itertools
import os
import re
from dataclasses import dataclass

from host.errors import SoftLoopError
from host.target.cia402 import Cia402Master, DriveError, DriveSettings, state_name

__all__ = ["DRIVE_KINDS", "DrivesSpec", "is_drives_link", "parse_drives", "drives_link", "DriveLink",
           "start_drives"]

#: the drive families a drives link names
DRIVE_KINDS = ("epos4",)
_IFACE = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_count = itertools.count()


@dataclass(frozen=True)
class DrivesSpec:
    kind: str            # "epos4"
    interface: str       # "virtual" or a python-can interface
    channel: str         # the virtual bus's channel, or the interface's CHANNEL[,KEY=VALUE...]

    @property
    def virtual(self) -> bool:
        return self.interface == "virtual"


def is_drives_link(link) -> bool:
    """True for a drives link (``epos4`` or ``epos4:...``)."""
    return isinstance(link, str) and any(link == k or link.startswith(k + ":") for k in DRIVE_KINDS)


def _unique_channel() -> str:
    return f"softloop-epos4-{os.getpid()}-{next(_count)}-{os.urandom(3).hex()}"


def parse_drives(link: str) -> DrivesSpec:
    """A drives link's parts; SoftLoopError naming the accepted forms."""
    forms = ("epos4 (simulated drives on a virtual bus), epos4:virtual[:NAME], or epos4:INTERFACE:CHANNEL "
             "for real drives on a python-can interface (epos4:socketcan:can0, epos4:pcan:PCAN_USBBUS1)")
    parts = link.split(":", 2)
    if parts[0] not in DRIVE_KINDS:
        raise SoftLoopError(f"unknown drives '{link}': use {forms}")
    if len(parts) == 1 or parts[1:] == ["virtual"]:
        return DrivesSpec(parts[0], "virtual", _unique_channel())
    if parts[1] == "virtual" and len(parts) == 3 and parts[2]:
        return DrivesSpec(parts[0], "virtual", parts[2])
    if len(parts) == 3 and _IFACE.fullmatch(parts[1]) and parts[2] and not parts[2].startswith(","):
        return DrivesSpec(parts[0], parts[1], parts[2])
    raise SoftLoopError(f"drives '{link}': use {forms}")


def drives_link(spec: str | None) -> str | None:
    """The session link of a ``--drives`` value (checked); None stays None (the firmware's loop)."""
    if spec is None:
        return None
    if not is_drives_link(spec):
        raise SoftLoopError(f"--drives {spec}: use epos4, epos4:virtual[:NAME] or epos4:INTERFACE:CHANNEL")
    parse_drives(spec)
    return spec


class _Telemetry:
    """What a session and a run read of a board's telemetry, filled from the drives."""

    def __init__(self, n: int):
        self.state = "IDLE"
        self.faults: list = []
        self.position_m: dict = {}
        self.motor_duty_pct: dict = {}   # a drive's PWM is its own: not on the bus
        self.duty_pct: dict = {}
        self.pressure_pa: dict = {}
        self.rx_dropped = self.rx_ok = self.resync = self.bad_frames = 0
        self.heartbeats = self.heartbeat_gaps = self.link_status_count = 0
        self.model = None
        self.statusword: list = [None] * n


class DriveLink:
    """The drives where a session has its firmware link (see the module's text)."""

    drives = True

    def __init__(self, master: Cia402Master, codec, dt: float):
        self.master = master
        self.settings = master.settings
        self.codec = codec
        self.bus = master.network.bus
        self.dt = dt
        self.n = master.n
        self.tm = _Telemetry(self.n)
        self.retransmits = self.param_retries = self.mode_resends = self.measurements_skipped = 0
        self._zeros = [0.0] * self.n
        self._seen_rx = 0
        self._seen_hb = 0
        ids = getattr(codec, "id", {})
        self._tel_id, self._hb_id = ids.get("MOTOR_TELEMETRY"), ids.get("FW_HEARTBEAT")

    # ------------------------------------------------------------------ the session's calls
    @property
    def now_s(self) -> float:
        return self.master.now_s

    @now_s.setter
    def now_s(self, t: float) -> None:
        self.master.now_s = t

    def heartbeat(self) -> None:
        self.master.heartbeat()

    def keep_mode(self) -> bool:
        return True

    def set_mode(self, mode: str) -> None:
        """``pressure`` (the closed loop): every drive enabled; ``vent`` / ``idle``: quick stop
        on every drive (held there); ``clear``: fault reset, then enabled again."""
        m = self.master
        if mode == "pressure":
            if m.halted:
                m.resume()
        elif mode in ("vent", "idle"):
            m.quick_stop_all()
            self.tm.state = "VENT" if mode == "vent" else "IDLE"
        elif mode == "clear":
            m.resume()
        else:
            raise SoftLoopError(f"unknown mode {mode!r} for the drives (pressure, vent, idle, clear)")
        self._update()

    def set_positions(self, metres) -> None:
        self.master.set_targets(metres)

    def set_setpoints(self, sp) -> None:
        raise SoftLoopError("CiA 402 drives take rod positions, not pressures")

    def send_measurement(self, y) -> None:
        """No board to receive the mocap: nothing is sent (the host keeps it)."""

    def send_hil_imu(self, samples) -> None:
        """No board: IMU samples are not sent anywhere."""

    def lockstep_tick(self, tick: int, counts, encoders=None, **_):
        self.master.now_s = tick * self.dt
        self._cycle()
        return self._zeros, self._zeros

    def _cycle(self) -> None:
        """One master cycle (SYNC, frames, safety checks); a drive error marks the run FAULT."""
        try:
            self.master.cycle()
        except DriveError as exc:
            self.tm.state = "FAULT"
            self.tm.faults.append(str(exc))
            raise
        finally:
            self._update()

    def drain(self, timeout: float = 0.0) -> int:
        """On the wall clock: the tick's SYNC and the safety checks; in lockstep nothing (the
        tick did it)."""
        if self.master.lockstep:
            return 0
        self._cycle()
        return 0

    def handle_raw(self, msg_id, data) -> None:
        """The live runtime's watch wraps this (the drives' TPDO1 counted as the motor telemetry,
        their heartbeats as the board's)."""

    def _update(self) -> None:
        m, tm = self.master, self.tm
        st = m.settings
        tm.position_m = {c: p * st.m_per_inc for c, p in enumerate(m.position_inc) if p is not None}
        tm.statusword = list(m.statusword)
        rx, hb = sum(m.tpdo1_count), sum(m.heartbeats)
        if not m.lockstep:
            if rx > self._seen_rx and self._tel_id is not None:
                self.handle_raw(self._tel_id, b"\x00")
            if hb > self._seen_hb and self._hb_id is not None:
                self.handle_raw(self._hb_id, b"")
        self._seen_rx, self._seen_hb = rx, hb
        tm.rx_ok, tm.heartbeats = rx, hb
        tm.link_status_count += 1
        if m.failure is not None:
            tm.state = "FAULT"
        elif not m.halted and all(s is not None and state_name(s) == "OPERATION_ENABLED" for s in m.statusword):
            tm.state = "PRESSURE"

    def report(self) -> dict:
        """The drives' side of a run, for its metrics (JSON-able)."""
        m = self.master
        st = m.settings
        return {"link": m.link, "nodes": {st.node_ids[i]: st.names[i] for i in range(m.n)},
                "syncs": m.syncs, "setpoints_sent": m.setpoints_sent, "tpdo1_received": list(m.tpdo1_count),
                "heartbeats": list(m.heartbeats),
                "statusword": [None if s is None else f"0x{s:04X}" for s in m.statusword],
                "state": [None if s is None else state_name(s) for s in m.statusword],
                "emcy": [{"node": st.node_ids[i], "code": f"0x{c:04X}", "register": r, "t_s": t}
                         for i, c, r, t in m.emcy_log],
                "profile_velocity_m_s": st.profile_velocity_m_s,
                "following_error_max_m": [e * st.m_per_inc for e in m.following_error_max_inc],
                "failure": None if m.failure is None else str(m.failure)}

    def shutdown(self) -> None:
        """Every drive disabled and NMT pre-operational, the bus closed."""
        self.master.close()


def start_drives(s, link: str, *, plant=None, seed: int = 0, camera: bool = False, can_log=None,
                 setpoints=None) -> None:
    """Start session ``s`` on drives (the module's text): the drives' plant, the master's bus
    (with ``can_log``: python-can's trace of every frame both ways), its configuration and
    enable sequence, then the session's schedule. Everything is closed again on a failure."""
    from host.loop.cia402_sim import DrivePlant
    from host.loop.plant import Plant, SimPlant
    from host.protocol.bus import open_bus
    from host.protocol.codec import Codec

    spec = parse_drives(link)
    cfg = s.cfg
    s.link = link
    s.transport = "canopen"
    s.k = 0
    s.can_log = None
    s._emu = s.bus = s.plant = None
    s._vented = False
    if getattr(cfg.robot, "actuator", "pneumatic") != "motor":
        raise SoftLoopError(f"--drives {link}: {cfg.robot.name} has no motors (CiA 402 drives move a motor "
                            f"robot's rods: tendon_arm)")
    master = bus = inner = None
    try:
        if spec.virtual:
            if not s.clock.lockstep:
                raise SoftLoopError("the simulated drives run in lockstep with the simulator: not on a wall clock")
            if plant is None:
                inner = SimPlant(cfg, seed=seed, camera=camera)
            elif isinstance(plant, Plant):
                inner = plant
            else:
                inner = plant(cfg)
            if not isinstance(inner, SimPlant):
                raise SoftLoopError(f"the simulated drives move a simulated arm, not {type(inner).__name__}")
            s.plant = DrivePlant(inner, spec.channel)
            inner = None
            transport, target = "virtual", spec.channel
        else:
            real = plant if isinstance(plant, Plant) else (plant(cfg) if plant is not None else None)
            if real is None or getattr(real, "steppable", True) or s.clock.lockstep:
                if real is not None:
                    real.close()
                raise SoftLoopError(f"real drives on {link} move a real arm: the run needs the robot's measurements "
                                    f"(--sensor SPEC) on the wall clock")
            s.plant = real
            transport, target = f"can:{spec.interface}", spec.channel
        opts = {} if can_log is None else {"can_log": can_log, "clock": s._log_time if s.clock.lockstep else None}
        bus = open_bus(transport, target, **opts)
        s.can_log = opts.get("can_log")
        # simulated drives answer SDOs from a Python thread, which a loaded machine may not run for a
        # while: give them longer than a drive's own firmware needs
        settings = DriveSettings.from_robot(cfg, **({"sdo_timeout_s": 2.0} if spec.virtual else {}))
        master = Cia402Master(bus, settings, lockstep=s.clock.lockstep, link=link)
        bus = None
        master.sync_dt = float(cfg.sim.dt_s)
        if spec.virtual:
            master.pump = s.plant.drives   # lockstep: the drives' frames handled in the session's thread
        s.fw = DriveLink(master, Codec(), float(cfg.sim.dt_s))
        s.bus = s.fw   # its shutdown() disables the drives and closes the master's bus
        s.codec = s.fw.codec
        master.configure()
        master.enable()
        s._start(s.plant, setpoints)
    except BaseException:
        try:
            if inner is not None:
                inner.close()
            if bus is not None:
                bus.shutdown()
            if master is not None and s.bus is None:
                master.close()
        finally:
            s.close()
        raise
