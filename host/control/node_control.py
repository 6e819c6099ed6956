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

Plants (``loop``): :class:`KinematicLoop` (the simulated tendon arm at the kinematic level:
rods set directly each control step, the arm's dynamics run ``1 kHz / rate`` ticks between
steps, the tip from the mocap or the camera's ArUco marker) and :class:`AnalyticPlant` (a
known function, for tests). Both have ``lo``, ``hi``, ``dt``, ``reset() -> x``,
``apply(u)`` and ``measure() -> x``.

Tasks (``run_task``): ``"static"`` (SSE, its deviation and settling time per axis) and the
trajectories ``"circle"``, ``"square"``, ``"eight"``, ``"triangle"``, ``"helix"`` (RMSE and
deviation per axis). The paper's sizes (circle r = 30 mm, ...) exceed this arm's workspace
(about +-19 mm in x, y at +-5 mm inputs), so the defaults are scaled: see ``TASK_DEFAULTS``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from host.errors import SoftLoopError

__all__ = ["ControllerConfig", "NodeController", "KinematicLoop", "AnalyticPlant", "run_task",
           "check_reachable", "damped_pinv", "trajectory", "run_static_targets", "TASKS", "TASK_DEFAULTS",
           "STATIC_TARGETS"]

TASKS = ("static", "circle", "square", "eight", "triangle", "helix")

#: trajectory sizes (m) and period (s); the paper's: circle r 0.03, square 0.06, eight a 0.03 b 0.05
#: T 100, triangle 0.06, helix r 0.03 pitch 0.02 (too big for this arm)
TASK_DEFAULTS = {
    "circle": {"radius": 8e-3, "period_s": 30.0},
    "square": {"side": 12e-3, "period_s": 30.0},
    "eight": {"a": 8e-3, "b": 12e-3, "period_s": 30.0},
    "triangle": {"side": 12e-3, "period_s": 30.0},
    "helix": {"radius": 8e-3, "pitch": 4e-3, "period_s": 30.0},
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


# ============================================================================ plants

class AnalyticPlant:
    """A known static map ``x = f(u)`` (plus optional Gaussian noise) as a loop."""

    def __init__(self, f, lo, hi, dt: float = 1 / 15, noise_m: float = 0.0, seed: int = 0):
        self.f = f
        self.lo = np.asarray(lo, float)
        self.hi = np.asarray(hi, float)
        self.dt = dt
        self.noise = noise_m
        self.rng = np.random.default_rng(seed)
        self.u = np.zeros(len(self.lo))

    def reset(self):
        self.u = np.zeros(len(self.lo))
        return self.measure()

    def apply(self, u):
        self.u = np.clip(np.asarray(u, float), self.lo, self.hi)

    def measure(self):
        x = np.asarray(self.f(self.u), float).ravel()
        return x + (self.rng.normal(0, self.noise, x.shape) if self.noise else 0.0)


class KinematicLoop:
    """The simulated tendon arm at the kinematic level: ``apply(u)`` sets the rods to
    ``input_map . u`` (the unpowered lead screws hold them) and runs the arm ``1/rate`` s;
    ``measure()`` is the mocap tip or (``feedback="camera"``) the ArUco tip (the last one
    when a frame misses the marker). Not the firmware path (see host/hil_sim/runner.py)."""

    def __init__(self, robot: str = "tendon_arm", sim=None, rate_hz: float = 15.0,
                 feedback: str = "mocap", settle_ticks: int = 1500):
        from host.hil_sim.actuation import InputSpace
        from host.hil_sim.chain import ChainSim

        if feedback not in ("mocap", "camera"):
            raise SoftLoopError(f"feedback {feedback!r}: use 'mocap' or 'camera'")
        self.sim = sim if sim is not None else ChainSim(robot, camera=(feedback == "camera"))
        self.space = InputSpace(self.sim.cfg)
        self.lo = np.array(self.space.lo)
        self.hi = np.array(self.space.hi)
        self.ticks = max(1, int(round(1.0 / (rate_hz * self.sim.dt))))
        self.dt = self.ticks * self.sim.dt
        self.feedback = feedback
        self.settle_ticks = settle_ticks
        self._tracker = self.sim.aruco_tracker() if feedback == "camera" else None
        self._last = None
        self.missed_frames = 0
        self._z = [0.0] * self.sim.n_channels

    def _set(self, u):
        self.sim._x = np.asarray(self.space.to_channels(list(map(float, u))), float)
        self.sim._xd = np.zeros_like(self.sim._x)

    def reset(self):
        self._set(np.zeros(len(self.lo)))
        for _ in range(self.settle_ticks):
            self.sim.step(self._z, self._z)
        return self.measure()

    def apply(self, u):
        self._set(np.clip(np.asarray(u, float), self.lo, self.hi))
        for _ in range(self.ticks):
            self.sim.step(self._z, self._z)

    def measure(self):
        if self.feedback == "mocap":
            return np.asarray(self.sim.tip_position(), float)
        det = self._tracker.detect(self.sim.render())
        if det is None or det.position_world is None:
            self.missed_frames += 1
            if self._last is None:
                raise SoftLoopError("the camera does not see the tip marker")
            return self._last
        self._last = np.asarray(self.sim.tip_from_marker(det), float)
        return self._last

    def truth(self):
        return np.asarray(self.sim.tip_position(), float)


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
    if task == "square":
        h = o["side"] / 2
        P = np.array([[h, -h, 0], [h, h, 0], [-h, h, 0], [-h, -h, 0]], float)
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
    Errors are of the measured tip (what the loop feeds back); with a loop that has
    ``truth()`` (the simulator) also ``sse_true`` / ``final_error_true`` / ``rmse_true``.
    Always: ``status`` ("ok", "unreachable", "saturated"), ``reachable``, ``reach_residual_m``,
    ``outside_demo``, ``damped_events``, ``saturated_steps``, ``saturated``."""
    if task not in TASKS:
        raise SoftLoopError(f"task {task!r}: choose one of {', '.join(TASKS)}")
    model = _resolve_model(model, models)
    cfg = cfg or ControllerConfig()
    x_home = loop.reset()
    loop_truth0 = loop.truth() if hasattr(loop, "truth") else None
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
           "damped_events": 0, "saturated_steps": 0, "saturated": False, "dt": dt}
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
    E = XD - X
    # the true tip's error (a camera-fed loop measures x with the camera's error), if known
    ET = None
    if truth is not None:
        XT = np.vstack([loop_truth0, np.array(XT)[:-1]])
        ET = XD - XT
    out.update(damped_events=ctl.damped_events, saturated_steps=ctl.saturated_steps,
               saturated=sat_flag_t is not None, saturated_at_s=sat_flag_t)
    if task == "static":
        w = ts >= total - window_s
        band = np.maximum(settle_tol_m, 0.05 * np.abs(E[0]))
        st = []
        for i in range(E.shape[1]):
            bad = np.flatnonzero(np.abs(E[:, i]) > band[i])
            st.append(0.0 if len(bad) == 0 else (float(ts[bad[-1] + 1]) if bad[-1] + 1 < len(ts) else math.nan))
        out.update(target=XD[0].tolist(), sse=np.abs(E[w]).mean(0).tolist(), sigma=E[w].std(0).tolist(),
                   settling_s=st, final_error=E[-1].tolist(),
                   sse_norm=float(np.linalg.norm(E[w], axis=1).mean()))
        if ET is not None:
            out.update(sse_true=np.abs(ET[w]).mean(0).tolist(), final_error_true=ET[-1].tolist())
    else:
        w = ts >= t_lead
        out.update(rmse=np.sqrt((E[w] ** 2).mean(0)).tolist(), sigma=E[w].std(0).tolist(),
                   rmse_norm=float(np.sqrt((np.linalg.norm(E[w], axis=1) ** 2).mean())),
                   max_error=float(np.linalg.norm(E[w], axis=1).max()))
        if ET is not None:
            out.update(rmse_true=np.sqrt((ET[w] ** 2).mean(0)).tolist())
    out["status"] = "saturated" if out["saturated"] else ("ok" if out["reachable"] else "unreachable")
    if keep_log:
        out["log"] = {"t": ts, "x": X, "x_d": XD, "u": U}
    return out


#: nine static targets (offsets from the rest tip, m) across the demonstration region and beyond
STATIC_TARGETS = [(0.0, 0.0, -2e-3), (8e-3, 0.0, 0.0), (-8e-3, 0.0, 0.0), (0.0, 8e-3, 0.0), (0.0, -8e-3, 0.0),
                  (6e-3, 6e-3, 1e-3), (-6e-3, 6e-3, -1e-3), (-6e-3, -6e-3, 1e-3), (6e-3, -6e-3, -1e-3)]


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
