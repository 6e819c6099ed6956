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
    until the next (zero-order hold); before the first row, 0. Chambers without a column get 0.

    ``limits_pa`` (one per chamber, the robot's ``setpoint_max_pa``): every value must lie in
    0 .. that limit; a value outside it, a non-number, a missing cell or a time that does not
    increase is refused with the file's line number (:class:`SoftLoopError`)."""

    def __init__(self, path: str | Path, n_chambers: int, limits_pa=None):
        path = Path(path)
        if not path.is_file():
            raise SoftLoopError(f"set-point file {path} " + ("is a folder, not a CSV file" if path.is_dir()
                                                             else "does not exist"))
        try:
            with path.open(newline="", encoding="utf-8") as f:
                rows = list(csv.reader(f))
        except UnicodeDecodeError as e:
            raise SoftLoopError(f"{path}: not a text CSV file ({e.reason} at byte {e.start})") from None
        except (OSError, csv.Error) as e:
            raise SoftLoopError(f"{path}: cannot read the set-points ({e})") from None
        if not rows or not rows[0] or rows[0][0].strip() != "t_s":
            raise SoftLoopError(f"{path}:1: the first line must be a header 't_s,chamber_0_kpa,...'")
        header = [h.strip() for h in rows[0]]
        cols = []
        for h in header[1:]:
            num = h[len("chamber_"):-len("_kpa")] if h.startswith("chamber_") and h.endswith("_kpa") else ""
            if not num.isdigit():
                raise SoftLoopError(f"{path}:1: column '{h}' is not chamber_N_kpa (N a chamber number)")
            c = int(num)
            if not 0 <= c < n_chambers:
                raise SoftLoopError(f"{path}:1: column '{h}': this robot has chambers 0..{n_chambers - 1}")
            if c in cols:
                raise SoftLoopError(f"{path}:1: column '{h}' appears twice")
            cols.append(c)
        limits = list(limits_pa) if limits_pa is not None else None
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
                raise SoftLoopError(f"{path}:{i}: non-finite value in {row}")
            if t < 0:
                raise SoftLoopError(f"{path}:{i}: time {t} s is negative (a run starts at t_s = 0)")
            if self.times and t <= self.times[-1]:
                raise SoftLoopError(f"{path}:{i}: times must increase (t={t} after {self.times[-1]})")
            sp = [0.0] * n_chambers
            for c, v, h in zip(cols, vals, header[1:]):
                if v < 0 or (limits is not None and v * 1e3 > limits[c]):
                    top = f"{limits[c] / 1e3:g}" if limits is not None else "its maximum"
                    raise SoftLoopError(f"{path}:{i}: {h} = {v:g} kPa is outside 0 .. {top} kPa, the "
                                        f"set-point range of chamber {c}")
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
