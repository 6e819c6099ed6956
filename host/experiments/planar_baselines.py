r"""The DeePC paper's two benchmark controllers (seeds/004, section IV-B) on the planar arm, run
on the host against fw_emu in lockstep (:class:`host.loop.session.Session`): the host reads the
motion-capture tip, decides the chamber pressure and sends it as the firmware's pressure
set-point, as the paper's host PC does over ROS. The controllers are
:class:`host.control.koopman_mpc.KoopmanMPC` (KMPC: EDMD + MPC) and
:class:`host.control.pcc_model_based.PCCModelBased` (PCC model + feedback linearisation).

Both run through :func:`run_host_tracking`: the same pre-roll as the firmware's DeePC runs (held at the
reference's start for the DeePC run's pre-roll + T_ini steps), the same reference and the same
score (true tip against y_ref every 10 ms), so their rows compare with DeePC's.
"""

from __future__ import annotations

import math
import time

import numpy as np

from host.control.pcc_model_based import chord_theta
from host.errors import SoftLoopError

__all__ = ["run_host_tracking"]


# ============================================================================ the host loop

def run_host_tracking(controller, kind: str, ref, t0: float, duration_s: float, link: str = "serial-socket",
                      seed: int = 0, progress: bool = False, robot: str = "planar_arm") -> dict:
    """One lockstep run of a host controller on the planar arm; returns metrics and a log.

    kind "kmpc": ``controller(y_hist, u_hist, y_ref_seq)`` at its model's dt; "pcc":
    ``controller(tip, theta_d, theta_d', theta_d'')`` at its ``dt``. Before ``t0`` (the reference's
    time origin, as in the firmware's DeePC runs) the arm is held at the feed-forward of the
    reference's start.
    """
    from host.loop.session import Session

    if kind not in ("kmpc", "pcc"):
        raise SoftLoopError(f"unknown host controller kind {kind!r}")
    u0 = list(ref.feedforward(0.0))
    xi, zi = ref.ws["x_index"], ref.ws["z_index"]
    log = {"t": [], "tip_x": [], "tip_z": [], "sp": []}
    err = []
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=round(duration_s, 1), unit="sim s", file=sys.stderr, leave=False, desc=kind)
    wall0 = time.perf_counter()
    with Session(robot, link=link, seed=seed) as s:
        chan = s.space.index[0]

        def send(u):
            sp = [0.0] * s.n
            sp[chan] = float(u)
            s.set_setpoints(sp)

        send(u0[0])
        dt = controller.dt
        if kind == "kmpc":
            hist_n = controller.n_past + 1
        step_ticks = int(round(dt / s.dt))
        score_every = int(round(0.01 / s.dt))
        y_hist, u_hist = [], []
        u = u0[0]
        n_ticks = int(round(duration_s / s.dt))
        sat = 0
        while s.k < n_ticks:
            t = s.t
            y = s.mocap()
            if s.k % step_ticks == 0:
                y_hist.append(list(y))
                u_hist.append([u])
                if t + 1e-9 >= t0:
                    tau = t - t0
                    if kind == "kmpc":
                        seq = [ref(tau + (j + 1) * dt) for j in range(controller.N)]
                        u = float(controller(np.array(y_hist[-hist_n:]), np.array(u_hist[-max(1, hist_n - 1):]),
                                             seq)[0])
                    else:
                        h = 0.02
                        th = [chord_theta(yr[xi], yr[zi]) for yr in (ref(tau - h), ref(tau), ref(tau + h))]
                        th_d, thd_d, thdd_d = th[1], (th[2] - th[0]) / (2 * h), (th[2] - 2 * th[1] + th[0]) / h ** 2
                        u = controller((y[xi], y[zi]), th_d, thd_d, thdd_d)
                    if u <= controller.u_lo or u >= controller.u_hi:
                        sat += 1
                    send(u)
            # to the next control step or score instant, whichever comes first
            ticks = min(step_ticks - s.k % step_ticks, score_every - s.k % score_every, n_ticks - s.k)
            s.advance(ticks * s.dt)
            if s.k % score_every == 0 and s.t + 1e-9 >= t0:
                tip = s.tip_position()
                yr = ref(s.t - t0)
                err.append(1e3 * math.hypot(tip[0] - yr[xi], tip[1] - yr[zi]))
                log["t"].append(s.t)
                log["tip_x"].append(tip[0])
                log["tip_z"].append(tip[1])
                log["sp"].append(u)
            if bar is not None and s.k % 100 == 0:
                bar.update(0.1)
        state = s.state
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0
    n = len(err)
    return {"mean_tracking_error_mm": sum(err) / n if n else None, "max_tracking_error_mm": max(err) if n else None,
            "rms_tracking_error_mm": math.sqrt(sum(e * e for e in err) / n) if n else None,
            "saturated_steps": sat, "final_state": state, "wall_s": wall,
            "real_time_factor": duration_s / wall if wall > 0 else None, "log": log}
