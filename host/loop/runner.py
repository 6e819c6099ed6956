"""HIL runs: the firmware (fw_emu or a board) closes its loop against the simulated robot.

:func:`run_hil` is a program over a :class:`~host.loop.session.Session`: set-points from a
function of time (or the firmware's own, with a predictive driver), scheduled events
(:mod:`host.loop.events`), a log row every tick and samples at a chosen rate. The session owns
the per-tick traffic and the clock; in lockstep (the default) the simulator owns the clock. For
each 1 kHz tick k:

1. the host's own traffic for this instant (heartbeat, set-points, measurements, commands)
2. HIL_SENSOR frames with the simulated ADC counts for tick k
3. the firmware runs tick k and answers HIL_ACTUATOR (microseconds each valve is open)
4. the simulator steps pneumatics and physics by one tick with those valve timings

No wall-clock time enters the loop, so a run is reproducible for a given seed.

A real robot (``RunConfig.sensor``; ``softloop run --link serial:PATH --sensor SPEC``): no
simulator. The board ticks on its own clock and reads its own sensors, the host runs a
:class:`~host.loop.clock.WallClock` session on a :class:`~host.loop.plant.RobotPlant` whose
measurements come from the sensor (``host.sense.source.open_sensor``: motion capture, a camera,
or ``wire:PATH``, the simulated robot of ``softloop robot-sim``). The log's channel values are
then the board's own readings (its telemetry), the tip is the measured one (there is no true
tip: scoring is on the measurement), and the metrics add the live runtime's counts: late host
ticks, late or missing telemetry per kind, and the jitter and latency of the measurement stream.
"""

from __future__ import annotations

import contextlib
import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from host.errors import FirmwareRebooted, SoftLoopError
from host.fileio import atomic_file, save_figure
from host.jsonout import dumps
from host.hil_sim.robot_config import ChainRobotConfig
from host.hil_sim.errors import SimulationUnstableError
from host.loop.events import EventSchedule
from host.protocol.enums import State
from host.loop.plant import SimPlant, quiet_c_output
from host.loop.session import SETPOINT_PERIOD_TICKS, Session

#: FW_HEARTBEAT.STATE by name, the log's ``state`` column (the DBC's value table)
STATE_CODES = {m.name: int(m) for m in State}


@dataclass
class RunConfig:
    """One HIL pressure run.

    events : list of (t_s, action)
        scheduled actions: ``"heartbeat_off"``, ``"heartbeat_on"``, ``"mode:idle|vent|pressure|clear"``,
        ``"corrupt"`` (a corrupted frame on the link: a MODE_CMD VENT whose CRC, or slcan hex, is broken),
        or the :mod:`host.loop.events` classes themselves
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
    can_log: str | None = None  # a CAN trace of every frame both ways (.asc / .blf / .log), simulated time stamps
    clock: object | None = None  # host.loop.clock.LockstepClock (default) or WallClock
    sensor: str | None = None  # a real robot: the measurement source's spec (no simulator; a WallClock)
    baud: int | None = None  # a real robot on serial:PATH: the line rate
    probe_timeout_s: float = 2.0  # a real robot: wait this long for the board's first valid frame
    target: str | None = None  # None / "fw_emu", or a board's HIL image in its emulator (host.target.pil.PIL_TARGETS)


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


def run_hil(rc: RunConfig, log_every: int = 1) -> RunResult:
    """Run one HIL pressure run (a program over a :class:`~host.loop.session.Session`) and
    return its metrics and log."""
    with quiet_c_output():  # pybullet's banner: queued at import, written at connect
        import host.hil_sim.chain  # noqa: F401
    from host.hil_sim.robot_config import load_robot

    cfg = load_robot(rc.robot)
    if rc.images and getattr(cfg, "camera", None) is None:
        raise SoftLoopError(f"{cfg.robot.name} has no camera: it cannot record images")
    schedule = EventSchedule(rc.events, cfg.sim.dt_s)  # a bad event is refused before the run
    live = rc.sensor is not None
    clock = rc.clock
    if live:
        if rc.images or rc.sim_factory is not None:
            raise SoftLoopError("a real robot (--sensor) has no simulator: no camera images or simulator to record")
        from host.loop.clock import WallClock
        from host.loop.plant import RobotPlant

        check_link(rc.link)
        clock = clock if clock is not None else WallClock()
        plant = RobotPlant(cfg, open_sensor(rc.sensor, cfg))  # before the board is touched
    elif rc.sim_factory is not None:
        def plant(c):
            return SimPlant(c, seed=rc.seed, sim=rc.sim_factory(c, rc.seed))
    else:
        def plant(c):
            return SimPlant(c, seed=rc.seed, camera=rc.images)
    program = rc.program
    if program is None:
        if isinstance(cfg, ChainRobotConfig):
            from host.hil_sim.actuation import DefaultProgram

            program = DefaultProgram(cfg)
        else:
            from host.loop.program import StepSine

            program = StepSine(len(cfg.chambers))
    driver = rc.driver
    s = None
    try:
        check = driver.check_firmware if driver is not None else None
        if live:
            check = board_check(rc.link, rc.baud, rc.probe_timeout_s, check)
        s = Session(rc.robot, rc.link, seed=rc.seed, camera=rc.images, fw_binary=rc.fw_binary, plant=plant,
                    clock=clock, can_log=rc.can_log, spin_s=None, setpoints=program(0.0),
                    check_firmware=check, baud=rc.baud, target=rc.target)
        if s.watch is not None and driver is not None:
            s.watch.expect("SOLVER_STATUS", driver.dt_model)  # one per model step while PREDICTIVE
        if live and driver is not None:
            first_measurement_follows_mode(s, driver)
        return _program(rc, cfg, s, program, schedule, log_every)
    except FirmwareRebooted:
        # the board is back on its default parameters: no set-point reaches it any more
        # (FirmwareLink refuses them); only a vent is sent, best effort, then the run stops
        if s is not None:
            s.vent_after_reboot()
        raise
    finally:
        if s is not None:
            if live:
                s.vent()  # a real robot is left venting, not holding the run's last set-points
            s.close()
        elif live and isinstance(plant, RobotPlant):
            plant.close()  # the session never took it


def _program(rc: RunConfig, cfg, s: Session, program, schedule: EventSchedule, log_every: int) -> RunResult:
    """The run: set-points from ``program`` (or a predictive driver), ``schedule``'s events, a
    log row every ``log_every`` ticks, samples at ``rc.sample_hz``; then the metrics."""
    sim = s.sim  # None: a real robot (its measured tip and its board's readings instead)
    fw = s.fw
    n = s.n
    dt = s.dt
    n_ticks = int(round(rc.duration_s / dt))
    motor = s.motor
    nan = float("nan")
    n_out = len(cfg.robot.outputs)
    if sim is not None:
        tip = sim.tip_position()
        chain = len(tip) == 3  # a chain robot's tip (x, y, z); the planar arm's stays (x, z)
        tip_now = sim.tip_position
        pressures = sim.pressures_pa
    else:
        chain = isinstance(cfg, ChainRobotConfig)
        n_tip_m = 3 if chain else 2

        def tip_now():  # the measured tip: the mocap sample's values when they are the tip's
            y = s._mocap
            return tuple(y) if y is not None and len(y) == n_tip_m else (nan,) * n_tip_m

        tip = tip_now()
        fw_chan = fw.tm.position_m if motor else fw.tm.pressure_pa

        def pressures():  # the board's own readings (its telemetry, 100 Hz)
            return [fw_chan.get(c, nan) for c in range(n)]
    mocap_every = s.mocap_every
    if motor:
        caps = [cfg.motor.travel_m] * n
    else:
        caps = [ch.cap_pa for ch in cfg.chambers]
    v = "x" if motor else "p"           # channel value: rod position (m) or pressure (Pa)
    tip_axes = ("x", "y", "z") if chain else ("x", "z")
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
    sample_period = n_sample = None
    if rc.sample_hz:
        if not 0 < rc.sample_hz <= 1.0 / dt:
            raise SoftLoopError(f"sample rate {rc.sample_hz} Hz must be in (0, {1 / dt:.0f}] Hz (the tick)")

        sample_period = 1.0 / rc.sample_hz
        n_sample = 1
        next_sample = sample_period - 0.5 * dt
    fw_vals = ((nan,) * n, (0.0,) * n, -1)
    cap_exceeded = 0
    bar = None
    if rc.progress:
        from tqdm import tqdm

        bar = tqdm(total=round(rc.duration_s, 3), unit="sim s", file=sys.stderr, leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")

    sp = s.setpoints
    tm = fw.tm
    driver = rc.driver
    state_code = STATE_CODES

    def before(k, t):
        nonlocal sp, tip
        if driver is not None:
            driver.before_tick(k, fw)
        if k >= schedule.next_tick:
            schedule.run_due(k, s)
        if k % SETPOINT_PERIOD_TICKS == 0:
            if driver is not None and driver.active:
                s.send_setpoints = False
                sp = driver.setpoints(fw, n)  # the firmware's own (PREDICT_INPUT), for the log
            else:
                s.send_setpoints = True
                sp = s.setpoints = program(t)
        if k % mocap_every == 0:
            tip = tip_now()

    def after(k, t):
        nonlocal cap_exceeded, fw_vals, next_sample, n_sample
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
            rows_append((t, sp, p, fw_vals, tip, s._mocap))
        if t >= next_sample:
            n_sample += 1
            next_sample = n_sample * sample_period - 0.5 * dt
            if sim is None:
                samples.append((t, list(sp), list(s._mocap or ()), [], []))
            elif chain:
                samples.append((t, list(sp), sim.mocap(), sim.state(), []))
                if rc.images:
                    images.append(sim.render())
            else:
                q, qd = sim.joint_state()
                samples.append((t, list(sp), sim.mocap(), list(q), list(qd)))
            inputs.append(list(getattr(program, "last_inputs", sp)))
        if bar is not None and k % 100 == 0:
            bar.update(0.1)

    unstable = None
    wall0 = time.perf_counter()
    try:
        s.run(n_ticks, before, after)
    except SimulationUnstableError as exc:  # stop, keep the log so far
        unstable = exc
    wall = time.perf_counter() - wall0
    if unstable is None:
        # The firmware reports its link counters once a second: keep ticking (not logged, not timed)
        # until the next LINK_STATUS, so frames dropped in the run's last second are counted too.
        # A predictive firmware keeps its measurements and its reference.
        def tail(k, t):
            if k % mocap_every == 0:
                driver.before_tick(k, fw)

        s.finish(before=tail if driver is not None else None, measurements=driver is not None)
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
    bus = s.bus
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
        "adc_saturated": s.codec.adc_saturated,
        "measurements_skipped": fw.measurements_skipped,
        "real_time_factor": rc.duration_s / wall if wall > 0 else float("inf"),
        "wall_s": wall,
        "final_state": tm.state,
        "faults": tm.faults,
        "fw_heartbeats": tm.heartbeats,
        "fw_heartbeat_gaps": tm.heartbeat_gaps,
    })
    if sim is None:
        metrics.update(live_metrics(s))
    if chain and sim is not None and hasattr(sim, "base_position") and not cfg.base.fixed:
        metrics["base_displacement_m"] = [b - a for a, b in zip(cfg.base.position_m, sim.base_position())]
    result = RunResult(metrics=metrics, log=log, telemetry=tm, samples=samples, images=images, inputs=inputs,
                       state_names=sim.state_names() if chain and sim is not None else [])
    if unstable is not None:
        metrics["aborted"] = str(unstable)
        metrics["duration_s"] = log["t"][-1] if log["t"] else 0.0
        unstable.result = result
        raise unstable
    return result


def check_link(link: str) -> None:
    """A real robot's link: a device (serial:PATH, can:...), and a serial device that exists."""
    import os

    from host.errors import LinkError
    from host.protocol.bus import parse_link

    spec = parse_link(link)
    if spec.emulated:
        raise SoftLoopError(f"--sensor runs a real robot: give its board's link (serial:PATH or can:INTERFACE:CHANNEL), "
                            f"not {link} (which starts fw_emu against the simulator)")
    if spec.transport in ("serial", "slcan") and not os.path.exists(spec.target):
        raise LinkError(f"no board at {spec.target}: the device does not exist (is the board plugged in? "
                        "`ls /dev/ttyACM* /dev/ttyUSB*` lists the serial devices)")


def board_check(link: str, baud, timeout_s: float, then=None):
    """The ``check_firmware`` of a real robot's session: a valid frame from the board within
    ``timeout_s`` (else the baud rate or the cable is wrong), then ``then(fw)`` (a predictive
    run's model check, its message made a board's); the board is sent a vent when a check fails
    after it answered."""
    from host.errors import LinkError

    def check(fw) -> None:
        import time

        deadline = time.monotonic() + timeout_s
        fw.heartbeat()  # the first heartbeat makes a firmware send MODEL_INFO too
        while fw.tm.heartbeats == 0 and not fw.tm.model and fw.tm.link_status_count == 0:
            left = deadline - time.monotonic()
            if left <= 0:
                what = f"{baud or 1_000_000} baud from {link.split(':', 1)[1]}" if link.startswith("serial:") else link
                raise LinkError(f"no telemetry at {what}: check --baud and the cable" if link.startswith("serial:")
                                else f"no telemetry from {what} within {timeout_s:g} s: check the bit rate and the cable")
            fw.drain(min(left, 0.05))
        if then is None:
            return
        try:
            then(fw)
        except LinkError as exc:
            try:
                fw.set_mode("vent")
            except (LinkError, OSError):
                pass
            raise LinkError(f"the board on {link} {board_model_message(str(exc))}") from None

    return check


def board_model_message(msg: str) -> str:
    """A predictive run's model check, said of a board (flash it with the model's image)."""
    fix = ("build and flash the board's image with the model's header: softloop flash --target stm32f405 "
           "--header HEADER (the board was left venting)")
    if "no MODEL_INFO" in msg:
        return f"sent no MODEL_INFO (its image predates models, or it is not a SoftLoop board): {fix}"
    if "no model" in msg:
        return f"has no model built in (MODEL_INFO KIND NONE): {fix}"
    return f"runs another model: {msg.split(': flash', 1)[0].replace('the firmware runs ', '')}: {fix}"


def first_measurement_follows_mode(s: Session, driver) -> None:
    """On the wall clock, the MODE_CMD PREDICTIVE is followed at once by the latest measurement.

    The firmware runs predictive step 0 at its first tick after the command and wants a
    measurement received since the command; in lockstep the tick's mocap sample follows the
    command within the same tick, on the wall clock the next sample may come up to a mocap
    period later (step 0 then has none, and its NaN stays in DeePC's past window until it leaves
    it). So the newest sample (no older than the source's ``max_age_s``) is sent right after the
    command, and the board's next tick finds it. On a byte-stream link (the framed serial link)
    the tick's frames -- the references, the command and the measurement -- go out in one write,
    so that the board (fw_emu reads what has arrived before it runs a tick) sees them together.

    The race is the firmware's: it empties its fresh-measurement mask on entering PREDICTIVE and
    runs step 0 at the next tick, so on a UART the measurement may still be on the wire then;
    keeping the mask on entry (a measurement of the last model period counts) would close it."""
    inner = driver.before_tick
    max_age = getattr(getattr(s.plant, "source", None), "max_age_s", 0.1)

    def before_tick(k, fw):
        was = driver.active
        if was or k != driver.k_switch:
            inner(k, fw)
            return
        with _one_write(fw.bus):
            inner(k, fw)
            m = s.latest.get("mocap")
            if driver.active and m is not None and s.t - m.t <= max_age:
                fw.send_measurement(m.value)

    driver.before_tick = before_tick


@contextlib.contextmanager
def _one_write(bus):
    """The frames a byte-stream bus sends meanwhile, written at once at the end (a bus without
    ``send_raw``, CAN: sent as they come)."""
    raw = getattr(bus, "send_raw", None)
    if raw is None:
        yield
        return
    own = "send_raw" in vars(bus)
    chunks: list = []
    bus.send_raw = chunks.append
    try:
        yield
    finally:
        if own:
            bus.send_raw = raw
        else:
            del bus.send_raw  # the class's own again
        if chunks:
            raw(b"".join(chunks))


def open_sensor(spec: str, cfg):
    """:func:`host.sense.source.open_sensor` (mocap:..., camera:..., wire:PATH)."""
    from host.sense.source import open_sensor as _open

    return _open(spec, cfg)


def live_metrics(s: Session) -> dict:
    """A real robot's run: the live runtime's counts (late host ticks, late / missing telemetry,
    the measurement stream's jitter and latency) and what the scoring is on."""
    clock = s.clock
    out = {"live": True, "scored_on": "the measured tip (the sensor's samples): a real robot has no true tip",
           "channel_values_from": "the board's telemetry (its own sensors)",
           "late_ticks": getattr(clock, "late_ticks", None), "max_late_s": getattr(clock, "max_late_s", None)}
    if s.watch is not None:
        out["telemetry"] = s.watch.report()
    stats = getattr(s.plant, "stream_stats", None)
    if stats is not None:
        out["measurement_stream"] = stats()
    return out


def _moving_mean(x: list, w: int) -> list:
    """Trailing mean over ``w`` samples; a value that is not finite (a board's reading before
    its first telemetry: NaN) is left out of its windows (a window of none: NaN)."""
    out, acc, cnt = [], 0.0, 0
    isfinite = math.isfinite
    for i, v in enumerate(x):
        if isfinite(v):
            acc += v
            cnt += 1
        if i >= w and isfinite(x[i - w]):
            acc -= x[i - w]
            cnt -= 1
        out.append(acc / cnt if cnt else math.nan)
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


#: the units of log.csv's columns, as the suffix of each name in its header (``t_s``, ``p_0_pa``)
LOG_UNITS = {"s": "s", "pa": "Pa", "m": "m", "pct": "%"}


def log_column_unit(col: str, motor: bool) -> str | None:
    """The unit suffix of a run log's column in log.csv (:data:`LOG_UNITS`; None: ``state``,
    the FW_HEARTBEAT.STATE code). ``t``: s; ``sp_<c>``: Pa (a motor robot's: m); ``p_<c>``,
    ``fw_p_<c>``: Pa (gauge); ``x_<c>``, ``fw_x_<c>``: m; ``duty_<c>``: %; ``tip_*``, ``mocap_*``: m.
    A column of no such name is refused (:class:`SoftLoopError`): every column says its unit."""
    head, _, tail = col.rpartition("_")
    if col == "t":
        return "s"
    if col == "state":
        return None
    if tail.isdigit():
        if head == "sp":
            return "m" if motor else "pa"
        if head in ("p", "fw_p"):
            return "pa"
        if head in ("x", "fw_x"):
            return "m"
        if head == "duty":
            return "pct"
    if col.startswith(("tip_", "mocap_")):
        return "m"
    raise SoftLoopError(f"run log column {col!r} has no unit (log.csv's header gives each column's unit)")


def log_csv_header(log: dict) -> list[str]:
    """log.csv's header: each column's name with its unit as a suffix (``t_s``, ``sp_0_pa``,
    ``p_0_pa``, ``fw_p_0_pa``, ``duty_0_pct``, ``tip_x_m``, ``mocap_x_m``, ``state``)."""
    motor = "x_0" in log
    out = []
    for c in log:
        u = log_column_unit(c, motor)
        out.append(c if u is None else f"{c}_{u}")
    return out


def write_log_csv(log: dict, path: Path) -> None:
    """Write the log atomically (a temporary file renamed into place), with the units in its
    header (:func:`log_csv_header`); time to 9 significant digits (1 ms steps stay exact to
    10^6 s), the other values to 6."""
    cols = list(log)
    with atomic_file(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(log_csv_header(log))
        i_t = cols.index("t") if "t" in cols else -1
        for row in zip(*(log[c] for c in cols)):
            out = [f"{v:.6g}" if isinstance(v, float) else v for v in row]
            if i_t >= 0:
                out[i_t] = f"{row[i_t]:.9g}"
            w.writerow(out)


def read_log_csv(path) -> dict:
    """A log.csv read back into :class:`RunResult`'s ``log`` (column name without its unit ->
    list of floats); a log from before the units (header ``t,sp_0,...``) reads too."""
    path = Path(path)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise SoftLoopError(f"{path} is empty: not a run's log.csv")
    header = rows[0]
    motor = any(h in ("x_0", "x_0_m") for h in header)
    cols = []
    for h in header:
        key = h
        head, _, tail = h.rpartition("_")
        if head and tail in LOG_UNITS:
            try:
                if log_column_unit(head, motor) == tail:
                    key = head
            except SoftLoopError:
                pass
        cols.append(key)
    log = {c: [] for c in cols}
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(cols):
            raise SoftLoopError(f"{path} line {i}: {len(r)} fields, its header has {len(cols)}")
        for c, v in zip(cols, r):
            log[c].append(float(v))
    return log


def write_json(obj, path: Path) -> None:
    """Strict JSON (:func:`host.jsonout.dumps`: NaN and inf as null; a value JSON cannot hold
    raises, naming its key, before anything is written), written atomically."""
    text = dumps(obj, indent=2) + "\n"
    with atomic_file(path, "w") as f:
        f.write(text)


def plot_run(log: dict, n: int, path: Path, title: str, *, robot=None, controller=None, model_hash=None,
             when=None) -> None:
    """PNG: set-point vs pressure (or rod position) per channel, the set-point error |set-point -
    measured| of each channel against time (mean and max in the legend), valve / H-bridge duty,
    tip path; stamped (:func:`host.plots.stamp`) with ``robot``, ``controller``, ``model_hash``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import error_panel, stamp

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = log["t"]
    fig, axes = plt.subplots(4, 1, figsize=(9, 12), constrained_layout=True)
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
        error_panel(ax, t, [abs(s - x) / scale for s, x in zip(log[f"sp_{c}"], log[f"{v}_{c}"])], f"{what} {c}",
                    unit="mm" if motor else "kPa")
    ax.set_ylabel("|set-point - rod position| (mm)" if motor else "|set-point - pressure| (kPa)")
    ax = axes[2]
    for c in range(n):
        ax.plot(t, log[f"duty_{c}"], label=f"{what} {c}")
    ax.set_ylabel("H-bridge duty % (+fwd / -rev)" if motor else "valve duty % (+inlet / -exhaust)")
    ax.set_xlabel("simulated time (s)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[3]
    ax.plot([x * 1e3 for x in log["tip_x"]], [z * 1e3 for z in log["tip_z"]], lw=1)
    ax.set_xlabel("tip x (mm)")
    ax.set_ylabel("tip z (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("tip path (motion capture frame)")
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    save_figure(fig, path, dpi=110)
