"""The quasi-static curve of a one-input arm, measured through the firmware.

:func:`static_sweep` steps the input up and back down, holds each level until the arm settles
and averages the mocap, on a :class:`~host.loop.session.Session` (fw_emu in lockstep with the
simulator); :func:`host.control.reference.with_static_curve` puts the curve into a workspace.
"""

from __future__ import annotations

import math

import numpy as np

from host.errors import SoftLoopError
from host.learn.errors import DataError
from host.loop.session import Session

__all__ = ["static_sweep"]


def static_sweep(robot: str = "planar_arm", u_range=None, levels: int = 24, settle_s: float = 4.0,
                 average_s: float = 1.0, link: str = "serial-socket", seed: int = 0, progress: bool = False) -> dict:
    """The quasi-static curve of a one-input arm, measured through the firmware (lockstep).

    The input is stepped up through ``levels`` evenly spaced set-points over ``u_range``
    (default: the input's whole range) and back down; each level is held ``settle_s`` and the
    mocap then averaged over ``average_s``. Returns {"u": (n, 1), "y": (n, p), "direction",
    "output_names", ...} as lists (JSON-able), one row per visited level.
    """
    if int(levels) < 4:
        raise DataError(f"a static sweep needs at least 4 levels, got {levels}")
    if not (settle_s > 0 and average_s > 0 and math.isfinite(settle_s) and math.isfinite(average_s)):
        raise DataError(f"settle and averaging times must be finite and > 0 (got {settle_s}, {average_s})")
    with Session(robot, link=link, seed=seed) as s:
        if len(s.space.names) != 1:
            raise SoftLoopError(f"a static sweep for the sine reference needs a one-input robot, {robot} has "
                                f"{len(s.space.names)} inputs")
        lo, hi = (s.space.lo[0], s.space.hi[0]) if u_range is None else (float(u_range[0]), float(u_range[1]))
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise DataError(f"the sweep's input range must be finite and increasing, got [{lo}, {hi}]")
        grid = np.linspace(lo, hi, int(levels))
        plan = [(float(u), "up") for u in grid] + [(float(u), "down") for u in grid[-2::-1]]
        rate = float(s.cfg.mocap.rate_hz)
        n_avg = max(1, int(round(average_s * rate)))
        bar = None
        if progress:
            import sys

            from tqdm import tqdm

            bar = tqdm(total=len(plan), unit="level", file=sys.stderr, leave=False, desc="static sweep")
        us, ys, dirs = [], [], []
        for u, d in plan:
            s.set_inputs([u])
            s.advance(settle_s)
            acc = np.zeros(len(s.mocap()))
            for _ in range(n_avg):
                s.advance(1.0 / rate)
                acc += np.asarray(s.mocap(), dtype=float)
            us.append([u])
            ys.append((acc / n_avg).tolist())
            dirs.append(d)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        names = list(s.cfg.robot.outputs)
    return {"robot": robot, "u": us, "y": ys, "direction": dirs, "output_names": names, "settle_s": float(settle_s),
            "average_s": float(average_s), "levels": int(levels)}
