"""``softloop collect``: motor babbling through the firmware into a dataset.

Each trial is one lockstep HIL run (fw_emu + simulator) whose pressure set-points babble:
random targets reached over random 1-5 s ramps (the visuo-dynamic paper's procedure) on the
robot's independent inputs. Recorded at ``sample_hz``: u = the robot's inputs (chamber set-points
in Pa; the tendon arm's extension and bends in m), y = its motion-capture outputs (m), x = the
simulator's full state (joint angles, rates, a floating base, rod positions), camera frames when
asked.
"""

from __future__ import annotations

import sys

import numpy as np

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
