"""How tests/data/dataset_format1.npz was made (kept so the fixture can be checked, never rerun
by the tests): the dataset below written by the ``save_dataset`` of commit 4429106, the last
before the HDF5 store, whose ``.npz`` + JSON meta is dataset format 1::

    git show 4429106:host/learn/datasets.py > /tmp/datasets_4429106.py
    SOFTLOOP_SHARED=/tmp .venv/bin/python tests/data/make_dataset_fixture.py /tmp/datasets_4429106.py \
        tests/data/dataset_format1.npz

Three trials (two train, one val) of 12 samples at 20 Hz: t, u (2 inputs), y (2 outputs), x (3
states) and 16 x 16 grey uint8 frames, all made from closed-form expressions (no random numbers)
so tests/test_datasets_h5.py can rebuild the expected arrays with :func:`fixture_dataset`.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np


def fixture_dataset(D):
    """The fixture's dataset, built with the ``Trial`` / ``Dataset`` classes of module ``D``."""
    trials = []
    for i, split in enumerate(("train", "train", "val")):
        n = 12
        t = np.arange(n) * 0.05
        u = np.stack([np.sin(t + i), np.cos(2 * t) * 1000.0], axis=1)
        y = np.stack([0.1 * u[:, 0], 1e-4 * u[:, 1] + i], axis=1)
        x = np.concatenate([y, (t * i)[:, None]], axis=1)
        im = ((np.arange(n)[:, None, None] * 7 + np.arange(16)[None, :, None] * 3
               + np.arange(16)[None, None, :] * 5 + 40 * i) % 256).astype(np.uint8)
        trials.append(D.Trial(t=t, u=u, y=y, x=x, name=f"trial{i}", split=split, images=im))
    return D.Dataset(trials=trials, dt=0.05, robot="fixture_arm", input_names=["p0", "p1"],
                     output_names=["tip_x", "tip_y"], state_names=["s0", "s1", "s2"],
                     units={"t": "s", "u": "Pa", "y": "m", "x": "mixed"}, source="tests/data fixture",
                     notes="format 1 fixture")


if __name__ == "__main__":
    module_path, out = sys.argv[1:3]
    spec = importlib.util.spec_from_file_location("datasets_then", module_path)
    D = importlib.util.module_from_spec(spec)
    sys.modules["datasets_then"] = D
    spec.loader.exec_module(D)
    print(D.save_dataset(fixture_dataset(D), out))
