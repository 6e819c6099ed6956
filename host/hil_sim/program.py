"""Pressure set-point programs for HIL runs: the default steps-and-sine, or a CSV file."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from host.errors import SoftLoopError


@dataclass(frozen=True)
class StepSine:
    """The default program, per chamber (Pa, gauge).

    chamber 0: 0 until ``t_step``; a 30 kPa step (the settling test); 60 kPa from 3 s;
    from 5 s a sine 40 kPa +- 20 kPa at 0.5 Hz.  chamber 1 (and others): a 15 kPa step from
    1.5 s to 4 s, else 0 -- the antagonist is exercised without fighting chamber 0 for long.
    """

    n_chambers: int
    t_step: float = 0.5

    def __call__(self, t: float) -> list[float]:
        if t < self.t_step:
            p0 = 0.0
        elif t < 3.0:
            p0 = 30e3
        elif t < 5.0:
            p0 = 60e3
        else:
            p0 = 40e3 + 20e3 * math.sin(2.0 * math.pi * 0.5 * (t - 5.0))
        p1 = 15e3 if 1.5 <= t < 4.0 else 0.0
        return [p0] + [p1] * (self.n_chambers - 1)


class CsvProgram:
    """Set-points from a CSV: header ``t_s,chamber_0_kpa[,chamber_1_kpa...]``; each row holds
    until the next (zero-order hold); before the first row, 0. Chambers without a column get 0."""

    def __init__(self, path: str | Path, n_chambers: int):
        path = Path(path)
        if not path.is_file():
            raise SoftLoopError(f"set-point file {path} does not exist")
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
        if not rows or rows[0][0].strip() != "t_s":
            raise SoftLoopError(f"{path}: the first line must be a header 't_s,chamber_0_kpa,...'")
        header = [h.strip() for h in rows[0]]
        cols = []
        for h in header[1:]:
            if not (h.startswith("chamber_") and h.endswith("_kpa")):
                raise SoftLoopError(f"{path}: column '{h}' is not chamber_N_kpa")
            c = int(h[len("chamber_"):-len("_kpa")])
            if not 0 <= c < n_chambers:
                raise SoftLoopError(f"{path}: column '{h}': this robot has chambers 0..{n_chambers - 1}")
            cols.append(c)
        self.times: list[float] = []
        self.values: list[list[float]] = []
        for i, row in enumerate(rows[1:], start=2):
            if not row or not "".join(row).strip():
                continue
            if len(row) != len(header):
                raise SoftLoopError(f"{path}:{i}: expected {len(header)} values, got {len(row)}")
            try:
                t = float(row[0])
                vals = [float(v) for v in row[1:]]
            except ValueError:
                raise SoftLoopError(f"{path}:{i}: not a number in {row}") from None
            if not all(math.isfinite(v) for v in [t, *vals]):
                raise SoftLoopError(f"{path}:{i}: non-finite value")
            if self.times and t <= self.times[-1]:
                raise SoftLoopError(f"{path}:{i}: times must increase (t={t} after {self.times[-1]})")
            sp = [0.0] * n_chambers
            for c, v in zip(cols, vals):
                sp[c] = v * 1e3
            self.times.append(t)
            self.values.append(sp)
        if not self.times:
            raise SoftLoopError(f"{path}: no set-point rows")
        self.n = n_chambers
        self._i = 0

    def __call__(self, t: float) -> list[float]:
        # monotone time in a run: walk forward
        if self._i and t < self.times[self._i - 1]:
            self._i = 0
        while self._i < len(self.times) and self.times[self._i] <= t:
            self._i += 1
        return list(self.values[self._i - 1]) if self._i else [0.0] * self.n
