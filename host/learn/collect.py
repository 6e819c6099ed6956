"""``softloop collect``: motor babbling through the firmware into a dataset.

Each trial is one lockstep HIL run (fw_emu + simulator) whose pressure set-points babble:
random targets reached over random 1-5 s ramps (the visuo-dynamic paper's procedure) on the
robot's actuated chambers. Recorded at ``sample_hz``: u = the commanded set-points of the
actuated chambers (Pa), y = the motion-capture tip (m), x = the full link state
[q (rad), q_dot (rad/s)] of the simulated chain.
"""

from __future__ import annotations

import sys

import numpy as np

from host.learn.datasets import Dataset, Trial, save_dataset


def collect(robot: str = "planar_arm", duration_s: float = 30.0, trials: int = 4, val_trials: int = 1,
            sample_hz: float = 100.0, link: str = "serial-socket", seed: int = 0, max_fraction: float = 1.0,
            progress: bool = True) -> Dataset:
    """Run ``trials`` babbling trials of ``duration_s`` simulated seconds; the last
    ``val_trials`` are the validation split."""
    from host.errors import SoftLoopError
    from host.hil_sim.babble import Babble
    from host.hil_sim.robot_config import load_robot
    from host.hil_sim.runner import RunConfig, run_hil

    if trials < 2 or not 1 <= val_trials < trials:
        raise SoftLoopError(f"need at least one training and one validation trial (trials={trials}, val={val_trials})")
    if duration_s <= 0:
        raise SoftLoopError("--duration must be > 0")
    if not 0 < max_fraction <= 1:
        raise SoftLoopError("--max-fraction must be in (0, 1]")
    cfg = load_robot(robot)
    names = [c.name for c in cfg.chambers]
    actuated = [names.index(n) for n in cfg.robot.inputs]
    hi = [cfg.chambers[c].setpoint_max_pa * max_fraction for c in actuated]
    out = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=trials, unit="trial", file=sys.stderr, desc=f"collect {robot}")
    for i in range(trials):
        prog = Babble(len(cfg.chambers), actuated, [0.0] * len(actuated), hi, seed=seed * 1000 + i)
        res = run_hil(RunConfig(robot=robot, link=link, duration_s=duration_s, program=prog,
                                program_label="babble", seed=seed * 1000 + i, sample_hz=sample_hz))
        s = res.samples
        t = np.array([r[0] for r in s])
        u = np.array([[r[1][c] for c in actuated] for r in s])
        y = np.array([list(r[2]) for r in s])
        x = np.array([r[3] + r[4] for r in s])
        split = "val" if i >= trials - val_trials else "train"
        out.append(Trial(t=t, u=u, y=y, x=x, name=f"babble{i}", split=split))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    n = cfg.arm.n_links
    return Dataset(trials=out, dt=1.0 / sample_hz, robot=cfg.robot.name, input_names=list(cfg.robot.inputs),
                   output_names=list(cfg.robot.outputs),
                   state_names=[f"q{j}" for j in range(n)] + [f"qd{j}" for j in range(n)],
                   units={"t": "s", "u": "Pa", "y": "m", "x": "rad, rad/s"},
                   source=f"softloop collect --robot {robot} (HIL over {link}, seed {seed})",
                   notes="motor babbling: random targets over random 1-5 s ramps; "
                         "state = joint angles then joint rates").validate()


def collect_to_file(path, **kw) -> Dataset:
    ds = collect(**kw)
    save_dataset(ds, path)
    return ds
