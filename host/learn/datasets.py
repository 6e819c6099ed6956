"""Datasets: trials of inputs u, outputs y and (optionally) full state x, with metadata.

Two containers on disk, chosen by the file's suffix, both of dataset format
:data:`FORMAT_VERSION` (the version is in each file's metadata; a newer one is refused):

- ``.npz`` (small data; format 1 since the first release): for trial i, ``t_i`` (N,), ``u_i``
  (N, m), ``y_i`` (N, p) and optionally ``x_i`` (N, n) and ``images_i``, plus ``meta`` (a JSON
  string: format, version, robot, sample time, units, input/output/state names, trial names and
  their split). Loaded whole into memory.
- ``.h5`` / ``.hdf5`` (datasets with camera frames): an HDF5 file (h5py) that describes itself:
  the same metadata as attributes of its root (``format``, ``version``, ``robot``, ``dt``, the
  name lists, ``units`` and ``extra`` as JSON strings, ``n_trials``), one group per trial
  ``trials/<i>`` (attributes ``name``, ``split``) holding ``t``, ``u``, ``y``, ``x`` and
  ``images``; the frames in chunks of a few frames (at most 64 KiB, at least one frame),
  gzip-compressed. On load t, u, y and x are read; ``images`` is a :class:`LazyFrames` that reads
  the frames asked for (``images[a:b]``, ``images[k]``, ``np.asarray(images)`` for all), so a
  dataset larger than memory trains (:mod:`host.learn.visuo` reads a batch at a time).

Both are written atomically: a temporary file renamed into place, so a failed write never
leaves a partial dataset. :func:`default_suffix` is the container a new dataset gets when no file
name is given (``softloop collect``): HDF5 with images, ``.npz`` without.

:func:`load_dataset` reads both, and the real soft arm's MATLAB file
(``softrobot_train-13_val-4.mat``: structs ``train`` and ``val`` with fields t, x, u, y).
A malformed file (a missing field, shapes that do not fit, a newer format version, a truncated
HDF5 file) is refused with a :class:`DataError` naming the file and what is wrong.
Train / validation is always a split by trial, never by shuffled samples.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host.fileio import atomic_file
from host.jsonout import JSONValueError
from host.jsonout import dumps as json_dumps
from host.learn.errors import DataError

#: the dataset format this code writes and reads, in both containers (.npz since the first
#: release; the HDF5 store is written in the same format, its metadata as attributes)
FORMAT_VERSION = 1
FORMAT_NAME = "softloop-dataset"
NPZ_SUFFIXES = (".npz",)
H5_SUFFIXES = (".h5", ".hdf5")
SUFFIXES = NPZ_SUFFIXES + H5_SUFFIXES
#: target size of one chunk of frames in the HDF5 store (at least one frame a chunk, at most 16)
H5_CHUNK_BYTES = 64 * 1024
H5_COMPRESSION = "gzip"
H5_COMPRESSION_LEVEL = 4


def shared_dir() -> Path:
    """The project's shared folder (papers, datasets): $SOFTLOOP_SHARED, else ``../shared``
    beside the repository."""
    env = os.environ.get("SOFTLOOP_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared"


#: The real pneumatic soft arm (Bruder et al. 2021): 13 training and 4 validation trials.
SOFT_ARM_MAT = shared_dir() / "datasets" / "bruder2021-soft-arm" / "softrobot_train-13_val-4.mat"


@dataclass
class Trial:
    """One recorded trial.

    Attributes
    ----------
    t : ndarray, shape (N,)
    u : ndarray, shape (N, m)   input applied at sample k (held until k+1)
    y : ndarray, shape (N, p)   output measured at sample k
    x : ndarray, shape (N, n) or None   full state, where the source has one
    name : str
    split : {"train", "val"}
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x: np.ndarray | None = None
    name: str = ""
    split: str = "train"
    # (N, H, W) grey or (N, H, W, 3) RGB, uint8, one per sample; a LazyFrames (read on demand) when
    # loaded from an HDF5 dataset
    images: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class Dataset:
    """Trials plus the metadata every estimator and report needs."""

    trials: list[Trial]
    dt: float
    robot: str = ""
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)
    state_names: list[str] = field(default_factory=list)
    units: dict = field(default_factory=dict)  # {"t": "s", "u": ..., "y": ..., "x": ...}
    source: str = ""
    notes: str = ""

    @property
    def m(self) -> int:
        return self.trials[0].u.shape[1]

    @property
    def p(self) -> int:
        return self.trials[0].y.shape[1]

    @property
    def has_images(self) -> bool:
        return bool(self.trials) and all(tr.images is not None for tr in self.trials)

    @property
    def has_state(self) -> bool:
        return all(tr.x is not None for tr in self.trials)

    def split(self, which: str) -> list[Trial]:
        """The trials of one split ("train" or "val")."""
        return [tr for tr in self.trials if tr.split == which]

    @property
    def train(self) -> list[Trial]:
        return self.split("train")

    @property
    def val(self) -> list[Trial]:
        return self.split("val")

    def subset(self, trials: list[Trial]) -> "Dataset":
        """The same metadata over other trials."""
        return Dataset(trials=list(trials), dt=self.dt, robot=self.robot, input_names=self.input_names,
                       output_names=self.output_names, state_names=self.state_names, units=self.units,
                       source=self.source, notes=self.notes)

    def validate(self) -> "Dataset":
        """Check every trial; raises DataError naming the trial and the field."""
        if not self.trials:
            raise DataError("the dataset has no trials")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise DataError(f"sample time dt must be a positive number (got {self.dt})")
        m = p = n = None
        for i, tr in enumerate(self.trials):
            label = f"trial {i} ({tr.name or 'unnamed'}, {tr.split})"
            if tr.split not in ("train", "val"):
                raise DataError(f"{label}: split must be 'train' or 'val', got {tr.split!r}")
            for fname in ("t", "u", "y", "x"):
                a = getattr(tr, fname)
                if a is None:
                    if fname == "x":
                        continue
                    raise DataError(f"{label}: field '{fname}' is missing")
                if fname == "t":
                    if a.ndim != 1:
                        raise DataError(f"{label}: 't' must be a vector, got shape {a.shape}")
                elif a.ndim != 2:
                    raise DataError(f"{label}: '{fname}' must be (samples, channels), got shape {a.shape}")
                if len(a) != len(tr.t):
                    raise DataError(f"{label}: '{fname}' has {len(a)} samples but 't' has {len(tr.t)}; "
                                    "every field of a trial needs one row per sample")
                bad = ~np.isfinite(a)
                if bad.any():
                    k = int(np.argwhere(bad)[0][0])
                    raise DataError(f"{label}: '{fname}' has {int(bad.sum())} non-finite values "
                                    f"(first at sample {k}); remove or repair them before fitting")
            if len(tr.t) < 2:
                raise DataError(f"{label}: needs at least 2 samples, has {len(tr.t)}")
            if tr.images is not None:
                im = tr.images
                if im.dtype != np.uint8 or im.ndim not in (3, 4) or (im.ndim == 4 and im.shape[3] != 3):
                    raise DataError(f"{label}: 'images' must be uint8 (N, H, W) grey or (N, H, W, 3) RGB, "
                                    f"got {im.dtype} {im.shape}")
                if len(im) != len(tr.t):
                    raise DataError(f"{label}: 'images' has {len(im)} frames but 't' has {len(tr.t)} samples; "
                                    "one frame per sample")
            shapes = (tr.u.shape[1], tr.y.shape[1], None if tr.x is None else tr.x.shape[1])
            if m is None:
                m, p, n = shapes
            elif shapes != (m, p, n):
                raise DataError(f"{label}: (inputs, outputs, states) = {shapes}, but trial 0 has {(m, p, n)}")
        if not self.train:
            raise DataError("the dataset has no training trials (split 'train')")
        return self


def atomic_savez(path: Path, arrays: dict, compressed: bool = True) -> None:
    """Write ``arrays`` to ``path`` (.npz) whole or not at all: a temporary file renamed into place."""
    with atomic_file(path, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)


def default_suffix(images: bool) -> str:
    """The container of a new dataset when its file name is not given: ``.h5`` (HDF5, chunked,
    read lazily) for a dataset with camera frames, ``.npz`` for one without."""
    return H5_SUFFIXES[0] if images else NPZ_SUFFIXES[0]


def _meta(ds: Dataset, extra_meta: dict | None) -> dict:
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "robot": ds.robot, "dt": ds.dt,
            "input_names": ds.input_names, "output_names": ds.output_names, "state_names": ds.state_names,
            "units": ds.units, "source": ds.source, "notes": ds.notes,
            "trials": [{"name": tr.name, "split": tr.split, "has_state": tr.x is not None,
                        "has_images": tr.images is not None} for tr in ds.trials]}
    for k, v in (extra_meta or {}).items():
        if k in meta:
            raise DataError(f"extra dataset metadata {k!r} would replace the format's own field of that name")
        meta[k] = v
    return meta


def save_dataset(ds: Dataset, path: str | Path, extra_meta: dict | None = None) -> Path:
    """Write ``ds`` as a SoftLoop dataset, validated first, written whole or not at all.

    The suffix picks the container: ``.npz`` (arrays and a JSON meta entry, loaded whole) or
    ``.h5`` / ``.hdf5`` (HDF5: chunked, compressed frames read lazily on load; see the module
    docstring). ``extra_meta``: more JSON-able metadata (e.g. a real robot's measured timing),
    stored beside the format's own fields and returned by :func:`read_meta`."""
    ds.validate()
    path = Path(path)
    if path.suffix not in SUFFIXES:
        raise DataError(f"dataset files end in {' or '.join(SUFFIXES)} (got {path.name}): .npz for small data, "
                        ".h5 (HDF5, frames read lazily) for datasets with images")
    meta = _meta(ds, extra_meta)
    try:
        meta_json = json_dumps(meta)
    except JSONValueError as e:
        raise DataError(f"{path}: the dataset's metadata cannot be written as JSON ({e})") from None
    if path.suffix in H5_SUFFIXES:
        _save_h5(ds, path, meta)
        return path
    arrays = {"meta": np.array(meta_json)}
    for i, tr in enumerate(ds.trials):
        arrays[f"t_{i}"] = tr.t
        arrays[f"u_{i}"] = tr.u
        arrays[f"y_{i}"] = tr.y
        if tr.x is not None:
            arrays[f"x_{i}"] = tr.x
        if tr.images is not None:
            arrays[f"images_{i}"] = tr.images  # LazyFrames too: np.savez reads one entry at a time
    atomic_savez(path, arrays)
    return path


def frames_per_chunk(frame_shape) -> int:
    """Frames in one HDF5 chunk: as many as fit :data:`H5_CHUNK_BYTES` (uint8), 1 to 16."""
    nbytes = int(np.prod(frame_shape))
    return int(max(1, min(16, H5_CHUNK_BYTES // max(nbytes, 1))))


def _save_h5(ds: Dataset, path: Path, meta: dict) -> None:
    import h5py

    str_list = h5py.string_dtype()
    with atomic_file(path, "wb") as f:
        with h5py.File(f, "w", libver="earliest") as h:
            a = h.attrs
            a["format"] = FORMAT_NAME
            a["version"] = FORMAT_VERSION
            a["robot"] = ds.robot
            a["dt"] = float(ds.dt)
            for k in ("input_names", "output_names", "state_names"):
                a[k] = np.array([str(v) for v in getattr(ds, k)], dtype=str_list)
            a["units"] = json_dumps(ds.units)
            a["source"] = ds.source
            a["notes"] = ds.notes
            a["n_trials"] = len(ds.trials)
            own = set(_meta(ds, None))
            a["extra"] = json_dumps({k: v for k, v in meta.items() if k not in own})
            trials = h.create_group("trials")
            for i, tr in enumerate(ds.trials):
                g = trials.create_group(str(i))
                g.attrs["name"] = tr.name
                g.attrs["split"] = tr.split
                for name in ("t", "u", "y", "x"):
                    arr = getattr(tr, name)
                    if arr is not None:
                        g.create_dataset(name, data=np.asarray(arr), compression=H5_COMPRESSION,
                                         compression_opts=H5_COMPRESSION_LEVEL)
                if tr.images is not None:
                    im = tr.images
                    k = min(frames_per_chunk(im.shape[1:]), len(im))
                    d = g.create_dataset("images", shape=im.shape, dtype=np.uint8, chunks=(k, *im.shape[1:]),
                                         compression=H5_COMPRESSION, compression_opts=H5_COMPRESSION_LEVEL)
                    step = k * 64  # a block of whole chunks at a time: a lazy source is never read whole
                    for s0 in range(0, len(im), step):
                        d[s0:s0 + step] = np.asarray(im[s0:s0 + step], dtype=np.uint8)


def read_meta(path: str | Path) -> dict:
    """The metadata of a SoftLoop dataset file (either container) as the ``.npz`` meta dict:
    format, version, robot, dt, names, units, source, notes, trials, and any ``extra_meta`` it
    was saved with. Reads no arrays."""
    path = Path(path)
    if path.suffix in H5_SUFFIXES:
        with _open_h5(path) as h:
            return _h5_meta(path, h)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "meta" not in z:
                raise DataError(f"{path}: no 'meta' entry: not a SoftLoop dataset")
            meta = json.loads(str(z["meta"]))
    except DataError:
        raise
    except Exception as e:  # noqa: BLE001 - any unreadable file
        raise DataError(f"{path}: not a readable .npz dataset ({type(e).__name__}: {e})") from None
    _check_version(path, meta)
    return meta


def _check_version(path: Path, meta) -> None:
    """Refuses metadata of another format, or of a format version this code does not read."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise DataError(f"{path}: its metadata does not describe a {FORMAT_NAME}")
    v = meta.get("version")
    if isinstance(v, (bool, float)) or not isinstance(v, (int, np.integer)):
        raise DataError(f"{path}: dataset format version {v!r} is not an integer (this softloop reads "
                        f"format {FORMAT_VERSION})")
    if int(v) > FORMAT_VERSION:
        raise DataError(f"{path}: dataset format version {int(v)} is newer than this softloop reads "
                        f"({FORMAT_VERSION}): update softloop to load it")
    if int(v) < 1:
        raise DataError(f"{path}: dataset format version {int(v)} does not exist (versions start at 1)")


def _load_npz(path: Path) -> Dataset:
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file
        raise DataError(f"{path}: not a readable .npz dataset ({e})") from None
    try:
        with z:
            return _from_npz(path, z)
    except DataError as e:
        msg = str(e)
        raise DataError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
    except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile,
            zlib.error) as e:
        # a damaged member (bad CRC, truncated), meta that is not JSON or not of the format's
        # types, an object array (allow_pickle=False)
        raise DataError(f"{path}: not a readable SoftLoop dataset ({type(e).__name__}: {e}); write it again "
                        "with softloop collect or save_dataset") from None


def _from_npz(path: Path, z) -> Dataset:
    if "meta" not in z:
        raise DataError(f"{path}: no 'meta' entry: not a SoftLoop dataset")
    try:
        meta = json.loads(str(z["meta"]))
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: its 'meta' entry is not valid JSON ({e})") from None
    _check_version(path, meta)
    if not isinstance(meta.get("trials"), list):
        raise DataError(f"{path}: 'meta' has no list of trials")
    trials = []
    for i, tm in enumerate(meta["trials"]):
        if not isinstance(tm, dict):
            raise DataError(f"{path}: trial {i} in 'meta' is not an object")
        for f in ("t", "u", "y"):
            if f"{f}_{i}" not in z:
                raise DataError(f"{path}: trial {i} has no field '{f}' ({f}_{i})")
        x = z[f"x_{i}"] if tm.get("has_state") else None
        if tm.get("has_images") and f"images_{i}" not in z:
            raise DataError(f"{path}: trial {i} says it has images but holds no images_{i}")
        images = z[f"images_{i}"] if tm.get("has_images") else None
        arrs = {"t": z[f"t_{i}"], "u": z[f"u_{i}"], "y": z[f"y_{i}"], "x": x}
        for k, a in arrs.items():
            if a is not None and a.dtype.kind not in "fiu":
                raise DataError(f"{path}: trial {i} field '{k}' holds {a.dtype}, not numbers")
        trials.append(Trial(**arrs, name=tm.get("name", ""), split=tm.get("split", "train"), images=images))
    try:
        dt = float(meta["dt"])
    except (KeyError, TypeError, ValueError):
        raise DataError(f"{path}: 'dt' in 'meta' must be the sample time in seconds, got {meta.get('dt')!r}") from None
    return Dataset(trials=trials, dt=dt, robot=meta.get("robot", ""),
                   input_names=meta.get("input_names", []), output_names=meta.get("output_names", []),
                   state_names=meta.get("state_names", []), units=meta.get("units", {}),
                   source=str(path), notes=meta.get("notes", "")).validate()


# ---------------------------------------------------------------------------------------------
# the HDF5 store


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


class _H5Source:
    """One HDF5 dataset file, opened read-only on first use and kept open (reopened in a forked
    or unpickled copy: an HDF5 handle does not cross processes)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = None
        self._pid = None

    def file(self):
        if self._file is None or self._pid != os.getpid() or not self._file.id.valid:
            self._file = _open_h5(self.path)
            self._pid = os.getpid()
        return self._file

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None

    def __getstate__(self):
        return {"path": self.path}

    def __setstate__(self, state):
        self.__init__(state["path"])


class LazyFrames:
    """A trial's camera frames in an HDF5 dataset, read when indexed.

    Behaves as the uint8 array (N, H, W) or (N, H, W, 3) it stands for where the code needs one:
    ``shape``, ``dtype``, ``ndim``, ``len()``; ``frames[k]`` (one frame), ``frames[a:b]``,
    ``frames[[i, j, ...]]`` and ``frames[a:b, r0:r1]`` read only those frames (returning
    ndarrays); ``np.asarray(frames)`` reads them all. A read that fails (a damaged chunk) raises
    :class:`DataError` naming the file, the trial and the frames. Picklable (the file is opened
    again where it is unpickled)."""

    def __init__(self, source: _H5Source, name: str, shape, dtype, label: str = ""):
        self._src = source
        self._name = name
        self.shape = tuple(int(v) for v in shape)
        self.dtype = np.dtype(dtype)
        self.label = label or name

    @property
    def path(self) -> Path:
        return self._src.path

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def nbytes(self) -> int:
        return self.size * self.dtype.itemsize

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return f"LazyFrames({self.path}:{self._name}, shape={self.shape}, dtype={self.dtype})"

    def _read(self, sel, what) -> np.ndarray:
        try:
            return np.asarray(self._src.file()[self._name][sel])
        except DataError:
            raise
        except (OSError, KeyError, ValueError, RuntimeError) as e:
            raise DataError(f"{self.path}: {self.label}: frames {what} could not be read ({_one_line(e)}); "
                            "the file is damaged: write it again") from None

    def __getitem__(self, key) -> np.ndarray:
        rest = ()
        if isinstance(key, tuple):
            key, rest = (key[0], key[1:]) if key else (slice(None), ())
        n = self.shape[0]
        if key is Ellipsis:
            key, rest = slice(None), ()
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            k = int(key) + (n if key < 0 else 0)
            if not 0 <= k < n:
                raise IndexError(f"frame {key} out of range for {n} frames")
            return self._read(k, k)[rest] if rest else self._read(k, k)
        if isinstance(key, slice):
            start, stop, step = key.indices(n)
            if step == 1:
                out = self._read(slice(start, max(start, stop)), f"{start}..{stop - 1}")
                return out[(slice(None), *rest)] if rest else out
            idx = np.arange(start, stop, step)
        else:
            idx = np.asarray(key)
            if idx.size == 0:
                idx = idx.astype(np.int64)  # [] is float64 to numpy
            if idx.dtype == bool:
                if idx.shape != (n,):
                    raise IndexError(f"boolean index of shape {idx.shape} for {n} frames")
                idx = np.flatnonzero(idx)
            elif idx.dtype.kind not in "iu":
                raise IndexError(f"frames are indexed by integers, slices or a boolean mask, got {idx.dtype}")
            idx = idx.astype(np.int64)
            idx = np.where(idx < 0, idx + n, idx)
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise IndexError(f"frame index out of range for {n} frames")
        uniq, inv = np.unique(idx.ravel(), return_inverse=True)
        if uniq.size == 0:
            out = np.empty((*idx.shape, *self.shape[1:]), self.dtype)
        else:
            out = self._read(uniq, f"{int(uniq[0])}..{int(uniq[-1])}")[inv].reshape(*idx.shape, *self.shape[1:])
        return out[(slice(None),) * idx.ndim + rest] if rest else out

    def __array__(self, dtype=None, copy=None):
        out = self._read(slice(None), f"0..{self.shape[0] - 1}")
        return out if dtype is None else out.astype(dtype)

    def __iter__(self):
        step = frames_per_chunk(self.shape[1:]) * 16
        for s0 in range(0, self.shape[0], step):
            yield from self[s0:s0 + step]


def _open_h5(path: Path):
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as e:
        msg = _one_line(e)
        hint = ("it is cut short (truncated): write it again" if "truncated" in msg else
                "not an HDF5 file" if "signature" in msg else "")
        raise DataError(f"{path}: not a readable HDF5 dataset ({msg}){'; ' + hint if hint else ''}") from None


def _attr_str(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return str(v)


def _attr_json(path: Path, a, key: str, default):
    if key not in a:
        return default
    try:
        return json.loads(_attr_str(a[key]))
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: attribute '{key}' is not valid JSON ({e})") from None


def _attr_names(a, key: str) -> list[str]:
    if key not in a:
        return []
    v = a[key]
    if isinstance(v, (str, bytes)):
        return [_attr_str(v)]
    return [_attr_str(x) for x in np.asarray(v).ravel()]


def _h5_meta(path: Path, h) -> dict:
    """The root attributes (and each trial's) as the .npz meta dict; checks format and version."""
    a = h.attrs
    fmt = _attr_str(a["format"]) if "format" in a else None
    ver = a.get("version")
    if isinstance(ver, np.generic):
        ver = ver.item()
    _check_version(path, {"format": fmt, "version": ver})
    for key in ("dt", "n_trials"):
        if key not in a:
            raise DataError(f"{path}: the root has no attribute '{key}' (a SoftLoop HDF5 dataset has format, "
                            "version, dt, n_trials and the name lists)")
    try:
        n = int(a["n_trials"])
    except (TypeError, ValueError):
        raise DataError(f"{path}: attribute 'n_trials' must be an integer, got {a['n_trials']!r}") from None
    if "trials" not in h and n:
        raise DataError(f"{path}: no group 'trials' (n_trials = {n})")
    trials = []
    for i in range(n):
        g = h["trials"].get(str(i))
        if g is None:
            raise DataError(f"{path}: trial {i} is missing (no group trials/{i}; n_trials = {n})")
        trials.append({"name": _attr_str(g.attrs.get("name", "")), "split": _attr_str(g.attrs.get("split", "train")),
                       "has_state": "x" in g, "has_images": "images" in g})
    extra = _attr_json(path, a, "extra", {})
    try:
        dt = float(a["dt"])
    except (TypeError, ValueError):
        raise DataError(f"{path}: attribute 'dt' must be the sample time in seconds, got {a['dt']!r}") from None
    meta = {"format": fmt, "version": int(ver), "robot": _attr_str(a.get("robot", "")), "dt": dt,
            "input_names": _attr_names(a, "input_names"), "output_names": _attr_names(a, "output_names"),
            "state_names": _attr_names(a, "state_names"), "units": _attr_json(path, a, "units", {}),
            "source": _attr_str(a.get("source", "")), "notes": _attr_str(a.get("notes", "")), "trials": trials}
    if isinstance(extra, dict):
        meta.update({k: v for k, v in extra.items() if k not in meta})
    return meta


def _load_h5(path: Path) -> Dataset:
    try:
        h = _open_h5(path)
        with h:
            return _from_h5(path, h)
    except DataError as e:
        msg = str(e)
        raise DataError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
    except (OSError, KeyError, ValueError, TypeError, AttributeError, RuntimeError) as e:
        raise DataError(f"{path}: not a readable SoftLoop HDF5 dataset ({type(e).__name__}: {_one_line(e)}); "
                        "write it again with softloop collect or save_dataset") from None


def _from_h5(path: Path, h) -> Dataset:
    import h5py

    meta = _h5_meta(path, h)
    src = _H5Source(path)
    trials = []
    for i, tm in enumerate(meta["trials"]):
        g = h["trials"][str(i)]
        arrs = {}
        for f in ("t", "u", "y", "x"):
            if f not in g:
                if f == "x":
                    arrs[f] = None
                    continue
                raise DataError(f"{path}: trial {i} has no field '{f}' (trials/{i}/{f})")
            d = g[f]
            if not isinstance(d, h5py.Dataset) or d.dtype.kind not in "fiu":
                raise DataError(f"{path}: trial {i} field '{f}' holds "
                                f"{d.dtype if isinstance(d, h5py.Dataset) else 'a group'}, not numbers")
            arrs[f] = d[()]
        images = None
        if "images" in g:
            d = g["images"]
            if not isinstance(d, h5py.Dataset):
                raise DataError(f"{path}: trial {i}: 'images' is a group, not an array of frames")
            images = LazyFrames(src, d.name, d.shape, d.dtype, f"trial {i} ({tm['name'] or 'unnamed'}) images")
        trials.append(Trial(**arrs, name=tm["name"], split=tm["split"], images=images))
    units = meta["units"] if isinstance(meta["units"], dict) else {}
    return Dataset(trials=trials, dt=meta["dt"], robot=meta["robot"], input_names=meta["input_names"],
                   output_names=meta["output_names"], state_names=meta["state_names"], units=units,
                   source=str(path), notes=meta["notes"]).validate()


def load_bruder_mat(path: str | Path) -> Dataset:
    """The real pneumatic soft arm (Bruder et al. 2021): MATLAB structs ``train`` and ``val``.

    Each trial has t (N,1) s, u (N,3) the three chambers' pressure commands, y (N,2) the planar
    tip position in cm, x (N,2) equal to y (the arm has no other measured state, so x is not
    treated as a full state).
    """
    import scipy.io as sio

    path = Path(path)
    try:
        raw = sio.loadmat(path)
    except Exception as e:  # noqa: BLE001
        raise DataError(f"{path}: not a readable MATLAB file ({e})") from None
    trials: list[Trial] = []
    for split in ("train", "val"):
        if split not in raw:
            raise DataError(f"{path}: no struct array '{split}' (expected 'train' and 'val' with fields t, x, u, y)")
        arr = raw[split]
        # a cell array of structs (1, N) of objects, or a struct array (1, N)
        elems = [arr.flat[i] for i in range(arr.size)]
        for i, e in enumerate(elems):
            if e.dtype.names is None and e.dtype == object and e.size == 1:
                e = e.flat[0]
            if e.dtype.names is None:
                raise DataError(f"{path}: {split}[{i}] is not a struct (expected fields t, x, u, y)")
            for f in ("t", "u", "y"):
                if f not in e.dtype.names:
                    raise DataError(f"{path}: {split}[{i}] has no field '{f}' (fields: {', '.join(e.dtype.names)})")

            def member(name, e=e):
                v = e[name]
                while v.dtype == object and v.size == 1:
                    v = v.flat[0]
                return np.asarray(v, dtype=float)

            t = member("t").ravel()
            u = np.atleast_2d(member("u"))
            y = np.atleast_2d(member("y"))
            if u.shape[0] != len(t) and u.shape[1] == len(t):
                u = u.T
            if y.shape[0] != len(t) and y.shape[1] == len(t):
                y = y.T
            trials.append(Trial(t=t, u=u, y=y, x=None, name=f"{split}{i}", split=split))
    dts = np.concatenate([np.diff(tr.t) for tr in trials if len(tr.t) > 1])
    dt = float(np.median(dts))
    ds = Dataset(trials=trials, dt=dt, robot="bruder2021_soft_arm",
                 input_names=["u1", "u2", "u3"], output_names=["tip_x", "tip_y"],
                 units={"t": "s", "u": "pressure command (as recorded, 0-7)", "y": "cm"},
                 source=str(path),
                 notes="Bruder et al. 2021 pneumatic soft arm; no full state (x equals y)")
    try:
        return ds.validate()
    except DataError as e:
        raise DataError(f"{path}: {e}") from None


def load_dataset(path: str | Path) -> Dataset:
    """Read a SoftLoop dataset (``.npz``, or ``.h5`` / ``.hdf5`` with its frames read lazily) or
    the soft arm's ``.mat`` file; validated, a malformed file refused with a :class:`DataError`
    naming it."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"dataset {path} does not exist")
    if path.suffix == ".mat":
        return load_bruder_mat(path)
    if path.suffix in NPZ_SUFFIXES:
        return _load_npz(path)
    if path.suffix in H5_SUFFIXES:
        return _load_h5(path)
    raise DataError(f"{path}: unknown dataset format (use a SoftLoop dataset, .npz or .h5, or the soft arm's .mat)")


def select_outputs(ds: Dataset, outputs) -> list[int]:
    """Output channel indices from names or indices (None: all)."""
    if outputs is None:
        return list(range(ds.p))
    idx = []
    for o in outputs:
        o = str(o).strip()
        if o in ds.output_names:
            idx.append(ds.output_names.index(o))
        elif o.lstrip("-").isdigit() and 0 <= int(o) < ds.p:
            idx.append(int(o))
        else:
            raise DataError(f"unknown output {o!r}: the dataset's outputs are {ds.output_names or list(range(ds.p))} "
                            f"(names or indices 0..{ds.p - 1})")
    if len(set(idx)) != len(idx):
        raise DataError(f"output(s) given twice: {outputs}")
    return idx
