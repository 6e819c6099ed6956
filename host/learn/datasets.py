"""Datasets: trials of inputs u, outputs y and (optionally) full state x, with metadata.

One format on disk: a ``.npz`` holding, for trial i, ``t_i`` (N,), ``u_i`` (N, m), ``y_i``
(N, p) and optionally ``x_i`` (N, n), plus ``meta`` (a JSON string: robot, sample time, units,
input/output/state names, trial names and their split). Written atomically: a temporary file
renamed into place, so a failed write never leaves a partial dataset.

:func:`load_dataset` reads that format and the real soft arm's MATLAB file
(``softrobot_train-13_val-4.mat``: structs ``train`` and ``val`` with fields t, x, u, y).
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
from host.learn.errors import DataError

FORMAT_VERSION = 1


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
    images: np.ndarray | None = None  # (N, H, W) grey or (N, H, W, 3) RGB, uint8, one per sample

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


def save_dataset(ds: Dataset, path: str | Path) -> Path:
    """Write ``ds`` as a SoftLoop dataset (.npz); validated first, written whole or not at all."""
    ds.validate()
    path = Path(path)
    if path.suffix != ".npz":
        raise DataError(f"dataset files end in .npz (got {path.name})")
    meta = {"format": "softloop-dataset", "version": FORMAT_VERSION, "robot": ds.robot, "dt": ds.dt,
            "input_names": ds.input_names, "output_names": ds.output_names, "state_names": ds.state_names,
            "units": ds.units, "source": ds.source, "notes": ds.notes,
            "trials": [{"name": tr.name, "split": tr.split, "has_state": tr.x is not None,
                        "has_images": tr.images is not None} for tr in ds.trials]}
    arrays = {"meta": np.array(json.dumps(meta))}
    for i, tr in enumerate(ds.trials):
        arrays[f"t_{i}"] = tr.t
        arrays[f"u_{i}"] = tr.u
        arrays[f"y_{i}"] = tr.y
        if tr.x is not None:
            arrays[f"x_{i}"] = tr.x
        if tr.images is not None:
            arrays[f"images_{i}"] = tr.images
    atomic_savez(path, arrays)
    return path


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
    if not isinstance(meta, dict) or meta.get("format") != "softloop-dataset":
        raise DataError(f"{path}: 'meta' does not describe a softloop-dataset")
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

            def field(name, e=e):
                v = e[name]
                while v.dtype == object and v.size == 1:
                    v = v.flat[0]
                return np.asarray(v, dtype=float)

            t = field("t").ravel()
            u = np.atleast_2d(field("u"))
            y = np.atleast_2d(field("y"))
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
    """Read a SoftLoop ``.npz`` dataset or the soft arm's ``.mat`` file."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"dataset {path} does not exist")
    if path.suffix == ".mat":
        return load_bruder_mat(path)
    if path.suffix == ".npz":
        return _load_npz(path)
    raise DataError(f"{path}: unknown dataset format (use a .npz SoftLoop dataset or the soft arm's .mat)")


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
