"""A robot's inputs and its firmware channels: input space, default programs, babbling.

The firmware drives *channels*: pressure chambers (Pa) or motors (rod position, m). A robot's
*inputs* are what a learning method or a controller sees (the paper's u):

- the planar arm and the chamber arms: the actuated chambers' pressure set-points, Pa;
- the swimmer: its six chamber set-points, Pa, moving in antagonistic pairs about the pair's
  fill pressure, ``u[2j] - bias = -(u[2j+1] - bias)`` (``[actuation]``);
- the tendon arm: (extension, bend_x, bend_y), m; rod ``i``'s set-point is ``input_map_i . u``.

Programs are callables ``t -> channel set-points`` (a list, one per channel); those made here
also keep ``last_inputs``, the robot's inputs at the last call, for datasets.
"""

from __future__ import annotations

import math
import random

from host.errors import SoftLoopError

from .robot_config import ChainRobotConfig

__all__ = ["InputSpace", "input_space", "DefaultProgram", "BabbleProgram", "inputs_to_channels"]


class InputSpace:
    """The robot's inputs: names, unit, limits, and the map to channel set-points."""

    def __init__(self, cfg):
        self.cfg = cfg
        chain = isinstance(cfg, ChainRobotConfig)
        self.motor = chain and cfg.robot.actuator == "motor"
        self.names = list(cfg.robot.inputs)
        self.n_channels = cfg.n_chambers
        self.pairs: list[tuple[int, int]] = []
        self.bias = 0.0
        if self.motor:
            self.unit = "m"
            self.map = [list(r.input_map) for r in cfg.rods]
            # the inputs' box: every rod stays within its set-point limit for any u in it
            w = [sum(abs(a) for a in row) for row in self.map]
            lim = cfg.motor.setpoint_max_m / max(w)
            self.lo = [-lim] * len(self.names)
            self.hi = [lim] * len(self.names)
            self.channel_unit = "m"
        else:
            self.unit = "Pa"
            self.channel_unit = "Pa"
            names = [c.name for c in cfg.chambers]
            self.index = [names.index(n) for n in self.names]
            self.lo = [0.0] * len(self.names)
            self.hi = [cfg.chambers[c].setpoint_max_pa for c in self.index]
            act = getattr(cfg, "actuation", None)
            if act is not None:
                self.bias = act.bias_pa
                for a, b in act.antagonistic_pairs:
                    self.pairs.append((names.index(a), names.index(b)))

    @property
    def m(self) -> int:
        return len(self.names)

    def to_channels(self, u) -> list[float]:
        """Channel set-points for inputs ``u`` (a list in input order)."""
        if len(u) != self.m:
            raise SoftLoopError(f"{self.cfg.robot.name} has {self.m} inputs ({', '.join(self.names)}), got {len(u)}")
        if self.motor:
            return [sum(a * x for a, x in zip(row, u)) for row in self.map]
        out = [0.0] * self.n_channels
        for c, v in zip(self.index, u):
            out[c] = v
        return out


def input_space(cfg) -> InputSpace:
    return InputSpace(cfg)


def inputs_to_channels(cfg, u) -> list[float]:
    return InputSpace(cfg).to_channels(u)


class DefaultProgram:
    """``softloop run``'s default set-points: steps, then a sine, on the first input.

    Pressure robots (scaled to the first input's set-point limit ``P``): 0 until 0.5 s (the
    settling step), ``0.2 P`` to 3 s, ``0.4 P`` to 5 s, then ``0.3 P + 0.15 P sin(pi t)``; the second
    input ``0.1 P`` from 1.5 to 4 s. An antagonistic pair moves about its fill pressure (the
    partner mirrors it). Motor robots (``X`` = the inputs' limit): the extension 0.2 X from 0.5 s,
    0.4 X from 3 s, from 5 s the second input 0.15 X sin(pi (t - 5) / 2).
    """

    def __init__(self, cfg):
        self.space = s = InputSpace(cfg)
        self.last_inputs = [0.0] * s.m

    def __call__(self, t: float) -> list[float]:
        s = self.space
        m = s.m
        if s.motor:
            X = s.hi[0]
            u = [0.0] * m
            if t >= 0.5:
                u[0] = 0.2 * X if t < 3.0 else 0.4 * X
            if t >= 5.0 and m > 1:   # within the lead screws' speed (a few mm/s)
                u[1] = 0.15 * X * math.sin(0.5 * math.pi * (t - 5.0))
            self.last_inputs = u
            return s.to_channels(u)
        P = s.hi[0]
        if t < 0.5:
            d0 = 0.0
        elif t < 3.0:
            d0 = 0.2 * P
        elif t < 5.0:
            d0 = 0.4 * P
        else:
            d0 = 0.3 * P + 0.15 * P * math.sin(math.pi * (t - 5.0))
        d1 = 0.1 * P if 1.5 <= t < 4.0 else 0.0
        u = [0.0] * m
        if s.pairs:
            amp = min(P - s.bias, s.bias)
            u = [s.bias] * m
            a, b = s.pairs[0]
            d = min(d0, amp)
            u[s.index.index(a)] = s.bias + d
            u[s.index.index(b)] = s.bias - d
        else:
            u[0] = d0
            if m > 1:
                u[1] = d1
        self.last_inputs = u
        return s.to_channels(u)


class BabbleProgram:
    """Motor babbling (the visuo-dynamic paper): each independent input ramps linearly to a
    random target, drawn uniformly in its range, over a random 1-5 s, then draws the next.

    Independent inputs: each input of a chamber robot; one per antagonistic pair (its swing
    about the fill pressure); the motor robot's inputs. ``max_fraction`` scales the ranges.
    Deterministic for a seed.
    """

    def __init__(self, cfg, seed: int = 0, max_fraction: float = 1.0, ramp_min_s: float = 1.0,
                 ramp_max_s: float = 5.0):
        if not 0 < max_fraction <= 1:
            raise SoftLoopError("max_fraction must be in (0, 1]")
        self.space = s = InputSpace(cfg)
        self.rng = random.Random(seed)
        self.rmin, self.rmax = ramp_min_s, ramp_max_s
        if s.pairs:
            paired = {c for pr in s.pairs for c in pr}
            amp = min(min(s.hi) - s.bias, s.bias) * max_fraction
            self.ranges = [(-amp, amp)] * len(s.pairs)
            self.free = [i for i, c in enumerate(s.index) if c not in paired]
            self.ranges += [(s.lo[i], s.hi[i] * max_fraction) for i in self.free]
        elif s.motor:
            self.ranges = [(lo * max_fraction, hi * max_fraction) for lo, hi in zip(s.lo, s.hi)]
            self.free = []
        else:
            self.ranges = [(lo, hi * max_fraction) for lo, hi in zip(s.lo, s.hi)]
            self.free = []
        start = [0.0] * len(self.ranges)
        self.seg = [self._next(0.0, v, k) for k, v in enumerate(start)]
        self.last_inputs = [0.0] * s.m

    def _next(self, t0: float, v0: float, k: int):
        lo, hi = self.ranges[k]
        return (t0, v0, t0 + self.rng.uniform(self.rmin, self.rmax), self.rng.uniform(lo, hi))

    def independent(self, t: float) -> list[float]:
        out = []
        for k in range(len(self.seg)):
            t0, v0, t1, v1 = self.seg[k]
            while t >= t1:
                self.seg[k] = self._next(t1, v1, k)
                t0, v0, t1, v1 = self.seg[k]
            out.append(v0 + (v1 - v0) * (t - t0) / (t1 - t0))
        return out

    def __call__(self, t: float) -> list[float]:
        s = self.space
        w = self.independent(t)
        if s.pairs:
            u = [s.bias] * s.m
            for j, (a, b) in enumerate(s.pairs):
                u[s.index.index(a)] = s.bias + w[j]
                u[s.index.index(b)] = s.bias - w[j]
            for k, i in enumerate(self.free):
                u[i] = w[len(s.pairs) + k]
        else:
            u = w
        self.last_inputs = u
        return s.to_channels(u)
