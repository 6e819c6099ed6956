"""Simulated CiA 402 drives (maxon EPOS4 in profile-position mode) moving the simulated tendon arm.

One :class:`SimDrive` per rod: a ``canopen.LocalNode`` with the object dictionary of
``protocol/epos4.eds`` (its SDO server, NMT slave and EMCY producer are the package's), all on
one ``canopen.Network`` on python-can's ``virtual`` bus (:class:`SimDriveBank`); the master of
:mod:`host.target.cia402` talks to them over that bus exactly as to real drives. What each drive
does, as the EPOS4 does it:

- the CiA 402 state machine on its controlword (0x6040, by SDO or RPDO) and its statusword
  (0x6041): Switch on disabled -> Ready to switch on -> Switched on -> Operation enabled, Quick
  stop active (quick stop option code 0x605A: 5/6 hold in Quick stop active, otherwise Switch on
  disabled once stopped), Fault (fault reset on bit 7's rising edge);
- PDOs as the master mapped them (read from its own 0x1400/0x1600 and 0x1800/0x1A00 when NMT
  starts it): RPDOs written into the dictionary at once (the controlword acted on after the
  PDO's other objects); TPDOs of transmission type 1..240 on every n-th SYNC;
- profile position: on the rising edge of controlword bit 4 it takes 0x607A (clamped to the
  software limits 0x607D, statusword bit 11) and acknowledges with statusword bit 12 until bit 4
  falls; bit 5 set replaces the running move at once, else the target waits for the end of the
  move; a trapezoidal trajectory generator (0x6081 profile velocity, 0x6083 / 0x6084
  acceleration / deceleration, 0x6085 on a quick stop) turns it into a demand position every
  tick; bit 10 "target reached" once the demand is at the target and the position has stayed
  within the position window 0x6067 for 0x6068 ms;
- its own position loop on the motor: the drive's power stage puts ``V = k_ff v_dem + k_p e +
  k_i int e`` (clamped to the supply) on the simulated DC motor, from the encoder it reads
  (the simulator's encoder counts = the EPOS4's increments). The gains are from the robot
  file's motor (as the EPOS4's auto-tuning finds them for the real one): ``k_ff`` the voltage
  of a steady speed, ``k_p`` a 30 rad/s position loop on the motor's speed gain, ``k_i`` a
  tenth of that per second;
- following error: ``|demand - actual|`` beyond 0x6065 -> Fault, EMCY 0x8611;
- heartbeat (0x1017) on the simulated clock, and the consumer of the master's heartbeat
  (0x1016): a master silent for longer -> Fault, EMCY 0x8130.

Lockstep: the master sends one SYNC per tick; the bank answers (in the network's notifier
thread) with the due TPDOs and heartbeats, then the end-of-tick marker
(:data:`host.target.cia402.SIM_TICK_COB_ID`), while the session's thread waits. Then the
session steps the plant (:class:`DrivePlant.step`): each drive runs its trajectory generator and
position loop on the encoder counts and the simulator steps with the drives' motor voltages
(as H-bridge on-times, the way the firmware's HIL_ACTUATOR drives it without drives). No
wall-clock time enters, so a run is reproducible.

Failures to test the master's safety (:meth:`SimDriveBank.fail`): ``"silent"`` (the drive's CAN
goes quiet: no PDO, heartbeat or SDO answer), ``"motor_open"`` (its motor leads cut: the next move
ends in a following error and its EMCY), ``"emcy"`` (a fault with the given EMCY code).
"""

from __future__ import annotations

import math
import threading

from host.errors import SoftLoopError
from host.loop.plant import Plant, Sensors, SimPlant
from host.target.cia402 import (CW, EDS_PATH, MASTER_NODE_ID, NOTIFIER_CYCLE_S, SIM_TICK_COB_ID, SW,
                                 pump_frames)

__all__ = ["SimDrive", "SimDriveBank", "DrivePlant", "FAILURES"]

#: the failures :meth:`SimDriveBank.fail` injects
FAILURES = ("silent", "motor_open", "emcy")

_NOT_READY, _SOD, _RTSO, _SO, _OE, _QSA, _FRA, _FAULT = range(8)
_STATE_BITS = {_NOT_READY: 0x0000, _SOD: 0x0040, _RTSO: 0x0021, _SO: 0x0023, _OE: 0x0027,
               _QSA: 0x0007, _FRA: 0x000F, _FAULT: 0x0008}


class SimDrive:
    """One simulated EPOS4 (see the module's text) for the motor of one rod.

    ``node_id``, ``network`` (the bank's ``canopen.Network``), ``motor`` (the robot's
    ``[motor]``), ``dt`` (the tick, s)."""

    def __init__(self, node_id: int, network, motor, dt: float):
        import canopen

        self.id = node_id
        self.dt = dt
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(EDS_PATH), node_id))
        self._cache: dict = {}
        self._stored: set = set()
        network.add_node(self.node)
        self.network = network
        # the heartbeat runs on the simulated clock (the bank's SYNCs), not canopen's wall-clock task
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self._on_write)
        self.supply_v = motor.supply_v
        # the motor model's speed gain (m/s per V) and damping, as in host.hil_sim.chain
        ratio = 2.0 * math.pi * motor.gear_ratio / motor.lead_m
        f_per_v = motor.force_per_torque * motor.torque_constant_nm_per_a / motor.resistance_ohm
        b = (motor.viscous_n_s_per_m
             + motor.force_per_torque * motor.torque_constant_nm_per_a ** 2 * ratio / motor.resistance_ohm)
        m_inc = motor.m_per_count
        self.inc_per_rpm_s = motor.encoder_counts_per_rev / 60.0     # inc/s per rpm
        self.k_ff = b / f_per_v * m_inc                 # V per (inc/s)
        self.k_p = 30.0 * self.k_ff                     # V per inc: a 30 rad/s position loop
        self.k_i = 0.1 * self.k_p                       # V per (inc s)
        self.state = _SOD
        self.cw_prev = 0
        self.fault_code = 0
        self.failure = None
        self.silent = False
        self.p_act = 0          # inc (the encoder)
        self.p_dem = 0.0        # inc (the trajectory generator)
        self.v_dem = 0.0        # inc/s
        self.target = None      # inc, the move in progress
        self.queued = None
        self.integral = 0.0
        self.in_window_ticks = 0
        self.ack = False
        self.limited = False
        self.fe_flag = False
        self.volts = 0.0
        self._v_hist = [0] * 11
        self.rpdos: list = []   # (cob_id, [(index, sub, bits)])
        self.tpdos: list = []   # (cob_id, trans_type, [(index, sub, bits)], [count])
        self.ticks = 0
        self.master_hb_tick = None
        self._put(0x6041, 0, self.statusword())

    # ------------------------------------------------------------------ dictionary
    def _od(self, index: int, sub: int):
        obj = self.node.object_dictionary[index]
        return obj[sub] if hasattr(obj, "subindices") else obj

    def _put(self, index: int, sub: int, value) -> None:
        """A value the drive itself produces (read-only objects), without the write callbacks."""
        key = (index, sub)
        if self._cache.get(key) == value and key in self._stored:
            return
        od = self._od(index, sub)
        self.node.data_store.setdefault(index, {})[sub] = od.encode_raw(value)
        self._cache[key] = value
        self._stored.add(key)

    def get(self, index: int, sub: int = 0):
        """An object's value (cached; every write goes through :meth:`_on_write` or :meth:`_put`)."""
        key = (index, sub)
        v = self._cache.get(key)
        if v is None:
            od = self._od(index, sub)
            v = self._cache[key] = od.decode_raw(self.node.get_data(index, sub))
        return v

    def _on_write(self, index, subindex, od, data, **_):
        self._cache[(index, subindex)] = od.decode_raw(data)
        if index == 0x6040:
            self._controlword(od.decode_raw(data))

    # ------------------------------------------------------------------ NMT and PDOs
    def nmt_changed(self) -> None:
        """Called after every NMT command: starting reads the PDO configuration from the dictionary."""
        if self.node.nmt.state == "OPERATIONAL":
            self.rpdos, self.tpdos = [], []
            for n in range(2):
                cob = self.get(0x1400 + n, 1)
                if not cob & 0x80000000:
                    self.rpdos.append((cob & 0x7FF, self._mapping(0x1600 + n)))
                cob = self.get(0x1800 + n, 1)
                if not cob & 0x80000000:
                    self.tpdos.append((cob & 0x7FF, self.get(0x1800 + n, 2), self._mapping(0x1A00 + n), [0]))
            for cob, _ in self.rpdos:
                self.network.subscribe(cob, self._on_rpdo)

    def _mapping(self, index: int) -> list:
        out = []
        for s in range(1, self.get(index, 0) + 1):
            v = self.get(index, s)
            out.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
        return out

    def _on_rpdo(self, can_id, data, timestamp) -> None:
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        for cob, mapping in self.rpdos:
            if cob != can_id:
                continue
            off = 0
            cw = None
            for index, sub, bits in mapping:
                raw = bytes(data[off // 8:(off + bits) // 8])
                off += bits
                if index == 0x6040:
                    cw = raw
                else:
                    self.node.set_data(index, sub, raw)
            if cw is not None:   # acted on after the PDO's other objects (the target first)
                self.node.set_data(0x6040, 0, cw)

    def transmit_tpdos(self) -> None:
        for cob, ttype, mapping, count in self.tpdos:
            if not 1 <= ttype <= 240:
                continue
            count[0] += 1
            if count[0] % ttype:
                continue
            payload = b"".join(self.node.get_data(i, s)[:bits // 8] for i, s, bits in mapping)
            self.network.send_message(cob, payload)

    # ------------------------------------------------------------------ CiA 402
    def statusword(self) -> int:
        sw = _STATE_BITS[self.state] | SW.REMOTE
        if self.state in (_SO, _OE, _QSA, _FRA):
            sw |= SW.VOLTAGE_ENABLED
        if self.state in (_OE,) and self.target is None and self.in_window_ticks >= self._window_ticks():
            sw |= SW.TARGET_REACHED
        if self.ack:
            sw |= SW.SETPOINT_ACK
        if self.limited:
            sw |= SW.INTERNAL_LIMIT
        if self.fe_flag:
            sw |= SW.FOLLOWING_ERROR
        return sw

    def _window_ticks(self) -> int:
        return max(1, int(round(self.get(0x6068) * 1e-3 / self.dt)))

    def _set_state(self, st: int) -> None:
        if st == _OE and self.state != _OE:
            self.p_dem, self.v_dem, self.target, self.queued, self.integral = float(self.p_act), 0.0, None, None, 0.0
        self.state = st
        self._put(0x6041, 0, self.statusword())

    def _controlword(self, cw: int) -> None:
        prev, self.cw_prev = self.cw_prev, cw
        st = self.state
        if st in (_FAULT, _FRA):
            if cw & CW.FAULT_RESET and not prev & CW.FAULT_RESET and st == _FAULT:
                self.fault_code = 0
                self._put(0x603F, 0, 0)
                self._put(0x1001, 0, 0)
                self.fe_flag = False
                self.node.emcy.reset()
                self._set_state(_SOD)
            return
        if not cw & 0x02:
            cmd = "disable_voltage"
        elif not cw & 0x04:
            cmd = "quick_stop"
        elif cw & 0x0F == 0x06:
            cmd = "shutdown"
        elif cw & 0x0F == 0x07:
            cmd = "switch_on"
        elif cw & 0x0F == 0x0F:
            cmd = "enable"
        else:
            cmd = None
        new = st
        if cmd == "disable_voltage":
            new = _SOD
        elif cmd == "quick_stop":
            new = _QSA if st == _OE else (_SOD if st in (_RTSO, _SO) else st)
        elif cmd == "shutdown" and st in (_SOD, _SO, _OE):
            new = _RTSO
        elif cmd == "switch_on" and st in (_RTSO, _OE):
            new = _SO
        elif cmd == "enable":
            new = {_RTSO: _OE, _SO: _OE, _QSA: _OE if self.get(0x605A) in (5, 6, 7, 8) else _QSA}.get(st, st)
        if new != st:
            self._set_state(new)
        if self.state == _OE and self.get(0x6060) == 1:
            if cw & CW.NEW_SETPOINT and not prev & CW.NEW_SETPOINT:
                self._accept(bool(cw & CW.CHANGE_IMMEDIATELY))
            elif not cw & CW.NEW_SETPOINT:
                self.ack = False
        elif not cw & CW.NEW_SETPOINT:
            self.ack = False
        self._put(0x6041, 0, self.statusword())

    def _accept(self, immediately: bool) -> None:
        tgt = self.get(0x607A)
        lo, hi = self.get(0x607D, 1), self.get(0x607D, 2)
        self.limited = not lo <= tgt <= hi
        tgt = min(max(tgt, lo), hi)
        if immediately or self.target is None:
            self.target, self.queued = tgt, None
        else:
            self.queued = tgt
        self.in_window_ticks = 0
        self.ack = True

    def fault(self, code: int) -> None:
        """Fault: the power stage off, error code 0x603F, error register 0x1001, an EMCY."""
        if self.state in (_FAULT, _FRA):
            return
        self.fault_code = code
        self._put(0x603F, 0, code)
        reg = 0x01 | (0x20 if code in (0x8611,) else 0) | (0x10 if code == 0x8130 else 0)
        self._put(0x1001, 0, reg)
        self._set_state(_FAULT)
        if not self.silent:
            self.node.emcy.send(code, reg)

    # ------------------------------------------------------------------ the drive's cycle
    def _profile(self, dt: float) -> None:
        """One tick of the trapezoidal trajectory generator (demand position and velocity, inc)."""
        if self.state == _QSA:
            target, v_max, a_dec = None, math.inf, self.get(0x6085) * self.inc_per_rpm_s
            a_acc = a_dec
        else:
            target = self.target
            v_max = self.get(0x6081) * self.inc_per_rpm_s
            a_acc = self.get(0x6083) * self.inc_per_rpm_s
            a_dec = self.get(0x6084) * self.inc_per_rpm_s
        p, v = self.p_dem, self.v_dem
        if target is None:   # stop on the ramp
            dv = min(abs(v), a_dec * dt)
            v -= math.copysign(dv, v) if v else 0.0
            self.p_dem, self.v_dem = p + v * dt, v
            return
        e = target - p
        if abs(e) < 0.5 and abs(v) <= a_dec * dt:
            self.p_dem, self.v_dem = float(target), 0.0
            self.target, self.queued = self.queued, None
            return
        v_want = math.copysign(min(v_max, math.sqrt(2.0 * a_dec * abs(e))), e)
        a = a_acc if abs(v_want) > abs(v) and v_want * v >= 0 else a_dec
        v = v + max(-a * dt, min(a * dt, v_want - v))
        p_next = p + v * dt
        if (target - p_next) * e <= 0:   # it would pass the target this tick: land on it
            p_next, v = float(target), 0.0
            self.target, self.queued = self.queued, None
        self.p_dem, self.v_dem = p_next, v

    def control(self, counts: int) -> float:
        """One tick of the drive on the encoder reading ``counts``: the motor voltage (V)."""
        self.ticks += 1
        self.p_act = counts
        self._v_hist = self._v_hist[1:] + [counts]
        self._put(0x6064, 0, counts)
        self._put(0x606C, 0, int(round((self._v_hist[-1] - self._v_hist[0]) / (10 * self.dt) / self.inc_per_rpm_s)))
        v_out = 0.0
        if self.state in (_OE, _QSA):
            self._profile(self.dt)
            e = self.p_dem - counts
            self._put(0x60F4, 0, int(round(e)))
            win = self.get(0x6065)
            if win != 0xFFFFFFFF and abs(e) > win:
                self.fe_flag = True
                self.fault(0x8611)
                return 0.0
            self.integral += e * self.dt
            v_out = self.k_ff * self.v_dem + self.k_p * e + self.k_i * self.integral
            if abs(v_out) > self.supply_v:   # anti-windup: hold the integral while saturated
                self.integral -= e * self.dt
                v_out = math.copysign(self.supply_v, v_out)
            if self.state == _QSA and self.v_dem == 0.0 and self.get(0x605A) not in (5, 6, 7, 8):
                self._set_state(_SOD)
            pw = self.get(0x6067)
            if self.target is None and (pw == 0xFFFFFFFF or abs(self.get(0x607A) - counts) <= pw):
                self.in_window_ticks += 1
            else:
                self.in_window_ticks = 0
        else:
            self.p_dem, self.v_dem, self.integral = float(counts), 0.0, 0.0
        self._put(0x6041, 0, self.statusword())
        if self.failure == "motor_open":
            v_out = 0.0   # the power stage drives leads that no longer reach the motor
        self.volts = v_out
        return v_out

    def on_sync(self) -> None:
        """The SYNC: TPDOs due, the heartbeat on the simulated clock, the master's heartbeat age."""
        if self.silent:
            return
        if self.node.nmt.state == "OPERATIONAL":
            self.transmit_tpdos()
        hb = self.get(0x1017)
        if hb and self.ticks % max(1, int(round(hb * 1e-3 / self.dt))) == 0:
            self.network.send_message(0x700 + self.id, bytes([self.node.nmt._state]))
        cons = self.get(0x1016, 1)
        ms = cons & 0xFFFF
        if ms and self.master_hb_tick is not None and self.state in (_OE, _QSA):
            if (self.ticks - self.master_hb_tick) * self.dt > ms * 1e-3:
                self.fault(0x8130)

    def on_master_heartbeat(self) -> None:
        self.master_hb_tick = self.ticks


class SimDriveBank:
    """The simulated drives of a motor robot on one ``canopen.Network`` on python-can's virtual
    bus ``channel`` (node ids 1..n, one per rod; see the module's text). ``sim``: the simulator
    whose motors they drive (its encoder counts are their encoders)."""

    def __init__(self, cfg, sim, channel: str):
        import canopen

        self.cfg = cfg
        self.sim = sim
        self.channel = channel
        self.dt = float(cfg.sim.dt_s)
        self.lock = threading.RLock()
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        self.network.connect(interface="virtual", channel=channel, receive_own_messages=False)
        self._threaded = True
        try:
            self.drives = [SimDrive(i + 1, self.network, cfg.motor, self.dt) for i in range(len(cfg.rods))]
            counts = sim.encoder_counts()
            for d, c in zip(self.drives, counts):
                d.p_act = c
                d._put(0x6064, 0, c)
                d._v_hist = [c] * 11
            self.network.subscribe(0x80, self._on_sync)
            self.network.subscribe(0, self._on_nmt)
            self.network.subscribe(0x700 + MASTER_NODE_ID, self._on_master_hb)
            for d in self.drives:   # boot-up: INITIALISING -> PRE-OPERATIONAL, the boot-up message
                d.node.nmt.send_command(0x80)
                self.network.send_message(0x700 + d.id, bytes([0]))
        except BaseException:
            self.network.disconnect()
            raise
        self.syncs = 0

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self.lock:
            self.syncs += 1
            counts = self.sim.encoder_counts()
            for d, c in zip(self.drives, counts):
                d._put(0x6064, 0, c)
                d.on_sync()
            self.network.send_message(SIM_TICK_COB_ID, b"")

    def _on_nmt(self, can_id, data, timestamp) -> None:
        with self.lock:   # the NMT slaves (subscribed first) have changed state already
            for d in self.drives:
                if not d.silent:
                    d.nmt_changed()

    def _on_master_hb(self, can_id, data, timestamp) -> None:
        with self.lock:
            for d in self.drives:
                d.on_master_heartbeat()

    def pump(self) -> None:
        """Handle every frame that has reached the drives, in this thread (the master's, in lockstep)."""
        pump_frames(self.network)

    def threaded(self, on: bool) -> None:
        """The drives' network read by its notifier thread (on) or by :meth:`pump` (off)."""
        import can

        if on == self._threaded or self.network is None:
            return
        if on:
            self.network.notifier = can.Notifier(self.network.bus, self.network.listeners, NOTIFIER_CYCLE_S)
        else:
            self.network.notifier.stop(1.0)
        self._threaded = on

    def control(self, counts) -> list:
        """One tick of every drive: the motor voltages."""
        with self.lock:
            return [d.control(c) for d, c in zip(self.drives, counts)]

    def drive(self, node_id: int) -> SimDrive:
        for d in self.drives:
            if d.id == node_id:
                return d
        raise SoftLoopError(f"no simulated drive with node id {node_id} (1..{len(self.drives)})")

    def fail(self, node_id: int, what: str, code: int = 0x2310) -> None:
        """Inject a failure into drive ``node_id``: ``silent``, ``motor_open`` or ``emcy``
        (a fault with EMCY ``code``, default 0x2310 overcurrent)."""
        if what not in FAILURES:
            raise SoftLoopError(f"unknown drive failure {what!r}: one of {', '.join(FAILURES)}")
        with self.lock:
            d = self.drive(node_id)
            if what == "silent":
                d.silent = True
                self.network.unsubscribe(d.node.sdo.rx_cobid, d.node.sdo.on_request)
            elif what == "motor_open":
                d.failure = "motor_open"
            else:
                d.fault(code)

    def close(self) -> None:
        self.threaded(True)   # (disconnect stops the notifier)
        net, self.network = self.network, None
        if net is not None:
            net.disconnect()


class DrivePlant(Plant):
    """The simulated tendon arm with its motors on simulated EPOS4 drives (a :class:`Plant`).

    ``inner``: the :class:`~host.loop.plant.SimPlant` of the robot (its simulator, mocap and
    camera); ``channel``: the virtual bus the drives listen on. The board's outputs
    (:meth:`apply`) drive nothing: the drives power the motors. :meth:`step` runs each drive's
    cycle on the encoder counts, then the simulator with the drives' voltages as H-bridge
    on-times. ``drives`` is the :class:`SimDriveBank` (failures for tests)."""

    steppable = True
    actuator = "motor"

    def __init__(self, inner: SimPlant, channel: str):
        if getattr(inner, "actuator", None) != "motor":
            raise SoftLoopError(f"{inner.cfg.robot.name} has no motors: CiA 402 drives move a motor robot's rods")
        self.inner = inner
        self.cfg = inner.cfg
        self.n = inner.n
        self.dt = inner.dt
        self.channel = channel
        self.mocap_every = inner.mocap_every
        self.drives = SimDriveBank(inner.cfg, inner.sim, channel)
        self._supply = float(inner.cfg.motor.supply_v)
        self._zeros = [0] * self.n

    @property
    def sim(self):
        return self.inner.sim

    def reset(self) -> None:
        raise SoftLoopError("a drive plant is not reset: start a new session (fresh drives and simulator)")

    def sensors(self, t: float) -> Sensors:
        return Sensors(self._zeros, None, None)   # no board: nothing for HIL frames

    def apply(self, actuators) -> None:
        return None

    def step(self, dt: float) -> None:
        ticks = int(round(dt / self.dt))
        if ticks < 1 or abs(ticks * self.dt - dt) > 1e-9 * max(1.0, dt):
            raise SoftLoopError(f"the simulator steps whole ticks of {self.dt:g} s, not {dt!r} s")
        sim, h, vs = self.inner.sim, self.dt, self._supply
        for _ in range(ticks):
            volts = self.drives.control(sim.encoder_counts())
            a = [min(v / vs, 1.0) * h if v > 0 else 0.0 for v in volts]
            b = [min(-v / vs, 1.0) * h if v < 0 else 0.0 for v in volts]
            sim.step(a, b)

    def measurements(self, t: float):
        return self.inner.measurements(t)

    def channel_values(self) -> list:
        return self.inner.channel_values()

    def tip_position(self):
        return self.inner.tip_position()

    def close(self) -> None:
        try:
            self.drives.close()
        finally:
            self.inner.close()

