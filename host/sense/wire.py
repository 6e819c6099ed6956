"""The wiring file: a simulated robot's wires to an emulated board, and its motion capture.

``fw_emu --serial pty --wire PATH`` (the board, on its own real-time 1 kHz clock) and
``softloop robot-sim --robot R --wire PATH`` (the simulator on the wall clock: the "robot")
share one memory-mapped file of a fixed layout (``firmware/src/hal/host/wire.h``; this module
is its one Python definition, :data:`FIELDS`, checked against ``fw_emu --wire-layout`` by
tests/test_live.py):

- robot -> board: the board's own sensors, ADC counts per chamber and encoder counts per motor,
  which fw_emu's HAL reads at each of its ticks (``hal_adc_read``, ``hal_encoder_read``: the
  host sends no HIL frame, exactly as to a real board);
- board -> robot: the valve / H-bridge on-times of each tick (what HIL_ACTUATOR would carry)
  and their running totals, which the robot integrates whatever its own step times are;
  ``out_tick`` counts the board's ticks (its pulse on the wire);
- robot -> host: the motion capture, one sample at a time at the robot's mocap rate, with its
  capture time (CLOCK_MONOTONIC: the host's ``time.monotonic``) and its number.

Each section has one writer and a sequence lock (odd while written). :class:`WireMocap` is the
host's :class:`~host.sense.source.MeasurementSource` over the mocap section (``--sensor
wire:PATH``).
"""

from __future__ import annotations

import mmap
import os
import struct
import time

from host.errors import SoftLoopError
from host.sense.measurement import MeasurementSource, SensorError

__all__ = ["MAGIC", "VERSION", "CHANNELS", "MOCAP_MAX", "FIELDS", "OFFSETS", "SIZE", "WireFile", "WireMocap",
           "WireError"]

MAGIC = 0x52574C53  # "SLWR" as bytes
VERSION = 1
CHANNELS = 8
MOCAP_MAX = 64

#: (name, struct code, count) in file order; natural alignment, no padding (wire.h)
FIELDS = (
    ("magic", "I", 1), ("version", "I", 1), ("size", "I", 1), ("channels", "I", 1),
    ("sensor_seq", "I", 1), ("robot_pid", "I", 1), ("sensor_count", "Q", 1), ("sensor_time_ns", "Q", 1),
    ("adc", "H", CHANNELS), ("encoder", "i", CHANNELS),
    ("out_seq", "I", 1), ("board_pid", "I", 1), ("out_tick", "Q", 1), ("out_time_ns", "Q", 1),
    ("inlet_us", "H", CHANNELS), ("exhaust_us", "H", CHANNELS),
    ("inlet_total_us", "Q", CHANNELS), ("exhaust_total_us", "Q", CHANNELS),
    ("mocap_seq", "I", 1), ("mocap_dim", "I", 1), ("mocap_count", "Q", 1), ("mocap_capture_ns", "Q", 1),
    ("mocap", "d", MOCAP_MAX),
)


def _offsets():
    off, out = 0, {}
    for name, code, count in FIELDS:
        size = struct.calcsize(code)
        if off % size:
            raise AssertionError(f"wire field {name} is not aligned")  # the layout has no padding
        out[name] = off
        off += size * count
    return out, off


OFFSETS, SIZE = _offsets()
_CODE = {name: (code, count) for name, code, count in FIELDS}


class WireError(SoftLoopError):
    """The wiring file cannot be opened, or it is not one of this layout."""


def _now_ns() -> int:
    return time.monotonic_ns()  # CLOCK_MONOTONIC, as fw_emu's clock_gettime


class WireFile:
    """A mapped wiring file (created with the layout when it does not exist or is empty)."""

    def __init__(self, path, create: bool = True):
        self.path = str(path)
        flags = os.O_RDWR | (os.O_CREAT if create else 0)
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as e:
            raise WireError(f"cannot open the wiring file {self.path}: {e.strerror}") from None
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX)  # fw_emu may be creating it at the same moment
            st = os.fstat(fd)
            fresh = st.st_size == 0
            if fresh:
                if not create:
                    raise WireError(f"{self.path} is empty: start `softloop robot-sim --wire {self.path}` "
                                    "(or fw_emu --wire) first")
                os.ftruncate(fd, SIZE)
            elif st.st_size != SIZE:
                raise WireError(f"{self.path} is not a wiring file of this layout ({st.st_size} bytes, "
                                f"expected {SIZE})")
            self._mm = mmap.mmap(fd, SIZE, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
            if fresh or self._get("magic") == 0:
                self._mm[:] = bytes(SIZE)
                self._put("version", VERSION)
                self._put("size", SIZE)
                self._put("channels", CHANNELS)
                self._put("adc", [410] * CHANNELS)  # 0 Pa on the default sensor, as fw_emu's HAL
                self._put("magic", MAGIC)
            else:
                got = (self._get("magic"), self._get("version"), self._get("size"))
                if got != (MAGIC, VERSION, SIZE):
                    self._mm.close()
                    raise WireError(f"{self.path} is not a wiring file of this version (magic 0x{got[0]:08X} "
                                    f"version {got[1]} size {got[2]}; expected 0x{MAGIC:08X}, {VERSION}, {SIZE})")
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)  # the mapping stays

    # ------------------------------------------------------------------ raw access
    def _get(self, name):
        code, count = _CODE[name]
        v = struct.unpack_from(f"<{count}{code}", self._mm, OFFSETS[name])
        return v[0] if count == 1 else list(v)

    def _put(self, name, value) -> None:
        code, count = _CODE[name]
        if count == 1:
            struct.pack_into(f"<{code}", self._mm, OFFSETS[name], value)
        else:
            struct.pack_into(f"<{len(value)}{code}", self._mm, OFFSETS[name], *value)

    def _write(self, seq: str, fields: dict) -> None:
        """One writer's update under its sequence lock (x86 and the kernel's shared mapping keep
        the stores in program order)."""
        s = self._get(seq)
        self._put(seq, (s + 1) & 0xFFFFFFFF)
        for k, v in fields.items():
            self._put(k, v)
        self._put(seq, (s + 2) & 0xFFFFFFFF)

    def _read(self, seq: str, names, tries: int = 4):
        """A consistent copy of ``names``; None when nothing was written yet, or when every try
        met the writer mid-write (a writer preempted between its two sequence stores: the
        caller reads again at its next tick, and loses nothing: the outputs are running totals,
        the mocap sample keeps its number)."""
        for _ in range(tries):
            s0 = self._get(seq)
            if s0 & 1:
                continue
            vals = [self._get(n) for n in names]
            if self._get(seq) == s0:
                return None if s0 == 0 else vals
        return None

    # ------------------------------------------------------------------ the robot's side
    def write_sensors(self, adc, encoders=None) -> None:
        adc = [int(min(max(a, 0), 0xFFFF)) for a in adc][:CHANNELS]
        adc += [410] * (CHANNELS - len(adc))
        enc = [int(e) for e in (encoders or ())][:CHANNELS]
        enc += [0] * (CHANNELS - len(enc))
        self._write("sensor_seq", {"robot_pid": os.getpid(), "sensor_count": self._get("sensor_count") + 1,
                                   "sensor_time_ns": _now_ns(), "adc": adc, "encoder": enc})

    def read_outputs(self):
        """``(out_tick, out_time_ns, inlet_total_us, exhaust_total_us)``; None before the board's
        first tick."""
        return self._read("out_seq", ("out_tick", "out_time_ns", "inlet_total_us", "exhaust_total_us"))

    def write_mocap(self, values, capture_ns: int) -> None:
        vals = [float(v) for v in values]
        if len(vals) > MOCAP_MAX:
            raise WireError(f"a mocap sample of {len(vals)} values does not fit the wiring file ({MOCAP_MAX})")
        self._write("mocap_seq", {"mocap_dim": len(vals), "mocap_count": self._get("mocap_count") + 1,
                                  "mocap_capture_ns": int(capture_ns), "mocap": vals + [0.0] * (MOCAP_MAX - len(vals))})

    # ------------------------------------------------------------------ the host's side
    def read_mocap(self):
        """``(count, capture_ns, values)`` of the latest mocap sample; None before the first."""
        got = self._read("mocap_seq", ("mocap_count", "mocap_capture_ns", "mocap_dim", "mocap"))
        if got is None:
            return None
        count, cap, dim, vals = got
        return count, cap, tuple(vals[:dim])

    def board(self):
        """``(out_tick, out_time_ns, board_pid)``: the board's pulse on the wire."""
        return self._get("out_tick"), self._get("out_time_ns"), self._get("board_pid")

    def close(self) -> None:
        mm, self._mm = getattr(self, "_mm", None), None
        if mm is not None:
            mm.close()


class WireMocap(MeasurementSource):
    """The motion capture a ``softloop robot-sim`` writes into its wiring file, as a
    :class:`~host.sense.source.MeasurementSource` (``--sensor wire:PATH``).

    Read at poll time (:meth:`_pump`): the file holds the latest sample, with its number and
    capture stamp (already on the host's monotonic clock); a number not seen before is offered
    to the base class (which never returns a stale or repeated sample). Samples written and
    overwritten between two polls are counted in ``stats()["missed"]`` (the host polls every
    1 ms tick and the mocap runs at its rate, so on an unloaded host there are none).

    ``max_age_s`` (default three mocap periods of the robot file) and ``lost_after_s`` (default
    1 s) as the base class's.
    """

    kind = "mocap"

    def __init__(self, path, cfg, max_age_s: float | None = None, lost_after_s: float = 1.0):
        path = str(path)
        if not os.path.exists(path):
            raise SensorError(f"no wiring file at {path}: start `softloop robot-sim --robot ROBOT --wire {path}` first")
        try:
            wire = WireFile(path, create=False)
        except WireError as e:
            raise SensorError(str(e)) from None
        outputs = tuple(cfg.robot.outputs)
        rate = float(cfg.mocap.rate_hz)
        super().__init__(f"wire mocap at {path}", len(outputs),
                         max_age_s=3.0 / rate if max_age_s is None else float(max_age_s),
                         lost_after_s=lost_after_s, outputs=outputs)
        self.path = path
        self.wire = wire
        self._seen = None  # the last sample number read
        self.missed = 0

    def _pump(self, now: float) -> None:
        w = self.wire
        if w is None:
            return
        got = w.read_mocap()
        if got is None:
            return
        count, cap_ns, value = got
        if count == self._seen:
            return
        if self._seen is not None and count > self._seen + 1:
            self.missed += count - self._seen - 1
        self._seen = count
        if len(value) != self.dim:
            self._fail(SensorError(f"{self.path}: mocap samples of {len(value)} values, the robot file has "
                                   f"{self.dim} outputs: is robot-sim running the same robot?"))
            return
        self._offer(count, cap_ns * 1e-9, now, value)

    def _lost_message(self, silent_s: float) -> str:
        return (f"no mocap sample in {self.path} for {silent_s:.1f} s: is `softloop robot-sim --wire {self.path}` "
                "running?")

    def stats(self) -> dict:
        d = super().stats()
        d["missed"] = self.missed
        return d

    def close(self) -> None:
        super().close()
        w, self.wire = self.wire, None
        if w is not None:
            w.close()
