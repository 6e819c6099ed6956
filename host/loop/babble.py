"""Motor babbling (visuo-dynamic paper): random targets reached over random 1-5 s ramps."""

from __future__ import annotations

import random


class Babble:
    """Piecewise-linear random set-points per actuated chamber.

    Each actuated chamber ramps linearly from its current value to a target drawn uniformly in
    [lo, hi] over a duration drawn uniformly in [ramp_min_s, ramp_max_s], then draws the next.
    Chambers not in ``actuated`` stay at 0. Deterministic for a seed.
    """

    def __init__(self, n_chambers: int, actuated: list[int], lo: list[float], hi: list[float],
                 seed: int = 0, ramp_min_s: float = 1.0, ramp_max_s: float = 5.0):
        self.n = n_chambers
        self.actuated = list(actuated)
        self.lo, self.hi = list(lo), list(hi)
        self.rng = random.Random(seed)
        self.rmin, self.rmax = ramp_min_s, ramp_max_s
        self.seg = {c: (0.0, 0.0, 0.0, 0.0) for c in self.actuated}  # t0, p0, t1, p1
        for i, c in enumerate(self.actuated):
            self._next(c, i, 0.0, 0.0)

    def _next(self, c: int, i: int, t0: float, p0: float) -> None:
        t1 = t0 + self.rng.uniform(self.rmin, self.rmax)
        self.seg[c] = (t0, p0, t1, self.rng.uniform(self.lo[i], self.hi[i]))

    def __call__(self, t: float) -> list[float]:
        out = [0.0] * self.n
        for i, c in enumerate(self.actuated):
            t0, p0, t1, p1 = self.seg[c]
            while t >= t1:
                self._next(c, i, t1, p1)
                t0, p0, t1, p1 = self.seg[c]
            out[c] = p0 + (p1 - p0) * (t - t0) / (t1 - t0)
        return out
