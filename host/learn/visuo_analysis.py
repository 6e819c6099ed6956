"""The seed paper's analyses of a visuo-dynamic model, and the same measures on real frames.

* :func:`decay_analysis` (paper Figure 8): start the LSTM from random hidden states (h, c), feed
  zero input, and measure the MSE of each predicted frame to the final (steady-state) frame over
  time; fit an exponential ``mse(t) ~ A exp(rate t)`` (rate < 0, 1/s) and report the time of a
  99 % drop of that MSE. :func:`decay_from_images` gives the same measure for image sequences of
  the real system (or the simulator) settling after a random input is removed.
* :func:`limit_cycle_analysis` (paper Figure 9): an oscillatory input with Gaussian noise for the
  first seconds, then clean; the MSE of the prediction to the noiseless-input prediction over time
  (its maximum, and when it settles onto the steady cycle). Pass the real system's frames for the
  same noisy and clean inputs to get the same curve for the real system.

Images may be uint8 (0..255) or float in [0, 1]; they are compared in [0, 1] units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from host.learn.errors import DataError, ModelError


def _as_unit(frames, label: str) -> np.ndarray:
    a = np.asarray(frames)
    if a.ndim < 3:
        raise DataError(f"{label}: expected frames (T, H, W), got shape {a.shape}")
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    a = a.astype(np.float32)
    if not np.all(np.isfinite(a)):
        raise DataError(f"{label}: frames hold non-finite values")
    if a.size and (a.min() < -1e-6 or a.max() > 1 + 1e-6):
        raise DataError(f"{label}: float frames must be in [0, 1] (got {a.min():.3g} .. {a.max():.3g}); "
                        "pass uint8 grey levels or scale them")
    return a


def frame_mse(a, b) -> np.ndarray:
    """Per-time-step MSE between two frame sequences (T, H, W) -> (T,)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise DataError(f"frame sequences differ in shape: {a.shape} vs {b.shape}")
    return ((a - b) ** 2).reshape(len(a), -1).mean(1)


# ----------------------------------------------------------------------------------------------
# decay to steady state


@dataclass
class DecayResult:
    """MSE to the steady-state frame over time, averaged over trials, and its exponential fit.

    t (T,) s; mse_mean, mse_min, mse_max (T,); rate: the fitted decay rate (1/s, negative: the
    paper's -2.49 s^-1); t99: time (s) at which the mean MSE first falls to 1 % of its initial
    value (nan if it never does within the sequence); t99_fit = ln(100) / -rate; fit_until: the
    end (s) of the window the fit used; per_trial (n, T).
    """

    t: np.ndarray
    mse_mean: np.ndarray
    mse_min: np.ndarray
    mse_max: np.ndarray
    rate: float
    t99: float
    t99_fit: float
    fit_until: float
    per_trial: np.ndarray = field(repr=False, default=None)

    def summary(self) -> dict:
        return {"rate_per_s": self.rate, "t99_s": self.t99, "t99_fit_s": self.t99_fit,
                "mse0": float(self.mse_mean[0]), "fit_until_s": self.fit_until}


def _decay_from_curves(curves: np.ndarray, dt: float, floor_frac: float = 1e-3) -> DecayResult:
    curves = np.asarray(curves, np.float64)
    mean = curves.mean(0)
    t = np.arange(curves.shape[1]) * dt
    m0 = mean[0]
    if not (m0 > 0):
        return DecayResult(t, mean, curves.min(0), curves.max(0), float("nan"), 0.0, float("nan"), 0.0, curves)
    below = np.nonzero(mean <= 0.01 * m0)[0]
    t99 = float(t[below[0]]) if len(below) else float("nan")
    # fit log(mean) on the window before the curve reaches the floor (where it is numerical noise)
    floor = max(floor_frac * m0, 1e-12)
    under = np.nonzero(mean <= floor)[0]
    end = int(under[0]) if len(under) else len(mean)
    end = max(end, min(3, len(mean)))
    sel = slice(0, end)
    y = np.log(np.maximum(mean[sel], 1e-300))
    if end >= 2:
        slope = float(np.polyfit(t[sel], y, 1)[0])
    else:
        slope = float("nan")
    t99_fit = float(np.log(100.0) / -slope) if slope < 0 else float("inf")
    return DecayResult(t, mean, curves.min(0), curves.max(0), slope, t99, t99_fit, float(t[end - 1]), curves)


def decay_from_images(sequences, dt: float, steady_frames: int = 1) -> DecayResult:
    """The decay measure on frames of a system settling (e.g. the simulator after a random input
    is removed): ``sequences`` a list of (T, H, W) arrays or one (n, T, H, W) array. Each frame
    is compared with the sequence's final frame (the mean of the last ``steady_frames``)."""
    seqs = [sequences] if (isinstance(sequences, np.ndarray) and sequences.ndim == 3) else list(sequences)
    if not seqs:
        raise DataError("decay_from_images needs at least one image sequence")
    T = min(len(s) for s in seqs)
    if T < 3:
        raise DataError(f"image sequences need at least 3 frames (shortest has {T})")
    curves = []
    for i, s in enumerate(seqs):
        a = _as_unit(s, f"sequence {i}")[:T]
        final = a[-steady_frames:].mean(0, keepdims=True)
        curves.append(frame_mse(a, np.broadcast_to(final, a.shape)))
    return _decay_from_curves(np.stack(curves), dt)


def random_hidden_states(model, n: int, seed: int = 0, c_scale: float = 1.0):
    """(h, c), each (n, lstm): h uniform in (-1, 1) (the LSTM's output range), c normal with std
    ``c_scale``."""
    rng = np.random.default_rng(seed)
    H = model.cfg.lstm
    h = rng.uniform(-1.0, 1.0, (n, H)).astype(np.float32)
    c = (rng.standard_normal((n, H)) * c_scale).astype(np.float32)
    return h, c


def decay_analysis(model, n_trials: int = 20, duration_s: float = 10.0, seed: int = 0, c_scale: float = 1.0,
                   u=None) -> DecayResult:
    """The model's decay to steady state from ``n_trials`` random hidden states at zero input
    (or at the constant input ``u`` in Pa). ``duration_s`` must be long enough for the model to
    settle: the final frame is taken as the steady state."""
    T = int(round(duration_s / model.dt))
    if T < 3:
        raise ModelError(f"duration_s {duration_s} is under 3 samples of dt {model.dt}")
    u0 = np.zeros(model.n_inputs, np.float32) if u is None else np.asarray(u, np.float32)
    U = np.broadcast_to(u0, (n_trials, T, model.n_inputs)).copy()
    h0 = random_hidden_states(model, n_trials, seed, c_scale)
    frames = model.predict_batch(U, h0=h0)
    return decay_from_images(list(frames), model.dt)


# ----------------------------------------------------------------------------------------------
# limit cycles


def oscillatory_inputs(duration_s: float, dt: float, period_s: float, u_min, u_max, phases=None) -> np.ndarray:
    """A cyclic input (T, m): each input a sine between its u_min and u_max, shifted by ``phases``
    (rad, default evenly spread over the inputs)."""
    lo, hi = np.asarray(u_min, np.float64), np.asarray(u_max, np.float64)
    m = len(lo)
    ph = np.arange(m) * 2 * np.pi / m if phases is None else np.asarray(phases, np.float64)
    t = np.arange(int(round(duration_s / dt)))[:, None] * dt
    return (lo + (hi - lo) * 0.5 * (1 + np.sin(2 * np.pi * t / period_s + ph))).astype(np.float32)


def make_noisy_inputs(u_clean, noise_std, noise_until_s: float, dt: float, seed: int = 0, u_range=None):
    """``u_clean`` (T, m) plus Gaussian noise of std ``noise_std`` (Pa; a scalar or per input) for
    t < ``noise_until_s``, clipped to ``u_range`` (u_min, u_max) where given. Apply the same
    array to the real system, so model and real see identical noise."""
    u = np.asarray(u_clean, np.float64)
    rng = np.random.default_rng(seed)
    k = min(len(u), int(round(noise_until_s / dt)))
    noisy = u.copy()
    noisy[:k] += rng.standard_normal((k, u.shape[1])) * np.asarray(noise_std, np.float64)
    if u_range is not None:
        noisy = np.clip(noisy, u_range[0], u_range[1])
    return noisy.astype(np.float32)


@dataclass
class LimitCycleResult:
    """MSE over time of the noisy-input frames to the clean-input frames.

    t (T,) s; mse (T,) the model's; max_deviation (max of mse); t_steady: the time (s) after which
    the MSE stays under ``settle_frac`` * max_deviation (nan if never); phase (T,) rad when a
    period was given (for the paper's polar plot); u_noisy: the inputs used; real_* the same for
    the real system's frames where given.
    """

    t: np.ndarray
    mse: np.ndarray
    max_deviation: float
    t_steady: float
    u_noisy: np.ndarray = field(repr=False, default=None)
    phase: np.ndarray | None = field(repr=False, default=None)
    real_mse: np.ndarray | None = field(repr=False, default=None)
    real_max_deviation: float = float("nan")
    real_t_steady: float = float("nan")

    def summary(self) -> dict:
        return {"max_deviation": self.max_deviation, "t_steady_s": self.t_steady,
                "real_max_deviation": self.real_max_deviation, "real_t_steady_s": self.real_t_steady}


def _settle_time(t, mse, settle_frac: float) -> float:
    """The time after which ``mse`` stays at or under ``settle_frac`` times its peak."""
    peak = float(np.max(mse)) if len(mse) else 0.0
    if peak <= 0:
        return 0.0
    above = np.nonzero(mse > settle_frac * peak)[0]
    if not len(above):
        return float(t[0])
    k = above[-1] + 1
    if k >= len(t):
        return float("nan")
    return float(t[k])


def limit_cycle_analysis(model, u_clean, noise_std, noise_until_s: float, seed: int = 0, u_noisy=None,
                         warmup_steps: int = 100, settle_frac: float = 0.05, period_s: float | None = None,
                         real_noisy_images=None, real_clean_images=None) -> LimitCycleResult:
    """The paper's limit-cycle test on ``model``: ``u_clean`` (T, m) Pa, noise of ``noise_std``
    (Pa) for the first ``noise_until_s`` seconds (or the given ``u_noisy``, e.g. the one applied
    to the real robot). Both runs start from the model's rest state after ``warmup_steps`` of zero
    input (the paper prepends 100 zero-input steps). With ``real_noisy_images`` and
    ``real_clean_images`` (T, H, W) of the real system under the same two inputs, the same curve
    is computed for it."""
    u_clean = np.asarray(u_clean, np.float32)
    if u_clean.ndim != 2 or u_clean.shape[1] != model.n_inputs:
        raise ModelError(f"u_clean must be (T, {model.n_inputs}); got {u_clean.shape}")
    if u_noisy is None:
        u_noisy = make_noisy_inputs(u_clean, noise_std, noise_until_s, model.dt, seed, model.u_range)
    u_noisy = np.asarray(u_noisy, np.float32)
    if u_noisy.shape != u_clean.shape:
        raise ModelError(f"u_noisy {u_noisy.shape} must match u_clean {u_clean.shape}")
    h0 = model.rest_state(warmup_steps) if warmup_steps else None
    h0b = None if h0 is None else tuple(np.stack([a, a]) for a in h0)
    frames = model.predict_batch(np.stack([u_clean, u_noisy]), h0=h0b)
    mse = frame_mse(frames[1], frames[0])
    t = np.arange(len(u_clean)) * model.dt
    res = LimitCycleResult(t=t, mse=mse, max_deviation=float(mse.max()),
                           t_steady=_settle_time(t, mse, settle_frac), u_noisy=u_noisy,
                           phase=None if period_s is None else (2 * np.pi * t / period_s) % (2 * np.pi))
    if (real_noisy_images is None) != (real_clean_images is None):
        raise DataError("pass both real_noisy_images and real_clean_images (the real system's frames under "
                        "the noisy and the clean inputs), or neither")
    if real_noisy_images is not None:
        a = _as_unit(real_noisy_images, "real_noisy_images")
        b = _as_unit(real_clean_images, "real_clean_images")
        if len(a) != len(b):
            raise DataError(f"real frame sequences differ in length ({len(a)} vs {len(b)})")
        rm = frame_mse(a, b)
        tr = np.arange(len(rm)) * model.dt
        res.real_mse = rm
        res.real_max_deviation = float(rm.max())
        res.real_t_steady = _settle_time(tr, rm, settle_frac)
    return res


def limit_cycle_from_images(noisy_images, clean_images, dt: float, settle_frac: float = 0.05):
    """(t, mse, max_deviation, t_steady) of real frames under noisy vs clean inputs."""
    a = _as_unit(noisy_images, "noisy_images")
    b = _as_unit(clean_images, "clean_images")
    mse = frame_mse(a, b)
    t = np.arange(len(mse)) * dt
    return t, mse, float(mse.max()), _settle_time(t, mse, settle_frac)


# ----------------------------------------------------------------------------------------------
# figures


def _save_fig(fig, path):
    from host.fileio import save_figure

    return save_figure(fig, path, dpi=90)


def plot_decay(result: DecayResult, path, real: DecayResult | None = None, *, robot=None,
               controller: str = "visuo-analysis: decay", model_hash=None, when=None):
    """The paper's Figure 8 bottom: mean MSE to steady state with min/max bounds (left) and on a
    log scale with the fitted rate (right); ``real`` overlays the real system's curve. Stamped
    (:func:`host.plots.stamp`) with ``robot``, ``controller``, ``model_hash``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import stamp

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for r, name, col in ((result, "model", "C0"), (real, "real", "C1")):
        if r is None:
            continue
        a.plot(r.t, r.mse_mean, col, label=f"{name} mean")
        a.fill_between(r.t, r.mse_min, r.mse_max, color=col, alpha=0.2)
        b.semilogy(r.t, np.maximum(r.mse_mean, 1e-12), col,
                   label=f"{name}: rate {r.rate:.2f} 1/s, 99 % drop at {r.t99:.2f} s")
    a.set_xlabel("t (s)")
    a.set_ylabel("MSE to steady state")
    b.set_xlabel("t (s)")
    a.legend()
    b.legend(fontsize=8)
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    return _save_fig(fig, path)


def plot_limit_cycle(result: LimitCycleResult, path, noise_until_s: float | None = None, *, robot=None,
                     controller: str = "visuo-analysis: limit cycle", model_hash=None, when=None):
    """MSE to the noiseless-input cycle over time (and over the cycle's phase when known).
    Stamped (:func:`host.plots.stamp`) with ``robot``, ``controller``, ``model_hash``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import stamp

    polar = result.phase is not None
    fig = plt.figure(figsize=(10 if polar else 6, 3.8))
    a = fig.add_subplot(1, 2 if polar else 1, 1)
    a.plot(result.t, result.mse, label="model")
    if result.real_mse is not None:
        a.plot(result.t[:len(result.real_mse)], result.real_mse, label="real")
    if noise_until_s is not None:
        a.axvline(noise_until_s, color="k", ls=":", label="noise removed")
    a.set_xlabel("t (s)")
    a.set_ylabel("MSE to noiseless cycle")
    a.legend()
    if polar:
        p = fig.add_subplot(1, 2, 2, projection="polar")
        p.plot(result.phase, result.mse, lw=0.8, label="model")
        if result.real_mse is not None:
            p.plot(result.phase[:len(result.real_mse)], result.real_mse, lw=0.8, label="real")
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    return _save_fig(fig, path)
