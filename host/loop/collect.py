"""``softloop collect``: motor babbling through the firmware into a dataset.

Each trial is one lockstep HIL run (fw_emu + simulator) whose pressure set-points babble:
random targets reached over random 1-5 s ramps (the visuo-dynamic paper's procedure) on the
robot's independent inputs. Recorded at ``sample_hz``: u = the robot's inputs (chamber set-points
in Pa; the tendon arm's extension and bends in m), y = its motion-capture outputs (m), x = the
simulator's full state (joint angles, rates, a floating base, rod positions), camera frames when
asked.

On a real robot (:func:`collect_real`: ``softloop collect --link serial:PATH --sensor SPEC``) the
same babble programs run in real time through the board: one
:class:`~host.loop.session.Session` on a :class:`~host.loop.clock.WallClock` with a
:class:`~host.loop.plant.RobotPlant` of ``open_sensor(SPEC)``; u = the inputs sent, y = the
sensor's samples interpolated at their capture times onto the ``sample_hz`` grid, no x; the
measured sample-time jitter (capture intervals, gaps, dropouts, stale samples, latency, late host
ticks, the board's telemetry counts) goes into the dataset's meta as ``"timing"``
(:func:`save_real_dataset`, :func:`dataset_meta`). A collect that stops (the board silent, the
sensor lost, the firmware leaving its loop, Ctrl-C) vents the board, writes the trials finished
before it to ``DATASET.partial.npz`` (never to the dataset's own path) and ends in one line.
"""

from __future__ import annotations

import sys

import numpy as np

from host.errors import SoftLoopError
from host.learn.datasets import Dataset, Trial, save_dataset


def collect(robot: str = "planar_arm", duration_s: float = 30.0, trials: int = 4, val_trials: int = 1,
            sample_hz: float | None = None, link: str = "serial-socket", seed: int = 0, max_fraction: float = 1.0,
            progress: bool = True, images: bool = False, full_state: bool = True, can_log=None) -> Dataset:
    """Run ``trials`` babbling trials of ``duration_s`` simulated seconds; the last
    ``val_trials`` are the validation split.

    ``sample_hz`` defaults to 100 Hz, or to the camera's rate when ``images`` are recorded (one
    frame per sample). u holds the robot's inputs (see :mod:`host.hil_sim.actuation`), y its
    outputs (motion capture), x the simulator's full state when ``full_state``. ``can_log``: a
    CAN trace per trial (:func:`trial_can_logs` of the path), None for none.
    """
    from host.errors import SoftLoopError
    from host.hil_sim.actuation import BabbleProgram, InputSpace
    from host.loop.babble import Babble
    from host.hil_sim.robot_config import ChainRobotConfig
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, run_hil

    if trials < 2 or not 1 <= val_trials < trials:
        raise SoftLoopError(f"need at least one training and one validation trial (trials={trials}, val={val_trials})")
    if duration_s <= 0:
        raise SoftLoopError("--duration must be > 0")
    if not 0 < max_fraction <= 1:
        raise SoftLoopError("--max-fraction must be in (0, 1]")
    cfg = load_robot(robot)
    chain = isinstance(cfg, ChainRobotConfig)
    if images and getattr(cfg, "camera", None) is None:
        raise SoftLoopError(f"{cfg.robot.name} has no camera; --images needs one "
                            f"(robots with a camera: six_input_arm, tendon_arm)")
    if sample_hz is None:
        sample_hz = cfg.camera.rate_hz if images else 100.0
    space = InputSpace(cfg)
    out = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=trials, unit="trial", file=sys.stderr, desc=f"collect {cfg.robot.name}")
    state_names: list[str] = []
    logs = trial_can_logs(can_log, trials) if can_log is not None else [None] * trials
    for i in range(trials):
        s_i = seed * 1000 + i
        if chain:
            prog = BabbleProgram(cfg, seed=s_i, max_fraction=max_fraction)
        else:
            names = [c.name for c in cfg.chambers]
            actuated = [names.index(n) for n in cfg.robot.inputs]
            hi = [cfg.chambers[c].setpoint_max_pa * max_fraction for c in actuated]
            prog = Babble(len(cfg.chambers), actuated, [0.0] * len(actuated), hi, seed=s_i)
        res = run_hil(RunConfig(robot=robot, link=link, duration_s=duration_s, program=prog,
                                program_label="babble", seed=s_i, sample_hz=sample_hz, images=images,
                                progress=progress and trials == 1, can_log=logs[i]))
        s = res.samples
        t = np.array([r[0] for r in s])
        if chain:
            u = np.array(res.inputs, dtype=float)
            x = np.array([r[3] for r in s]) if full_state else None
            state_names = res.state_names
        else:
            actuated = space.index
            u = np.array([[r[1][c] for c in actuated] for r in s])
            x = np.array([r[3] + r[4] for r in s]) if full_state else None
            n = cfg.arm.n_links
            state_names = [f"q{j}" for j in range(n)] + [f"qd{j}" for j in range(n)]
        y = np.array([list(r[2]) for r in s])
        ims = np.stack(res.images).astype(np.uint8) if images else None
        split = "val" if i >= trials - val_trials else "train"
        out.append(Trial(t=t, u=u, y=y, x=x, name=f"babble{i}", split=split, images=ims))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    notes = "motor babbling: random targets over random 1-5 s ramps"
    if space.pairs:
        notes += (f"; antagonistic pairs {[(space.names[space.index.index(a)], space.names[space.index.index(b)]) for a, b in space.pairs]}"
                  f" about a fill pressure of {space.bias:g} Pa: u[a] - bias = -(u[b] - bias)")
    if space.motor:
        notes += "; u = (extension, bend_x, bend_y) in m, rod set-point = input_map . u"
    if images:
        notes += f"; images: one {'grey' if cfg.camera.grey else 'RGB'} {cfg.camera.width}x{cfg.camera.height} frame per sample"
    units = {"t": "s", "u": space.unit, "y": "m", "x": "rad, rad/s (joints); m, m/s (extension, base, rods)" if chain else "rad, rad/s"}
    if images:
        units["images"] = "uint8 grey levels" if cfg.camera.grey else "uint8 RGB"
    return Dataset(trials=out, dt=1.0 / sample_hz, robot=cfg.robot.name, input_names=list(cfg.robot.inputs),
                   output_names=list(cfg.robot.outputs),
                   state_names=state_names if full_state else [],
                   units=units,
                   source=f"softloop collect --robot {robot} (HIL over {link}, seed {seed})",
                   notes=notes + ("; state = the simulator's full state" if full_state else "")).validate()


def trial_can_logs(path, trials: int) -> list:
    """The CAN trace of each trial: ``path``'s stem + ``-trial<i>``, same folder and suffix."""
    from pathlib import Path

    path = Path(path)
    return [path.with_name(f"{path.stem}-trial{i}{path.suffix}") for i in range(trials)]


def collect_to_file(path, **kw) -> Dataset:
    ds = collect(**kw)
    save_dataset(ds, path)
    return ds


# ------------------------------------------------------------------------------ a real robot

#: wall seconds each trial of a real robot starts with, holding the babble's first inputs (the
#: robot comes back to rest between trials, as each lockstep trial starts from a fresh simulator)
REST_S = 1.0
#: an interval between two sensor captures longer than this many nominal periods is a gap
GAP_FACTOR = 1.5
#: a real robot's board must send a valid frame this soon after the link opens (s)
PROBE_TIMEOUT_S = 2.0


class RealCollectError(SoftLoopError):
    """A real-robot collect stopped (the board went silent, the sensor was lost, ...): the trials
    finished before it are in :attr:`partial` (a path) when there were any."""

    def __init__(self, msg: str, partial=None, trials_done: int = 0):
        super().__init__(msg)
        self.partial = partial
        self.trials_done = trials_done


class _Recorder:
    """A measurement source that keeps every sample it hands on (``.samples``: the
    :class:`~host.sense.source.Sample`\\ s in the order returned). Everything else is the
    wrapped source's."""

    def __init__(self, source):
        self._src = source
        self.samples: list = []

    def poll(self, now=None):
        out = self._src.poll(now)
        self.samples.extend(out)
        return out

    def __getattr__(self, name):
        return getattr(self._src, name)


def _babble_program(cfg, seed: int, max_fraction: float):
    """The lockstep collect's babble program (chain robots: BabbleProgram over the input space;
    the planar arm: Babble over its actuated chambers) and a function giving the robot's inputs
    after a call (u of the dataset)."""
    from host.hil_sim.actuation import BabbleProgram, InputSpace
    from host.hil_sim.robot_config import ChainRobotConfig
    from host.loop.babble import Babble

    if isinstance(cfg, ChainRobotConfig):
        prog = BabbleProgram(cfg, seed=seed, max_fraction=max_fraction)
        return prog, lambda sp: list(prog.last_inputs)
    names = [c.name for c in cfg.chambers]
    actuated = [names.index(n) for n in cfg.robot.inputs]
    hi = [cfg.chambers[c].setpoint_max_pa * max_fraction for c in actuated]
    prog = Babble(len(cfg.chambers), actuated, [0.0] * len(actuated), hi, seed=seed)
    index = InputSpace(cfg).index
    return prog, lambda sp: [sp[c] for c in index]


def _interval_stats(tc: np.ndarray, nominal_s: float) -> dict:
    """Capture intervals of the sensor samples: mean, std (jitter), min, max; gaps (intervals
    over GAP_FACTOR nominal periods) and the periods they lost."""
    d = np.diff(tc)
    out = {"nominal_interval_s": nominal_s, "samples": int(len(tc)), "intervals": int(len(d))}
    if len(d) == 0:
        return {**out, "interval_mean_s": None, "interval_std_s": None, "interval_min_s": None,
                "interval_max_s": None, "gaps": 0, "gap_missing_samples": 0}
    gaps = d[d > GAP_FACTOR * nominal_s]
    return {**out, "interval_mean_s": float(d.mean()), "interval_std_s": float(d.std(ddof=1)) if len(d) > 1 else 0.0,
            "interval_min_s": float(d.min()), "interval_max_s": float(d.max()), "gaps": int(len(gaps)),
            "gap_missing_samples": int(sum(max(0, int(round(g / nominal_s)) - 1) for g in gaps))}


def _resample_trial(t0: float, n: int, sample_hz: float, sends: list, ts: np.ndarray, ys: np.ndarray):
    """One trial on its sample grid t0 + j / sample_hz (session seconds): u = the inputs last
    sent at or before each grid time (held), y = the measured outputs interpolated linearly
    between the captures around it (held beyond the first / last capture: counted)."""
    grid = t0 + np.arange(n) / sample_hz
    t_send = np.array([t for t, _ in sends])
    u_send = np.array([u for _, u in sends], dtype=float)
    i = np.clip(np.searchsorted(t_send, grid + 1e-9, side="right") - 1, 0, len(sends) - 1)
    u = u_send[i]
    y = np.column_stack([np.interp(grid, ts, ys[:, c]) for c in range(ys.shape[1])])
    held = int(np.sum(grid < ts[0]) + np.sum(grid > ts[-1]))
    # the largest distance from a grid time to the nearest capture: how far interpolation reached
    j = np.clip(np.searchsorted(ts, grid), 1, len(ts) - 1)
    reach = float(np.max(np.minimum(np.abs(grid - ts[j - 1]), np.abs(ts[j] - grid)))) if len(ts) > 1 else float("inf")
    return grid - t0, u, y, held, reach


def collect_real(robot: str, link: str, sensor: str, duration_s: float = 30.0, trials: int = 4, val_trials: int = 1,
                 sample_hz: float | None = None, seed: int = 0, max_fraction: float = 1.0, progress: bool = True,
                 baud: int | None = None, can_log=None, rest_s: float = REST_S, partial_path=None):
    """Motor babbling on a real robot: the board on ``link`` (``serial:PATH``, ``can:...``) runs
    its own clock, the host runs a :class:`~host.loop.session.Session` on a
    :class:`~host.loop.clock.WallClock` with a :class:`~host.loop.plant.RobotPlant` of
    ``open_sensor(sensor, cfg)``, and sends the lockstep collect's babble (the same programs,
    seeds and limits) in real time: per trial ``rest_s`` wall seconds holding its first inputs,
    then ``duration_s`` wall seconds of babbling. One session for every trial (a board is not
    reopened between trials: an Arduino resets when its port opens).

    Returns ``(dataset, timing)``: u = the inputs sent (held between the 100 Hz set-point
    updates), y = the sensor's samples interpolated at their capture times onto the
    ``sample_hz`` grid (default 100 Hz), no x (a real robot has no full state); timing = the
    measured sample-time jitter and the link's and clock's counts (:func:`save_real_dataset`
    writes it into the dataset's meta).

    A run that stops (the board silent, the sensor lost, the firmware leaving its loop) vents
    the board and raises :class:`RealCollectError`; the trials finished before it are written
    to ``partial_path`` (when given and there is one), never to the dataset's own path.
    """
    import time

    from host.hil_sim.actuation import InputSpace
    from host.hil_sim.robot_config import load_robot
    from host.loop.clock import WallClock
    from host.loop.plant import RobotPlant
    from host.loop.runner import board_check, check_link
    from host.loop.session import SETPOINT_PERIOD_TICKS, Session
    from host.protocol.bus import parse_link
    from host.sense.source import open_sensor

    if trials < 2 or not 1 <= val_trials < trials:
        raise SoftLoopError(f"need at least one training and one validation trial (trials={trials}, val={val_trials})")
    if not duration_s > 0:
        raise SoftLoopError("--duration must be > 0")
    if not 0 < max_fraction <= 1:
        raise SoftLoopError("--max-fraction must be in (0, 1]")
    spec = parse_link(link)
    if spec.emulated:
        raise SoftLoopError(f"--sensor is for a real robot: its board's link is serial:PATH or can:INTERFACE:CHANNEL "
                            f"(got --link {link}, which starts fw_emu against the simulator)")
    cfg = load_robot(robot)
    sample_hz = 100.0 if sample_hz is None else float(sample_hz)
    if not 0 < sample_hz <= 1000.0:
        raise SoftLoopError(f"sample rate {sample_hz:g} Hz must be in (0, 1000] Hz (the tick)")
    space = InputSpace(cfg)
    nominal = 1.0 / cfg.mocap.rate_hz
    clock = WallClock()
    windows: list = []        # (t_start, sends of the trial) of each trial started
    done: list = []           # Trial objects of the finished trials
    prog0, inputs_of0 = _babble_program(cfg, seed * 1000, max_fraction)
    bar = None
    stop_reason = None
    t_wall0 = time.monotonic()
    total_s = trials * (rest_s + duration_s)
    n_grid = int(round(duration_s * sample_hz))
    rec = None

    def plant(c):  # once the board holds its parameters: the sensor is opened after the board answered
        nonlocal rec
        rec = _Recorder(open_sensor(sensor, c))
        return RobotPlant(c, rec)

    # a board that is not there or does not answer (the live runtime's checks: the device exists, a
    # valid frame within PROBE_TIMEOUT_S, else the baud rate or the cable is wrong), or a sensor
    # that does not open: nothing ran, nothing to keep
    check_link(link)
    s = Session(robot, link, plant=plant, clock=clock, can_log=can_log, setpoints=prog0(0.0),
                check_firmware=board_check(link, baud, PROBE_TIMEOUT_S), baud=baud)
    source = rec._src
    try:
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=round(total_s, 1), unit="s", file=sys.stderr, desc=f"collect {cfg.robot.name} (real time)",
                       bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} wall s [{elapsed}<{remaining}]")

        def tick_bar(k, t):
            if k % 100 == 0:
                _check_loop(s)
                if bar is not None:
                    bar.n = min(bar.total, round(time.monotonic() - t_wall0, 1))
                    bar.refresh()

        for i in range(trials):
            prog, inputs_of = (prog0, inputs_of0) if i == 0 else _babble_program(cfg, seed * 1000 + i, max_fraction)
            sp0 = prog(0.0)
            s.send_setpoints = True
            s.set_setpoints(sp0)           # rest: the trial's first inputs, held
            s.run(max(1, int(round(rest_s / s.dt))), None, tick_bar)
            t_start = s.t
            trial_sends = [(t_start, inputs_of(sp0))]
            windows.append((t_start, trial_sends))

            def before(k, t, prog=prog, inputs_of=inputs_of, t_start=t_start, trial_sends=trial_sends):
                if k % SETPOINT_PERIOD_TICKS == 0:
                    sp = prog(t - t_start)
                    s.setpoints = sp  # the session sends it this tick
                    trial_sends.append((t, inputs_of(sp)))

            s.run(max(1, int(round(duration_s / s.dt))), before, tick_bar)
            _check_loop(s)
            done.append(i)
        # the last captures of the last trial arrive a latency later: hold a little longer
        s.run(max(1, int(round((2 * nominal + 0.05) / s.dt))), None, None)
    except SoftLoopError as exc:
        stop_reason = " ".join(str(exc).split())
        s.vent()
    except KeyboardInterrupt:
        stop_reason = "interrupted (Ctrl-C)"
        s.vent()
    except BaseException:
        s.vent()
        s.close()
        source.close()
        raise
    finally:
        if bar is not None:
            bar.close()
    try:
        if stop_reason is None:
            s.vent()  # done: exhausts open / H-bridges off before the link closes
        t0 = clock.t0 if clock.t0 is not None else t_wall0
        samples = rec.samples
        ts = np.array([x.t_capture for x in samples]) - t0   # session seconds
        ys = np.array([list(x.value) for x in samples], dtype=float).reshape(len(samples), len(cfg.robot.outputs))
        out, per_trial = [], []
        for i in done:
            t_start, trial_sends = windows[i]
            if len(ts) < 2:
                raise SoftLoopError(f"the sensor {sensor} gave {len(ts)} samples in the whole collect: nothing to "
                                    "resample the outputs from")
            t, u, y, held, reach = _resample_trial(t_start, n_grid, sample_hz, trial_sends, ts, ys)
            split = "val" if i >= trials - val_trials else "train"
            out.append(Trial(t=t, u=u, y=y, x=None, name=f"babble{i}", split=split))
            in_win = (ts >= t_start) & (ts <= t_start + duration_s)
            per_trial.append({"name": f"babble{i}", "sensor_samples": int(in_win.sum()),
                              "grid_points_held": held, "max_grid_to_capture_s": reach,
                              "setpoints_sent": len(trial_sends)})
        timing = {"robot_run": "real time", "link": link, "sensor": sensor, "sample_hz": sample_hz,
                  "rest_s": rest_s, "trial_duration_s": duration_s,
                  "sensor_intervals": _interval_stats(np.array([x.t_capture for x in samples]), nominal),
                  "sensor_stats": _clean(source.stats()),
                  "latency": _latency(samples),
                  "wall_clock": {"late_ticks": clock.late_ticks, "max_late_s": clock.max_late_s},
                  "trials": per_trial}
        timing["board"] = _board_report(s)
        timing["measurement_stream"] = _clean(s.plant.stream_stats()) if hasattr(s.plant, "stream_stats") else None
        if stop_reason is not None:
            timing["stopped"] = stop_reason
    finally:
        try:
            s.close()
        finally:
            source.close()
    notes = ("motor babbling on a real robot in real time: random targets over random 1-5 s ramps, "
             f"{rest_s:g} s at the first inputs before each trial; y = the sensor's samples ({sensor}) "
             f"interpolated at their capture times onto the {sample_hz:g} Hz grid; no state x")
    if space.motor:
        notes += "; u = (extension, bend_x, bend_y) in m, rod set-point = input_map . u"
    units = {"t": "s", "u": space.unit, "y": "m"}

    def dataset(trs):
        return Dataset(trials=trs, dt=1.0 / sample_hz, robot=cfg.robot.name, input_names=list(cfg.robot.inputs),
                       output_names=list(cfg.robot.outputs), state_names=[], units=units,
                       source=f"softloop collect --robot {robot} --link {link} --sensor {sensor} (real time, seed {seed})",
                       notes=notes)

    if stop_reason is not None:
        partial = None
        if out and any(tr.split == "train" for tr in out) and partial_path is not None:
            partial = save_real_dataset(dataset(out).validate(), partial_path, timing)
        kept = (f"; the {len(out)} trial(s) finished before it are in {partial}" if partial is not None
                else "; no trial had finished: nothing was written")
        raise RealCollectError(f"the collect stopped during trial {len(done) + 1} of {trials}: {stop_reason}{kept}",
                               partial=partial, trials_done=len(out))
    return dataset(out).validate(), timing


def _check_loop(s) -> None:
    st = s.fw.tm.state
    if st in ("FAULT", "VENT"):
        raise SoftLoopError(f"the firmware left its loop at t = {s.t:.2f} s: state {st}, faults {s.fw.tm.faults}")


def _latency(samples) -> dict:
    lat = np.array([x.t_receive - x.t_capture for x in samples])
    if len(lat) == 0:
        return {"latency_mean_s": None, "latency_std_s": None, "latency_max_s": None}
    return {"latency_mean_s": float(lat.mean()), "latency_std_s": float(lat.std()), "latency_max_s": float(lat.max())}


def _clean(d: dict) -> dict:
    """A stats dict as JSON (numbers, strings, None)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = float(v) if isinstance(v, float) else v
        elif isinstance(v, dict):
            out[k] = _clean(v)
        else:
            out[k] = str(v)
    return out


def _board_report(s) -> dict:
    tm = s.fw.tm
    rep = {"final_state": tm.state, "fw_heartbeats": tm.heartbeats, "fw_heartbeat_gaps": tm.heartbeat_gaps,
           "fw_rx_dropped": tm.rx_dropped, "faults": [f["name"] if isinstance(f, dict) else str(f) for f in tm.faults]}
    watch = getattr(s, "watch", None)
    if watch is not None and hasattr(watch, "report"):
        rep["telemetry"] = _clean(watch.report())
    return rep


def save_real_dataset(ds: Dataset, path, timing: dict):
    """:func:`~host.learn.datasets.save_dataset`'s file, with ``timing`` (the measured sample-time
    jitter, :func:`collect_real`) added to its meta as ``"timing"``; written whole or not at all
    (a temporary dataset beside it, then the final file renamed into place)."""
    import json
    import os
    from pathlib import Path

    from host.learn.datasets import atomic_savez

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.untimed.npz")
    try:
        save_dataset(ds, tmp)
        with np.load(tmp, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays["meta"]))
        meta["timing"] = timing
        arrays["meta"] = np.array(json.dumps(meta))
        atomic_savez(path, arrays)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def dataset_meta(path) -> dict:
    """The meta JSON of a dataset file (with ``timing`` for a real robot's)."""
    import json

    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"]))
