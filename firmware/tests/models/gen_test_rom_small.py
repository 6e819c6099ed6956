"""Writes (or checks) firmware/tests/models/test_rom_small.h, the ROM-MPC header of
firmware/tests/test_rom_mpc_fw.cpp, from the small LTI below (host/codegen/rom_artifact.py).

    .venv/bin/python firmware/tests/models/gen_test_rom_small.py           # write
    .venv/bin/python firmware/tests/models/gen_test_rom_small.py --check   # exit 1 if it differs

The plant (dt 0.1 s): 3 states, 3 physical inputs of which 0 and 1 are an antagonistic pair
(u1 = -u0 about the operating point: 2 independent inputs), 2 outputs with a direct feedthrough
D; operating point u_op = (0.1, -0.1, 0.2), y_op = (0.5, -0.25). ROM-MPC: N 2, Wy 10, Wu 0.01,
Wdu 0.1, |u - u_op| <= 1, |du| <= 0.3 per step, observer poles 0.3, 0.4, 0.5. The GoogleTest
repeats A, B, C, D, u_op, y_op (kA ... in the test) to simulate the plant.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from host.codegen.header import render_header, write_header  # noqa: E402
from host.codegen.rom_artifact import rom_artifact  # noqa: E402
from host.learn.lti import DiscreteLTI  # noqa: E402

HEADER = Path(__file__).with_name("test_rom_small.h")
SOURCE = "gen_test_rom_small.py"

A = np.array([[0.9, 0.2, 0.0], [-0.2, 0.8, 0.1], [0.0, 0.0, 0.7]])
B = np.array([[0.0, 0.0, 0.3], [0.5, -0.5, 0.0], [0.2, 0.1, 0.4]])
C = np.array([[1.0, 0.0, 0.0], [0.5, 1.0, 0.0]])
D = np.array([[0.05, 0.0, 0.0], [0.0, 0.0, 0.02]])
U_OP = np.array([0.1, -0.1, 0.2])
Y_OP = np.array([0.5, -0.25])
SETTINGS = dict(horizon=2, Wy=10.0, Wu=0.01, Wdu=0.1, u_max=1.0, du_max=0.3, pairs=[(0, 1)],
                observer_poles=[0.3, 0.4, 0.5], u_op=U_OP, y_op=Y_OP)


def artifact():
    art, _ = rom_artifact(DiscreteLTI(A, B, C, D, 0.1), units={"u": "Pa", "y": "m", "t": "s"}, **SETTINGS)
    return art


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    art = artifact()
    if "--check" in argv:
        text, s = render_header(art, SOURCE, name="test_rom_small")
        if not HEADER.is_file() or HEADER.read_text() != text:
            print(f"{HEADER} differs from what {SOURCE} generates (hash {s['hash']}); rerun it", file=sys.stderr)
            return 1
        print(f"{HEADER}: up to date (hash {s['hash']})")
        return 0
    s = write_header(art, HEADER, SOURCE, name="test_rom_small")
    print(f"wrote {HEADER}: hash {s['hash']}, {s['total_bytes']} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
