"""The simulated robot on the wall clock: the "robot" of a live run without hardware.

``softloop robot-sim --robot R --wire PATH`` runs :class:`RobotSim`: the robot's simulator
stepped at its 1 kHz tick on the wall clock (sleeping to each step's wall time), wired to an
emulated board (``fw_emu --serial pty --wire PATH``, on its own real-time clock) through the
wiring file (:mod:`host.sense.wire`), exactly as a real robot is wired to a board:

- at each step k (wall time t0 + k dt) the valve (or H-bridge) on-times the board's timers gave
  during the step just elapsed are the board's running totals less those of the step before
  (so no board tick is lost or counted twice whatever the two clocks do; an on-time above the
  step's length waits for the next step), and the simulator integrates that step with them;
- the board's sensors (ADC counts per chamber, encoder counts per motor) at the new state are
  written for the board's HAL to read at its next tick;
- every ``1 / mocap.rate_hz`` the mocap sample (the robot's outputs) is written with its
  capture time (the step's wall time on CLOCK_MONOTONIC) and its number.

A step that starts more than one step after its wall time is late (counted; late steps run
back to back so that simulated time keeps up with the wall). The host never talks to this
process: it sees the board on its link and the mocap through ``--sensor wire:PATH``.
"""

from __future__ import annotations

import signal
import time

from host.errors import SoftLoopError

__all__ = ["RobotSim"]

#: longest on-time (s) carried into later steps (a board that stalled and caught up)
MAX_CARRY_S = 0.05


class RobotSim:
    """The simulator of ``robot`` as a robot on the wall clock, wired through ``wire_path``."""

    def __init__(self, robot, wire_path, seed: int = 0):
        from host.hil_sim.robot_config import load_robot
        from host.loop.plant import make_simulator
        from host.sense.wire import CHANNELS, MOCAP_MAX, WireFile

        self.cfg = load_robot(robot)
        self.sim = make_simulator(self.cfg, seed=seed)
        self.n = self.sim.n_chambers
        if self.n > CHANNELS:
            raise SoftLoopError(f"{self.cfg.robot.name} has {self.n} channels; the wiring file has {CHANNELS}")
        if len(self.cfg.robot.outputs) > MOCAP_MAX:
            raise SoftLoopError(f"{self.cfg.robot.name} has {len(self.cfg.robot.outputs)} mocap outputs; the "
                                f"wiring file holds {MOCAP_MAX}")
        self.motor = getattr(self.sim, "actuator", "pneumatic") == "motor"
        self.dt = float(self.sim.dt)
        self.mocap_every = max(1, int(round(1.0 / (self.cfg.mocap.rate_hz * self.dt))))
        self.wire = WireFile(wire_path)
        self.steps = 0
        self.late_steps = 0
        self.max_late_s = 0.0
        self.mocap_samples = 0
        self.board_ticks = 0
        self._stop = False

    def stop(self, *_):
        self._stop = True

    def _sensors(self) -> None:
        if self.motor:  # no pressure sensor wired: the ADC inputs stay at the HAL's idle counts (0 Pa)
            self.wire.write_sensors((), self.sim.encoder_counts())
        else:
            self.wire.write_sensors(self.sim.sensor_counts())

    def run(self, duration_s: float | None = None, handle_signals: bool = True) -> dict:
        """Step until SIGTERM / SIGINT (or ``duration_s`` wall seconds); returns the summary."""
        if handle_signals:
            signal.signal(signal.SIGTERM, self.stop)
            signal.signal(signal.SIGINT, self.stop)
        sim, wire, n, dt = self.sim, self.wire, self.n, self.dt
        step, mocap, write_mocap = sim.step, sim.mocap, wire.write_mocap
        dt_us = dt * 1e6
        max_carry = MAX_CARRY_S * 1e6
        self._sensors()
        prev = None
        carry_a = [0.0] * n
        carry_b = [0.0] * n
        zeros = [0.0] * n
        t0 = time.monotonic()
        write_mocap(mocap(), int(t0 * 1e9))
        self.mocap_samples += 1
        k = 0
        end = None if duration_s is None else int(round(duration_s / dt))
        while not self._stop and (end is None or k < end):
            k += 1
            t_k = t0 + k * dt
            wait = t_k - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            elif -wait > dt:
                self.late_steps += 1
                self.max_late_s = max(self.max_late_s, -wait)
            out = wire.read_outputs()
            a_s, b_s = zeros, zeros
            if out is not None:
                tick, _, ta, tb = out
                if prev is None:
                    prev = (ta, tb)  # the board's totals when the robot first saw it
                pa, pb = prev
                a_s, b_s = [0.0] * n, [0.0] * n
                for c in range(n):
                    a = carry_a[c] + (ta[c] - pa[c])
                    b = carry_b[c] + (tb[c] - pb[c])
                    ua, ub = min(a, dt_us), min(b, dt_us)
                    carry_a[c] = min(a - ua, max_carry)
                    carry_b[c] = min(b - ub, max_carry)
                    a_s[c], b_s[c] = ua * 1e-6, ub * 1e-6
                prev = (ta, tb)
                self.board_ticks = tick
            step(a_s, b_s)
            self._sensors()
            if k % self.mocap_every == 0:
                write_mocap(mocap(), int(t_k * 1e9))  # captured at the step's wall time
                self.mocap_samples += 1
            self.steps = k
        return self.summary()

    def summary(self) -> dict:
        return {"robot": self.cfg.robot.name, "steps": self.steps, "simulated_s": self.steps * self.dt,
                "late_steps": self.late_steps, "max_late_s": self.max_late_s,
                "mocap_samples": self.mocap_samples, "board_ticks": self.board_ticks}

    def close(self) -> None:
        sim, self.sim = self.sim, None
        if sim is not None:
            sim.close()
        self.wire.close()
