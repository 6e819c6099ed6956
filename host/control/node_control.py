"""Jacobian-based inverse-kinematics controller of the Neural-ODE paper (seeds/002, Sec. II-C).

``du/dt = J^+ (dx_d/dt + K x~)``, ``x~ = x_d - x`` (m), ``K = K_const + diag(exp((beta x~_i)^2))``
with ``K_const = 0.45`` and ``beta = 150`` (paper Sec. III-A); ``J = dx/du`` of a learned model
by central differences (eq. 9). Integrated (explicit Euler) at the control rate, ``u`` clipped
to the input limits. Additions of ours, each reported in the metrics:

- ``K`` is capped per axis at ``k_max_dt / dt`` (default 0.8 / dt): the exponential term grows
  without bound (``exp(9) ~ 8100`` at 20 mm) and an Euler step with ``K dt > 2`` diverges;
- a damped pseudo-inverse ``J^T (J J^T + lambda^2 I)^-1`` where ``sigma_min / sigma_max`` of J
  is below ``sing_tol`` (``damped_events`` counts them);
- reachability: before a run the targets are checked against the model's reachable set (a
  projected Gauss-Newton on ``x(u) = x_d`` within the input box; residual above
  ``reach_tol_m`` = unreachable) and, by default, an unreachable task is not run
  (``status = "unreachable"``); during a run a saturation detector flags an input held at its
  limit while the error stops shrinking (``saturated``). Targets outside the box of the
  model's training tips are flagged ``outside_demo`` (informational: the paper's point is
  that the NODE generalises beyond it).

Plants (``loop``, passed in; this module runs none): anything with ``lo``, ``hi``, ``dt``,
``reset() -> x``, ``apply(u)`` and ``measure() -> x``, and optionally ``truth()`` (the true tip:
errors are then scored on it), ``missed_frames`` and ``feedback``. The tendon arm's are in
:mod:`host.loop.node_rig`: ``FirmwareLoop`` (through the firmware: fw_emu in lockstep with the
simulator, the firmware's motor position PID driving the rods, the tip from the camera's ArUco
marker or the mocap, measured every control period), ``KinematicLoop`` (the arm at the
quasi-static level, through the firmware too: each control step's rod set-points reached before
the tip is measured) and ``AnalyticPlant`` (a known function, for tests).

Tasks (``run_task``): ``"static"`` (SSE, its deviation and settling time per axis) and the
trajectories ``"circle"``, ``"square"``, ``"eight"``, ``"triangle"``, ``"helix"`` and
``"square_helix"`` (the paper's unseen task: the square in x-y, z rising linearly by one pitch
a turn) (RMSE and deviation per axis).

Task sizes (``TASK_DEFAULTS``): the paper's (circle r 30 mm, square and triangle side 60 mm,
eight a 30 mm b 50 mm, helix r 30 mm pitch 20 mm, square helix side 40 mm pitch 10 mm) scaled
to this arm in the proportion of the paper's tasks to its workspace. The paper draws its
workspace (Fig. 1) without numbers; its largest tasks reach +-30 mm in x-y and +-10 mm in z,
and we take them as 80 % of its reach (the margin a user leaves for the controller and the
loads). This arm reaches +-19 mm in x-y (bend inputs at their +-5 mm limit; +-11.5 mm at the
demonstrations' +-3 mm) and +-5 mm in z (the extension), so 80 % of that is +-15 mm and
+-4 mm: ``SCALE_XY = 15/30 = 0.5`` and ``SCALE_Z = 4/10 = 0.4``. The tip rises as the arm
bends (~1.6 mm at 15 mm), so the experiment centres the helices that much higher in z.

Speeds: the firmware's motor PID moves a rod at most ~2.5 mm/s (a 1 mm step settles in
0.42 s), about 9.5 mm/s of tip in bending. The paper's tasks are slow (its eight: T = 100 s,
peak tip speed ~3 mm/s); the default period here is 100 s too, the experiment runs 30 s
(node_experiment.PERIOD_S, peak tip speeds 3-5 mm/s, a fifth to half of the motors' limit):
measured on the 15 mm circle through the firmware with the FNN and mocap feedback, true-tip
RMSE in x 0.016 / 0.031 / 0.051 / 0.076 mm at T = 100 / 50 / 30 / 20 s, and 0.044 mm in the
kinematic loop at 30 s: the speed-dependent part is mostly the discrete control step's, not
the motors' lag (the integrating controller takes a ramp's lag out), and at 30 s it stays far
below the NODE's model error and the camera's error (0.1-0.4 mm). Faster tasks do meet the
limit: the 15 mm circle at T = 6 s (15.7 mm/s) saturates through the firmware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from host.errors import SoftLoopError

__all__ = ["ControllerConfig", "NodeController", "run_task",
           "check_reachable", "damped_pinv", "trajectory", "run_static_targets", "TASKS", "TASK_DEFAULTS",
           "STATIC_TARGETS", "STATIC_TARGETS_SMALL", "SCALE_XY", "SCALE_Z"]

TASKS = ("static", "circle", "square", "eight", "triangle", "helix", "square_helix")

#: this arm's reach over the paper's (see the module docstring): x-y and z
SCALE_XY = 0.5
SCALE_Z = 0.4

#: trajectory sizes (m) and period (s): the paper's (circle r 30 mm, square and triangle side
#: 60 mm, eight a 30 b 50 mm, helix r 30 mm pitch 20 mm, square helix side 40 mm pitch 10 mm)
#: times SCALE_XY in x-y and SCALE_Z in z; the paper's period for all (its eight: T = 100 s)
TASK_DEFAULTS = {
    "circle": {"radius": 30e-3 * SCALE_XY, "period_s": 100.0},
    "square": {"side": 60e-3 * SCALE_XY, "period_s": 100.0},
    "eight": {"a": 30e-3 * SCALE_XY, "b": 50e-3 * SCALE_XY, "period_s": 100.0},
    "triangle": {"side": 60e-3 * SCALE_XY, "period_s": 100.0},
    "helix": {"radius": 30e-3 * SCALE_XY, "pitch": 20e-3 * SCALE_Z, "period_s": 100.0},
    "square_helix": {"side": 40e-3 * SCALE_XY, "pitch": 10e-3 * SCALE_Z, "period_s": 100.0},
}


@dataclass
class ControllerConfig:
    k_const: float = 0.45          # 1/s (paper: 0.45)
    beta: float = 150.0            # 1/m (paper: 150)
    k_max_dt: float = 0.8          # cap on K dt per axis (ours; the Euler step's stability)
    sing_tol: float = 1e-3         # sigma_min / sigma_max below this: damped pseudo-inverse
    damping_rel: float = 1e-2      # lambda = damping_rel * sigma_max
    reach_tol_m: float = 1e-3      # the reachability check's residual bound
    sat_window_s: float = 2.0      # saturation detector: input at a limit this long ...
    sat_progress: float = 0.05     # ... with the error shrinking less than this fraction


def damped_pinv(J, sing_tol: float = 1e-3, damping_rel: float = 1e-2):
    """``(J^+, damped)``: the Moore-Penrose inverse, or the damped least-squares inverse
    ``J^T (J J^T + lambda^2 I)^-1`` (``lambda = damping_rel sigma_max``) where
    ``sigma_min / sigma_max < sing_tol`` (or J is all zero / non-finite)."""
    J = np.asarray(J, float)
    if not np.all(np.isfinite(J)):
        return np.zeros(J.T.shape), True
    s = np.linalg.svd(J, compute_uv=False)
    smax = s[0] if len(s) else 0.0
    if smax <= 0.0:
        return np.zeros(J.T.shape), True
    if s[-1] / smax < sing_tol or min(J.shape) < max(J.shape):
        lam = damping_rel * smax
        return J.T @ np.linalg.inv(J @ J.T + lam ** 2 * np.eye(J.shape[0])), True
    return np.linalg.pinv(J), False


def _static_map(model, xd=None):
    """The model's static map u -> x. For a NARX, ``x = NARX(x_d, u)``: u holds the tip at
    ``x_d`` (iterating NARX to a fixed point is not reliable)."""
    if getattr(model, "kind", None) == "narx":
        if xd is None:
            return model.steady
        return lambda u: model.predict(u, xd)
    return model.predict


def check_reachable(model, targets, lo, hi, tol: float = 1e-3, iters: int = 30, u0=None):
    """For each target, a projected Gauss-Newton on the model's (steady) map within
    ``[lo, hi]`` from ``u0`` (default 0; warm-started along the list); a NARX is asked for
    the input that holds the tip at the target. Returns
    ``(ok (k,) bool, residual (k,) m, u (k, 3))``."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    u = np.zeros(len(lo)) if u0 is None else np.asarray(u0, float).copy()
    res, us = [], []
    for xd in np.atleast_2d(targets):
        f = _static_map(model, xd)
        for _ in range(iters):
            x = np.asarray(f(u), float)
            r = xd - x
            if np.linalg.norm(r) < 0.05 * tol:
                break
            Jp, _ = damped_pinv(model.jacobian(u, x))
            u = np.clip(u + Jp @ r, lo, hi)
        res.append(float(np.linalg.norm(xd - np.asarray(f(u), float))))
        us.append(u.copy())
    res = np.array(res)
    return res <= tol, res, np.array(us)


class NodeController:
    """One control step ``u_next = clip(u + dt J^+ (xd_dot + K x~))``; counts damped inverses
    and saturated steps."""

    def __init__(self, model, lo, hi, dt: float, cfg: ControllerConfig | None = None):
        self.model = model
        self.lo = np.asarray(lo, float)
        self.hi = np.asarray(hi, float)
        self.dt = float(dt)
        self.cfg = cfg or ControllerConfig()
        self.damped_events = 0
        self.saturated_steps = 0

    def gain(self, xt) -> np.ndarray:
        c = self.cfg
        k = c.k_const + np.exp(np.minimum((c.beta * np.asarray(xt, float)) ** 2, 50.0))
        return np.minimum(k, c.k_max_dt / self.dt)

    def step(self, u, x, x_d, xd_dot):
        xt = np.asarray(x_d, float) - np.asarray(x, float)
        J = self.model.jacobian(u, x)
        Jp, damped = damped_pinv(J, self.cfg.sing_tol, self.cfg.damping_rel)
        self.damped_events += int(damped)
        u_raw = np.asarray(u, float) + self.dt * (Jp @ (np.asarray(xd_dot, float) + self.gain(xt) * xt))
        u_new = np.clip(u_raw, self.lo, self.hi)
        sat = bool(np.any(u_new != u_raw))
        self.saturated_steps += int(sat)
        return u_new, sat


# ============================================================================ tasks

def _polyline(points, s):
    """Point at fraction ``s`` (0..1) of the closed polyline's arc length."""
    P = np.vstack([points, points[:1]])
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(seg)])
    d = (s % 1.0) * cum[-1]
    i = min(int(np.searchsorted(cum, d, side="right")) - 1, len(seg) - 1)
    return P[i] + (P[i + 1] - P[i]) * (d - cum[i]) / seg[i]


def trajectory(task: str, center, **kw):
    """``p(t)`` (m) of a task about ``center``, and its period. ``kw`` overrides
    ``TASK_DEFAULTS[task]``."""
    if task not in TASK_DEFAULTS:
        raise SoftLoopError(f"task {task!r}: choose one of {', '.join(TASKS)}")
    o = dict(TASK_DEFAULTS[task])
    unknown = set(kw) - set(o)
    if unknown:
        raise SoftLoopError(f"task {task!r} has no parameter(s) {sorted(unknown)} (has {sorted(o)})")
    o.update(kw)
    c = np.asarray(center, float)
    T = float(o["period_s"])
    if task == "circle":
        r = o["radius"]
        return (lambda t: c + r * np.array([math.cos(2 * math.pi * t / T), math.sin(2 * math.pi * t / T), 0.0])), T
    if task == "eight":
        a, b = o["a"], o["b"]
        return (lambda t: c + np.array([a * math.cos(2 * math.pi * t / T),
                                        b / 2 * math.sin(4 * math.pi * t / T), 0.0])), T
    if task == "helix":
        r, h = o["radius"], o["pitch"]
        return (lambda t: c + np.array([r * math.cos(2 * math.pi * t / T), r * math.sin(2 * math.pi * t / T),
                                        h * (t / T - 0.5)])), T
    if task in ("square", "square_helix"):
        h = o["side"] / 2
        P = np.array([[h, -h, 0], [h, h, 0], [-h, h, 0], [-h, -h, 0]], float)
        if task == "square_helix":   # the square in x-y, z rising linearly by one pitch a turn
            dz = o["pitch"]
            return (lambda t: c + _polyline(P, t / T) + np.array([0.0, 0.0, dz * (t / T - 0.5)])), T
    else:  # triangle, centroid at the centre
        R = o["side"] / math.sqrt(3)
        P = np.array([[R * math.cos(a), R * math.sin(a), 0] for a in
                      (0.0, 2 * math.pi / 3, 4 * math.pi / 3)], float)
    return (lambda t: c + _polyline(P, t / T)), T


def _resolve_model(model, models):
    if isinstance(model, str):
        if not models or model not in models:
            raise SoftLoopError(f"model kind {model!r}: pass models={{'{model}': ...}} (have "
                                f"{sorted(models or {})})")
        return models[model]
    return model


def run_task(model, task: str, loop, models: dict | None = None, cfg: ControllerConfig | None = None,
             target=None, offset=(0.0, 0.0, 0.0), duration_s: float | None = None, lead_s: float = 5.0,
             window_s: float = 2.0, settle_tol_m: float = 5e-4, chase_unreachable: bool = False,
             reach_points: int = 16, keep_log: bool = False, **task_kw) -> dict:
    """Run one task in closed loop and return its metrics (all in m and s).

    ``model``: a model (``predict``, ``jacobian(u, x)``) or a kind (``"node"``, ``"fnn"``,
    ``"narx"``) looked up in ``models``. ``task``: one of ``TASKS``. The plant ``loop`` is
    reset first (``u = 0``); the centre of the task is the rest tip + ``offset`` (for
    ``"static"``: ``target`` absolute, or rest tip + ``offset``).

    static: runs ``duration_s`` (default 10 s); ``sse`` = mean |x~_i| over the last
    ``window_s``, ``sigma`` = its deviation there, ``settling_s`` = first time after which
    |x~_i| stays within ``max(settle_tol_m, 5 % of |x~_i(0)|)`` (NaN if never).
    trajectories: ``lead_s`` to reach the start point, then one period; ``rmse`` and
    ``sigma`` per axis of the error over the period.
    The controller sees the measured tip and the targets in its frame (the measured rest tip
    + ``offset``, as the paper's camera-frame tasks). With a loop that has ``truth()`` (the
    simulator) the errors are scored on the TRUE tip (``scored_on = "true"``) against the
    target in the world, ``x_d - (x_home_meas - x_home_true)`` (the measurement's offset at rest,
    ``home_meas_error``, is a calibration constant, not counted); the same metrics of the
    measured tip are in ``sse_meas`` / ``rmse_meas`` / ...; and the measurement's own error
    over the scoring window, less its rest offset: ``meas_error_rms`` (per axis),
    ``meas_error_mean`` (per axis) and ``meas_error_max`` (norm). Without ``truth()``
    (``AnalyticPlant``) the measured tip is scored (``scored_on = "measured"``).
    Always: ``status`` ("ok", "unreachable", "saturated"), ``reachable``, ``reach_residual_m``,
    ``outside_demo``, ``damped_events``, ``saturated_steps``, ``saturated``."""
    if task not in TASKS:
        raise SoftLoopError(f"task {task!r}: choose one of {', '.join(TASKS)}")
    model = _resolve_model(model, models)
    cfg = cfg or ControllerConfig()
    x_home = loop.reset()
    loop_truth0 = loop.truth() if hasattr(loop, "truth") else None
    missed0 = getattr(loop, "missed_frames", 0)
    dt = loop.dt
    if task == "static":
        xd_const = np.asarray(target, float) if target is not None else x_home + np.asarray(offset, float)
        p = lambda t: xd_const  # noqa: E731
        T = 0.0
        t_lead = 0.0
        total = 10.0 if duration_s is None else float(duration_s)
        check = xd_const[None]
    else:
        p0, T = trajectory(task, x_home + np.asarray(offset, float), **task_kw)
        if duration_s is not None:
            T = float(duration_s)
        t_lead = float(lead_s)
        p = lambda t: p0(max(0.0, t - t_lead))  # noqa: E731
        total = t_lead + T
        check = np.array([p0(T * k / reach_points) for k in range(reach_points)])
    ok, res, _ = check_reachable(model, check, loop.lo, loop.hi, cfg.reach_tol_m)
    out = {"task": task, "model": getattr(model, "kind", type(model).__name__), "reachable": bool(ok.all()),
           "reach_residual_m": float(res.max()), "unreachable_points": int((~ok).sum()),
           "damped_events": 0, "saturated_steps": 0, "saturated": False, "dt": dt,
           "loop": type(loop).__name__, "feedback": getattr(loop, "feedback", None)}
    lo_d = hi_d = None
    if hasattr(model, "train_box"):
        lo_d, hi_d = model.train_box
    out["outside_demo"] = bool(lo_d is not None and np.any((check < lo_d - 1e-3) | (check > hi_d + 1e-3)))
    if not ok.all() and not chase_unreachable:
        out["status"] = "unreachable"
        return out

    ctl = NodeController(model, loop.lo, loop.hi, dt, cfg)
    n = int(round(total / dt))
    u = np.zeros(len(loop.lo))
    x = x_home
    ts, X, XD, U, XT = [], [], [], [], []
    truth = getattr(loop, "truth", None)
    sat_run = 0
    errs: list[float] = []
    sat_flag_t = None
    h = 1e-3
    for k in range(n):
        t = k * dt
        xd = p(t)
        xd_dot = (p(t + h) - p(max(0.0, t - h))) / (t + h - max(0.0, t - h))
        ts.append(t)
        X.append(x)
        XD.append(xd)
        U.append(u)
        u, sat = ctl.step(u, x, xd, xd_dot)
        e = float(np.linalg.norm(xd - x))
        errs.append(e)
        # saturation detector: an input at its limit for the whole last window while the
        # error shrank less than sat_progress over it
        sat_run = sat_run + 1 if sat else 0
        w_steps = max(1, int(round(cfg.sat_window_s / dt)))
        if sat_flag_t is None and sat_run >= w_steps and len(errs) > w_steps and e > settle_tol_m \
                and e > (1 - cfg.sat_progress) * errs[-1 - w_steps]:
            sat_flag_t = t
        loop.apply(u)
        x = loop.measure()
        if truth is not None:
            XT.append(truth())
    ts, X, XD, U = map(np.array, (ts, X, XD, U))
    EM = XD - X                     # the error the controller saw (measured tip)
    out.update(damped_events=ctl.damped_events, saturated_steps=ctl.saturated_steps,
               saturated=sat_flag_t is not None, saturated_at_s=sat_flag_t)
    if truth is not None:
        XT = np.vstack([loop_truth0, np.array(XT)[:-1]])       # the true tip at each measurement
        off = x_home - loop_truth0                              # the measurement's offset at rest
        E = (XD - off) - XT
        M = X - XT - off                                        # the measurement's error, less it
        out.update(scored_on="true", home_meas_error=off.tolist())
    else:
        E, M = EM, None
        out["scored_on"] = "measured"
    w = ts >= (total - window_s if task == "static" else t_lead)
    if task == "static":
        def static_metrics(E):
            band = np.maximum(settle_tol_m, 0.05 * np.abs(E[0]))
            st = []
            for i in range(E.shape[1]):
                bad = np.flatnonzero(np.abs(E[:, i]) > band[i])
                st.append(0.0 if len(bad) == 0 else (float(ts[bad[-1] + 1]) if bad[-1] + 1 < len(ts) else math.nan))
            return dict(sse=np.abs(E[w]).mean(0).tolist(), sigma=E[w].std(0).tolist(), settling_s=st,
                        final_error=E[-1].tolist(), sse_norm=float(np.linalg.norm(E[w], axis=1).mean()))
        out["target"] = XD[0].tolist()
        out.update(static_metrics(E))
        if M is not None:
            out.update({k + "_meas": v for k, v in static_metrics(EM).items()})
    else:
        def traj_metrics(E):
            return dict(rmse=np.sqrt((E[w] ** 2).mean(0)).tolist(), sigma=E[w].std(0).tolist(),
                        rmse_norm=float(np.sqrt((np.linalg.norm(E[w], axis=1) ** 2).mean())),
                        max_error=float(np.linalg.norm(E[w], axis=1).max()))
        out.update(traj_metrics(E))
        if M is not None:
            out.update({k + "_meas": v for k, v in traj_metrics(EM).items()})
    if M is not None:
        out.update(meas_error_rms=np.sqrt((M[w] ** 2).mean(0)).tolist(), meas_error_mean=M[w].mean(0).tolist(),
                   meas_error_max=float(np.linalg.norm(M[w], axis=1).max()))
    if hasattr(loop, "missed_frames"):
        out["missed_frames"] = int(loop.missed_frames - missed0)
    out["status"] = "saturated" if out["saturated"] else ("ok" if out["reachable"] else "unreachable")
    if keep_log:
        out["log"] = {"t": ts, "x": X, "x_d": XD, "u": U}
        if truth is not None:
            out["log"]["x_true"] = XT
    return out


#: nine static targets (offsets from the rest tip, m) across the workspace (the paper's "9
#: various static targets across the workspace"): the rest column extended 3 mm, four at 15 mm
#: along the bending axes (80 % of the reach, outside the demonstration region, which ends at
#: ~11.5 mm) and four at (+-6, +-6) mm inside it, with z offsets of up to 2 mm
STATIC_TARGETS = [(0.0, 0.0, -3e-3), (15e-3, 0.0, 2e-3), (0.0, 15e-3, 0.0), (-15e-3, 0.0, 2e-3), (0.0, -15e-3, 0.0),
                  (6e-3, 6e-3, 1e-3), (-6e-3, 6e-3, -1e-3), (-6e-3, -6e-3, 1e-3), (6e-3, -6e-3, -1e-3)]

#: the earlier nine (all within +-8 mm: inside the demonstration region), for plants of that size
STATIC_TARGETS_SMALL = [(0.0, 0.0, -2e-3), (8e-3, 0.0, 0.0), (-8e-3, 0.0, 0.0), (0.0, 8e-3, 0.0),
                        (0.0, -8e-3, 0.0), (6e-3, 6e-3, 1e-3), (-6e-3, 6e-3, -1e-3), (-6e-3, -6e-3, 1e-3),
                        (6e-3, -6e-3, -1e-3)]


def run_static_targets(model, loop, offsets=STATIC_TARGETS, **kw) -> dict:
    """The paper's Table II: ``run_task(model, "static", loop, offset=o, **kw)`` for each
    offset; per axis the mean SSE, the deviation of the per-target SSEs and the mean settling
    time over the targets reached (``"runs"`` holds each run's metrics)."""
    runs = [run_task(model, "static", loop, offset=o, **kw) for o in offsets]
    done = [r for r in runs if "sse" in r]
    out = {"runs": runs, "n": len(runs), "n_run": len(done),
           "n_unreachable": sum(r["status"] == "unreachable" for r in runs),
           "n_saturated": sum(bool(r["saturated"]) for r in runs)}
    if done:
        S = np.array([r["sse"] for r in done])
        ST = np.array([r["settling_s"] for r in done], float)
        out.update(sse=S.mean(0).tolist(), sigma=S.std(0).tolist(), settling_s=np.nanmean(ST, 0).tolist()
                   if np.isfinite(ST).any() else [math.nan] * 3)
    return out
