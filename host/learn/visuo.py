"""Visuo-dynamic self-model: actuator inputs -> predicted camera frames (torch).

After "Visuo-dynamic self-modelling of soft robotic systems" (the seed paper, Section 2 and its
Figure 2A): the inputs u (scaled to [0, 1] by the input range stored with the model) pass through
a dense layer, an LSTM and a second dense layer, which splits into the mean and log-std heads of a
Gaussian latent (sampled with the reparameterisation trick in training; the mean alone when
predicting, so predictions are deterministic). A dense layer maps the latent to a small image
(C x g x g), and a transposed-CNN decoder upscales it to an ``image_size`` x ``image_size`` grey
image in [0, 1] (sigmoid).

Two additions to the paper's description, both about where training starts, not what the model
can express: a learned per-pixel background logit added before the sigmoid, initialised to the
logit of the training frames' mean image (so epoch 1 starts at the mean-image baseline instead of
spending its first epochs learning the white background), and the log-std head's bias starting at
``logstd_init`` = -3 (sampling noise std ~0.05 rather than 1, which otherwise drowns the latent's
mean early in training).

Training: MSE between predicted and real frames (plus ``cfg.kl_weight`` times the KL divergence of
the latent to N(0, I); 0 by default, so the loss is the paper's plain MSE), Adam, truncated
backpropagation through time: each training trial is cut into contiguous streams, a batch of
streams is run chunk by chunk (``seq_len`` samples), the LSTM state is carried from one chunk to
the next and detached between them; the first ``burn_in`` samples of every stream (started from a
zero state) are left out of the loss. Validation is open-loop over whole validation trials from a
zero hidden state, scored after ``burn_in`` samples.

Public API::

    cfg = VisuoConfig.default()                      # or .tiny() for tests
    res = train_visuo(dataset, cfg, "out/visuo")     # TrainResult(model, history, paths, ...)
    model = res.model                                # a VisuoDynamicModel
    frames = model.predict(u_pa)                     # (T, m) Pa -> (T, H, W) float32 in [0, 1]
    frames = model.predict_batch(U_pa)               # (B, T, m) -> (B, T, H, W)
    model.save("visuo.pt"); model = VisuoDynamicModel.load("visuo.pt")

The paper's analyses (decay to steady state from a random hidden state, limit cycles under noisy
oscillatory inputs) are in :mod:`host.learn.visuo_analysis`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from host.fileio import atomic_file, atomic_write_text, save_figure
from host.jsonout import dumps as json_dumps
from host.learn.devices import DEVICES, DeviceError, device_name
from host.learn.devices import resolve_device as _resolve_device
from host.learn.errors import DataError, ModelError

FORMAT = "softloop-visuo"
FORMAT_VERSION = 1
CHECKPOINT_FORMAT = "softloop-visuo-checkpoint"


class VisuoDeviceError(DeviceError):
    """The asked-for torch device is not available here."""


def _torch():
    return torch


# ----------------------------------------------------------------------------------------------
# configuration


@dataclass
class VisuoConfig:
    """Architecture and training settings of the visuo-dynamic model.

    image_size : side of the square grey frames the model predicts (128, the paper's, or 64 =
        the dataset's frames downsampled with cv2.INTER_AREA; any ``grid * 2**k`` is accepted).
    dense : width of the dense layers before and after the LSTM.
    lstm : width (hidden size) of the LSTM.
    latent : dimension of the Gaussian latent.
    grid, channels : the decoder starts from a ``channels`` x ``grid`` x ``grid`` image.
    decoder_channels : channels after each transposed convolution but the last (which gives 1);
        empty = halve from ``channels`` at every stage, at least 4.
    epochs, batch_size (parallel streams per step), seq_len (truncated BPTT chunk length),
    stream_len (samples per stream; 0 = whole trials), burn_in (samples from a zero state left
    out of the loss), lr (Adam's at epoch 0), lr_decay (factor per epoch: epoch e trains at
    lr * lr_decay**e, whatever the total, so resuming is exact), kl_weight (0 = plain MSE),
    logstd_init (initial bias of the log-std head: the latent's sampling noise starts small),
    time_limit_s (0 = none; else stop after the epoch that passes it: not reproducible across
    machines), seed, device ("auto": a CUDA GPU where torch sees one, else the CPU; "cpu";
    "cuda"), threads (torch CPU threads; 0 = torch's setting). The same seed gives the same
    weights on the CPU; on a GPU close but not bit for bit (its convolution gradients are summed
    in no fixed order).
    """

    image_size: int = 128
    dense: int = 128
    lstm: int = 128
    latent: int = 64
    grid: int = 8
    channels: int = 32
    decoder_channels: tuple = ()
    epochs: int = 60
    batch_size: int = 4
    seq_len: int = 60
    stream_len: int = 300
    burn_in: int = 30
    lr: float = 2e-3
    lr_decay: float = 0.98
    kl_weight: float = 0.0
    logstd_init: float = -3.0
    time_limit_s: float = 0.0
    seed: int = 0
    device: str = "auto"
    threads: int = 0

    @classmethod
    def default(cls) -> "VisuoConfig":
        """The documented default: 128x128 frames, 60 epochs. Measured on the six-input arm's image
        dataset (7 train + 1 val trials of 60 s at 30 Hz; 2 shared CPU cores, torch CPU): 18 min,
        validation MSE 0.0011 after epoch 60 (0.0038 after 10, 0.0020 after 20) against the
        mean-image baseline's 0.0132 on the same frames, the paper's "satisfactory" threshold being
        0.05 (which the mean image alone already meets on these mostly white frames)."""
        return cls()

    @classmethod
    def tiny(cls) -> "VisuoConfig":
        """For tests: 32x32 frames, ~17k weights, well under a second per epoch on small data; on
        the CPU (reproducible bit for bit, and faster than a GPU at this size)."""
        return cls(image_size=32, dense=32, lstm=32, latent=8, grid=8, channels=8, decoder_channels=(8,),
                   epochs=4, batch_size=4, seq_len=20, stream_len=60, burn_in=5, lr=3e-3, lr_decay=1.0,
                   seed=0, device="cpu")

    def replace(self, **kw) -> "VisuoConfig":
        d = asdict(self)
        d.update(kw)
        return VisuoConfig(**d)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["decoder_channels"] = list(self.decoder_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "VisuoConfig":
        names = set(cls.__dataclass_fields__)
        unknown = set(d) - names
        if unknown:
            raise ModelError(f"unknown visuo config fields: {', '.join(sorted(unknown))}")
        d = dict(d)
        d["decoder_channels"] = tuple(d.get("decoder_channels", ()))
        return cls(**d)

    def n_upsamplings(self) -> int:
        k = self.image_size / self.grid
        n = int(round(math.log2(k))) if k >= 2 else 0
        if n < 1 or self.grid * 2 ** n != self.image_size:
            raise ModelError(f"image_size {self.image_size} must be grid ({self.grid}) times a power of two "
                             "(at least 2): e.g. 128 or 64 with grid 8")
        return n

    def stage_channels(self) -> list[int]:
        """Channels of the decoder's input and after every transposed convolution (last is 1)."""
        n = self.n_upsamplings()
        if self.decoder_channels:
            mid = list(self.decoder_channels)
            if len(mid) != n - 1:
                raise ModelError(f"decoder_channels needs {n - 1} entries for {self.grid} -> {self.image_size} "
                                 f"({n} transposed convolutions), got {len(mid)}")
        else:
            mid, c = [], self.channels
            for _ in range(n - 1):
                c = max(4, c // 2)
                mid.append(c)
        return [self.channels, *mid, 1]

    def validate(self) -> "VisuoConfig":
        self.stage_channels()
        for name in ("dense", "lstm", "latent", "grid", "channels", "epochs", "batch_size", "seq_len"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ModelError(f"VisuoConfig.{name} must be a positive integer (got {v!r})")
        if self.burn_in < 0 or self.stream_len < 0:
            raise ModelError("VisuoConfig.burn_in and stream_len must be >= 0")
        if self.stream_len and self.stream_len <= self.burn_in:
            raise ModelError(f"stream_len ({self.stream_len}) must exceed burn_in ({self.burn_in})")
        if not (self.lr > 0):
            raise ModelError(f"VisuoConfig.lr must be positive (got {self.lr})")
        if self.device not in DEVICES:
            raise ModelError(f"VisuoConfig.device must be one of {', '.join(DEVICES)} (got {self.device!r})")
        return self


def resolve_device(name: str):
    """A torch.device for ``name``: "auto" (cuda where torch sees a GPU, else cpu), "cpu", or
    "cuda" only where torch sees a GPU (:class:`VisuoDeviceError` otherwise)."""
    return _resolve_device(name, VisuoDeviceError)


# ----------------------------------------------------------------------------------------------
# the model


class VisuoDynamicModel(nn.Module):
    """See the module docstring. Built with :func:`VisuoDynamicModel`."""

    def __init__(self, cfg: VisuoConfig, u_min, u_max, input_names=(), dt: float = 1 / 30):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        u_min = np.asarray(u_min, dtype=np.float64).ravel()
        u_max = np.asarray(u_max, dtype=np.float64).ravel()
        if u_min.shape != u_max.shape or not np.all(u_max > u_min):
            raise ModelError(f"input range needs u_max > u_min for every input (got {u_min} .. {u_max})")
        self.input_names = list(input_names) or [f"u{i}" for i in range(len(u_min))]
        self.dt = float(dt)
        m = len(u_min)
        self.register_buffer("u_min", torch.tensor(u_min, dtype=torch.float32))
        self.register_buffer("u_scale", torch.tensor(1.0 / (u_max - u_min), dtype=torch.float32))
        self.inp = nn.Sequential(nn.Linear(m, cfg.dense), nn.ReLU())
        self.lstm = nn.LSTM(cfg.dense, cfg.lstm, batch_first=True)
        self.post = nn.Sequential(nn.Linear(cfg.lstm, cfg.dense), nn.ReLU())
        self.mu = nn.Linear(cfg.dense, cfg.latent)
        self.logstd = nn.Linear(cfg.dense, cfg.latent)
        with torch.no_grad():  # start with small sampling noise (std ~0.05), not N(0, 1)
            self.logstd.weight.mul_(0.1)
            self.logstd.bias.fill_(cfg.logstd_init)
        self.to_grid = nn.Linear(cfg.latent, cfg.channels * cfg.grid * cfg.grid)
        ch = cfg.stage_channels()
        layers: list = []
        for i in range(len(ch) - 1):
            layers.append(nn.ConvTranspose2d(ch[i], ch[i + 1], kernel_size=4, stride=2, padding=1))
            if i < len(ch) - 2:
                layers.append(nn.ReLU())
        self.decoder = nn.Sequential(*layers)
        # a per-pixel logit bias (the static background), set by train_visuo to the logit of the
        # training frames' mean image, so training starts at the mean-image baseline and the
        # decoder learns the arm's deviation from it
        self.background = nn.Parameter(torch.zeros(cfg.image_size, cfg.image_size))

    def init_background(self, mean_image: np.ndarray) -> None:
        """Set the background logit to the logit of ``mean_image`` (S, S) in [0, 1]."""
        m = np.clip(np.asarray(mean_image, np.float64), 0.01, 0.99)
        with torch.no_grad():
            self.background.copy_(torch.from_numpy(np.log(m / (1 - m))).float())

    # -- properties
    @property
    def image_size(self) -> int:
        return self.cfg.image_size

    @property
    def n_inputs(self) -> int:
        return int(self.u_min.numel())

    @property
    def u_range(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.u_min.detach().cpu().double().numpy()
        return lo, lo + 1.0 / self.u_scale.detach().cpu().double().numpy()

    @property
    def device(self):
        return self.u_min.device

    # -- core
    def scale(self, u):
        return (u - self.u_min) * self.u_scale

    def latent_stats(self, u_scaled, state=None):
        """(mu, logstd, (h, c)) for scaled inputs (B, T, m)."""
        x = self.inp(u_scaled)
        x, state = self.lstm(x, state)
        x = self.post(x)
        return self.mu(x), self.logstd(x).clamp(-10.0, 4.0), state

    def decode(self, z):
        """Latents (..., latent) -> frames (..., S, S) in [0, 1]."""
        lead = z.shape[:-1]
        g = self.cfg.grid
        x = self.to_grid(z.reshape(-1, z.shape[-1])).view(-1, self.cfg.channels, g, g)
        if not torch.is_grad_enabled():  # prediction: channels-last transposed convs are ~1.5x faster on CPU
            x = x.contiguous(memory_format=torch.channels_last)
        x = torch.sigmoid(self.decoder(x).squeeze(1) + self.background)
        return x.reshape(*lead, self.cfg.image_size, self.cfg.image_size)

    def forward(self, u_scaled, state=None, sample: bool = False, generator=None):
        """Scaled inputs (B, T, m) -> (frames (B, T, S, S), state, kl per element)."""
        mu, logstd, state = self.latent_stats(u_scaled, state)
        if sample:
            eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
            z = mu + eps * logstd.exp()
        else:
            z = mu
        kl = 0.5 * (mu.pow(2) + (2 * logstd).exp() - 1.0 - 2 * logstd).mean()
        return self.decode(z), state, kl

    # -- prediction
    def _state_tensors(self, h0, batch: int):
        if h0 is None:
            return None
        h, c = h0
        hs = []
        for a in (h, c):
            t = torch.as_tensor(np.asarray(a) if not torch.is_tensor(a) else a, dtype=torch.float32,
                                device=self.device)
            if t.dim() == 1:
                t = t.expand(batch, -1)
            if t.dim() == 2:
                t = t.unsqueeze(0)
            if t.shape != (1, batch, self.cfg.lstm):
                raise ModelError(f"h0 entries must be (lstm,), (B, lstm) or (1, B, lstm) with lstm = "
                                 f"{self.cfg.lstm} and B = {batch}; got {tuple(t.shape)}")
            hs.append(t.contiguous())
        return tuple(hs)

    def _check_u(self, u, ndim: int):
        u = np.require(u, np.float32, ["C", "W"])
        if u.ndim != ndim or u.shape[-1] != self.n_inputs:
            want = "(T, m)" if ndim == 2 else "(B, T, m)"
            raise ModelError(f"inputs must be {want} with m = {self.n_inputs} ({', '.join(self.input_names)}); "
                             f"got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ModelError("inputs hold non-finite values")
        return u

    def predict_batch(self, U, h0=None, return_state: bool = False, times=None, chunk: int = 4096):
        """Inputs (B, T, m) in the dataset's units (Pa) -> frames (B, T, S, S) float32 in [0, 1].

        Deterministic (the latent's mean), no gradients. ``h0``: an LSTM state (h, c), each
        (lstm,), (B, lstm) or (1, B, lstm); None = zeros. ``times``: indices of the time steps
        to decode (the LSTM still runs over all T): the decoder is the cost, so a controller
        that scores a few frames asks only for those; the result is then (B, len(times), S, S).
        ``return_state``: also the final state (h, c) as (B, lstm) arrays.
        """
        U = self._check_u(U, 3)
        B, T, _ = U.shape
        with torch.inference_mode():
            u = torch.from_numpy(U).to(self.device)
            mu, _, (h, c) = self.latent_stats(self.scale(u), self._state_tensors(h0, B))
            if times is not None:
                idx = torch.as_tensor(np.asarray(times, dtype=np.int64), device=self.device)
                mu = mu.index_select(1, idx)
            flat = mu.reshape(-1, mu.shape[-1])
            out = torch.empty((flat.shape[0], self.cfg.image_size, self.cfg.image_size),
                               dtype=torch.float32, device=self.device)
            for i in range(0, flat.shape[0], chunk):
                out[i:i + chunk] = self.decode(flat[i:i + chunk])
            frames = out.view(B, mu.shape[1], self.cfg.image_size, self.cfg.image_size).cpu().numpy()
        if return_state:
            return frames, (h[0].cpu().numpy(), c[0].cpu().numpy())
        return frames

    def predict(self, u, h0=None, return_state: bool = False, times=None):
        """Inputs (T, m) in Pa -> frames (T, S, S) float32 in [0, 1] (see :meth:`predict_batch`);
        with ``return_state`` also the final LSTM state (h, c), each (lstm,)."""
        u = self._check_u(u, 2)
        if h0 is not None:
            h0 = tuple(np.asarray(a.detach().cpu() if torch.is_tensor(a) else a).reshape(1, -1) for a in h0)
        res = self.predict_batch(u[None], h0=h0, return_state=return_state, times=times)
        if return_state:
            frames, (h, c) = res
            return frames[0], (h[0], c[0])
        return res[0]

    def rest_state(self, n_steps: int = 300, u=None):
        """The LSTM state (h, c) after ``n_steps`` of a constant input (zeros by default) from a
        zero state: the paper's alternative to prepending 100 zero-input steps to every motion."""
        u0 = np.zeros(self.n_inputs, np.float32) if u is None else np.asarray(u, np.float32)
        U = np.broadcast_to(u0, (n_steps, self.n_inputs))
        _, st = self.predict(U, return_state=True, times=[n_steps - 1])
        return st

    # -- persistence
    def to_payload(self) -> dict:
        lo, hi = self.u_range
        return {"format": FORMAT, "version": FORMAT_VERSION, "config": self.cfg.to_dict(),
                "u_min": [float(x) for x in lo], "u_max": [float(x) for x in hi],
                "input_names": list(self.input_names), "dt": self.dt, "image_size": self.image_size,
                "trained_on": getattr(self, "trained_on", None),
                "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()}}

    def save(self, path) -> Path:
        """One .pt file (torch.save of plain types and tensors; loads with weights_only=True)
        holding the config, input range and names, image size, dt and the weights. Atomic."""
        path = Path(path)
        _atomic_torch_save(self.to_payload(), path)
        return path

    @classmethod
    def from_payload(cls, p: dict, source: str = "payload", device: str = "cpu"):
        if not isinstance(p, dict) or p.get("format") != FORMAT:
            raise ModelError(f"{source}: not a SoftLoop visuo-dynamic model (format "
                             f"{p.get('format') if isinstance(p, dict) else type(p).__name__!r}, "
                             f"expected {FORMAT!r})")
        if p.get("version") != FORMAT_VERSION:
            raise ModelError(f"{source}: visuo model format version {p.get('version')} (this code reads "
                             f"{FORMAT_VERSION})")
        cfg = VisuoConfig.from_dict(p["config"])
        cfg.device = device
        model = cls(cfg, p["u_min"], p["u_max"], p.get("input_names", ()), p.get("dt", 1 / 30))
        try:
            model.load_state_dict(p["state_dict"])
        except RuntimeError as e:
            raise ModelError(f"{source}: weights do not fit the stored config ({e})") from None
        model.trained_on = p.get("trained_on")  # "cpu" or the GPU's name; None in older files
        model.eval()
        return model.to(resolve_device(device))

    @classmethod
    def load(cls, path, device: str = "cpu"):
        """Read a file written by :meth:`save`; refuses any other kind of file."""
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        try:
            p = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unreadable file
            raise ModelError(f"{path}: not a SoftLoop visuo-dynamic model file (torch could not read it: "
                             f"{type(e).__name__})") from None
        return cls.from_payload(p, str(path), device)



#: the wrapper name the issue uses: the module itself carries predict / save / load
VisuoModel = VisuoDynamicModel


def load_model(path, device: str = "cpu") -> VisuoDynamicModel:
    """A :class:`VisuoDynamicModel` from a file written by its ``save``."""
    return VisuoDynamicModel.load(path, device)


# ----------------------------------------------------------------------------------------------
# files


def _atomic_torch_save(obj, path: Path) -> None:
    """torch.save ``obj`` to ``path`` whole or not at all: a temporary file renamed into place."""
    torch = _torch()
    with atomic_file(path, "wb", durable=True) as f:
        torch.save(obj, f)



# ----------------------------------------------------------------------------------------------
# data


def _check_frames(shape, dtype, image_size: int, label: str) -> None:
    """Refuses frames of ``shape`` / ``dtype`` the model cannot learn at ``image_size``."""
    shape = tuple(shape)
    if len(shape) == 4 and shape[-1] in (3, 4):
        raise DataError(f"{label}: frames have {shape[-1]} colour channels (shape {shape}); the visuo "
                        "model predicts grey frames: convert to (N, H, W) grey first (e.g. cv2.cvtColor "
                        "with COLOR_RGB2GRAY)")
    if len(shape) != 3:
        raise DataError(f"{label}: frames must be (N, H, W) grey, got shape {shape}")
    if np.dtype(dtype) != np.uint8:
        raise DataError(f"{label}: frames must be uint8 grey levels, got {dtype}")
    _, h, w = shape
    if h != w:
        raise DataError(f"{label}: frames are {h}x{w}, not square; crop them to a square first")
    if h % image_size:
        raise DataError(f"{label}: frames are {h}x{w}, which cannot be downsampled to the model's "
                        f"{image_size}x{image_size} (the side must be a multiple of {image_size}); use "
                        "128x128 or 64x64 frames or set VisuoConfig.image_size")


def prepare_images(images: np.ndarray, image_size: int, label: str = "images") -> np.ndarray:
    """uint8 (N, H, W) grey frames -> uint8 (N, S, S), downsampled with cv2.INTER_AREA where
    H = W is a multiple of S. Refuses RGB, non-square frames and sizes that are not multiples."""
    im = np.asarray(images)
    _check_frames(im.shape, im.dtype, image_size, label)
    n, h, w = im.shape
    if h == image_size:
        return im
    import cv2

    out = np.empty((n, image_size, image_size), np.uint8)
    for i in range(n):
        out[i] = cv2.resize(im[i], (image_size, image_size), interpolation=cv2.INTER_AREA)
    return out


class LazyPreparedFrames:
    """A trial's frames read from a lazy source (a dataset's :class:`~host.learn.datasets.LazyFrames`,
    HDF5) and brought to the model's size (:func:`prepare_images`) only when sliced: training reads
    one batch of streams at a time, so the dataset never sits whole in memory. ``frames[a:b]`` and
    ``frames[k]`` give uint8 ndarrays at ``image_size``; shapes are checked when it is made."""

    def __init__(self, frames, image_size: int, label: str = "images"):
        _check_frames(frames.shape, frames.dtype, image_size, label)
        self._src = frames
        self._size = int(image_size)
        self._label = label
        self.shape = (len(frames), self._size, self._size)
        self.dtype = np.dtype(np.uint8)
        self.ndim = 3

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key) -> np.ndarray:
        if isinstance(key, (int, np.integer)):
            k = int(key) + (len(self) if key < 0 else 0)
            if not 0 <= k < len(self):
                raise IndexError(f"frame {key} out of range for {len(self)} frames")
            return prepare_images(self._src[k:k + 1], self._size, self._label)[0]
        if not isinstance(key, slice):
            raise TypeError("frames are read by an index or a slice of samples")
        return prepare_images(self._src[key], self._size, self._label)

    def __array__(self, dtype=None, copy=None):
        out = self[:]
        return out if dtype is None else out.astype(dtype)


#: frames read at a time where a lazy trial is summed whole (the mean image)
_BLOCK_FRAMES = 256


def _blocks(im):
    """``im`` itself when in memory, else slices of :data:`_BLOCK_FRAMES` frames."""
    if isinstance(im, np.ndarray):
        yield im
        return
    for s in range(0, len(im), _BLOCK_FRAMES):
        yield im[s:s + _BLOCK_FRAMES]


def _check_dataset(ds, image_size: int):
    """(train [(u, img)], val [(u, img)]) with images at ``image_size``; DataError when unusable.
    ``img`` is a uint8 array, or a :class:`LazyPreparedFrames` where the dataset's frames are
    read lazily (an HDF5 dataset)."""
    ds.validate()
    missing = [f"{i} ({tr.name or 'unnamed'})" for i, tr in enumerate(ds.trials) if tr.images is None]
    if missing:
        raise DataError(f"the dataset has no camera images for trial(s) {', '.join(missing)}; the visuo-dynamic "
                        "model learns frames from inputs: collect a dataset with images (one grey frame "
                        "per sample)")
    out = {"train": [], "val": []}
    for i, tr in enumerate(ds.trials):
        label = f"trial {i} ({tr.name or 'unnamed'}) images"
        if isinstance(tr.images, np.ndarray):
            img = prepare_images(tr.images, image_size, label)
        else:  # read on demand (HDF5): checked now, read batch by batch
            img = LazyPreparedFrames(tr.images, image_size, label)
        out[tr.split].append((np.asarray(tr.u, np.float32), img))
    if not out["val"]:
        raise DataError("the dataset has no validation trials (split 'val'); the visuo model is scored "
                        "open-loop on whole validation trials")
    return out["train"], out["val"]


def mean_image(trials) -> np.ndarray:
    """The mean frame (S, S) in [0, 1] of [(u, images)] trials (lazy ones read in blocks: the
    sum of uint8 levels in float64 is exact, so the mean is the same read whole or in blocks)."""
    acc = np.zeros(trials[0][1].shape[1:], np.float64)
    n = 0
    for _, im in trials:
        for block in _blocks(im):
            acc += block.sum(0, dtype=np.float64)
            n += len(block)
    return acc / n / 255.0


def mean_image_baseline(train, val, burn_in: int = 0) -> float:
    """MSE on the validation frames (after ``burn_in``) of the training frames' mean image."""
    mean = mean_image(train)
    se, cnt = 0.0, 0
    for _, im in val:
        x = np.asarray(im[burn_in:]).astype(np.float64) / 255.0  # one validation trial at a time
        se += float(((x - mean) ** 2).sum())
        cnt += x.size
    return se / cnt


def _make_streams(train, stream_len: int, burn_in: int, rng: np.random.Generator):
    """Contiguous pieces (trial index, start) of the training trials, with a random offset."""
    streams = []
    for k, (u, _) in enumerate(train):
        n = len(u)
        if not stream_len or stream_len >= n:
            streams.append((k, 0, n))
            continue
        off = int(rng.integers(0, stream_len))
        # pieces [off + j*L, off + (j+1)*L) plus the head [0, off) when long enough
        if off > burn_in + 1:
            streams.append((k, 0, off))
        s = off
        while s + stream_len <= n:
            streams.append((k, s, s + stream_len))
            s += stream_len
        if n - s > burn_in + 1:
            streams.append((k, s, n))
    return streams


# ----------------------------------------------------------------------------------------------
# training


@dataclass
class TrainResult:
    model: object
    history: list[dict]
    paths: dict = field(default_factory=dict)  # checkpoint, model, history, frames
    baseline_mean_image_mse: float = float("nan")
    config: VisuoConfig | None = None
    device: str = "cpu"        # the torch device type it trained on: "cpu" or "cuda"
    device_name: str = "cpu"   # "cpu" or the GPU's name (torch.cuda.get_device_name)

    @property
    def val_mse(self) -> float:
        return self.history[-1]["val_mse"] if self.history else float("nan")


def _set_seed(seed: int):
    torch = _torch()
    torch.manual_seed(seed)
    np.random.seed(seed % (2 ** 32))


def _val_mse(model, val, burn_in: int, dev) -> float:
    torch = _torch()
    se, cnt = 0.0, 0
    model.eval()
    with torch.inference_mode():
        for u, im in val:
            pred = model.predict(u)
            x = np.asarray(im[burn_in:]).astype(np.float32) / 255.0  # one validation trial at a time
            se += float(((pred[burn_in:] - x).astype(np.float64) ** 2).sum())
            cnt += x.size
    return se / max(cnt, 1)


def _train_epoch(model, opt, train, cfg: VisuoConfig, epoch: int, dev, bar=None) -> float:
    torch = _torch()
    model.train()
    rng = np.random.default_rng([cfg.seed, epoch, 1])
    gen = torch.Generator(device=dev)
    gen.manual_seed(int(cfg.seed) * 1_000_003 + epoch)
    streams = _make_streams(train, cfg.stream_len, cfg.burn_in, rng)
    order = rng.permutation(len(streams))
    if bar is not None:
        bar.reset(total=math.ceil(len(streams) / cfg.batch_size))
    se, cnt = 0.0, 0
    for b0 in range(0, len(order), cfg.batch_size):
        group = [streams[i] for i in order[b0:b0 + cfg.batch_size]]
        L = max(e - s for _, s, e in group)
        B = len(group)
        u = np.zeros((B, L, train[0][0].shape[1]), np.float32)
        y = np.zeros((B, L, cfg.image_size, cfg.image_size), np.uint8)
        w = np.zeros((B, L), np.float32)
        for j, (k, s, e) in enumerate(group):
            u[j, :e - s] = train[k][0][s:e]
            y[j, :e - s] = train[k][1][s:e]
            w[j, cfg.burn_in:e - s] = 1.0
        ut = model.scale(torch.from_numpy(u).to(dev))
        yt = torch.from_numpy(y).to(dev)
        wt = torch.from_numpy(w).to(dev)
        state = None
        for c0 in range(0, L, cfg.seq_len):
            c1 = min(L, c0 + cfg.seq_len)
            wc = wt[:, c0:c1]
            frames, state, kl = model(ut[:, c0:c1], state, sample=True, generator=gen)
            state = tuple(s.detach() for s in state)
            nw = float(wc.sum())
            if nw == 0:
                continue
            target = yt[:, c0:c1].float() / 255.0
            err = ((frames - target) ** 2).mean(dim=(2, 3))
            mse = (err * wc).sum() / nw
            loss = mse + cfg.kl_weight * kl if cfg.kl_weight else mse
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            se += float(mse.detach()) * nw
            cnt += nw
        if bar is not None:
            bar.update(1)
            bar.set_postfix(train_mse=f"{se / max(cnt, 1):.5f}")
    return se / max(cnt, 1)


def _n_batches(train, cfg) -> int:
    return math.ceil(len(_make_streams(train, cfg.stream_len, cfg.burn_in, np.random.default_rng([cfg.seed, 0, 1])))
                     / cfg.batch_size)


def save_frames_png(model, u, images, path, n_times: int = 6, burn_in: int = 0, title: str = "", *,
                    robot=None, controller: str = "visuo-dynamic model, validation frames", model_hash=None,
                    when=None) -> Path:
    """A two-row grid: predicted (top) against real (bottom) frames at ``n_times`` time points;
    stamped (:func:`host.plots.stamp`) with ``robot``, ``controller``, ``model_hash``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import stamp

    pred = model.predict(u)
    real = np.asarray(images).astype(np.float32) / 255.0
    T = len(u)
    idx = np.linspace(burn_in, T - 1, n_times).round().astype(int)
    fig, axes = plt.subplots(2, n_times, figsize=(2 * n_times, 4.4))
    for j, k in enumerate(idx):
        for r, (arr, name) in enumerate(((pred, "predicted"), (real, "real"))):
            ax = axes[r, j]
            ax.imshow(arr[k], cmap="gray", vmin=0, vmax=1)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t = {k * model.dt:.1f} s", fontsize=9)
            if j == 0:
                ax.set_ylabel(name)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    return save_figure(fig, path, dpi=80)




def train_visuo(dataset, cfg: VisuoConfig | None = None, out_dir="out/visuo", resume: bool = False,
                progress: bool = True, u_range=None, frames_png: bool = True) -> TrainResult:
    """Train a :class:`VisuoDynamicModel` on ``dataset``'s images.

    ``u_range``: (u_min, u_max) per input for the [0, 1] scaling; default the training inputs'
    range. Each epoch writes ``checkpoint.pt`` (model, optimiser, history; atomically) and
    ``history.json`` in ``out_dir``; at the end ``model.pt`` and ``frames.png`` (predicted against
    real frames of the first validation trial). ``resume=True`` continues from ``checkpoint.pt``
    (the same result as an uninterrupted run: every epoch's shuffling and noise derive from
    (seed, epoch)), training up to ``cfg.epochs``.

    ``cfg.device`` "auto" trains on a CUDA GPU where torch sees one, else the CPU; the device used
    is in the result (``device``, ``device_name``), ``history.json`` and the model file
    (``trained_on``). A dataset loaded from HDF5 (frames read lazily) is read one batch of
    streams at a time, never whole; it trains to the same weights as the same data in memory.
    """
    torch = _torch()
    cfg = (cfg or VisuoConfig.default()).validate()
    dev = resolve_device(cfg.device)
    dev_name = device_name(dev)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    train, val = _check_dataset(dataset, cfg.image_size)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "checkpoint.pt"
    paths = {"checkpoint": ckpt_path, "history": out_dir / "history.json", "model": out_dir / "model.pt",
             "frames": out_dir / "frames.png"}
    if u_range is None:
        allu = np.concatenate([u for u, _ in train])
        lo, hi = allu.min(0).astype(np.float64), allu.max(0).astype(np.float64)
        hi = np.where(hi > lo, hi, lo + 1.0)
    else:
        lo, hi = (np.asarray(a, np.float64) for a in u_range)
    baseline = mean_image_baseline(train, val, cfg.burn_in)

    _set_seed(cfg.seed)
    Model = VisuoDynamicModel
    model = Model(cfg, lo, hi, dataset.input_names, dataset.dt)
    model.init_background(mean_image(train))
    model = model.to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    history: list[dict] = []
    start_epoch = 0
    if resume:
        if not ckpt_path.is_file():
            raise ModelError(f"{ckpt_path}: no checkpoint to resume from (train without resume first)")
        ck = torch.load(ckpt_path, map_location=dev, weights_only=True)
        if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
            raise ModelError(f"{ckpt_path}: not a visuo training checkpoint")
        old = VisuoConfig.from_dict(ck["config"])
        diff = [k for k in cfg.to_dict() if k not in ("epochs", "device", "threads", "time_limit_s")
                and cfg.to_dict()[k] != old.to_dict()[k]]
        if diff:
            raise ModelError(f"{ckpt_path}: the checkpoint was trained with other settings ({', '.join(diff)}); "
                             "resume with the same config (only epochs may grow) or start afresh")
        model = Model.from_payload(ck["model"], str(ckpt_path), cfg.device)
        model.cfg = cfg
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        opt.load_state_dict(ck["optimizer"])
        history = list(ck["history"])
        start_epoch = int(ck["epoch"])

    nb = _n_batches(train, cfg)
    t_start = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs):
        if cfg.time_limit_s and time.perf_counter() - t_start > cfg.time_limit_s:
            break
        t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = cfg.lr * cfg.lr_decay ** epoch
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=nb, desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False)
        try:
            tr_mse = _train_epoch(model, opt, train, cfg, epoch, dev, bar)
            v_mse = _val_mse(model, val, cfg.burn_in, dev)
        finally:
            if bar is not None:
                bar.close()
        secs = time.perf_counter() - t0
        history.append({"epoch": epoch + 1, "train_mse": tr_mse, "val_mse": v_mse, "seconds": secs})
        if progress:
            print(f"epoch {epoch + 1}/{cfg.epochs}: train MSE {tr_mse:.5f}, val MSE {v_mse:.5f} "
                  f"(mean-image baseline {baseline:.5f}), {secs:.1f} s", flush=True)
        _atomic_torch_save({"format": CHECKPOINT_FORMAT, "epoch": epoch + 1, "config": cfg.to_dict(),
                            "model": model.to_payload(), "optimizer": opt.state_dict(), "history": history},
                           ckpt_path)
        atomic_write_text(paths["history"], json_dumps(
            {"baseline_mean_image_mse": baseline, "config": cfg.to_dict(), "device": dev.type,
             "device_name": dev_name, "history": history}, indent=1))
    model.eval()
    model.trained_on = dev_name
    model.save(paths["model"])
    if frames_png:
        u, im = val[0]
        save_frames_png(model, u, im, paths["frames"], burn_in=cfg.burn_in, robot=getattr(dataset, "robot", None),
                        controller=f"train visuo, {len(history)} epochs, seed {cfg.seed}",
                        title=f"validation: predicted (top) vs real (bottom); val MSE "
                              f"{history[-1]['val_mse']:.4f} (mean image {baseline:.4f})" if history else "")
    return TrainResult(model=model, history=history, paths=paths, baseline_mean_image_mse=baseline, config=cfg,
                       device=dev.type, device_name=dev_name)
