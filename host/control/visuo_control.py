"""Open-loop trajectory optimisation on a visuo-dynamic model (seeds/001, "Controller design").

The paper's controller: the model predicts the robot's images for an input sequence; the inputs
are piecewise linear (n knots per input, linear in between, held after the last), preceded by
100 zero-input steps that settle the model's hidden state; the cost is the MSE between the
Otsu-thresholded predictions and the target shape(s) at the frames that matter, plus a large
penalty for any robot pixel on an obstacle in any frame; dual annealing searches the knots
within the constraints (each input limited to a fraction of its maximum, a disabled actuator's
knots held at zero). The optimised inputs are then sent open loop to the robot.

Against a model with the duck-typed interface :class:`VisuoModel` (``predict_batch(U)`` on
(B, T, m) pressures in Pa -> (B, T, H, W) float images, robot dark; ``image_size``, ``n_inputs``,
``dt``, ``input_range``)::

    inp = PiecewiseLinearInputs.for_model(model, n_knots=3, horizon_s=2.0)   # + 100 settle steps
    res = optimise_inputs(model, ShapeTarget.from_png("drawn.png", model.image_size), inp, seed=0)
    program, t0 = program_for(res, chamber_index_map=range(6))  # refuses a result not res.usable

Search variables: the free knots (disabled inputs removed), each scaled to [0, 1] over its
bounds [0, fraction_i * u_max_i], so the annealer's visiting distribution and the local search
see a well-conditioned box. The thresholded cost is piecewise constant in the inputs (zero
finite-difference gradient), so the default local search is a bounded compass (pattern) search,
not the annealer's gradient-based L-BFGS-B (``local_search="l-bfgs-b"`` or ``None`` also work).

Obstacle penalty, per horizon frame t with c_t robot pixels on an obstacle and r_t robot pixels:
``weight * (1[c_t > 0] + c_t / max(r_t, 1))``, summed over every frame of the horizon: any
overlap costs at least ``weight`` (default 1, more than the whole image's MSE can be), and more
overlap costs more so the search has a direction.
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol, Sequence, runtime_checkable

import numpy as np
from scipy.optimize import OptimizeResult, dual_annealing

from host.fileio import atomic_write_text, save_figure
from host.jsonout import dumps
from host.control.visuo_targets import (ControlError, Target, check_mask, otsu_mask, otsu_masks)

__all__ = ["ControlError", "VisuoModel", "PiecewiseLinearInputs", "VisuoObjective", "VisuoControlResult",
           "optimise_inputs", "obstacle_penalty", "setpoint_program", "program_for", "compare_run",
           "plot_target_prediction_result", "markdown_table", "rows_json", "write_rows_json", "ROW_KEYS"]

#: the paper's settle: 100 zero-input steps before the control horizon
SETTLE_STEPS = 100


@runtime_checkable
class VisuoModel(Protocol):
    """What the controller needs of a visuo-dynamic model (host.learn.visuo). ``input_range`` may
    be called ``u_range`` instead; a predict_batch that takes ``times=`` (the steps to decode)
    is asked for the scored frames only."""

    image_size: int
    n_inputs: int
    dt: float

    def predict_batch(self, U) -> np.ndarray:
        """(B, T, m) inputs in Pa -> (B, T, H, W) float32 images in [0, 1], robot ~0, background ~1."""
        ...


# --------------------------------------------------------------------------------------------
# input parametrisation

class PiecewiseLinearInputs:
    """n knot values per input, equally spaced over the horizon, linear in between and held at the
    last knot's value to the end, after ``settle_steps`` zero-input steps.

    Knot j (0 <= j < n) sits at horizon step j * horizon_steps / n: with n = 1 the input is a
    step held over the whole horizon; with n = horizon_steps every step is free (the paper's
    general form). The search vector x is knot-major: x.reshape(n_knots, m)[j, i] is input i's
    value at knot j, in Pa.
    """

    def __init__(self, n_knots: int, horizon_steps: int, m: int, u_max, settle_steps: int = SETTLE_STEPS):
        if int(n_knots) != n_knots or n_knots < 1:
            raise ControlError(f"the piecewise-linear inputs need at least one knot per input, got n_knots = {n_knots}")
        if int(horizon_steps) != horizon_steps or horizon_steps < 1:
            raise ControlError(f"the horizon must be >= 1 step, got {horizon_steps}")
        if n_knots > horizon_steps:
            raise ControlError(f"{n_knots} knots do not fit a {horizon_steps}-step horizon: "
                               f"use at most one knot a step")
        if int(m) != m or m < 1:
            raise ControlError(f"the number of inputs must be >= 1, got {m}")
        if int(settle_steps) != settle_steps or settle_steps < 0:
            raise ControlError(f"settle_steps must be a whole number >= 0, got {settle_steps}")
        self.n_knots, self.horizon_steps, self.m = int(n_knots), int(horizon_steps), int(m)
        self.settle_steps = int(settle_steps)
        um = np.broadcast_to(np.asarray(u_max, dtype=float), (self.m,)).copy()
        if not np.all(np.isfinite(um)) or np.any(um <= 0):
            raise ControlError(f"u_max must be finite and > 0 for every input, got {um.tolist()}")
        self.u_max = um
        self.knot_steps = np.arange(self.n_knots) * (self.horizon_steps / self.n_knots)
        # W (H, n): horizon inputs = W @ knots (np.interp holds the last knot to the end)
        k = np.arange(self.horizon_steps, dtype=float)
        W = np.empty((self.horizon_steps, self.n_knots))
        for j in range(self.n_knots):
            e = np.zeros(self.n_knots)
            e[j] = 1.0
            W[:, j] = np.interp(k, self.knot_steps, e) if self.n_knots > 1 else 1.0
        self.W = W

    @classmethod
    def for_model(cls, model, n_knots: int, horizon_s: float, settle_steps: int = SETTLE_STEPS):
        """Knots for a model: horizon_s seconds at the model's dt, its n_inputs and input maxima."""
        _, m, dt, _, hi = _check_model(model)
        steps = int(round(float(horizon_s) / dt))
        if steps < 1:
            raise ControlError(f"a {horizon_s} s horizon is less than one step of {dt:.4f} s")
        return cls(n_knots, steps, m, hi, settle_steps)

    @property
    def n_vars(self) -> int:
        return self.n_knots * self.m

    @property
    def total_steps(self) -> int:
        return self.settle_steps + self.horizon_steps

    def knots(self, x) -> np.ndarray:
        """x (n_knots * m,) -> (n_knots, m)."""
        a = np.asarray(x, dtype=float)
        if a.shape != (self.n_vars,):
            raise ControlError(f"the knot vector must have n_knots * m = {self.n_knots} * {self.m} = {self.n_vars} "
                               f"values, got shape {a.shape}")
        return a.reshape(self.n_knots, self.m)

    def to_sequence(self, x) -> np.ndarray:
        """U (settle_steps + horizon_steps, m) in Pa: zeros, then the interpolated knots."""
        a = np.asarray(x, dtype=float)
        if a.shape == (self.n_knots, self.m):
            a = a.ravel()
        return self.to_sequences(self.knots(a).reshape(1, -1))[0]

    def to_sequences(self, X) -> np.ndarray:
        """Vectorised :meth:`to_sequence`: X (B, n_knots * m) -> U (B, settle + horizon, m)."""
        a = np.asarray(X, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.n_vars:
            raise ControlError(f"knot vectors must be (B, {self.n_vars}), got shape {a.shape}")
        K = a.reshape(a.shape[0], self.n_knots, self.m)
        U = np.zeros((a.shape[0], self.total_steps, self.m))
        U[:, self.settle_steps:] = np.einsum("hn,bnm->bhm", self.W, K)
        return U

    def describe(self) -> dict:
        return {"n_knots": self.n_knots, "horizon_steps": self.horizon_steps, "m": self.m,
                "settle_steps": self.settle_steps, "knot_steps": self.knot_steps.tolist(),
                "u_max_pa": self.u_max.tolist()}


# --------------------------------------------------------------------------------------------
# cost

def obstacle_penalty(masks, obstacle, weight: float = 1.0) -> np.ndarray:
    """Per-frame penalty of a (T, H, W) stack of robot masks against one obstacle mask (H, W):
    weight * (1[overlap > 0] + overlap / max(robot pixels, 1))."""
    ms = np.asarray(masks, bool)
    c = np.count_nonzero(ms & obstacle[None], axis=(1, 2)).astype(float)
    r = np.maximum(np.count_nonzero(ms, axis=(1, 2)), 1).astype(float)
    return weight * ((c > 0).astype(float) + c / r)


def _input_range(model):
    """(lo, hi) per input: ``model.input_range``, or ``model.u_range`` (host.learn.visuo's name)."""
    for a in ("input_range", "u_range"):
        if hasattr(model, a):
            return getattr(model, a)
    raise ControlError("the model has neither input_range nor u_range: the controller needs each input's (lo, hi)")


def _accepts_times(model) -> bool:
    """Whether predict_batch takes ``times=`` (decode only the listed steps, host.learn.visuo)."""
    try:
        return "times" in inspect.signature(model.predict_batch).parameters
    except (TypeError, ValueError):
        return False


def _check_model(model) -> tuple[int, int, float, np.ndarray, np.ndarray]:
    for a in ("predict_batch", "image_size", "n_inputs", "dt"):
        if not hasattr(model, a):
            raise ControlError(f"the model has no {a!r}: the controller needs predict_batch, image_size, "
                               f"n_inputs, dt and input_range or u_range (host.learn.visuo)")
    n, m, dt = int(model.image_size), int(model.n_inputs), float(model.dt)
    lo, hi = (np.broadcast_to(np.asarray(v, dtype=float), (m,)).copy() for v in _input_range(model))
    if not (dt > 0 and math.isfinite(dt)):
        raise ControlError(f"the model's dt must be > 0, got {model.dt}")
    if np.any(hi <= lo) or not np.all(np.isfinite(hi)):
        raise ControlError(f"the model's input_range must have hi > lo for every input, got {lo} .. {hi}")
    return n, m, dt, lo, hi


class VisuoObjective:
    """The cost of a knot vector: the target's goals at their frames plus obstacle penalties over
    every horizon frame. ``free`` maps the search vector into the full knot vector (the others
    stay 0); ``scale`` maps a search value in [0, 1] to Pa (``lo + z * (hi - lo)``)."""

    def __init__(self, model, target: Target, inputs: PiecewiseLinearInputs, obstacles=(),
                 obstacle_weight: float = 1.0, free=None, lo=None, hi=None):
        n, m, dt, _, _ = _check_model(model)
        if inputs.m != m:
            raise ControlError(f"the inputs are for {inputs.m} actuators but the model takes {m}")
        if target.image_size != n:
            raise ControlError(f"the target is for {target.image_size}x{target.image_size} images but the model's "
                               f"are {n}x{n}")
        self.model, self.target, self.inputs = model, target, inputs
        self.image_size, self.dt = n, dt
        self.obstacles = [check_mask(o, n, "obstacle mask") for o in (obstacles or [])]
        self.obstacle_union = np.logical_or.reduce(self.obstacles) if self.obstacles else None
        if not obstacle_weight >= 0:
            raise ControlError(f"obstacle_weight must be >= 0, got {obstacle_weight}")
        self.obstacle_weight = float(obstacle_weight)
        self.schedule = target.schedule(inputs.horizon_steps, dt)
        self.key_frames = [f for f, _ in self.schedule]
        self.free = np.arange(inputs.n_vars) if free is None else np.asarray(free, dtype=int)
        self.lo = np.zeros(self.free.size) if lo is None else np.asarray(lo, float)
        self.hi = np.ones(self.free.size) if hi is None else np.asarray(hi, float)
        self.n_evaluations = 0
        self.accepts_times = _accepts_times(model)

    # search vector (scaled) <-> knots in Pa
    def knots_of(self, z) -> np.ndarray:
        Z = np.atleast_2d(np.asarray(z, dtype=float))
        X = np.zeros((Z.shape[0], self.inputs.n_vars))
        X[:, self.free] = self.lo + Z * (self.hi - self.lo)
        return X

    def search_of(self, x_full) -> np.ndarray:
        x = np.asarray(x_full, dtype=float).reshape(-1)[self.free]
        return np.clip((x - self.lo) / (self.hi - self.lo), 0.0, 1.0)

    def predict(self, X, frames=None) -> np.ndarray:
        """Horizon frames (B, H, n, n) for full knot vectors X (B, n_vars) in Pa; with ``frames``
        (horizon indices) only those, (B, len(frames), n, n), decoded alone where the model's
        predict_batch takes ``times=``."""
        U = self.inputs.to_sequences(X)
        s0, T = self.inputs.settle_steps, self.inputs.total_steps
        if frames is not None and self.accepts_times:
            times = [s0 + int(k) for k in frames]
            imgs = np.asarray(self.model.predict_batch(U, times=times), dtype=np.float32)
            want = (U.shape[0], len(times), self.image_size, self.image_size)
        else:
            imgs = np.asarray(self.model.predict_batch(U), dtype=np.float32)
            want = (U.shape[0], T, self.image_size, self.image_size)
        if imgs.shape != want:
            raise ControlError(f"predict_batch returned shape {imgs.shape}, expected {want}")
        self.n_evaluations += U.shape[0]
        if frames is not None and self.accepts_times:
            return imgs
        imgs = imgs[:, s0:]
        return imgs if frames is None else imgs[:, list(frames)]

    def _frames_needed(self):
        """The horizon frames the cost reads: the goals' frames, or all where there are obstacles."""
        return None if self.obstacle_union is not None else self.key_frames

    def cost_of_frames(self, frames, keys=None) -> float:
        """The objective of one horizon's frames (H, n, n), or of the goals' frames alone when
        ``keys`` lists their horizon indices: only the frames that matter are thresholded (all
        of them where there are obstacles)."""
        pos = {k: i for i, k in enumerate(keys)} if keys is not None else None
        if self.obstacle_union is None:
            return float(sum(g.cost(otsu_mask(frames[f if pos is None else pos[f]])) for f, g in self.schedule))
        if pos is not None:
            raise ControlError("obstacle penalties need every frame of the horizon")
        masks = otsu_masks(frames)
        c = sum(g.cost(masks[f]) for f, g in self.schedule)
        return float(c + obstacle_penalty(masks, self.obstacle_union, self.obstacle_weight).sum())

    def _costs(self, X) -> np.ndarray:
        keys = self._frames_needed()
        F = self.predict(X, frames=keys)
        c = np.array([self.cost_of_frames(f, keys) for f in F])
        return np.where(np.isfinite(c), c, 1e9)

    def __call__(self, z) -> float:
        """The cost of one search vector (one predict_batch with B = 1)."""
        return float(self._costs(self.knots_of(z))[0])

    def batch(self, Z) -> np.ndarray:
        """The costs of a batch of search vectors Z (B, d) (one predict_batch)."""
        return self._costs(self.knots_of(Z))

    def batch_full(self, X) -> np.ndarray:
        """The costs of full knot vectors X (B, n_vars) in Pa (disabled knots included)."""
        return self._costs(np.atleast_2d(np.asarray(X, dtype=float)))

    def curves(self, frames) -> dict:
        """Per-frame cost (to the next goal in time), obstacle penalty, the goals' costs, the total."""
        masks = otsu_masks(frames)
        curve = np.empty(len(frames))
        j = 0
        for k in range(len(frames)):
            while j < len(self.schedule) - 1 and self.schedule[j][0] < k:
                j += 1
            curve[k] = self.schedule[j][1].cost(masks[k])
        goals = [float(g.cost(masks[f])) for f, g in self.schedule]
        if self.obstacle_union is not None:
            pen = obstacle_penalty(masks, self.obstacle_union, self.obstacle_weight)
            overlap = np.count_nonzero(masks & self.obstacle_union[None], axis=(1, 2))
        else:
            pen, overlap = np.zeros(len(frames)), np.zeros(len(frames), int)
        return {"cost_curve": curve, "penalty_curve": pen, "goal_costs": goals, "target_cost": float(sum(goals)),
                "penalty": float(pen.sum()), "total": float(sum(goals) + pen.sum()),
                "collision_frames": int(np.count_nonzero(overlap)), "masks": masks}


# --------------------------------------------------------------------------------------------
# optimiser

def _compass_search(fun, x0, args=(), bounds=None, maxfev: int = 400, step0: float = 0.25,
                    step_min: float = 1.0 / 1024, **_unused) -> OptimizeResult:
    """Bounded coordinate pattern search (derivative-free, deterministic): try +-step along each
    coordinate, keep the first improvement, halve the step when a sweep finds none."""
    lo = np.array([b[0] for b in bounds], float)
    hi = np.array([b[1] for b in bounds], float)
    x = np.clip(np.asarray(x0, float), lo, hi)
    f = fun(x, *args)
    nfev, step = 1, float(step0)
    while step >= step_min and nfev < maxfev:
        improved = False
        for i in range(x.size):
            for s in (step, -step):
                xt = x.copy()
                xt[i] = min(max(x[i] + s, lo[i]), hi[i])
                if xt[i] == x[i]:
                    continue
                ft = fun(xt, *args)
                nfev += 1
                if ft < f:
                    x, f, improved = xt, ft, True
                    break
                if nfev >= maxfev:
                    break
            if nfev >= maxfev:
                break
        if not improved:
            step *= 0.5
    return OptimizeResult(x=x, fun=f, nfev=nfev, nit=0, success=True, message="compass search done")


@dataclass
class VisuoControlResult:
    """An optimised open-loop input sequence and what the model predicts it does.

    ``usable`` is False where the best found is no better than doing nothing (the zero input,
    within ``improvement_tol``) or where the prediction still overlaps an obstacle: the caller
    must not send such a result without saying so (``message`` tells why)."""

    knots: np.ndarray            # (n_knots, m) Pa, disabled inputs 0
    U: np.ndarray                # (settle + horizon, m) Pa, the sequence to send
    frames: np.ndarray           # (horizon, n, n) predicted images of the horizon
    cost_curve: np.ndarray       # (horizon,) thresholded MSE of each frame to the next goal in time
    penalty_curve: np.ndarray    # (horizon,) obstacle penalty of each frame
    cost: float                  # the objective: goals' costs + penalties
    target_cost: float           # the goals' costs alone
    goal_costs: list             # each goal's cost at its frame
    zero_cost: float             # the objective of the zero input
    zero_cost_curve: np.ndarray  # (horizon,) the zero input's per-frame cost
    optimise_s: float
    n_evaluations: int
    no_better_than_zero: bool
    usable: bool
    message: str
    collision_frames: int
    key_frames: list
    dt: float
    settle_steps: int
    target_name: str = "target"
    options: dict = field(default_factory=dict)

    @property
    def final_cost(self) -> float:
        """The objective of the returned inputs (the same as ``cost``)."""
        return self.cost

    @property
    def horizon_start_s(self) -> float:
        return self.settle_steps * self.dt

    def row(self, achieved_mse=None, note: str | None = None) -> dict:
        """A row of the experiments table (:func:`markdown_table`)."""
        return {"target": self.target_name, "predicted_mse": self.target_cost, "achieved_mse": achieved_mse,
                "optimise_s": self.optimise_s, "n_evaluations": self.n_evaluations,
                "note": self.message if note is None else note}

    def describe(self) -> dict:
        """JSON-able summary (no images)."""
        return {"target": self.target_name, "cost": self.cost, "target_cost": self.target_cost,
                "goal_costs": self.goal_costs, "zero_cost": self.zero_cost, "optimise_s": self.optimise_s,
                "n_evaluations": self.n_evaluations, "no_better_than_zero": self.no_better_than_zero,
                "usable": self.usable, "message": self.message, "collision_frames": self.collision_frames,
                "key_frames": self.key_frames, "dt": self.dt, "settle_steps": self.settle_steps,
                "knots_pa": self.knots.tolist(), "options": self.options}


def optimise_inputs(model, target: Target, inputs: PiecewiseLinearInputs, *, obstacles=(),
                    obstacle_weight: float = 1.0, fraction=1.0, disabled: Sequence[int] = (),
                    maxiter: int = 100, maxfun: int | None = None, seed: int | None = 0, x0=None,
                    local_search: str | None = "compass", local_maxfev: int | None = None,
                    improvement_tol: tuple[float, float] = (1e-6, 0.01), time_limit_s: float | None = None,
                    n_initial_samples: int = 0, batch_size: int = 64,
                    callback: Callable | None = None) -> VisuoControlResult:
    """Dual annealing over the free knots within [0, fraction_i * u_max_i] (u_max from the
    model's input_range), disabled inputs' knots fixed at 0.

    fraction : one number or one per input, in [0, 1] (0 is the same as disabled).
    x0 : an initial guess, full knot vector (n_knots * m,) or (n_knots, m) in Pa (clipped into
        the bounds; disabled entries ignored).
    local_search : "compass" (default), "l-bfgs-b" (scipy's default; useless on a piecewise
        constant cost) or None (no local search).
    improvement_tol : (absolute, relative): the result counts as better than the zero input
        only if cost < zero_cost - max(absolute, relative * zero_cost).
    n_initial_samples : before annealing, score that many uniform random knot vectors (seeded,
        ``batch_size`` per predict_batch call: cheap on a GPU model) and start the annealer from
        the best of them and x0 (0, the default, is the paper's plain dual annealing).
    maxfun, time_limit_s : stop the annealer after that many evaluations / wall seconds (checked
        once per annealing iteration); callback(x, f, context) as scipy's, True stops.
    """
    n, m, dt, lo_m, hi_m = _check_model(model)
    if inputs.m != m:
        raise ControlError(f"the inputs are for {inputs.m} actuators but the model takes {m}")
    frac = np.broadcast_to(np.asarray(fraction, dtype=float), (m,)).copy()
    if not np.all(np.isfinite(frac)) or np.any(frac < 0) or np.any(frac > 1):
        raise ControlError(f"input fractions must be in [0, 1], got {frac.tolist()}")
    dis = sorted({int(i) for i in disabled})
    if any(not 0 <= i < m for i in dis):
        raise ControlError(f"disabled inputs must be in 0..{m - 1}, got {list(disabled)}")
    active = np.array([i not in dis and frac[i] > 0 for i in range(m)])
    if not active.any():
        raise ControlError("every input is disabled (or limited to 0): there is nothing to optimise")
    lo_i = np.maximum(lo_m, 0.0)
    hi_i = lo_i + frac * (np.minimum(hi_m, inputs.u_max) - lo_i)
    free = np.array([j * m + i for j in range(inputs.n_knots) for i in range(m) if active[i]], int)
    lo, hi = lo_i[free % m], hi_i[free % m]
    obj = VisuoObjective(model, target, inputs, obstacles, obstacle_weight, free, lo, hi)

    t0 = time.perf_counter()
    zero_frames = obj.predict(np.zeros((1, inputs.n_vars)))[0]
    zero = obj.curves(zero_frames)
    z0 = None
    if x0 is not None:
        xa = np.asarray(x0, dtype=float).reshape(-1)
        if xa.size != inputs.n_vars:
            raise ControlError(f"the initial guess must have n_knots * m = {inputs.n_vars} values, got {xa.size}")
        z0 = obj.search_of(xa)
    d = free.size
    n_init = int(n_initial_samples)
    if n_init < 0 or int(batch_size) < 1:
        raise ControlError(f"n_initial_samples must be >= 0 and batch_size >= 1, got {n_initial_samples}, {batch_size}")
    if n_init:
        rs = np.random.default_rng(seed)
        Z = rs.uniform(0.0, 1.0, (n_init, d))
        if z0 is not None:
            Z = np.vstack([z0[None], Z])
        costs = np.concatenate([obj.batch(Z[i:i + int(batch_size)]) for i in range(0, len(Z), int(batch_size))])
        z0 = Z[int(np.argmin(costs))]

    def _stop(x, f, context):
        if callback is not None and callback(x, f, context):
            return True
        return time_limit_s is not None and time.perf_counter() - t0 > time_limit_s

    kw = {"maxiter": int(maxiter), "rng": seed, "x0": z0, "callback": _stop}
    if maxfun is not None:
        kw["maxfun"] = int(maxfun)
    bounds = [(0.0, 1.0)] * d
    if local_search is None:
        kw["no_local_search"] = True
    elif local_search == "compass":
        kw["minimizer_kwargs"] = {"method": _compass_search, "bounds": bounds,
                                  "options": {"maxfev": int(local_maxfev or max(400, 40 * d))}}
    elif local_search.lower() == "l-bfgs-b":
        pass
    else:
        raise ControlError(f"local_search must be 'compass', 'l-bfgs-b' or None, got {local_search!r}")
    res = dual_annealing(obj, bounds, **kw)
    best_z = np.clip(np.asarray(res.x, float), 0.0, 1.0)
    X = obj.knots_of(best_z)
    frames = obj.predict(X)[0]
    elapsed = time.perf_counter() - t0
    cur = obj.curves(frames)

    abs_tol, rel_tol = improvement_tol
    nbz = not (cur["total"] < zero["total"] - max(abs_tol, rel_tol * abs(zero["total"])))
    msgs = []
    if nbz:
        msgs.append(f"no better than the zero input: best cost {cur['total']:.5g} vs zero input {zero['total']:.5g} "
                    f"(tolerance {max(abs_tol, rel_tol * abs(zero['total'])):.2g}); do not send it as a solution")
    if cur["collision_frames"]:
        msgs.append(f"the prediction still overlaps an obstacle in {cur['collision_frames']} frame(s)")
    if not msgs:
        msgs.append(f"cost {cur['total']:.5g} (zero input {zero['total']:.5g}) after {obj.n_evaluations} evaluations")
    U = inputs.to_sequence(X[0])
    return VisuoControlResult(
        knots=X[0].reshape(inputs.n_knots, m), U=U, frames=frames, cost_curve=cur["cost_curve"],
        penalty_curve=cur["penalty_curve"], cost=cur["total"], target_cost=cur["target_cost"],
        goal_costs=cur["goal_costs"], zero_cost=zero["total"], zero_cost_curve=zero["cost_curve"],
        optimise_s=elapsed, n_evaluations=obj.n_evaluations, no_better_than_zero=nbz,
        usable=not nbz and cur["collision_frames"] == 0, message="; ".join(msgs),
        collision_frames=cur["collision_frames"], key_frames=obj.key_frames, dt=dt,
        settle_steps=inputs.settle_steps, target_name=getattr(target, "name", "target"),
        options={"maxiter": int(maxiter), "maxfun": maxfun, "time_limit_s": time_limit_s, "seed": seed,
                 "local_search": local_search, "n_initial_samples": n_init,
                 "fraction": frac.tolist(), "disabled": dis, "obstacle_weight": obstacle_weight,
                 "n_obstacles": len(obj.obstacles), "inputs": inputs.describe(), "search_dim": int(d),
                 "annealer_nfev": int(res.nfev), "annealer_message": list(np.atleast_1d(res.message))})


# --------------------------------------------------------------------------------------------
# closing the loop (no simulator import: the caller runs the program through the firmware)

class _Program:
    def __init__(self, U, dt, cmap, n_chambers, after):
        self.U, self.dt, self.cmap, self.n_chambers, self.after = U, dt, cmap, n_chambers, after
        self.duration_s = U.shape[0] * dt

    def __call__(self, t: float) -> list:
        k = math.floor(float(t) / self.dt + 1e-9)
        out = [0.0] * self.n_chambers
        if k < 0 or (k >= self.U.shape[0] and self.after == "zero"):
            return out
        u = self.U[min(k, self.U.shape[0] - 1)]
        for i, chs in enumerate(self.cmap):
            for c in chs:
                out[c] = float(u[i])
        return out


def setpoint_program(U, dt: float, chamber_index_map, settle_steps: int = SETTLE_STEPS,
                     n_chambers: int | None = None, after: str = "hold"):
    """(program, t_horizon_start): program(t) -> chamber set-points (Pa) at time t (s from the
    start of U), a zero-order hold of U at dt; t_horizon_start = settle_steps * dt, when the
    optimised part starts (compare the robot's frames from there).

    chamber_index_map : one entry per model input: the chamber index it drives, a sequence of
        indices (a chamber pair driven together) or None (not sent). Chambers no input drives
        are 0.
    after : "hold" keeps the last set-points after U ends, "zero" vents to 0.
    """
    Ua = np.asarray(U, dtype=float)
    if Ua.ndim != 2:
        raise ControlError(f"U must be (T, m), got shape {Ua.shape}")
    if not np.all(np.isfinite(Ua)) or np.any(Ua < 0):
        raise ControlError("U has negative or non-finite pressures: refusing to make set-points of it")
    if not (dt > 0 and math.isfinite(dt)):
        raise ControlError(f"dt must be > 0, got {dt}")
    if after not in ("hold", "zero"):
        raise ControlError(f"after must be 'hold' or 'zero', got {after!r}")
    cm = list(chamber_index_map)
    if len(cm) != Ua.shape[1]:
        raise ControlError(f"chamber_index_map has {len(cm)} entries but U has {Ua.shape[1]} inputs")
    cmap = [() if c is None else (int(c),) if np.ndim(c) == 0 else tuple(int(v) for v in c) for c in cm]
    used = [c for chs in cmap for c in chs]
    if len(set(used)) != len(used):
        raise ControlError(f"a chamber is driven by two inputs in chamber_index_map {cm}")
    nc = (max(used) + 1 if used else 0) if n_chambers is None else int(n_chambers)
    if any(not 0 <= c < nc for c in used):
        raise ControlError(f"chamber indices {used} do not fit {nc} chambers")
    if not 0 <= settle_steps <= Ua.shape[0]:
        raise ControlError(f"settle_steps {settle_steps} is outside the sequence's {Ua.shape[0]} steps")
    return _Program(Ua, float(dt), cmap, nc, after), settle_steps * float(dt)


def program_for(result: VisuoControlResult, chamber_index_map, force: bool = False, **kw):
    """:func:`setpoint_program` of an optimised result; refuses a result that is not ``usable``
    (no better than the zero input, or predicted to hit an obstacle) unless ``force``."""
    if not result.usable and not force:
        raise ControlError(f"refusing to send the inputs for {result.target_name!r}: {result.message} "
                           f"(pass force=True to send them anyway)")
    return setpoint_program(result.U, result.dt, chamber_index_map, settle_steps=result.settle_steps, **kw)


def _frames(a, n: int, what: str) -> np.ndarray:
    f = np.asarray(a, dtype=np.float32)
    if f.ndim != 3 or f.shape[1:] != (n, n):
        raise ControlError(f"the {what} must be (T, {n}, {n}) images (the target's size), got shape {f.shape}")
    return f


class _FramesOnly:
    """A stand-in model for scoring given frames (compare_run): it is never asked to predict."""

    n_inputs = 1
    input_range = (np.zeros(1), np.ones(1))

    def __init__(self, n: int, dt: float):
        self.image_size, self.dt = int(n), float(dt)

    def predict_batch(self, U):
        raise ControlError("compare_run scores given frames; it does not predict")


def compare_run(target: Target, predicted_frames, real_frames, dt: float, obstacles=(),
                obstacle_weight: float = 1.0) -> dict:
    """Predicted vs real (closed through the robot / HIL simulator) against the target, frame by
    frame over the horizon (both stacks start at the horizon start; the real one may run longer,
    extra frames are ignored): thresholded MSE to the next goal in time, each goal's cost, the
    predicted-vs-real mask MSE, and, with obstacles, the penalty curves and collision frames."""
    n = target.image_size
    P = _frames(predicted_frames, n, "predicted frames")
    R = _frames(real_frames, n, "real frames")
    H = P.shape[0]
    if R.shape[0] < H:
        raise ControlError(f"the real run has {R.shape[0]} frames, fewer than the {H} predicted ones: "
                           f"record the whole horizon")
    R = R[:H]
    inp = PiecewiseLinearInputs(1, H, 1, 1.0, settle_steps=0)

    obj = VisuoObjective(_FramesOnly(n, dt), target, inp, obstacles, obstacle_weight)
    cp, cr = obj.curves(P), obj.curves(R)
    pm, rm = cp.pop("masks"), cr.pop("masks")
    pvr = np.count_nonzero(pm ^ rm, axis=(1, 2)) / float(n * n)
    t = np.arange(H) * dt
    return {"t_s": t.tolist(), "key_frames": obj.key_frames,
            "predicted_mse": cp["cost_curve"].tolist(), "real_mse": cr["cost_curve"].tolist(),
            "predicted_goal_costs": cp["goal_costs"], "real_goal_costs": cr["goal_costs"],
            "predicted_cost": cp["total"], "real_cost": cr["total"],
            "predicted_final_mse": float(cp["cost_curve"][-1]), "real_final_mse": float(cr["cost_curve"][-1]),
            "predicted_penalty": cp["penalty_curve"].tolist(), "real_penalty": cr["penalty_curve"].tolist(),
            "predicted_collision_frames": cp["collision_frames"], "real_collision_frames": cr["collision_frames"],
            "predicted_vs_real_mse": pvr.tolist(), "n_frames": H}


def plot_target_prediction_result(path, target_mask, predicted_frame, real_frame=None, cost_curves=None,
                                  dt: float | None = None, obstacles=(), title: str | None = None, *,
                                  robot=None, controller: str = "visuo control", model_hash=None,
                                  when=None) -> Path:
    """PNG: target (cyan) over the predicted frame's and the real frame's robot (red), obstacles
    grey; and the cost curves (a dict name -> per-frame values, or one array: the error to the
    target) against time (s when dt is given, else frames), mean and max in the legend. Stamped
    (:func:`host.plots.stamp`) with ``robot``, ``controller``, ``model_hash``. Written atomically
    (temp file + os.replace)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import error_panel, stamp

    tm = np.asarray(target_mask, bool)
    n = tm.shape[0]
    check_mask(tm, n, "target mask")
    obs = [check_mask(o, n, "obstacle mask") for o in (obstacles or [])]
    panels = [("predicted", predicted_frame)] + ([("real", real_frame)] if real_frame is not None else [])
    curves = {} if cost_curves is None else (cost_curves if isinstance(cost_curves, dict) else {"cost": cost_curves})
    ncol = len(panels) + (1 if curves else 0)
    fig, axes = plt.subplots(1, ncol, figsize=(3.6 * ncol, 3.6), squeeze=False)
    axes = axes[0]
    for ax, (name, fr) in zip(axes, panels):
        f = np.asarray(fr, dtype=np.float32)
        check_mask(np.zeros(f.shape, bool), n, f"{name} frame")
        rm = otsu_mask(f)
        rgb = np.stack([f, f, f], axis=-1) * 0.35 + 0.65
        for o in obs:
            rgb[o] = (0.55, 0.55, 0.55)
        rgb[rm] = (0.85, 0.1, 0.1)
        rgb[tm & ~rm] = (0.1, 0.8, 0.85)
        rgb[tm & rm] = (0.45, 0.2, 0.6)
        ax.imshow(np.clip(rgb, 0, 1), interpolation="nearest")
        mse = np.count_nonzero(rm ^ tm) / tm.size
        ax.set_title(f"{name}: red, target: cyan, both: purple\nmask MSE {mse:.4f}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if curves:
        ax = axes[-1]
        for name, c in curves.items():
            c = np.asarray(c, dtype=float)
            x = np.arange(c.size) * dt if dt else np.arange(c.size)
            error_panel(ax, x, c, name, unit="", lw=1.2)
        ax.set_xlabel("time from horizon start (s)" if dt else "frame")
        ax.set_ylabel("thresholded MSE to next target")
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    return save_figure(fig, path, dpi=100)


# --------------------------------------------------------------------------------------------
# experiments table

ROW_KEYS = ("target", "predicted_mse", "achieved_mse", "optimise_s", "n_evaluations", "note")


def _check_rows(rows) -> list[dict]:
    out = []
    for i, r in enumerate(rows):
        missing = [k for k in ROW_KEYS if k not in r and k not in ("achieved_mse", "note")]
        if missing:
            raise ControlError(f"experiments row {i} lacks {missing} (a row needs {list(ROW_KEYS)})")
        out.append({**{k: r.get(k) for k in ROW_KEYS}, **{k: v for k, v in r.items() if k not in ROW_KEYS}})
    return out


def _fmt(v, spec: str) -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return format(v, spec)


def markdown_table(rows) -> str:
    """The experiments as a Markdown table; achieved_mse None (loop not yet closed) shows as –."""
    rs = _check_rows(rows)
    lines = ["| target | predicted MSE | achieved MSE | optimise (s) | evaluations | note |",
             "|---|---:|---:|---:|---:|---|"]
    for r in rs:
        note = str(r.get("note") or "").replace("|", "/").replace("\n", " ")
        lines.append(f"| {r['target']} | {_fmt(r['predicted_mse'], '.4f')} | {_fmt(r['achieved_mse'], '.4f')} | "
                     f"{_fmt(r['optimise_s'], '.2f')} | {_fmt(r['n_evaluations'], 'd')} | {note} |")
    return "\n".join(lines) + "\n"


def rows_json(rows) -> str:
    """The experiments as JSON (a list of rows; extra keys kept; strict: NaN as null)."""
    return dumps(list(_check_rows(rows)), indent=1)


def write_rows_json(path, rows) -> Path:
    """:func:`rows_json` written atomically."""
    return atomic_write_text(path, rows_json(rows))
