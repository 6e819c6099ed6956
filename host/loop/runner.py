"""HIL runs: the firmware (fw_emu or a board) closes its loop against the simulated robot.

In lockstep the simulator owns the clock. For each 1 kHz tick k:

1. the host's own traffic for this instant (heartbeat, set-points, measurements, commands)
2. HIL_SENSOR frames with the simulated ADC counts for tick k
3. the firmware runs tick k and answers HIL_ACTUATOR (microseconds each valve is open)
4. the simulator steps pneumatics and physics by one tick with those valve timings

No wall-clock time enters the loop, so a run is reproducible for a given seed.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import can

from host.errors import FirmwareRebooted, LinkError, SoftLoopError
from host.fileio import atomic_file, save_figure
from host.protocol.bus import open_bus, parse_link
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

from host.hil_sim.errors import SimulationUnstableError

SETPOINT_PERIOD_TICKS = 10   # the host refreshes set-points at 100 Hz
HEARTBEAT_PERIOD_TICKS = 100  # host heartbeat at 10 Hz


@dataclass
class RunConfig:
    """One HIL pressure run.

    events : list of (t_s, action)
        scheduled actions: ``"heartbeat_off"``, ``"heartbeat_on"``, ``"mode:idle|vent|pressure|clear"``,
        ``"corrupt"`` (a corrupted frame on the link: a MODE_CMD VENT whose CRC, or slcan hex, is broken)
    """

    robot: str = "planar_arm"
    link: str = "slcan"
    duration_s: float = 10.0
    program: Callable[[float], list] | None = None
    program_label: str = "steps+sine"
    seed: int = 0
    events: list = field(default_factory=list)
    progress: bool = False
    settle_band: float = 0.02
    sample_hz: float | None = None  # also record (t, set-points, mocap, joint state) at this rate
    images: bool = False  # with sample_hz: also render a camera frame at every sample (robots with a camera)
    sim_factory: Callable | None = None  # (cfg, seed) -> simulator; default: the robot's own
    fw_binary: str | None = None  # fw_emu to start (default: build/host/fw_emu; a model image for predictive runs)
    driver: object | None = None  # host.loop.predictive.PredictiveDriver: the PREDICTIVE-mode schedule


@dataclass
class RunResult:
    metrics: dict
    log: dict  # column name -> list
    telemetry: object
    samples: list = field(default_factory=list)  # (t, set-points, mocap (x, z), q, qdot) at sample_hz
    # with RunConfig.images: one camera frame per sample; inputs: the robot's inputs per sample
    images: list = field(default_factory=list)
    inputs: list = field(default_factory=list)
    state_names: list = field(default_factory=list)

    def column(self, name):
        return self.log[name]


def firmware_params(cfg) -> dict:
    """Firmware parameters for this robot, from its TOML (sent with PARAM_SET before a run)."""
    if getattr(cfg.robot, "actuator", "pneumatic") == "motor":
        return motor_firmware_params(cfg)
    b, s = cfg.board, cfg.sensor
    full = (1 << s.adc_bits) - 1
    params = {
        "N_CHAMBERS": len(cfg.chambers),
        "PWM_PERIOD_S": b.pwm_period_s,
        "PWM_MIN_PULSE_S": b.min_pulse_s,
        "PWM_DEAD_BAND": b.dead_band,
        "PID_KP": b.pid.kp,
        "PID_KI": b.pid.ki,
        "PID_KD": b.pid.kd,
        "PID_D_TAU_S": b.pid.d_filter_tau_s,
        "HEARTBEAT_TIMEOUT_MS": b.heartbeat_timeout_ms,
        "SENSOR_P_MAX_PA": s.p_max_pa,
        "SENSOR_ADC_BITS": s.adc_bits,
        "SENSOR_V_MIN_FRAC": s.v_min_frac,
        "SENSOR_V_MAX_FRAC": s.v_max_frac,
        "ADC_MIN_COUNTS": math.floor(0.05 * full),
        "ADC_MAX_COUNTS": math.ceil(0.95 * full),
    }
    for i, ch in enumerate(cfg.chambers):
        # the set-point limit first: the firmware refuses a cap below the current limit
        params[f"SETPOINT_MAX_PA_{i}"] = ch.setpoint_max_pa
        params[f"CAP_PA_{i}"] = ch.cap_pa
    return params


def motor_firmware_params(cfg) -> dict:
    """A motor robot's parameters: actuator kind MOTOR, encoder scale, travel limits, the
    motor position PID ([board.pid], duty per m) and the H-bridge PWM."""
    b, m = cfg.board, cfg.motor
    params = {   # in an order the firmware accepts from its defaults (each set stays consistent)
        "N_CHAMBERS": len(cfg.rods),
        "ACTUATOR_KIND": 1,
        "PWM_MIN_PULSE_S": b.min_pulse_s,
        "PWM_PERIOD_S": b.pwm_period_s,
        "PWM_DEAD_BAND": b.dead_band,
        "MOTOR_KP": b.pid.kp,
        "MOTOR_KI": b.pid.ki,
        "MOTOR_KD": b.pid.kd,
        "MOTOR_D_TAU_S": b.pid.d_filter_tau_s,
        "HEARTBEAT_TIMEOUT_MS": b.heartbeat_timeout_ms,
        "ENCODER_M_PER_COUNT": m.m_per_count,
    }
    for i in range(len(cfg.rods)):
        params[f"POSITION_MAX_M_{i}"] = m.setpoint_max_m
        params[f"TRAVEL_MAX_M_{i}"] = m.travel_m
    return params


def upload_params(fw: FirmwareLink, params: dict) -> None:
    """PARAM_SET every parameter. The firmware refuses a value that would make the whole set
    inconsistent (a cap below the current set-point limit, say), so a refused one is retried
    after the others; what is still refused then is an error."""
    pending = dict(params)
    for _ in range(3):
        refused = {}
        for name, value in pending.items():
            try:
                fw.set_param(name, value)
            except LinkError as exc:
                if "OUT_OF_RANGE" not in str(exc):
                    raise
                refused[name] = (value, exc)
        if not refused:
            return
        if len(refused) == len(pending):
            break
        pending = {k: v for k, (v, _) in refused.items()}
    name, (value, exc) = next(iter(refused.items()))
    raise exc


def make_sim(cfg, seed: int = 0, camera: bool = False):
    """The simulator of a robot config: the planar arm's or a chain robot's."""
    from host.hil_sim.chain_config import ChainRobotConfig

    with quiet_c_output():
        if isinstance(cfg, ChainRobotConfig):
            from host.hil_sim.chain import ChainSim

            return ChainSim(cfg, seed=seed, camera=camera)
        from host.hil_sim.planar_arm import PlanarArmSim

        return PlanarArmSim(cfg, seed=seed)


def _corrupt_frame(bus, codec: Codec, transport: str) -> None:
    """Put one corrupted MODE_CMD VENT frame on the link (it must be counted and ignored)."""
    msg = codec.encode("MODE_CMD", MODE=1)
    if transport in ("serial", "serial-socket"):
        from host.protocol.framing import cobs_encode, crc16_ccitt_false

        raw = bytes([1, 0xEE, msg.arbitration_id >> 8, msg.arbitration_id & 0xFF, len(msg.data)]) + bytes(msg.data)
        crc = crc16_ccitt_false(raw) ^ 0x5A5A  # wrong CRC
        bus.send_raw(cobs_encode(raw + bytes([crc >> 8, crc & 0xFF])) + b"\x00")
    elif transport == "slcan":
        # a frame line with a non-hex data byte: malformed, counted by the firmware
        bus.serialPortOrig.write(b"t0201Z1\r")
        bus.serialPortOrig.flush()
    else:
        raise SoftLoopError(f"cannot inject a corrupted frame on a {transport} link")


@contextlib.contextmanager
def quiet_c_output():
    """Keep pybullet's build banner (written by C code on connect) off the terminal."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        try:  # C stdio may still hold it in a buffer: flush into /dev/null before restoring
            import ctypes

            ctypes.CDLL(None).fflush(None)
        except OSError:
            pass
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def run_hil(rc: RunConfig, log_every: int = 1) -> RunResult:
    """Run one lockstep HIL pressure run and return its metrics and log."""
    with quiet_c_output():  # pybullet's banner: queued at import, written at connect
        import host.hil_sim.planar_arm  # noqa: F401
    from host.hil_sim.robot_config import load_robot

    cfg = load_robot(rc.robot)
    if rc.images and getattr(cfg, "camera", None) is None:
        raise SoftLoopError(f"{cfg.robot.name} has no camera: it cannot record images")
    spec = parse_link(rc.link)
    emu = None
    bus = None
    sim = None
    codec = Codec()
    try:
        if spec.emulated:
            emu = Emulator(spec.transport, iface=spec.target, lockstep=True, binary=rc.fw_binary)
            target = emu.path if spec.transport != "socketcan" else spec.target
        else:
            target = spec.target
        bus = open_bus(spec.transport, target)
        fw = FirmwareLink(bus, codec)
        if rc.driver is not None:
            rc.driver.check_firmware(fw)
        upload_params(fw, firmware_params(cfg))
        if rc.sim_factory is not None:
            sim = rc.sim_factory(cfg, rc.seed)
        else:
            sim = make_sim(cfg, seed=rc.seed, camera=rc.images)
        return _loop(rc, cfg, sim, fw, bus, codec, spec.transport, log_every)
    except FirmwareRebooted:
        # the board is back on its default parameters: no set-point reaches it any more
        # (FirmwareLink refuses them); only a vent is sent, best effort, then the run stops
        try:
            fw.set_mode("vent")
        except (LinkError, OSError, can.CanError):
            pass
        raise
    finally:
        if bus is not None:
            bus.shutdown()
        if sim is not None:
            sim.close()
        if emu is not None:
            emu.stop()


def _loop(rc: RunConfig, cfg, sim, fw: FirmwareLink, bus, codec, transport, log_every: int) -> RunResult:
    n = sim.n_chambers
    dt = sim.dt
    n_ticks = int(round(rc.duration_s / dt))
    chain = hasattr(sim, "state_names")
    motor = getattr(sim, "actuator", "pneumatic") == "motor"
    program = rc.program
    if program is None:
        if chain:
            from host.hil_sim.actuation import DefaultProgram

            program = DefaultProgram(cfg)
        else:
            from host.loop.program import StepSine

            program = StepSine(n)
    mocap_every = max(1, int(round(1.0 / (cfg.mocap.rate_hz * dt))))
    events = sorted(((int(round(t / dt)), a) for t, a in rc.events), key=lambda e: e[0])
    ev_i = 0
    heartbeat_on = True
    if motor:
        caps = [cfg.motor.travel_m] * n
    else:
        caps = [ch.cap_pa for ch in cfg.chambers]
    v = "x" if motor else "p"           # channel value: rod position (m) or pressure (Pa)
    tip_axes = ("x", "y", "z") if chain else ("x", "z")
    n_out = len(cfg.robot.outputs)
    mocap_cols = [f"mocap_{nm}" for nm in cfg.robot.outputs] if n_out <= 3 else []

    cols = ["t", *[f"sp_{c}" for c in range(n)], *[f"{v}_{c}" for c in range(n)],
            *[f"fw_{v}_{c}" for c in range(n)], *[f"duty_{c}" for c in range(n)],
            *[f"tip_{a}" for a in tip_axes], *(mocap_cols if chain else ["mocap_x", "mocap_z"]), "state"]
    rows: list = []
    rows_append = rows.append
    samples: list = []
    images: list = []
    inputs: list = []
    next_sample = math.inf   # samples at the tick nearest to each multiple of 1 / sample_hz
    if rc.sample_hz:
        if not 0 < rc.sample_hz <= 1.0 / dt:
            raise SoftLoopError(f"sample rate {rc.sample_hz} Hz must be in (0, {1 / dt:.0f}] Hz (the tick)")

        sample_period = 1.0 / rc.sample_hz
        n_sample = 1
        next_sample = sample_period - 0.5 * dt
    nan = float("nan")
    fw_vals = ((nan,) * n, (0.0,) * n, -1)
    cap_exceeded = 0
    bar = None
    if rc.progress:
        from tqdm import tqdm

        bar = tqdm(total=round(rc.duration_s, 3), unit="sim s", file=sys.stderr, leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")

    fw.heartbeat()
    fw.set_mode("pressure")  # confirmed by fw.keep_mode() after each heartbeat (lost on a noisy link)
    sp = program(0.0)
    send_sp = fw.set_positions if motor else fw.set_setpoints
    send_sp(sp)
    mocap = sim.mocap()
    tip = sim.tip_position()
    wall0 = time.perf_counter()
    state_code = {"BOOT": 0, "IDLE": 1, "PRESSURE": 2, "VENT": 3, "FAULT": 4, "PREDICTIVE": 5}
    tm = fw.tm
    sensor_counts = sim.sensor_counts
    sim_step = sim.step
    lockstep_tick = fw.lockstep_tick
    encoders = sim.encoder_counts if motor else None
    pressures = sim.pressures_pa
    inv_us = 1e-6
    driver = rc.driver
    send_y = n_out <= 48

    def tick(k):
        if encoders is not None:
            return lockstep_tick(k, sensor_counts(), encoders=encoders())
        return lockstep_tick(k, sensor_counts())

    unstable = None
    try:
        for k in range(1, n_ticks + 1):
            t = k * dt
            fw.now_s = t
            if driver is not None:
                driver.before_tick(k, fw)
            while ev_i < len(events) and events[ev_i][0] <= k:
                action = events[ev_i][1]
                ev_i += 1
                if action == "heartbeat_off":
                    heartbeat_on = False
                elif action == "heartbeat_on":
                    heartbeat_on = True
                elif action.startswith("mode:"):
                    fw.set_mode(action[5:])
                elif action == "corrupt":
                    _corrupt_frame(bus, codec, transport)
                else:
                    raise SoftLoopError(f"unknown run event {action!r}")
            if heartbeat_on and k % HEARTBEAT_PERIOD_TICKS == 0:
                fw.heartbeat()
                fw.keep_mode()
            if k % SETPOINT_PERIOD_TICKS == 0:
                if driver is not None and driver.active:
                    sp = driver.setpoints(fw, n)  # the firmware's own (PREDICT_INPUT), for the log
                else:
                    sp = program(t)
                    send_sp(sp)
            if k % mocap_every == 0:
                mocap = sim.mocap()
                tip = sim.tip_position()
                if send_y:
                    fw.send_measurement(mocap)
            inlet_us, exhaust_us = tick(k)
            sim_step([u * inv_us for u in inlet_us], [u * inv_us for u in exhaust_us])
            p = pressures()
            for c in range(n):
                if abs(p[c]) > caps[c]:
                    cap_exceeded += 1
                    break
            if k % 10 == 0:  # firmware telemetry and state arrive at 100 Hz / 10 Hz
                fw_v = tm.position_m if motor else tm.pressure_pa
                fw_vals = (tuple(fw_v.get(c, nan) for c in range(n)),
                           tuple((tm.motor_duty_pct if motor else tm.duty_pct).get(c, 0.0) for c in range(n)),
                           state_code.get(tm.state, -1))
            if k % log_every == 0:
                rows_append((t, sp, p, fw_vals, tip, mocap))
            if t >= next_sample:
                n_sample += 1
                next_sample = n_sample * sample_period - 0.5 * dt
                if chain:
                    samples.append((t, list(sp), sim.mocap(), sim.state(), []))
                    if rc.images:
                        images.append(sim.render())
                else:
                    q, qd = sim.joint_state()
                    samples.append((t, list(sp), sim.mocap(), list(q), list(qd)))
                inputs.append(list(getattr(program, "last_inputs", sp)))
            if bar is not None and k % 100 == 0:
                bar.update(0.1)
    except SimulationUnstableError as exc:  # stop, keep the log so far
        unstable = exc
    wall = time.perf_counter() - wall0
    # The firmware reports its link counters once a second: keep ticking (not logged, not timed)
    # until the next LINK_STATUS, so frames dropped in the run's last second are counted too.
    seen = tm.link_status_count
    k = n_ticks
    while unstable is None and tm.link_status_count == seen and k < n_ticks + 1100:
        k += 1
        if heartbeat_on and k % HEARTBEAT_PERIOD_TICKS == 0:
            fw.heartbeat()
        if driver is not None and k % mocap_every == 0:
            fw.send_measurement(sim.mocap())  # a predictive firmware keeps its measurements
            driver.before_tick(k, fw)
        inlet_us, exhaust_us = tick(k)
        sim_step([u * inv_us for u in inlet_us], [u * inv_us for u in exhaust_us])
    log = {c: [] for c in cols}
    n_tip = len(tip_axes)
    mcols = mocap_cols if chain else ["mocap_x", "mocap_z"]
    for t, sp_k, p_k, (fw_p, duty, state), tip_k, mocap_k in rows:
        log["t"].append(t)
        for c in range(n):
            log[f"sp_{c}"].append(sp_k[c])
            log[f"{v}_{c}"].append(p_k[c])
            log[f"fw_{v}_{c}"].append(fw_p[c])
            log[f"duty_{c}"].append(duty[c])
        for a in range(n_tip):
            log[f"tip_{tip_axes[a]}"].append(tip_k[a])
        for a, nm in enumerate(mcols):
            log[nm].append(mocap_k[a])
        log["state"].append(state)
    fw.drain(0.05)
    if bar is not None:
        bar.close()
    host_rejected = sum(getattr(bus, "rejected", {}).values()) if hasattr(bus, "rejected") else 0
    if motor:
        metrics = compute_metrics(log, n, dt * log_every, rc.settle_band, value="x", scale=1e-3, unit="mm")
    else:
        metrics = compute_metrics(log, n, dt * log_every, rc.settle_band)
    metrics.update({
        "robot": rc.robot,
        "actuator": "motor" if motor else "pneumatic",
        "link": rc.link,
        "duration_s": rc.duration_s,
        "program": rc.program_label,
        "seed": rc.seed,
        ("travel_exceeded_samples" if motor else "cap_exceeded_samples"): cap_exceeded,
        "frames_dropped": tm.rx_dropped + host_rejected,
        "fw_rx_dropped": tm.rx_dropped,
        "fw_rx_ok": tm.rx_ok,
        "host_rx_rejected": host_rejected,
        "lockstep_retransmits": fw.retransmits,
        "param_retries": fw.param_retries,
        "mode_resends": fw.mode_resends,
        "fw_resync": tm.resync,
        "host_resync": getattr(bus, "resync", 0),
        "bad_frames": tm.bad_frames,
        "adc_saturated": codec.adc_saturated,
        "measurements_skipped": fw.measurements_skipped,
        "real_time_factor": rc.duration_s / wall if wall > 0 else float("inf"),
        "wall_s": wall,
        "final_state": tm.state,
        "faults": tm.faults,
        "fw_heartbeats": tm.heartbeats,
        "fw_heartbeat_gaps": tm.heartbeat_gaps,
    })
    if chain and hasattr(sim, "base_position") and not cfg.base.fixed:
        metrics["base_displacement_m"] = [b - a for a, b in zip(cfg.base.position_m, sim.base_position())]
    result = RunResult(metrics=metrics, log=log, telemetry=tm, samples=samples, images=images, inputs=inputs,
                       state_names=sim.state_names() if chain else [])
    if unstable is not None:
        metrics["aborted"] = str(unstable)
        metrics["duration_s"] = log["t"][-1] if log["t"] else 0.0
        unstable.result = result
        raise unstable
    return result


def _moving_mean(x: list, w: int) -> list:
    out, acc = [], 0.0
    for i, v in enumerate(x):
        acc += v
        if i >= w:
            acc -= x[i - w]
        out.append(acc / min(i + 1, w))
    return out


def compute_metrics(log: dict, n: int, dt: float, band: float = 0.02, value: str = "p",
                    scale: float = 1e3, unit: str = "kpa") -> dict:
    """Pressure metrics of a run.

    settle_time_s: chamber 0's first set-point step; the time from the step until the pressure,
    averaged over one 10 ms PWM period, stays within ``band`` of the step size around the new
    set-point for the rest of that set-point. pressure_rmse_kpa: per chamber, RMS of
    (pressure - set-point) from the end of that settling to the end of the run.
    """
    t = log["t"]
    sp0 = log["sp_0"]
    i_step = next((i for i in range(1, len(sp0)) if sp0[i] != sp0[i - 1]), None)
    settle = None
    step = None
    i_from = 0
    if i_step is not None:
        step = {"t_s": t[i_step], f"from_{unit}": sp0[i_step - 1] / scale, f"to_{unit}": sp0[i_step] / scale}
        i_end = next((i for i in range(i_step + 1, len(sp0)) if sp0[i] != sp0[i_step]), len(sp0))
        p_avg = _moving_mean(log[f"{value}_0"], max(1, int(round(0.01 / dt))))
        tol = band * abs(sp0[i_step] - sp0[i_step - 1])
        last_out = None
        for i in range(i_step, i_end):
            if abs(p_avg[i] - sp0[i_step]) > tol:
                last_out = i
        if last_out is None:
            settle = 0.0
            i_from = i_step
        elif last_out < i_end - 1:
            settle = t[last_out + 1] - t[i_step]
            i_from = last_out + 1
        else:
            i_from = i_end  # never settled within the step
    rmse = []
    for c in range(n):
        p, s = log[f"{value}_{c}"], log[f"sp_{c}"]
        err = [(p[i] - s[i]) ** 2 for i in range(i_from, len(p))]
        rmse.append(math.sqrt(sum(err) / len(err)) / scale if err else None)
    if value == "p":
        return {"settle_time_s": settle, "settle_step": step, "settle_band": band,
                "pressure_rmse_kpa": rmse,
                "max_pressure_kpa": [max(log[f"p_{c}"]) / 1e3 for c in range(n)] if t else []}
    return {"settle_time_s": settle, "settle_step": step, "settle_band": band,
            f"position_rmse_{unit}": rmse,
            f"max_abs_position_{unit}": [max(abs(x) for x in log[f"{value}_{c}"]) / scale for c in range(n)] if t else []}


def write_log_csv(log: dict, path: Path) -> None:
    """Write the log atomically (a temporary file renamed into place)."""
    cols = list(log)
    with atomic_file(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in zip(*(log[c] for c in cols)):
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])


def write_json(obj, path: Path) -> None:
    with atomic_file(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def plot_run(log: dict, n: int, path: Path, title: str) -> None:
    """PNG: set-point vs pressure (or rod position) per channel, valve / H-bridge duty, tip path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = log["t"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), constrained_layout=True)
    motor = "x_0" in log
    v, scale, what = ("x", 1e-3, "motor") if motor else ("p", 1e3, "chamber")
    ax = axes[0]
    for c in range(n):
        line, = ax.plot(t, [x / scale for x in log[f"{v}_{c}"]], label=f"{what} {c}")
        ax.plot(t, [x / scale for x in log[f"sp_{c}"]], "--", color=line.get_color(), lw=0.8)
    ax.set_ylabel("rod position (mm); dashed: set-point" if motor else "kPa (gauge); dashed: set-point")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    ax = axes[1]
    for c in range(n):
        ax.plot(t, log[f"duty_{c}"], label=f"{what} {c}")
    ax.set_ylabel("H-bridge duty % (+fwd / -rev)" if motor else "valve duty % (+inlet / -exhaust)")
    ax.set_xlabel("simulated time (s)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    ax.plot([x * 1e3 for x in log["tip_x"]], [z * 1e3 for z in log["tip_z"]], lw=1)
    ax.set_xlabel("tip x (mm)")
    ax.set_ylabel("tip z (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("tip path (motion capture frame)")
    save_figure(fig, path, dpi=110)
