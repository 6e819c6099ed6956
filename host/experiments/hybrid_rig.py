"""The eight-chamber arm of the hybrid experiment, through the firmware like every other run.

:class:`SessionRig` stands a loop :class:`~host.loop.session.Session` (the firmware in lockstep
with the simulated arm) behind the static moves of seeds/003's procedures:

- chamber pressures are **set-points** to the firmware's pressure PID (PRESSURE_SETPOINT; the
  firmware's valves, through the simulated pneumatics, make the pressures);
- the IMU samples reach the host the way a real board's would: the simulator's IMUs are wired
  to the board (HIL_IMU frames, sent by the session's clock at the IMUs' rate), the firmware
  checks and forwards each one (IMU_TELEMETRY), and the host's
  :class:`~host.learn.pcc.ImuTipSensor` reads them from the firmware's telemetry
  (``session.fw.tm.imu``), never from the simulator;
- the truth for scoring (the segment-tip orientations, the tip) comes from the simulator
  (``session.sim``), as a motion-capture reference would; ``rig.sim`` is also where the bench
  procedures of :mod:`host.learn.pcc` load the arm (a known tip force, gravity off for the
  gravity-free model).

``move(P, move_s, hold_s, avg_s)`` keeps the semantics of the earlier direct-pressure rig: the
set-points blend from the last ones to ``P`` along a half cosine over ``move_s`` (a new
set-point every tick), are held ``hold_s``, and the sensed and true configurations are averaged
over the last ``avg_s`` of the hold (at each new IMU sample). What changed is that a PID now
makes the pressures: they lag the blend by the loop's response and carry its PWM ripple and the
sensor noise the PID sees.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from host.errors import SoftLoopError
from host.learn.pcc import ImuTipSensor, bending_of_rotation, mean_q, pcc_from_rotations

__all__ = ["SessionRig"]


class SessionRig:
    """The eight-chamber arm on a loop session (see the module's text).

    Parameters
    ----------
    robot : robot name or TOML path (a robot with ``[[imus]]``, one per segment tip)
    seed : the simulated plant's noise seed
    tau_s : the complementary filters' time constant
    calibrate_s : the rest calibration (pressures 0, hanging straight) at the start
    link, fw_binary : as :class:`~host.loop.session.Session` (default the serial-socket link and
        build/host/fw_emu, or $SOFTLOOP_FW_EMU)

    Attributes: ``session``, ``sim`` (scoring and bench loads only), ``cfg``, ``lengths``, ``n``,
    ``p_max``, ``sensor`` (:class:`~host.learn.pcc.ImuTipSensor`), ``P`` (the set-points held,
    Pa), ``steps`` (ticks run).
    """

    def __init__(self, robot: str = "eight_chamber_arm", seed: int = 0, tau_s: float = 0.25,
                 calibrate_s: float = 1.0, link: str = "serial-socket", fw_binary: str | None = None):
        from host.loop.session import Session

        self.session = Session(robot, link, seed=seed, fw_binary=fw_binary)
        try:
            self._setup(tau_s, calibrate_s)
        except BaseException:
            self.close()
            raise

    def _setup(self, tau_s: float, calibrate_s: float) -> None:
        s = self.session
        cfg = s.cfg
        self.cfg = cfg
        imus = list(getattr(cfg, "imus", None) or ())
        if len(imus) < 2:
            raise SoftLoopError(f"{s.robot}: the hybrid rig needs an IMU at each of two segment tips "
                                f"([[imus]] in the robot file), found {len(imus)}")
        self.sim = s.sim
        self.lengths = [sg.length_m for sg in cfg.segments]
        self.n = s.n
        self.dt = s.dt
        self.p_max = np.array([c.setpoint_max_pa for c in cfg.chambers])
        self.n_imus = len(imus)
        self.sensor = ImuTipSensor(self.n_imus, dt=1.0 / imus[0].rate_hz, tau_s=tau_s,
                                   g=cfg.sim.gravity_m_s2)
        self.P = np.zeros(self.n)
        self._sent = np.zeros(self.n)  # the set-points the session holds
        self._last_t = None            # time of the last IMU reading handed to the sensor
        self.steps = 0
        # rest calibration: pressures 0, hanging straight
        samples = []
        for _ in range(int(round(calibrate_s / self.dt))):
            self._advance()
            r = self.imu_reading()
            if r is not None:
                samples.append(r)
        if not samples:
            raise SoftLoopError(
                f"no IMU sample reached the host from the firmware in {calibrate_s:g} s: the firmware "
                "does not forward HIL_IMU as IMU_TELEMETRY (an image older than the IMU messages: "
                "rebuild it, make firmware) or the session does not send the IMUs' samples")
        self.sensor.calibrate(samples[len(samples) // 4:])

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        s, self.session = getattr(self, "session", None), None
        if s is not None:
            s.close()

    def __enter__(self) -> "SessionRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ ticks
    def _advance(self) -> None:
        """One tick: the set-points ``P`` (sent when they changed), then the session's tick."""
        s = self.session
        if not np.array_equal(self.P, self._sent):
            s.set_setpoints(self.P.tolist())
            self._sent = self.P.copy()
        s.advance(self.dt)
        self.steps += 1

    def imu_reading(self) -> list[dict] | None:
        """The IMUs' latest samples as the firmware forwarded them, one dict per IMU (``t``,
        ``accel_m_s2``, ``gyro_rad_s``, ``counter``, ``status``), once per new sample: None when
        no new sample of every IMU (taken together, at one time) has arrived since the last call,
        or when one of them is not an OK sample (SATURATED, STALE)."""
        tm = self.session.fw.tm.imu
        if len(tm) < self.n_imus:
            return None
        r = [tm.get(k) for k in range(self.n_imus)]
        if any(x is None for x in r):
            return None
        t = r[0]["t_s"]
        if (self._last_t is not None and t <= self._last_t) or any(x["t_s"] != t for x in r):
            return None
        self._last_t = t
        if any(x["status"] != "OK" for x in r):
            return None
        return [{"t": x["t_s"], "accel_m_s2": x["accel_m_s2"], "gyro_rad_s": x["gyro_rad_s"],
                 "counter": x["counter"], "status": x["status"]} for x in r]

    def tick(self) -> bool:
        """One tick; a new IMU sample from the firmware goes to the sensor. True if one did."""
        self._advance()
        r = self.imu_reading()
        return r is not None and self.sensor.update(r)

    # ------------------------------------------------------------------ truth (scoring only)
    def true_rotations(self) -> list[np.ndarray]:
        """The simulator's true orientations of the IMU frames (segment tips)."""
        return [np.array(r["orientation_true"]) for r in self.sim.imu()]

    def tip_position(self) -> np.ndarray:
        """The simulator's true tip (m)."""
        return np.asarray(self.session.tip_position(), float)

    # ------------------------------------------------------------------ moves
    def move(self, P: Sequence[float] | None, move_s: float = 0.4, hold_s: float = 0.4,
             avg_s: float = 0.22) -> dict:
        """Blend the set-points to ``P`` (None: stay), hold, average. Returns ``q_imu``,
        ``theta_imu`` (total tip bend, sensed), ``q_true``, ``theta_true``, ``tip`` (true, m)."""
        P0 = self.P.copy()
        P1 = P0 if P is None else np.asarray(P, float)
        if P1.shape != (self.n,) or not np.all(np.isfinite(P1)):
            raise SoftLoopError(f"move: {self.n} finite set-points (Pa) needed, got {P!r}")
        nm = int(round(move_s / self.dt))
        nh = int(round(hold_s / self.dt))
        na = max(1, int(round(avg_s / self.dt)))
        for k in range(nm):
            w = 0.5 - 0.5 * math.cos(math.pi * (k + 1) / nm)
            self.P = P0 + w * (P1 - P0)
            self.tick()
        self.P = P1.copy()
        qs, th, qt, tt, tips = [], [], [], [], []
        for k in range(nh):
            new = self.tick()
            if k >= nh - na:
                tips.append(self.tip_position())
                if new:
                    qs.append(self.sensor.q())
                    th.append(self.sensor.bending())
                    R = self.true_rotations()
                    qt.append(pcc_from_rotations(R[0], R[1]))
                    tt.append(bending_of_rotation(R[1]))
        if not qs:   # a hold shorter than one IMU period
            qs, th = [self.sensor.q()], [self.sensor.bending()]
            R = self.true_rotations()
            qt, tt = [pcc_from_rotations(R[0], R[1])], [bending_of_rotation(R[1])]
        if not tips:
            tips = [self.tip_position()]
        return {"q_imu": mean_q(qs), "theta_imu": float(np.mean(th)), "q_true": mean_q(qt),
                "theta_true": float(np.mean(tt)), "tip": np.mean(np.array(tips), axis=0)}
