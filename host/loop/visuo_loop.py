"""Input sequences through the firmware on the simulated arm, with its camera: the real side
of the visuo-dynamic experiments (closing the loop, the decay and limit-cycle analyses).

An input sequence U (T, m) in Pa at the model's sample time dt is held (zero-order) and sent to
the firmware as pressure set-points (its PID follows them); the camera frame at t = (i + 1) dt
is the one the model predicts from u_0 .. u_i.
"""

from __future__ import annotations

import math

import numpy as np

from host.errors import SoftLoopError

__all__ = ["HeldInputs", "run_inputs", "decay_sequences"]


class HeldInputs:
    """``t -> chamber set-points``: the rows of U held for dt each (0 before, the last row after)."""

    def __init__(self, cfg, U: np.ndarray, dt: float):
        from host.hil_sim.actuation import InputSpace

        self.space = InputSpace(cfg)
        U = np.asarray(U, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.space.m:
            raise SoftLoopError(f"input sequence must be (T, {self.space.m}) for {cfg.robot.name} "
                                f"({', '.join(self.space.names)}), got {U.shape}")
        if not np.all(np.isfinite(U)):
            raise SoftLoopError("input sequence has non-finite values")
        lo, hi = np.array(self.space.lo), np.array(self.space.hi)
        if (U < lo - 1e-6).any() or (U > hi + 1e-6).any():
            raise SoftLoopError(f"input sequence leaves the inputs' range [{lo.min():g}, {hi.max():g}] "
                                f"{self.space.unit}")
        self.U, self.dt = U, float(dt)
        self.last_inputs = [0.0] * self.space.m

    def __call__(self, t: float) -> list[float]:
        i = min(int(math.floor(t / self.dt + 1e-9)), len(self.U) - 1)
        u = self.U[i].tolist()
        self.last_inputs = u
        return self.space.to_channels(u)


def run_inputs(U: np.ndarray, dt: float, robot: str = "six_input_arm", link: str = "serial-socket",
               seed: int = 0, progress: bool = False):
    """Run U through the firmware in lockstep; returns (frames (T, H, W) uint8, metrics)."""
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, run_hil

    cfg = load_robot(robot)
    if getattr(cfg, "camera", None) is None:
        raise SoftLoopError(f"{cfg.robot.name} has no camera")
    prog = HeldInputs(cfg, U, dt)
    T = len(prog.U)
    res = run_hil(RunConfig(robot=robot, link=link, duration_s=T * dt, program=prog, program_label="visuo inputs",
                            seed=seed, sample_hz=1.0 / dt, images=True, progress=progress))
    frames = np.stack(res.images)[:T]
    if len(frames) < T:
        raise SoftLoopError(f"the run returned {len(frames)} frames for {T} inputs")
    return frames, res.metrics


def decay_sequences(n: int, dt: float, u_max, drive_s: float = 3.0, settle_s: float = 4.0,
                    robot: str = "six_input_arm", link: str = "serial-socket", seed: int = 0):
    """The simulator's side of the decay analysis: ``n`` runs, each a random constant input for
    ``drive_s`` then zero for ``settle_s``; returns the frames after the input is removed,
    (n, settle_s / dt, H, W) uint8."""
    rng = np.random.default_rng(seed)
    u_max = np.asarray(u_max, dtype=float)
    nd, ns = int(round(drive_s / dt)), int(round(settle_s / dt))
    out = []
    for k in range(n):
        U = np.zeros((nd + ns, len(u_max)))
        U[:nd] = rng.uniform(0.0, 1.0, len(u_max)) * u_max
        frames, _ = run_inputs(U, dt, robot=robot, link=link, seed=seed * 100 + k)
        out.append(frames[nd:])
    return np.stack(out)
