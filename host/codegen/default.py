"""The firmware's default model header, from a synthetic dataset made here with a fixed seed.

    python -m host.codegen.default --out firmware/src/models/default_deepc.h          # make models
    python -m host.codegen.default --out firmware/src/models/default_deepc.h --check  # exit 1 if it differs

The plant is a small stable LTI like a linearised planar arm: one chamber pressure (Pa) drives a
lightly damped bending mode (natural frequency 1.5 Hz, damping 0.3) and a slower creep mode; the
outputs are the tip's x and z (m). Babbling inputs (random levels in 0..100 kPa, held 2..6
samples) over 240 samples at 20 Hz, one training trial, small seeded sensor noise. DeePC:
T_ini 4, N 10, no SVD reduction, box 0..100 kPa, rate limit 20 kPa per step; so the header is
small (QP 10 x 10, 10 rate rows). Weights for SI units (Q per m^2, R per Pa^2); on the plant,
the closed loop reaches 97 % of a 5 cm tip step in 4 s, within the limits.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.codegen.deepc_artifact import train_deepc
from host.codegen.header import render_header, write_header
from host.learn.synthetic import SOURCE, synthetic_dataset

DEFAULT_HEADER = Path("firmware/src/models/default_deepc.h")
#: weights Q 1e5 per m^2, R 1e-9 per Pa^2, lambda_y = lambda_g = 1e3, all times COST_SCALE: the
#: minimiser is the same, and H is O(1) (not O(1e-8)) for the firmware's float32 ADMM solver
COST_SCALE = 1.0e8
SETTINGS = dict(T_ini=4, N=10, r=None, lambda_y=1.0e3 * COST_SCALE, lambda_g=1.0e3 * COST_SCALE,
                Q=1.0e5 * COST_SCALE, R=1.0e-9 * COST_SCALE, u_min=0.0, u_max=1.0e5, du_max=2.0e4)


def default_artifact() -> dict:
    art, _ = train_deepc(synthetic_dataset(), **SETTINGS)
    return art


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.codegen.default", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_HEADER, help=f"header to write (default {DEFAULT_HEADER})")
    ap.add_argument("--check", action="store_true", help="compare with the committed file; write nothing")
    args = ap.parse_args(argv)
    art = default_artifact()
    if args.check:
        text, summary = render_header(art, SOURCE, name="default_deepc")
        have = args.out.read_text() if args.out.is_file() else None
        if have != text:
            why = "is missing" if have is None else "differs from what host.codegen.default generates"
            print(f"{args.out} {why} (hash {summary['hash']}); run `make models` and commit it", file=sys.stderr)
            return 1
        print(f"{args.out}: up to date (hash {summary['hash']})")
        return 0
    summary = write_header(art, args.out, SOURCE, name="default_deepc")
    print(f"wrote {args.out}: hash {summary['hash']}, {summary['total_bytes']} bytes of float32 arrays")
    return 0


if __name__ == "__main__":
    sys.exit(main())
