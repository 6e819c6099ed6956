"""Datasets that scale: the HDF5 store (chunked, compressed, frames read lazily) beside the .npz
format, one ``load_dataset`` for both, the format version in both, a format-1 file written by the
previous code still loading, malformed files refused in one line; visuo training from a lazy
HDF5 dataset giving the same model as from the same data in memory; the training device ("auto"
resolves to the CPU where torch sees no GPU, and is recorded; "cuda" refused there).

tests/data/dataset_format1.npz was written by the save_dataset of commit 4429106 (the last
before the HDF5 store); tests/data/make_dataset_fixture.py says how and builds the same dataset.
"""

from __future__ import annotations

import importlib.util
import json
import pickle
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from host.learn import datasets as D  # noqa: E402
from host.learn.datasets import LazyFrames, load_dataset, read_meta, save_dataset  # noqa: E402
from host.learn.devices import DeviceError, resolve_device  # noqa: E402
from host.learn.errors import DataError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "dataset_format1.npz"


def _fixture_module():
    spec = importlib.util.spec_from_file_location("make_dataset_fixture", DATA / "make_dataset_fixture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def ds():
    return _fixture_module().fixture_dataset(D)


def _same_dataset(a, b):
    for f in ("dt", "robot", "input_names", "output_names", "state_names", "units", "notes"):
        assert getattr(a, f) == getattr(b, f), f
    assert len(a.trials) == len(b.trials)
    for ta, tb in zip(a.trials, b.trials):
        assert (ta.name, ta.split) == (tb.name, tb.split)
        for f in ("t", "u", "y", "x"):
            np.testing.assert_array_equal(getattr(ta, f), getattr(tb, f))  # stored exactly: no tolerance
        np.testing.assert_array_equal(np.asarray(ta.images), np.asarray(tb.images))


def test_a_format1_dataset_written_by_the_previous_code_still_loads(ds):
    old = load_dataset(FIXTURE)
    _same_dataset(old, ds)
    assert read_meta(FIXTURE)["version"] == 1 == D.FORMAT_VERSION
    assert isinstance(old.trials[0].images, np.ndarray)  # .npz: in memory, as before


def test_h5_round_trip_chunked_self_describing_and_lazy(ds, tmp_path):
    p = save_dataset(ds, tmp_path / "d.h5", extra_meta={"timing": {"jitter_ms": 0.5}})
    with h5py.File(p) as h:
        assert (h.attrs["format"], int(h.attrs["version"]), float(h.attrs["dt"])) == ("softloop-dataset", 1, 0.05)
        assert list(h.attrs["input_names"]) == ["p0", "p1"] and json.loads(h.attrs["units"])["u"] == "Pa"
        im = h["trials/0/images"]
        assert im.chunks == (12, 16, 16) and im.compression == "gzip"  # 16 x 16 frames: 16 fit 64 KiB, 12 frames
    assert D.frames_per_chunk((128, 128)) == 4 and D.frames_per_chunk((480, 480, 3)) == 1
    back = load_dataset(p)
    _same_dataset(back, ds)
    assert read_meta(p)["timing"] == {"jitter_ms": 0.5} and back.has_images and back.has_state
    lazy, real = back.trials[1].images, ds.trials[1].images
    assert isinstance(lazy, LazyFrames) and lazy.shape == real.shape and lazy.dtype == np.uint8 and len(lazy) == 12
    for key in (3, -1, slice(2, 9), slice(None, None, -3), [5, 1, 1], np.array([True] * 6 + [False] * 6),
                (slice(1, 4), slice(2, 5)), (4, 3)):
        np.testing.assert_array_equal(lazy[key], real[key], err_msg=str(key))
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(lazy))[7], real[7])  # reopens the file
    # a lazy dataset written again, to either container, reads its frames block by block
    _same_dataset(load_dataset(save_dataset(back, tmp_path / "again.npz")), ds)
    _same_dataset(load_dataset(save_dataset(back, tmp_path / "again.hdf5")), ds)


def test_frames_are_read_only_when_asked(ds, tmp_path):
    """Loading reads no frame: a damaged chunk of frames loads, and fails (one line, naming the
    file and the frames) only when those frames are read."""
    p = save_dataset(ds.subset([ds.trials[0], ds.trials[2]]), tmp_path / "d.h5")
    with h5py.File(p) as h:
        info = h["trials/1/images"].id.get_chunk_info(0)
    with open(p, "r+b") as f:
        f.seek(info.byte_offset)
        f.write(b"\xff" * info.size)
    back = load_dataset(p)  # t, u, y, x read and checked; the frames not
    np.testing.assert_array_equal(back.trials[0].images[:], ds.trials[0].images)
    with pytest.raises(DataError, match=r"d\.h5: trial 1 \(trial2\) images: frames 0\.\.11 could not be read") as e:
        back.trials[1].images[:]
    assert "\n" not in str(e.value)


def _refused(path, *match):
    with pytest.raises(DataError) as e:
        load_dataset(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    for m in match:
        assert m in msg, msg


def test_malformed_datasets_are_refused_in_one_line(ds, tmp_path):
    good = save_dataset(ds, tmp_path / "good.h5")
    raw = good.read_bytes()
    (tmp_path / "cut.h5").write_bytes(raw[: len(raw) // 2])
    _refused(tmp_path / "cut.h5", "truncated")
    (tmp_path / "text.h5").write_text("not hdf5\n")
    _refused(tmp_path / "text.h5", "not an HDF5 file")

    def edited(name, fn):
        p = tmp_path / name
        p.write_bytes(raw)
        with h5py.File(p, "r+") as h:
            fn(h)
        return p

    _refused(edited("future.h5", lambda h: h.attrs.__setitem__("version", 2)),
             "format version 2 is newer than this softloop reads (1)")
    _refused(edited("noy.h5", lambda h: h.__delitem__("trials/1/y")), "trial 1 has no field 'y'")
    _refused(edited("nodt.h5", lambda h: h.attrs.__delitem__("dt")), "no attribute 'dt'")

    def short_u(h):
        u = h["trials/0/u"][()]
        del h["trials/0/u"]
        h["trials/0/u"] = u[:-1]

    _refused(edited("shape.h5", short_u), "'u' has 11 samples but 't' has 12")

    def bad_frames(h):
        del h["trials/2/images"]
        h["trials/2/images"] = np.zeros((12, 16, 16), np.float32)

    _refused(edited("frames.h5", bad_frames), "'images' must be uint8")
    # the .npz container: a newer version, no version, a missing field
    npz = dict(np.load(FIXTURE, allow_pickle=False))
    meta = json.loads(str(npz["meta"]))
    for name, change, match in (("future.npz", {"version": 3}, "format version 3 is newer"),
                                ("nover.npz", {"version": None}, "version None is not an integer")):
        np.savez(tmp_path / name, **{**npz, "meta": np.array(json.dumps({**meta, **change}))})
        _refused(tmp_path / name, match)
    np.savez(tmp_path / "nou.npz", **{k: v for k, v in npz.items() if k != "u_1"})
    _refused(tmp_path / "nou.npz", "trial 1 has no field 'u'")
    with pytest.raises(DataError, match=r"end in \.npz or \.h5 or \.hdf5 \(got d\.zarr\)"):
        save_dataset(ds, tmp_path / "d.zarr")


def _bar_dataset(size=64, n=90):
    """Two inputs moving a dark bar across white frames (64 x 64: the tiny model downsamples)."""
    rng = np.random.default_rng(3)
    trials = []
    for i, split in enumerate(("train", "train", "val")):
        u = np.repeat(rng.uniform(0, 5e4, (n // 10, 2)), 10, axis=0)
        pos = np.clip((u[:, 0] + 0.3 * u[:, 1]) / 6.5e4, 0, 1)
        im = np.full((n, size, size), 255, np.uint8)
        for k, c in enumerate(np.round(pos * (size - 12)).astype(int)):
            im[k, 8:size - 8, c:c + 12] = 0
        trials.append(D.Trial(t=np.arange(n) / 30, u=u, y=pos[:, None], name=f"b{i}", split=split, images=im))
    return D.Dataset(trials=trials, dt=1 / 30, robot="bar", input_names=["p0", "p1"], output_names=["pos"])


def test_visuo_trains_the_same_model_from_h5_as_from_npz(tmp_path):
    """Same seed, same batch order, on the CPU: torch's CPU kernels are deterministic, so the
    weights must be equal bit for bit (no tolerance); the lazy HDF5 frames are read per batch."""
    from host.learn.visuo import LazyPreparedFrames, VisuoConfig, _check_dataset, train_visuo

    data = _bar_dataset()
    npz, h5 = load_dataset(save_dataset(data, tmp_path / "d.npz")), load_dataset(save_dataset(data, tmp_path / "d.h5"))
    assert isinstance(_check_dataset(h5, 32)[0][0][1], LazyPreparedFrames)
    cfg = VisuoConfig.tiny().replace(epochs=2, stream_len=40, seq_len=20)
    a = train_visuo(npz, cfg, tmp_path / "a", progress=False, frames_png=False)
    b = train_visuo(h5, cfg, tmp_path / "b", progress=False, frames_png=False)
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert [h["val_mse"] for h in a.history] == [h["val_mse"] for h in b.history]
    assert a.baseline_mean_image_mse == b.baseline_mean_image_mse
    # "auto": a GPU where torch sees one, else the CPU, recorded in the result, history.json, model.pt
    want = "cuda" if torch.cuda.is_available() else "cpu"
    c = train_visuo(h5, cfg.replace(epochs=1, device="auto"), tmp_path / "c", progress=False, frames_png=False)
    hist = json.loads(c.paths["history"].read_text())
    assert c.device == hist["device"] == want and hist["device_name"] == c.device_name
    assert torch.load(c.paths["model"], weights_only=True)["trained_on"] == c.device_name
    if want == "cpu":
        assert c.device_name == "cpu"


def test_node_training_device_auto_recorded_and_cuda_refused_without_gpu(tmp_path):
    from host.learn.node import NodeConfig, TrainingPoints, load_model, train_node

    rng = np.random.default_rng(0)
    U = rng.uniform(-3e-3, 3e-3, (25, 3))
    X = np.array([0.0, 0.0, 0.2]) + U @ np.diag([2.0, 2.0, 0.5])
    pts = TrainingPoints(U, X, np.array([0.0, 0.0, 0.2]), "mocap")
    cfg = NodeConfig(iterations=5, step_size=0.5)
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    node, info = train_node(pts, cfg)  # default device "auto"
    assert info["device"] == node.trained_on
    assert load_model(node.save(tmp_path / "n.pt")).trained_on == info["device"]
    if not torch.cuda.is_available():
        assert info["device"] == "cpu"
        with pytest.raises(DeviceError, match="device 'cuda' was asked for but torch sees no CUDA GPU"):
            train_node(pts, cfg, device="cuda")
    with pytest.raises(DeviceError, match="unknown device 'gpu'"):
        train_node(pts, cfg, device="gpu")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "host.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT)


def test_collect_writes_h5_by_suffix_and_train_visuo_reads_it(tmp_path):
    out = tmp_path / "imgs.h5"
    r = _cli("collect", "--robot", "six_input_arm", "--images", "--duration", "1", "--trials", "2", "--out", out,
             "--can-log", "none", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert h5py.is_hdf5(out) and isinstance(load_dataset(out).trials[0].images, LazyFrames)
    r = _cli("train", "visuo", "--dataset", out, "--tiny", "--epochs", "1", "--out", tmp_path / "m", "--json",
             "--no-progress")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["device"] == ("cuda" if torch.cuda.is_available() else "cpu") and info["epochs"] == 1
    r = _cli("collect", "--robot", "six_input_arm", "--out", tmp_path / "d.zarr")
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "end in .npz or .h5" in r.stderr
