"""Neural-ODE forward kinematics from 25 points, and its FNN / NARX baselines (seeds/002).

The paper (Sections II-IV) learns the forward kinematics ``x = f(u)`` of an extensible
tendon arm from only 25 demonstration points as a boundary-value problem: a learned vector
field ``f_theta`` is integrated (torchdiffeq, ``fixed_adams``) from the rest tip ``x_0`` (at
``u = 0``) with the input held constant (``du/dt = 0``, the paper's ``u_0 = u_k``) and the
loss is the boundary error ``|| x_hat(t_k) - x(t_k) ||`` (eq. 7). The Jacobian ``dx/du`` is
taken by central differences (eq. 9). The baselines, trained by MSE on the whole
demonstration set with the same hidden sizes, are an FNN ``u -> x`` and a NARX
``(x_t, u_t) -> x_{t+1}``.

Two NODE vector fields (``NodeConfig.field``):

- ``"paper"``: ``d xi / ds = f_theta(xi, nu)``, ``s`` in [0, 1], ``nu`` (the scaled input)
  constant along the integration: the paper's formulation.
- ``"path"`` (default): ``d xi / ds = M_theta(xi, s nu) nu``: a learned Jacobian field
  integrated along the straight input path from ``u = 0`` to ``u`` (a line integral of
  ``dx/du``), so ``x(u = 0) = x_0`` holds exactly. Same hidden layers; the last layer has
  nine outputs (the 3 x 3 matrix) instead of three.

``xi = (x - x_0) / x_scale`` and ``nu = u / u_scale`` (per-axis scales from the training
points). Everything runs in float64. The trainers take ``device`` ("auto", the default: a CUDA GPU
where torch sees one, else the CPU; "cpu"; "cuda", refused where torch sees none) and report
it (``info["device"]``: "cpu" or the GPU's name, also saved in the model file as
``trained_on``); the trained model is moved back to the CPU, where it predicts and controls.
On the CPU the same seed gives the same weights; the random batches and noise are drawn on the
CPU whatever the device, so a GPU sees the same batches.

Data (:class:`Demonstrations`) are recorded elsewhere: on the simulated tendon arm through the
firmware by :func:`host.loop.node_rig.collect_demonstrations` (slow random input trajectories
within +-3 mm, the paper's demonstration region, at 15 Hz; the inputs the rods reached, the
mocap tip always and the camera's ArUco tip for the samples asked, the 25 training points by
default). This module holds the datasets, the models and their training; it runs no simulator.

Public API::

    from host.loop.node_rig import NodeRig, collect_demonstrations
    with NodeRig(camera=True) as rig:
        demo = collect_demonstrations(rig, n=3000, seed=0, camera_idx=pick_indices(3000, 25, seed=1))
    pts = training_points(demo, 25, tip="camera", seed=1)      # refuses fewer than asked
    node, info = train_node(pts, NodeConfig())
    fnn, _ = train_fnn(demo_train);  narx, _ = train_narx(demo_train)
    node.predict(u) -> x;  node.jacobian(u) -> 3x3 (central differences)
    node.save(path);  load_model(path)
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from host.fileio import atomic_file
from host.learn.devices import device_name, resolve_device, synchronize
from host.learn.errors import DataError, ModelError

__all__ = [
    "Demonstrations", "TrainingPoints", "NodeConfig", "MLPConfig",
    "NodeModel", "FNNModel", "NARXModel",
    "pick_indices", "training_points", "split_demo",
    "train_node", "train_fnn", "train_narx", "central_jacobian", "load_model",
    "DEMO_HALF_RANGE_M", "N_POINTS",
]

FORMAT = "softloop-node-fk"
FORMAT_VERSION = 1
DEMO_HALF_RANGE_M = 3e-3      # paper: rods pulled / pushed up to 3 mm in the demonstrations
N_POINTS = 25                  # paper: only 25 points
HIDDEN = (64, 32, 16)          # paper Table I
DTYPE = torch.float64


# ============================================================================ data

@dataclass
class Demonstrations:
    """A demonstration record at ``rate_hz``: ``u`` (N, 3) m (the inputs the rods were at),
    ``x_mocap`` (N, 3) m (truth), ``x_cam`` (N, 3) m (ArUco; NaN where no frame was taken /
    found), ``x0_mocap`` and ``x0_cam`` the rest tip at ``u = 0``; optionally ``u_setpoint``
    (N, 3) m, the set-points sent at each sample, and ``t`` (N,) s, the sample times."""

    u: np.ndarray
    x_mocap: np.ndarray
    x_cam: np.ndarray
    x0_mocap: np.ndarray
    x0_cam: np.ndarray
    rate_hz: float = 15.0
    robot: str = "tendon_arm"
    u_setpoint: np.ndarray | None = None
    t: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.u)

    def tips(self, tip: str) -> np.ndarray:
        if tip == "mocap":
            return self.x_mocap
        if tip == "camera":
            return self.x_cam
        raise DataError(f"tip source {tip!r}: use 'mocap' or 'camera'")

    def x0(self, tip: str) -> np.ndarray:
        return self.x0_mocap if tip == "mocap" else self.x0_cam

    def subset(self, idx) -> "Demonstrations":
        idx = np.asarray(idx)
        return Demonstrations(self.u[idx], self.x_mocap[idx], self.x_cam[idx], self.x0_mocap,
                              self.x0_cam, self.rate_hz, self.robot,
                              None if self.u_setpoint is None else self.u_setpoint[idx],
                              None if self.t is None else self.t[idx])


@dataclass
class TrainingPoints:
    """The NODE's training set: ``u`` (n, 3), ``x`` (n, 3) and the rest tip ``x0`` (3,)."""

    u: np.ndarray
    x: np.ndarray
    x0: np.ndarray
    tip: str = "camera"


def pick_indices(n: int, k: int, seed: int = 0) -> np.ndarray:
    """``k`` distinct sample indices out of ``n`` (sorted), drawn at random."""
    if k > n:
        raise DataError(f"cannot pick {k} points out of {n} samples: fewer than the points asked for")
    return np.sort(np.random.default_rng(seed).choice(n, size=k, replace=False))


def training_points(demo: Demonstrations, n: int = N_POINTS, tip: str = "camera", seed: int = 0,
                    idx=None) -> TrainingPoints:
    """Exactly ``n`` points from the demonstrations (the paper: 25 drawn at random). With
    ``tip="camera"`` only samples with a camera tip qualify. Refuses when fewer are
    available ("fewer than the points asked for")."""
    X = demo.tips(tip)
    ok = np.flatnonzero(np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(demo.u), axis=1))
    if idx is not None:
        idx = np.asarray(idx)
        ok = np.intersect1d(ok, idx)
    if len(ok) < n:
        raise DataError(f"{len(ok)} usable demonstration points with a {tip} tip: fewer than the points "
                        f"asked for ({n}); record more (for the camera: pass their indices as camera_idx)")
    sel = ok if len(ok) == n else np.sort(np.random.default_rng(seed).choice(ok, size=n, replace=False))
    x0 = demo.x0(tip)
    if not np.all(np.isfinite(x0)):
        raise DataError(f"no {tip} tip at u = 0 (the NODE's initial condition)")
    return TrainingPoints(demo.u[sel].copy(), X[sel].copy(), np.asarray(x0, float).copy(), tip)


def split_demo(demo: Demonstrations, test_fraction: float = 0.2):
    """(train, test): the last ``test_fraction`` of the record held out (a contiguous block,
    so NARX pairs do not leak across)."""
    n = len(demo)
    cut = int(round(n * (1 - test_fraction)))
    return demo.subset(np.arange(cut)), demo.subset(np.arange(cut, n))


# ============================================================================ networks

def _mlp(n_in: int, n_out: int, hidden=HIDDEN) -> nn.Sequential:
    layers = []
    d = n_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ELU()]
        d = h
    layers.append(nn.Linear(d, n_out))
    return nn.Sequential(*layers).to(DTYPE)


def central_jacobian(fun, u, du=1e-4) -> np.ndarray:
    """Central-difference Jacobian (paper eq. 9): column ``i`` is
    ``(f(u + du/2 e_i) - f(u - du/2 e_i)) / du``. ``fun`` maps an (k, m) array of inputs to
    (k, n) outputs; all 2m perturbed inputs go in one batch."""
    u = np.asarray(u, float).ravel()
    m = len(u)
    dus = np.broadcast_to(np.asarray(du, float), (m,))
    E = np.eye(m) * (dus / 2)[:, None]
    U = np.concatenate([u + E, u - E], axis=0)
    Y = np.asarray(fun(U), float)
    return ((Y[:m] - Y[m:]) / dus[:, None]).T


class _Scaled:
    """Common scaling and persistence of the three models."""

    kind = "?"

    def _payload_extra(self) -> dict:
        return {}

    def save(self, path) -> Path:
        """One .pt file (plain types and tensors; loads with weights_only=True). Atomic."""
        path = Path(path)
        p = {"format": FORMAT, "version": FORMAT_VERSION, "kind": self.kind,
             "x0": [float(v) for v in self.x0], "u_scale": [float(v) for v in self.u_scale],
             "x_scale": [float(v) for v in self.x_scale],
             "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()}}
        p.update(self._payload_extra())
        p["trained_on"] = getattr(self, "trained_on", None)  # "cpu" or the GPU's name
        box = getattr(self, "train_box", None)
        if box is not None:
            p["train_box"] = [[float(v) for v in box[0]], [float(v) for v in box[1]]]
        with atomic_file(path, "wb") as f:
            torch.save(p, f)
        return path


@dataclass
class NodeConfig:
    field: str = "path"              # "path" (default) or "paper"; see the module docstring
    iterations: int = 1500           # Adam steps (paper Table I: 7000 with one point a step)
    batch_size: int = 25             # points a step (paper: 1); 25 = the whole set
    lr: float = 1e-3                 # paper Table I
    step_size: float = 0.25          # fixed_adams grid step on s in [0, 1] (0.1: ~8x slower, no better)
    rtol: float = 1e-7               # paper Table I (corrector iterations)
    atol: float = 1e-9               # paper Table I
    adjoint: bool = False            # paper: adjoint sensitivities (memory); direct backprop is faster here
    seed: int = 0
    jac_du_m: float = 1e-4           # central-difference step on u, m


class _NodeFunc(nn.Module):
    def __init__(self, field_kind: str):
        super().__init__()
        self.field = field_kind
        self.net = _mlp(6, 9 if field_kind == "path" else 3)
        self.nu = None

    def forward(self, s, xi):
        nu = self.nu
        if self.field == "path":
            M = self.net(torch.cat([xi, s * nu], dim=-1)).reshape(-1, 3, 3)
            return (M @ nu.unsqueeze(-1)).squeeze(-1)
        return self.net(torch.cat([xi, nu], dim=-1))


class NodeModel(_Scaled):
    """The Neural-ODE forward kinematics ``x = x0 + x_scale * xi(1)``."""

    kind = "node"

    def __init__(self, x0, u_scale, x_scale, cfg: NodeConfig | None = None):
        self.cfg = cfg or NodeConfig()
        if self.cfg.field not in ("path", "paper"):
            raise ModelError(f"NodeConfig.field = {self.cfg.field!r}: use 'path' or 'paper'")
        self.x0 = np.asarray(x0, float)
        self.u_scale = np.asarray(u_scale, float)
        self.x_scale = np.asarray(x_scale, float)
        torch.manual_seed(self.cfg.seed)
        self.func = _NodeFunc(self.cfg.field)
        self.net = self.func  # what gets saved
        self.hidden = HIDDEN

    def _solve(self, nu: torch.Tensor) -> torch.Tensor:
        import torchdiffeq

        self.func.nu = nu
        xi0 = torch.zeros(nu.shape[0], 3, dtype=DTYPE, device=nu.device)
        t = torch.tensor([0.0, 1.0], dtype=DTYPE, device=nu.device)
        solve = torchdiffeq.odeint_adjoint if self.cfg.adjoint else torchdiffeq.odeint
        kw = dict(method="fixed_adams", rtol=self.cfg.rtol, atol=self.cfg.atol,
                  options={"step_size": self.cfg.step_size})
        if self.cfg.adjoint:
            kw["adjoint_params"] = tuple(self.func.parameters())
        with warnings.catch_warnings():
            # rtol / atol of Table I are tighter than the corrector's 4 iterations reach
            warnings.filterwarnings("ignore", message="Functional iteration did not converge")
            return solve(self.func, xi0, t, **kw)[-1]

    def predict(self, u) -> np.ndarray:
        """Tip(s) (k, 3) m for input(s) ``u`` (k, 3) or (3,) m."""
        u = np.asarray(u, float)
        one = u.ndim == 1
        nu = torch.as_tensor(np.atleast_2d(u) / self.u_scale, dtype=DTYPE)
        with torch.no_grad():
            xi = self._solve(nu).numpy()
        x = self.x0 + xi * self.x_scale
        return x[0] if one else x

    def jacobian(self, u, x=None) -> np.ndarray:
        """``dx/du`` (3 x 3) by central differences at ``u`` (``x`` unused: a static map)."""
        return central_jacobian(self.predict, u, self.cfg.jac_du_m)

    def _payload_extra(self) -> dict:
        return {"config": asdict(self.cfg)}


@dataclass
class MLPConfig:
    iterations: int = 4000
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    jac_du_m: float = 1e-4
    x_noise_m: float = 0.0           # NARX: Gaussian noise on the x_t inputs while training (m)


class FNNModel(_Scaled):
    """Baseline FNN ``u -> x`` (MLP 64-32-16 ELU) trained by MSE on the whole set."""

    kind = "fnn"
    n_in = 3

    def __init__(self, x0, u_scale, x_scale, cfg: MLPConfig | None = None):
        self.cfg = cfg or MLPConfig()
        self.x0 = np.asarray(x0, float)
        self.u_scale = np.asarray(u_scale, float)
        self.x_scale = np.asarray(x_scale, float)
        torch.manual_seed(self.cfg.seed)
        self.net = _mlp(self.n_in, 3)

    def _features(self, u, x=None) -> np.ndarray:
        return np.atleast_2d(u) / self.u_scale

    def predict(self, u, x=None) -> np.ndarray:
        u = np.asarray(u, float)
        one = u.ndim == 1
        with torch.no_grad():
            xi = self.net(torch.as_tensor(self._features(u, x), dtype=DTYPE)).numpy()
        out = self.x0 + xi * self.x_scale
        return out[0] if one else out

    def jacobian(self, u, x=None) -> np.ndarray:
        return central_jacobian(lambda U: self.predict(U, None if x is None else
                                                       np.broadcast_to(x, U.shape)), u, self.cfg.jac_du_m)

    def _payload_extra(self) -> dict:
        return {"config": asdict(self.cfg)}


class NARXModel(FNNModel):
    """Baseline NARX ``(x_t, u_t) -> x_{t+1}`` (MLP 64-32-16 ELU) trained by MSE on the whole
    set. ``predict(u, x)`` is the one-step prediction; ``steady(u)`` iterates it to a fixed
    point from ``x0`` (not reliable: it may drift); ``jacobian(u, x)`` at the measured ``x``:
    see ``jacobian_mode``."""

    kind = "narx"
    n_in = 6

    def _features(self, u, x=None) -> np.ndarray:
        if x is None:
            raise ModelError("NARX.predict needs the current tip x (or use steady(u))")
        u2 = np.atleast_2d(u)
        x2 = np.broadcast_to(np.atleast_2d(x), u2.shape)
        return np.concatenate([(x2 - self.x0) / self.x_scale, u2 / self.u_scale], axis=1)

    def steady(self, u, iters: int = 30) -> np.ndarray:
        u = np.asarray(u, float)
        x = np.broadcast_to(self.x0, np.atleast_2d(u).shape).copy()
        for _ in range(iters):
            x = np.atleast_2d(self.predict(np.atleast_2d(u), x))
        return x[0] if u.ndim == 1 else x

    #: "steady" (default): the quasi-static Jacobian of the fixed point x = F(x, u) at the measured
    #: x, (I - dF/dx)^-1 dF/du; "one_step": dF/du (d x_{t+1} / d u_t). From slow demonstrations
    #: x_t and u_t are nearly collinear and dF/du alone is poorly identified.
    jacobian_mode = "steady"

    def jacobian(self, u, x=None) -> np.ndarray:
        if x is None:
            x = self.steady(u)
        Fu = super().jacobian(u, x)
        if self.jacobian_mode == "one_step":
            return Fu
        u = np.asarray(u, float)
        Fx = central_jacobian(lambda X: self.predict(np.broadcast_to(u, X.shape), X), x,
                              0.1 * self.cfg.jac_du_m)
        A = np.eye(3) - Fx
        if np.linalg.cond(A) > 1e8:
            return Fu
        return np.linalg.solve(A, Fu)


# ============================================================================ training

def _scales(u, x, x0):
    u_scale = np.maximum(np.abs(u).max(axis=0), 1e-4)
    x_scale = np.maximum((x - x0).std(axis=0), 2e-4)
    return u_scale, x_scale


def train_node(pts: TrainingPoints, cfg: NodeConfig | None = None, n_required: int = N_POINTS,
               device: str = "auto"):
    """Train the NODE on exactly ``n_required`` points (the paper: 25) with the boundary loss
    ``mean || xi_hat(1) - xi_k ||`` (eq. 7) on ``device`` (see the module docstring). Returns
    (model, info: time_s, train_rmse_m, n_points, iterations, device)."""
    cfg = cfg or NodeConfig()
    dev = resolve_device(device)
    u = np.asarray(pts.u, float)
    x = np.asarray(pts.x, float)
    if u.ndim != 2 or u.shape[1] != 3 or x.shape != u.shape:
        raise DataError(f"training points: u {u.shape} and x {x.shape}, both must be (n, 3)")
    if len(u) < n_required:
        raise DataError(f"{len(u)} training points: fewer than the points asked for ({n_required})")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(x)) and np.all(np.isfinite(pts.x0))):
        raise DataError("training points hold non-finite values (a camera frame without the marker?)")
    u, x = u[:n_required], x[:n_required]
    u_scale, x_scale = _scales(u, x, pts.x0)
    model = NodeModel(pts.x0, u_scale, x_scale, cfg)
    model.func.to(dev)
    nu = torch.as_tensor(u / u_scale, dtype=DTYPE, device=dev)
    xi = torch.as_tensor((x - pts.x0) / x_scale, dtype=DTYPE, device=dev)
    opt = torch.optim.Adam(model.func.parameters(), lr=cfg.lr)
    g = torch.Generator().manual_seed(cfg.seed)  # on the CPU whatever the device: the same batches
    t0 = time.perf_counter()
    n = len(u)
    for _ in range(cfg.iterations):
        if cfg.batch_size >= n:
            bu, bx = nu, xi
        else:
            j = torch.randint(0, n, (cfg.batch_size,), generator=g).to(dev)
            bu, bx = nu[j], xi[j]
        loss = torch.linalg.vector_norm(model._solve(bu) - bx, dim=1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    synchronize(dev)
    dt = time.perf_counter() - t0
    model.func.to("cpu")
    model.func.nu = None
    model.trained_on = device_name(dev)
    model.train_box = (x.min(axis=0), x.max(axis=0))
    err = np.linalg.norm(model.predict(u) - x, axis=1)
    return model, {"time_s": dt, "train_rmse_m": float(np.sqrt(np.mean(err ** 2))), "n_points": n_required,
                   "iterations": cfg.iterations, "device": model.trained_on}


def _train_mlp(model, F, Y, cfg: MLPConfig, noise=None, device: str = "auto"):
    """MSE training of ``model.net`` on ``device``; back on the CPU after. Returns the seconds."""
    dev = resolve_device(device)
    model.net.to(dev)
    Ft = torch.as_tensor(F, dtype=DTYPE, device=dev)
    nz = None if noise is None else torch.as_tensor(noise, dtype=DTYPE, device=dev)
    Yt = torch.as_tensor(Y, dtype=DTYPE, device=dev)
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    g = torch.Generator().manual_seed(cfg.seed)  # on the CPU whatever the device: the same batches
    t0 = time.perf_counter()
    n = len(F)
    for _ in range(cfg.iterations):
        j = torch.randint(0, n, (min(cfg.batch_size, n),), generator=g).to(dev)
        Fj = Ft[j]
        if nz is not None:
            Fj = Fj + torch.randn(Fj.shape, generator=g, dtype=DTYPE).to(dev) * nz
        loss = ((model.net(Fj) - Yt[j]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    synchronize(dev)
    secs = time.perf_counter() - t0
    model.net.to("cpu")
    model.trained_on = device_name(dev)
    return secs


def _check_demo(demo: Demonstrations, tip: str, n_min: int):
    X = demo.tips(tip)
    if len(demo) < n_min:
        raise DataError(f"{len(demo)} demonstration samples: fewer than the points asked for ({n_min})")
    if not np.all(np.isfinite(X)):
        raise DataError(f"the {tip} tips hold NaN (frames without the marker); use tip='mocap' or drop them")
    return X


def train_fnn(demo: Demonstrations, cfg: MLPConfig | None = None, tip: str = "mocap", device: str = "auto"):
    """FNN ``u -> x`` by MSE on the whole demonstration set, on ``device`` (see the module docstring)."""
    cfg = cfg or MLPConfig()
    resolve_device(device)  # refused before the data are checked
    X = _check_demo(demo, tip, 50)
    x0 = demo.x0(tip)
    u_scale, x_scale = _scales(demo.u, X, x0)
    m = FNNModel(x0, u_scale, x_scale, cfg)
    t = _train_mlp(m, demo.u / u_scale, (X - x0) / x_scale, cfg, device=device)
    m.train_box = (X.min(axis=0), X.max(axis=0))
    return m, {"time_s": t, "n_points": len(demo), "device": m.trained_on}


def train_narx(demo: Demonstrations, cfg: MLPConfig | None = None, tip: str = "mocap", device: str = "auto"):
    """NARX ``(x_t, u_t) -> x_{t+1}`` by MSE on the consecutive pairs of the whole set. The
    default config injects 0.3 mm of noise on the ``x_t`` inputs (the camera's level): from
    noise-free slow demonstrations ``x_t`` and ``u_t`` are nearly collinear and the plain fit's
    input Jacobian is wrong enough that the control loop does not converge (measured: 5 mm SSE
    vs 0 with the noise). ``device``: see the module docstring."""
    cfg = cfg or MLPConfig(x_noise_m=3e-4)
    resolve_device(device)  # refused before the data are checked
    X = _check_demo(demo, tip, 50)
    x0 = demo.x0(tip)
    u_scale, x_scale = _scales(demo.u, X, x0)
    m = NARXModel(x0, u_scale, x_scale, cfg)
    F = m._features(demo.u[:-1], X[:-1])
    noise = None
    if cfg.x_noise_m > 0:
        noise = np.concatenate([cfg.x_noise_m / x_scale, np.zeros(3)])
    t = _train_mlp(m, F, (X[1:] - x0) / x_scale, cfg, noise, device=device)
    m.train_box = (X.min(axis=0), X.max(axis=0))
    return m, {"time_s": t, "n_points": len(demo) - 1, "device": m.trained_on}


# ============================================================================ persistence

def load_model(path):
    """A NodeModel / FNNModel / NARXModel from a file written by its ``save``."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such model file")
    try:
        p = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise ModelError(f"{path}: not a SoftLoop NODE/FNN/NARX model file ({type(e).__name__})") from None
    if not isinstance(p, dict) or p.get("format") != FORMAT or p.get("version") != FORMAT_VERSION:
        raise ModelError(f"{path}: not a {FORMAT} v{FORMAT_VERSION} file")
    kind = p.get("kind")
    if kind == "node":
        m = NodeModel(p["x0"], p["u_scale"], p["x_scale"], NodeConfig(**p["config"]))
    elif kind in ("fnn", "narx"):
        cls = FNNModel if kind == "fnn" else NARXModel
        m = cls(p["x0"], p["u_scale"], p["x_scale"], MLPConfig(**p["config"]))
    else:
        raise ModelError(f"{path}: unknown model kind {kind!r}")
    try:
        m.net.load_state_dict(p["state_dict"])
    except RuntimeError as e:
        raise ModelError(f"{path}: weights do not fit the stored config ({e})") from None
    if "train_box" in p:
        m.train_box = (np.array(p["train_box"][0]), np.array(p["train_box"][1]))
    m.trained_on = p.get("trained_on")  # "cpu" or the GPU's name; None in older files
    return m
