"""IMU samples on the wire: HIL_IMU (simulator -> firmware) and IMU_TELEMETRY (firmware -> host).

Both messages carry one IMU sample as two frames (``KIND`` ACCEL, then GYRO) sharing the
sample's ``COUNTER`` (modulo 256), each axis an int16 register count as an MPU6050 holds it;
the DBC's scale makes them m/s^2 (accelerometer, +-4 g full scale) and rad/s (gyro,
+-500 deg/s). Nothing here re-declares the layout: ranges, scales and ids come from
``protocol/softloop.dbc`` through cantools.

- :class:`ImuEncoder` turns samples in SI units into HIL_IMU payloads. A value beyond the full
  scale saturates at the register's limit (as the IMU's own ADC does; the firmware then marks the
  sample SATURATED); a sample with a non-finite value is not sent (counted in
  :attr:`ImuEncoder.skipped`): its counter is used up all the same, so the firmware counts it
  as lost, as it would a sample a real bus dropped.
- :func:`imu_frames` is the one-call form: ``[(frame_id, payload), ...]`` for a list of samples
  ``(index, counter, accel (3), gyro (3))`` (what :class:`host.loop.plant.SimPlant` hands the
  loop) or for an object with an ``imu()`` method returning the simulator's sample dicts.
- :class:`ImuAssembler` pairs the two IMU_TELEMETRY halves of each sample back into one
  record per IMU (what :class:`host.target.firmware.FirmwareLink` keeps in ``tm.imu``).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

from host.errors import SoftLoopError
from host.protocol.dbc import load_db
from host.protocol.enums import ImuKind, names

__all__ = ["ImuEncoder", "ImuAssembler", "imu_frames", "IMU_KINDS"]

#: KIND names of HIL_IMU / IMU_TELEMETRY by value (the DBC's value table,
#: :class:`host.protocol.enums.ImuKind`)
IMU_KINDS = names(ImuKind)


class ImuEncoder:
    """HIL_IMU payloads from IMU samples in SI units (see the module's text).

    Parameters
    ----------
    db : cantools Database, optional
        Defaults to :func:`host.protocol.dbc.load_db`.
    """

    def __init__(self, db=None):
        db = db if db is not None else load_db()
        self.message = db.get_message_by_name("HIL_IMU")
        #: the HIL_IMU frame id
        self.frame_id = self.message.frame_id
        sig = {s.name: s for s in self.message.signals}
        #: (scale, raw min, raw max) of one accelerometer / gyro axis, by kind
        self._axis = {}
        for kind in IMU_KINDS:
            s = sig[f"{kind}_X"]
            lo = math.ceil(s.minimum / s.scale - 1e-9)
            hi = math.floor(s.maximum / s.scale + 1e-9)
            self._axis[kind] = (float(s.scale), int(lo), int(hi))
        #: IMU indices the message can carry (0 .. max)
        self.max_index = int(sig["IMU"].maximum)
        #: samples not sent because a value was not finite
        self.skipped = 0
        #: axis values sent saturated at the register's limit
        self.saturated = 0

    def counts(self, kind: str, xyz: Sequence[float]) -> list[int]:
        """Register counts of one half (``kind`` ``"ACCEL"`` or ``"GYRO"``) from m/s^2 or rad/s:
        rounded to the nearest count, saturated at the int16 limits. Raises ValueError for a
        non-finite value or a vector that is not 3 long."""
        scale, lo, hi = self._axis[kind]
        if len(xyz) != 3:
            raise ValueError(f"an IMU {kind.lower()} sample has 3 axes, got {len(xyz)}")
        out = []
        for v in xyz:
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"IMU {kind.lower()} value {v!r} is not finite")
            c = round(v / scale)
            if c < lo or c > hi:
                self.saturated += 1
                c = lo if c < lo else hi
            out.append(int(c))
        return out

    def payloads(self, index: int, counter: int, accel: Sequence[float], gyro: Sequence[float]) -> list[bytes]:
        """The two HIL_IMU payloads (ACCEL, then GYRO) of one sample. Raises ValueError for an
        index outside ``0 .. max_index`` or a non-finite value (nothing is encoded then)."""
        index = int(index)
        if not 0 <= index <= self.max_index:
            raise ValueError(f"IMU index {index} outside 0..{self.max_index} (HIL_IMU's IMU signal)")
        halves = [("ACCEL", self.counts("ACCEL", accel)), ("GYRO", self.counts("GYRO", gyro))]
        out = []
        for kind_value, (kind, c) in enumerate(halves):
            sig = {"KIND": kind_value, "IMU": index, "COUNTER": int(counter) & 0xFF,
                   f"{kind}_X": c[0], f"{kind}_Y": c[1], f"{kind}_Z": c[2]}
            out.append(bytes(self.message.encode(sig, scaling=False, strict=True)))
        return out

    def frames(self, samples: Iterable[tuple]) -> list[tuple[int, bytes]]:
        """``[(frame_id, payload), ...]`` for samples ``(index, counter, accel, gyro)``; a sample
        with a non-finite value is left out (counted in :attr:`skipped`)."""
        out = []
        fid = self.frame_id
        for index, counter, accel, gyro in samples:
            try:
                pl = self.payloads(index, counter, accel, gyro)
            except ValueError as exc:
                if "not finite" not in str(exc):
                    raise
                self.skipped += 1
                continue
            out.extend((fid, d) for d in pl)
        return out


_DEFAULT_ENCODER: ImuEncoder | None = None


def imu_frames(sim_or_samples, counters: Sequence[int] | None = None,
               encoder: ImuEncoder | None = None) -> list[tuple[int, bytes]]:
    """HIL_IMU ``(frame_id, payload)`` pairs, ACCEL then GYRO per sample.

    Parameters
    ----------
    sim_or_samples : samples ``(index, counter, accel_m_s2 (3), gyro_rad_s (3))``, or an object
        whose ``imu()`` returns one dict per IMU with ``accel_m_s2`` and ``gyro_rad_s`` (a
        simulator: every IMU's latest sample, numbered by ``counters``)
    counters : the sample counter of each IMU (needed with a simulator; ignored otherwise)
    encoder : the :class:`ImuEncoder` to use (its counters of skipped and saturated values);
        default one shared encoder
    """
    global _DEFAULT_ENCODER
    if encoder is None:
        if _DEFAULT_ENCODER is None:
            _DEFAULT_ENCODER = ImuEncoder()
        encoder = _DEFAULT_ENCODER
    reader = getattr(sim_or_samples, "imu", None)
    if callable(reader):
        readings = reader()
        if counters is None or len(counters) != len(readings):
            raise SoftLoopError(f"imu_frames: {len(readings)} IMUs need as many sample counters, "
                                f"got {None if counters is None else len(counters)}")
        samples = [(i, counters[i], r["accel_m_s2"], r["gyro_rad_s"]) for i, r in enumerate(readings)]
    else:
        samples = sim_or_samples
    return encoder.frames(samples)


class ImuAssembler:
    """Pairs IMU_TELEMETRY halves into samples: :meth:`add` takes one decoded frame (physical
    values, ``decode_choices=False``) and returns the IMU's complete sample when both halves of
    one counter have arrived, else None.

    A sample record: ``{"imu", "counter", "status", "accel_m_s2", "gyro_rad_s", "t_s"}``,
    ``status`` the DBC's name (``"OK"``, ``"SATURATED"``, ``"STALE"``), ``t_s`` the caller's
    clock when it completed. :attr:`lost` counts samples missing between consecutive counters,
    :attr:`unpaired` halves whose partner never came.
    """

    def __init__(self, db=None):
        db = db if db is not None else load_db()
        sig = db.get_message_by_name("IMU_TELEMETRY").get_signal_by_name("STATUS")
        self.status_names = {int(k): str(v) for k, v in sig.choices.items()}
        self._half: dict[int, tuple[int, int, dict]] = {}
        self._last_counter: dict[int, int] = {}
        self.lost = 0
        self.unpaired = 0

    def add(self, s: dict, t_s: float) -> dict | None:
        imu = int(s["IMU"])
        kind = int(s["KIND"])
        counter = int(s["COUNTER"])
        prefix = IMU_KINDS[kind]
        xyz = [float(s[f"{prefix}_{a}"]) for a in "XYZ"]
        pend = self._half.get(imu)
        if pend is not None and (pend[0] != counter or pend[1] == kind):
            self.unpaired += 1
            pend = None
        if pend is None:
            self._half[imu] = (counter, kind, {"xyz": xyz, "status": int(s["STATUS"])})
            return None
        del self._half[imu]
        other = pend[2]
        accel, gyro = (other["xyz"], xyz) if kind == 1 else (xyz, other["xyz"])
        st = max(int(s["STATUS"]), other["status"])
        status = self.status_names.get(st, str(st))
        if status != "STALE":  # a stale report repeats the last sample's counter
            last = self._last_counter.get(imu)
            if last is not None:
                gap = (counter - last) & 0xFF
                if gap > 1:
                    self.lost += gap - 1
            self._last_counter[imu] = counter
        return {"imu": imu, "counter": counter, "status": status, "accel_m_s2": accel,
                "gyro_rad_s": gyro, "t_s": float(t_s)}
