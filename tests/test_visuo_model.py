"""The visuo-dynamic self-model (host.learn.visuo) and the paper's analyses (visuo_analysis)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from host.learn.datasets import Dataset, Trial  # noqa: E402
from host.learn.errors import DataError, ModelError  # noqa: E402
from host.errors import OutputError  # noqa: E402
from host.learn.visuo import (  # noqa: E402
    VisuoConfig,
    VisuoDeviceError,
    VisuoDynamicModel,
    _atomic_torch_save,
    resolve_device,
    train_visuo,
)
from host.learn.visuo_analysis import (  # noqa: E402
    decay_analysis,
    decay_from_images,
    limit_cycle_analysis,
    make_noisy_inputs,
    oscillatory_inputs,
)

DT = 1 / 30
PMAX = 50_000.0


def bar_frames(pos: np.ndarray, size: int = 32, width: int = 8) -> np.ndarray:
    """Black vertical bars on white, column = pos in [0, 1] across the frame."""
    n = len(pos)
    im = np.full((n, size, size), 255, np.uint8)
    cols = np.round(pos * (size - width)).astype(int)
    for k, c in enumerate(cols):
        im[k, 4:size - 4, c:c + width] = 0
    return im


def synthetic_dataset(n_train: int = 4, n_val: int = 1, n: int = 240, size: int = 32, seed: int = 0,
                      tau: float = 0.2) -> Dataset:
    """Two inputs (Pa); a bar whose position follows a first-order lag of (u0 + 0.2 u1) / 1.2P."""
    rng = np.random.default_rng(seed)
    trials = []
    for i in range(n_train + n_val):
        u = np.zeros((n, 2))
        k = 0
        while k < n:
            d = int(rng.integers(10, 30))
            u[k:k + d] = rng.uniform(0, PMAX, 2)
            k += d
        target = (u[:, 0] + 0.2 * u[:, 1]) / (1.2 * PMAX)
        pos = np.zeros(n)
        a = DT / tau
        for k in range(1, n):
            pos[k] = pos[k - 1] + a * (target[k - 1] - pos[k - 1])
        t = np.arange(n) * DT
        trials.append(Trial(t=t, u=u, y=pos[:, None], name=f"s{i}", split="train" if i < n_train else "val",
                            images=bar_frames(pos, size)))
    return Dataset(trials=trials, dt=DT, robot="bar", input_names=["p0", "p1"], output_names=["pos"])


@pytest.fixture(scope="module")
def ds():
    return synthetic_dataset()


@pytest.fixture(scope="module")
def trained(ds, tmp_path_factory):
    cfg = VisuoConfig.tiny().replace(epochs=16)
    return train_visuo(ds, cfg, tmp_path_factory.mktemp("trained"), progress=False)


def _weights(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def _same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# ---------------------------------------------------------------------------------------------


def test_shapes_and_range():
    cfg = VisuoConfig.tiny()
    m = VisuoDynamicModel(cfg, [0, 0, 0], [PMAX] * 3, ["a", "b", "c"], DT)
    assert (m.image_size, m.n_inputs, m.dt) == (32, 3, DT)
    u = np.random.default_rng(0).uniform(0, PMAX, (25, 3))
    f = m.predict(u)
    assert f.shape == (25, 32, 32) and f.dtype == np.float32
    assert f.min() >= 0 and f.max() <= 1
    fb, (h, c) = m.predict_batch(np.stack([u, u, u]), return_state=True)
    assert fb.shape == (3, 25, 32, 32) and h.shape == (3, cfg.lstm) and c.shape == (3, cfg.lstm)
    assert m.predict_batch(u[None], times=[0, 24]).shape == (1, 2, 32, 32)
    with pytest.raises(ModelError, match="m = 3"):
        m.predict(u[:, :2])
    for size in (64, 128):
        big = VisuoDynamicModel(VisuoConfig.default().replace(image_size=size), [0] * 6, [PMAX] * 6)
        assert big.predict(np.zeros((2, 6))).shape == (2, size, size)
    with pytest.raises(ModelError, match="power of two"):
        VisuoConfig(image_size=100).validate()


def test_device_cuda_refused_without_gpu():
    if torch.cuda.is_available():
        assert resolve_device("cuda").type == "cuda"
    else:
        with pytest.raises(VisuoDeviceError, match="no CUDA"):
            resolve_device("cuda")


def test_training_beats_mean_image_baseline(trained):
    h = trained.history
    assert [r["epoch"] for r in h] == list(range(1, 17))
    base = trained.baseline_mean_image_mse
    assert base > 0.02  # the moving bar is not explained by one image
    assert h[-1]["val_mse"] < 0.6 * base, (h[-1]["val_mse"], base)
    assert h[-1]["val_mse"] < h[0]["val_mse"]
    for p in ("checkpoint", "model", "history", "frames"):
        assert trained.paths[p].is_file(), p
    hist = json.loads(trained.paths["history"].read_text())
    assert hist["history"][-1]["val_mse"] == h[-1]["val_mse"]
    assert set(hist["history"][0]) == {"epoch", "train_mse", "val_mse", "seconds"}
    assert trained.paths["frames"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_predict_batch_matches_predict(trained):
    m = trained.model
    rng = np.random.default_rng(1)
    U = rng.uniform(0, PMAX, (3, 40, 2))
    fb = m.predict_batch(U)
    for b in range(3):
        np.testing.assert_allclose(fb[b], m.predict(U[b]), atol=1e-5)
    # carrying the state: two halves == the whole
    f1, st = m.predict(U[0, :20], return_state=True)
    f2 = m.predict(U[0, 20:], h0=st)
    np.testing.assert_allclose(np.concatenate([f1, f2]), fb[0], atol=1e-5)


def test_save_load_round_trip(trained, tmp_path):
    m = trained.model
    p = m.save(tmp_path / "v.pt")
    m2 = VisuoDynamicModel.load(p)
    U = np.random.default_rng(2).uniform(0, PMAX, (2, 30, 2))
    np.testing.assert_array_equal(m.predict_batch(U), m2.predict_batch(U))
    assert m2.input_names == ["p0", "p1"] and m2.dt == DT and m2.image_size == 32
    np.testing.assert_allclose(m2.u_range[1], m.u_range[1])
    # other kinds of file are refused
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ModelError, match="not a SoftLoop visuo"):
        VisuoDynamicModel.load(tmp_path / "x.npz")
    torch.save({"format": "something-else"}, tmp_path / "o.pt")
    with pytest.raises(ModelError, match="not a SoftLoop visuo"):
        VisuoDynamicModel.load(tmp_path / "o.pt")
    with pytest.raises(ModelError, match="not a SoftLoop visuo"):
        VisuoDynamicModel.load(trained.paths["checkpoint"])


def test_deterministic_and_resume_equivalent(ds, tmp_path):
    small = ds.subset([ds.trials[0], ds.val[0]])
    cfg = VisuoConfig.tiny().replace(epochs=4)
    a = train_visuo(small, cfg, tmp_path / "a", progress=False, frames_png=False)
    b = train_visuo(small, cfg, tmp_path / "b", progress=False, frames_png=False)
    assert _same(_weights(a.model), _weights(b.model))
    assert [r["val_mse"] for r in a.history] == [r["val_mse"] for r in b.history]
    c = train_visuo(small, cfg.replace(seed=1), tmp_path / "c", progress=False, frames_png=False)
    assert not _same(_weights(a.model), _weights(c.model))
    # 2 epochs, then resume to 4 == 4 straight
    train_visuo(small, cfg.replace(epochs=2), tmp_path / "r", progress=False, frames_png=False)
    r = train_visuo(small, cfg, tmp_path / "r", resume=True, progress=False, frames_png=False)
    assert _same(_weights(a.model), _weights(r.model))
    assert [h["val_mse"] for h in r.history] == [h["val_mse"] for h in a.history]
    with pytest.raises(ModelError, match="other settings"):
        train_visuo(small, cfg.replace(lr=1e-2), tmp_path / "r", resume=True, progress=False)
    with pytest.raises(ModelError, match="no checkpoint"):
        train_visuo(small, cfg, tmp_path / "none", resume=True, progress=False)


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    target = tmp_path / "checkpoint.pt"
    _atomic_torch_save({"format": "x", "v": 1}, target)
    real_save = torch.save

    def failing_save(obj, f, *a, **k):
        f.write(b"partial bytes")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", failing_save)
    # the writer's OSError becomes the package's one-line OutputError, naming the file
    with pytest.raises(OutputError, match=r"cannot write .*checkpoint\.pt: disk full"):
        _atomic_torch_save({"format": "x", "v": 2}, target)
    monkeypatch.setattr(torch, "save", real_save)
    assert os.listdir(tmp_path) == ["checkpoint.pt"]  # no temp file left behind
    assert torch.load(target, weights_only=True)["v"] == 1  # the old checkpoint is intact


def test_bad_datasets_refused(ds, tmp_path):
    cfg = VisuoConfig.tiny().replace(epochs=1)

    def variant(fn):
        trials = [Trial(t=tr.t, u=tr.u, y=tr.y, name=tr.name, split=tr.split, images=fn(tr.images))
                  for tr in ds.trials]
        return ds.subset(trials)

    with pytest.raises(DataError, match="no camera images"):
        train_visuo(variant(lambda im: None), cfg, tmp_path, progress=False)
    with pytest.raises(DataError, match="colour channels"):
        train_visuo(variant(lambda im: np.repeat(im[..., None], 3, axis=3)), cfg, tmp_path, progress=False)
    with pytest.raises(DataError, match="not square"):
        train_visuo(variant(lambda im: im[:, :, :30]), cfg, tmp_path, progress=False)
    with pytest.raises(DataError, match="multiple of 32"):
        train_visuo(variant(lambda im: im[:, :30, :30]), cfg, tmp_path, progress=False)
    no_val = ds.subset(ds.train)
    with pytest.raises(DataError, match="no validation"):
        train_visuo(no_val, cfg, tmp_path, progress=False)
    # 64x64 frames are downsampled (INTER_AREA) to the model's 32x32
    big = variant(lambda im: np.repeat(np.repeat(im, 2, axis=1), 2, axis=2))
    res = train_visuo(big.subset([big.trials[0], big.val[0]]), cfg, tmp_path / "big", progress=False,
                      frames_png=False)
    assert res.model.image_size == 32 and np.isfinite(res.history[-1]["val_mse"])


def test_decay_analysis(trained):
    m = trained.model
    r = decay_analysis(m, n_trials=6, duration_s=6.0, seed=0)
    assert r.mse_mean.shape == (180,) and r.per_trial.shape == (6, 180)
    assert np.isfinite(r.rate) and r.rate < 0
    assert np.isfinite(r.t99) and 0 < r.t99 < 6.0
    assert np.all(r.mse_min <= r.mse_mean + 1e-12) and np.all(r.mse_mean <= r.mse_max + 1e-12)


def test_decay_from_images_known_rate():
    # a bar relaxing exponentially: frame-to-final MSE decays with it
    t = np.arange(150) * DT
    seqs = []
    for p0 in (0.2, 0.9):
        pos = 0.5 + (p0 - 0.5) * np.exp(-2.0 * t)
        f = np.full((150, 64, 64), 1.0, np.float32)
        x = np.arange(64)[None, :]
        f[:] = 1.0 - np.exp(-((x - pos[:, None] * 63) ** 2) / 50.0)[:, None, :]  # smooth bar
        seqs.append(f)
    r = decay_from_images(seqs, DT)
    assert r.rate < 0 and 0 < r.t99 < 5
    with pytest.raises(DataError):
        decay_from_images([np.zeros((2, 8, 8))], DT)


def test_limit_cycle_analysis(trained):
    m = trained.model
    lo, hi = m.u_range
    u = oscillatory_inputs(8.0, DT, 3.0, lo, hi)
    r = limit_cycle_analysis(m, u, noise_std=0.2 * PMAX, noise_until_s=3.0, seed=0, period_s=3.0)
    assert r.mse.shape == (len(u),) and r.max_deviation > 0
    assert np.all(r.mse[int(3.0 / DT) + 60:] < r.max_deviation)  # the noise's effect decays
    assert np.isfinite(r.t_steady) and r.t_steady < 8.0
    # identical noise for the real system: pass its frames, get the same measure
    un = make_noisy_inputs(u, 0.2 * PMAX, 3.0, DT, 0, m.u_range)
    np.testing.assert_array_equal(un, r.u_noisy)
    real_clean = (m.predict(u) * 255).astype(np.uint8)
    real_noisy = (m.predict(un) * 255).astype(np.uint8)
    r2 = limit_cycle_analysis(m, u, 0.2 * PMAX, 3.0, u_noisy=un, real_noisy_images=real_noisy,
                              real_clean_images=real_clean)
    assert r2.real_mse.shape == r2.mse.shape and np.isfinite(r2.real_max_deviation)


def test_analysis_figures(trained, tmp_path):
    from host.learn.visuo_analysis import plot_decay, plot_limit_cycle

    m = trained.model
    d = decay_analysis(m, n_trials=3, duration_s=3.0)
    lo, hi = m.u_range
    lc = limit_cycle_analysis(m, oscillatory_inputs(4.0, DT, 2.0, lo, hi), 0.1 * PMAX, 2.0, period_s=2.0)
    for p in (plot_decay(d, tmp_path / "d.png", real=d), plot_limit_cycle(lc, tmp_path / "l.png", 2.0)):
        assert p.read_bytes()[:4] == b"\x89PNG"
