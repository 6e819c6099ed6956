"""The measurement-source base: :class:`Sample`, :class:`MeasurementSource`, :class:`SensorError` and
the spec helpers, re-exported by :mod:`host.sense.source` (read its docstring: the rules every source
keeps). Sources (mocap, camera, wire) import their base from here, so that :func:`host.sense.source.open_sensor`
can import them without a circle of imports."""

from __future__ import annotations

import abc
import collections
import math
import re
import threading
import time
from dataclasses import dataclass

from host.errors import SoftLoopError

__all__ = ["Sample", "MeasurementSource", "SensorError", "parse_spec", "output_axes", "take_float",
           "common_options"]


class SensorError(SoftLoopError):
    """A measurement source could not be opened, or it stopped delivering (one line: which
    sensor, what happened, what to check)."""


@dataclass(frozen=True)
class Sample:
    """One measurement.

    Attributes
    ----------
    t_capture : float
        When the sensor captured it, host ``time.monotonic()`` seconds (the sensor's stamp mapped
        to host time, or ``t_receive`` less the sensor's known latency).
    t_receive : float
        When the host had the result (for a camera: after the marker detection).
    value : tuple of float
        The robot's outputs, in its ``robot.outputs`` order (m).
    seq : int
        The sensor's frame number (increasing; a gap is a frame dropped, stale or a dropout).
    """

    t_capture: float
    t_receive: float
    value: tuple
    seq: int

    @property
    def latency_s(self) -> float:
        """Capture to result, s."""
        return self.t_receive - self.t_capture


class _Running:
    """Mean, standard deviation and maximum of a stream of numbers (Welford)."""

    __slots__ = ("n", "mean", "m2", "max")

    def __init__(self):
        self.n, self.mean, self.m2, self.max = 0, 0.0, 0.0, -math.inf

    def add(self, x: float) -> None:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self.m2 += d * (x - self.mean)
        self.max = max(self.max, x)

    def std(self) -> float | None:
        return math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else None


class MeasurementSource(abc.ABC):
    """The robot's measured outputs from an external sensor (see the module docstring).

    Parameters
    ----------
    name : str
        What the messages call the sensor (``"mocap qualisys at HOST"``, ``"camera 0"``).
    dim : int
        Length of each sample's value.
    max_age_s : float
        A sample older than this at poll time is stale: dropped, counted, never returned.
    lost_after_s : float
        A poll this long after the last sample (or after the open, before any) raises
        :class:`SensorError` (:meth:`_lost_message`).
    queue_size : int
        Frames kept between polls; beyond it the oldest go (``overruns``).
    outputs : tuple of str
        The names of the value's components (the robot's outputs).
    """

    #: "mocap" or "camera"
    kind: str = ""

    def __init__(self, name: str, dim: int, max_age_s: float = 0.1, lost_after_s: float = 1.0,
                 queue_size: int = 256, outputs: tuple = ()):
        if not (max_age_s > 0 and lost_after_s > 0 and int(queue_size) >= 1):
            raise SensorError(f"{name}: max_age, lost and queue must be positive (got {max_age_s:g} s, "
                              f"{lost_after_s:g} s, {queue_size})")
        self.name = name
        self.dim = int(dim)
        self.outputs = tuple(outputs)
        self.max_age_s = float(max_age_s)
        self.lost_after_s = float(lost_after_s)
        self._lock = threading.Lock()
        self._pending = collections.deque(maxlen=int(queue_size))
        self._error: BaseException | None = None
        self._closed = False
        self._t_open = time.monotonic()
        self._last_seq: int | None = None
        self._last_tc: float | None = None
        self._t_last_good: float | None = None     # receive time of the last frame with a value
        self._frames = 0                           # frames the sensor delivered (with or without the body)
        self._n = {"samples": 0, "dropouts": 0, "stale": 0, "repeats": 0, "overruns": 0}
        self._outliers: int | None = None          # a source that rejects outliers sets 0
        self._ivl_prev: float | None = None
        self._lat = _Running()
        self._age = _Running()
        self._ivl = _Running()

    # ------------------------------------------------------------------ producer side

    def _offer(self, seq: int, t_capture: float, t_receive: float, value) -> None:
        """A frame with a measurement (thread-safe)."""
        with self._lock:
            self._frames += 1
            if len(self._pending) == self._pending.maxlen:
                self._n["overruns"] += 1
            self._pending.append((int(seq), float(t_capture), float(t_receive), tuple(float(v) for v in value)))

    def _dropout(self, seq: int | None = None, t_receive: float | None = None) -> None:
        """A frame in which the sensor did not see the body (thread-safe)."""
        with self._lock:
            self._frames += 1
            self._n["dropouts"] += 1

    def _outlier(self) -> None:
        with self._lock:
            self._frames += 1
            self._outliers = (self._outliers or 0) + 1

    def _fail(self, exc: BaseException) -> None:
        """The sensor failed; the next poll raises ``exc`` (after the samples before it)."""
        with self._lock:
            if self._error is None:
                self._error = exc

    def _pump(self, now: float) -> None:
        """A source read at poll time reads its sensor here (default: none, a thread feeds it)."""

    def _lost_message(self, silent_s: float) -> str:
        return f"{self.name}: no sample for {silent_s:.1f} s"

    # ------------------------------------------------------------------ consumer side

    def poll(self, now: float | None = None) -> list[Sample]:
        """The samples that arrived since the last poll and were never returned, oldest first.

        ``now`` (host monotonic seconds, default ``time.monotonic()``): a frame received after it
        waits for a later poll; one captured more than ``max_age_s`` before it is stale (dropped,
        counted). Raises :class:`SensorError` when the sensor failed, or when no sample has come for
        ``lost_after_s``.
        """
        if self._closed:
            raise SensorError(f"{self.name}: poll() after close()")
        now = time.monotonic() if now is None else float(now)
        self._pump(now)
        with self._lock:
            raw = []
            keep = collections.deque(maxlen=self._pending.maxlen)
            for f in self._pending:
                (raw if f[2] <= now else keep).append(f)
            self._pending = keep
            err = self._error
        out = []
        for seq, tc, tr, v in raw:
            if (self._last_seq is not None and seq <= self._last_seq) or \
                    (self._last_tc is not None and tc <= self._last_tc):
                self._n["repeats"] += 1
                continue
            self._last_seq, self._last_tc = seq, tc
            if len(v) != self.dim or not all(math.isfinite(x) for x in v):
                self._n["dropouts"] += 1
                continue
            self._t_last_good = tr
            if now - tc > self.max_age_s:
                self._n["stale"] += 1
                continue
            self._n["samples"] += 1
            self._lat.add(tr - tc)
            self._age.add(now - tc)
            if self._ivl_prev is not None:
                self._ivl.add(tc - self._ivl_prev)
            self._ivl_prev = tc
            out.append(Sample(tc, tr, v, seq))
        if err is not None and not out:
            raise err
        if not out:
            since = self._t_last_good if self._t_last_good is not None else self._t_open
            if now - since > self.lost_after_s:
                raise SensorError(self._lost_message(now - since))
        return out

    def stats(self) -> dict:
        """Counts and timing: samples (returned), dropouts, stale, repeats, overruns (and outliers where
        the source rejects them), frames, latency_mean_s / latency_max_s (capture to result), age_mean_s /
        age_max_s (capture to poll), interval_mean_s / interval_std_s (between returned samples' captures:
        the jitter). Times are None before there is anything to measure."""
        with self._lock:
            d = dict(self._n, frames=self._frames)
            if self._outliers is not None:
                d["outliers"] = self._outliers
        f = lambda r: None if r.n == 0 else r.mean  # noqa: E731
        d.update(latency_mean_s=f(self._lat), latency_max_s=self._lat.max if self._lat.n else None,
                 age_mean_s=f(self._age), age_max_s=self._age.max if self._age.n else None,
                 interval_mean_s=f(self._ivl), interval_std_s=self._ivl.std())
        d["kind"] = self.kind
        d["sensor"] = self.name
        return d

    def close(self) -> None:
        """Stop reading the sensor (idempotent)."""
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------- specs

_OPT = re.compile(r",(?=[A-Za-z_][A-Za-z0-9_]*=)")


def parse_spec(spec: str) -> tuple[str, str, dict]:
    """``"KIND:REST,k=v,k2=v2"`` -> ``(kind, rest, {k: v})``. An option's value may hold commas
    (``rigid_bodies=tip(0,0,0,1,0,0,0)``): a new option starts only at ``,name=``."""
    if not isinstance(spec, str) or ":" not in spec:
        raise SensorError(f"--sensor {spec!r}: expected mocap:TYPE:HOST:BODY, camera:DEVICE_OR_FILE "
                          f"or wire:PATH")
    parts = _OPT.split(spec)
    head, opts = parts[0], {}
    for p in parts[1:]:
        k, _, v = p.partition("=")
        if k in opts:
            raise SensorError(f"--sensor {spec!r}: option {k} given twice")
        opts[k] = v
    kind, _, rest = head.partition(":")
    return kind.strip().lower(), rest, opts


def output_axes(cfg, what: str) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The robot's outputs (names) and, for each, its axis in (x, y, z): the tip outputs of a robot
    file (``tip_x``, ``tip_z`` / ``tip_x``, ``tip_y``, ``tip_z``). ``cfg`` None: (x, y, z)."""
    outputs = tuple(getattr(getattr(cfg, "robot", None), "outputs", None) or ("tip_x", "tip_y", "tip_z"))
    axes = []
    for o in outputs:
        m = re.fullmatch(r"tip_([xyz])", o)
        if m is None:
            raise SensorError(f"{what} measures one point (the tip); the robot's outputs are "
                              f"{', '.join(outputs)}: use a robot file whose [mocap] has points = \"tip\"")
        axes.append("xyz".index(m.group(1)))
    return outputs, tuple(axes)


def take_float(opts: dict, key: str, default: float, what: str, low: float = 0.0, open_low: bool = True) -> float:
    """Pop option ``key`` as a finite number above ``low`` (``default`` if absent)."""
    if key not in opts:
        return default
    raw = opts.pop(key)
    try:
        v = float(raw)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or (v <= low if open_low else v < low):
        raise SensorError(f"{what}: option {key}={raw!r} must be a number {'>' if open_low else '>='} {low:g}")
    return v


def common_options(opts: dict, what: str) -> dict:
    """max_age_ms, lost_s, queue: the base class's keyword arguments."""
    q = take_float(opts, "queue", 256, what, low=1, open_low=False)
    if q != int(q):
        raise SensorError(f"{what}: option queue={q:g} must be an integer >= 1")
    return dict(max_age_s=take_float(opts, "max_age_ms", 100.0, what) / 1e3,
                lost_after_s=take_float(opts, "lost_s", 1.0, what), queue_size=int(q))
