"""Writes (or checks) firmware/tests/models/test_deepc_inc_small.h, the offset-free (incremental)
DeePC header of firmware/tests/test_deepc_inc_fw.cpp, with host/codegen/deepc_artifact.py
(train_deepc(..., incremental=True): host.learn.deepc.incremental_data + IncrementalDeePC).

    .venv/bin/python firmware/tests/models/gen_test_deepc_inc_small.py           # write
    .venv/bin/python firmware/tests/models/gen_test_deepc_inc_small.py --check   # exit 1 if it differs

The plant (dt 0.1 s) is the LTI of test_deepc_small.h (the paper's DeePC test header) with a
static output offset:

    x(k+1) = A x(k) + B u(k),  y(k) = C x(k) + y0,
    A = [0.9 0.2; -0.2 0.8], B = [0; 0.5], C = [1 0; 0.5 1], y0 = (0.3, -0.2)

Data: one noise-free trial of 60 samples, u ~ U(-1, 1) (numpy default_rng(7), the same inputs as
test_deepc_small.h), x0 = 0. The increments du, dy do not see y0, so the header is the same as the
one made from the offset-free LTI's data; y0 is there because the closed-loop test runs this plant.
DeePC: T_ini 3, N 4, all Hankel columns (r none), lambda_y 1000, lambda_g 0.01, Q 10, R 0.1 (on du),
|u| <= 1, |du| <= 0.3 per step (so SL_QP_M = 4). The GoogleTest repeats A, B, C, y0 (kA ... in
the test) to simulate the plant.
"""
from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from host.codegen.deepc_artifact import train_deepc  # noqa: E402
from host.codegen.header import render_header, write_header  # noqa: E402
from host.learn.datasets import Dataset, Trial  # noqa: E402

HEADER = Path(__file__).with_name("test_deepc_inc_small.h")
SOURCE = "gen_test_deepc_inc_small.py"
NAME = "test_deepc_inc_small"

DT = 0.1
A = np.array([[0.9, 0.2], [-0.2, 0.8]])
B = np.array([[0.0], [0.5]])
C = np.array([[1.0, 0.0], [0.5, 1.0]])
Y0 = np.array([0.3, -0.2])
SAMPLES = 60
SEED = 7
SETTINGS = dict(T_ini=3, N=4, r=None, lambda_y=1000.0, lambda_g=0.01, Q=10.0, R=0.1, u_min=-1.0, u_max=1.0,
                du_max=0.3, n=2, incremental=True)


def dataset() -> Dataset:
    """The training trial: the plant above driven by u ~ U(-1, 1) from rest."""
    u = np.random.default_rng(SEED).uniform(-1.0, 1.0, SAMPLES).reshape(-1, 1)
    x = np.zeros(2)
    y = np.zeros((SAMPLES, 2))
    for k in range(SAMPLES):
        y[k] = C @ x + Y0
        x = A @ x + B @ u[k]
    tr = Trial(t=DT * np.arange(SAMPLES), u=u, y=y, name="lti_offset", split="train")
    return Dataset(trials=[tr], dt=DT, robot="test", input_names=["u"], output_names=["y0", "y1"],
                   units={"u": "Pa", "y": "m", "t": "s"}, source=SOURCE)


def artifact() -> dict:
    with contextlib.redirect_stdout(io.StringIO()):  # OSQP's notes, if any
        art, _ = train_deepc(dataset(), **SETTINGS)
    return art


def render() -> tuple[str, dict]:
    """The header text this script writes now, and its summary."""
    return render_header(artifact(), SOURCE, name=NAME)


def check() -> tuple[bool, str]:
    """(True, message) when the committed header is what this script generates now."""
    text, s = render()
    if not HEADER.is_file() or HEADER.read_text() != text:
        return False, f"{HEADER} differs from what {SOURCE} generates (hash {s['hash']}); rerun it"
    return True, f"{HEADER}: up to date (hash {s['hash']})"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--check" in argv:
        ok, msg = check()
        print(msg, file=sys.stdout if ok else sys.stderr)
        return 0 if ok else 1
    s = write_header(artifact(), HEADER, SOURCE, name=NAME)
    print(f"wrote {HEADER}: hash {s['hash']}, {s['total_bytes']} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
