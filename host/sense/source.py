"""Measurement sources: a real robot's external sensors (motion capture, a camera) behind one interface.

A :class:`MeasurementSource` delivers the robot's measured outputs (its robot file's
``robot.outputs``: a planar arm's tip ``(x, z)``, a 3-D arm's ``(x, y, z)``, metres, the robot's
world frame) as :class:`Sample`\\ s, each stamped with when the sensor captured it and when the
host had it, both in the host's ``time.monotonic()`` seconds::

    src = open_sensor("mocap:qualisys:192.168.1.10:tip", cfg)      # or camera:0,intrinsics=cam.json
    for s in src.poll():            # only samples never returned before, oldest first
        s.value, s.t_capture, s.latency_s
    src.stats()                     # samples, dropouts, stale, latency, interval jitter, ...
    src.close()

Rules every source keeps (the base class enforces them, whatever the sensor):

- **never stale as fresh**: a sample whose capture is older than ``max_age_s`` at poll time is
  dropped and counted ``stale``, never returned;
- **never twice**: a sample that repeats one already returned or dropped (the same or an
  earlier sensor frame number ``seq``, or the same or an earlier capture stamp) is counted
  ``repeats`` and not returned;
- **never a dropout**: a frame in which the sensor did not see the body or marker (absent, NaN)
  is counted ``dropouts`` and never forwarded; after ``lost_after_s`` without a sample the next
  poll raises :class:`SensorError` naming the sensor (``mocap body tip is not tracked by
  qualisys at HOST``);
- **latency stamped and measured**: ``t_capture`` is the sensor's own capture stamp mapped to
  host time, or the receive time less the sensor's known latency; ``Sample.latency_s =
  t_receive - t_capture``; ``stats()`` also gives the age of the samples when the consumer got
  them (``age_mean_s``, ``age_max_s``: capture to poll), and the capture interval's mean and
  standard deviation (the stream's jitter).

A source fed by a background thread (the mocap reader, the camera reader) hands each frame to
:meth:`MeasurementSource._offer` (a bounded queue: when the consumer does not poll, the oldest
pending frames are dropped and counted ``overruns``), a frame without the body to
:meth:`_dropout`, and a failure to :meth:`_fail` (raised at the next poll, after the samples that
came before it). A source read at poll time overrides :meth:`_pump`.

Specs of :func:`open_sensor` (options ``,key=value`` after the spec; the ones a source does not
know are refused, except mocap's, which go on to libmotioncapture)::

    mocap:TYPE:HOST:BODY[,k=v...]       libmotioncapture (vicon, optitrack, qualisys, vrpn, mock)
    camera:DEVICE_OR_FILE[,k=v...]      OpenCV VideoCapture (an integer: a device index) + ArUco
    wire:PATH                           the simulated robot's mocap through a wiring file

Common options: ``max_age_ms`` (default 100), ``lost_s`` (default 1.0), ``queue`` (pending
frames kept, default 256).

The base classes live in :mod:`host.sense.measurement` and are re-exported here; a source module
(mocap, camera_source, wire) imports them from there, so that :func:`open_sensor` can import the
source modules without a circle of imports (tests/test_layers.py counts lazy imports too).
"""

from __future__ import annotations

from host.sense.measurement import (MeasurementSource, Sample, SensorError, common_options, output_axes,
                                    parse_spec, take_float)

__all__ = ["Sample", "MeasurementSource", "SensorError", "open_sensor", "parse_spec", "output_axes",
           "take_float", "common_options"]


def open_sensor(spec: str, cfg=None) -> MeasurementSource:
    """A measurement source from a ``--sensor`` spec (see the module docstring); ``cfg``: the robot
    config (its ``robot.outputs``; for a camera its ``[aruco]`` marker)."""
    kind, rest, opts = parse_spec(spec)
    if kind == "mocap":
        from host.sense.mocap import MocapSource

        return MocapSource.from_spec(rest, opts, cfg)
    if kind == "camera":
        from host.sense.camera_source import CameraSource

        return CameraSource.from_spec(rest, opts, cfg)
    if kind == "wire":
        if opts:
            raise SensorError(f"--sensor {spec!r}: wire:PATH takes no options (got {', '.join(opts)})")
        from host.sense.wire import WireMocap

        return WireMocap(rest, cfg)
    raise SensorError(f"--sensor {spec!r}: unknown sensor kind {kind!r}: expected mocap:TYPE:HOST:BODY, "
                      f"camera:DEVICE_OR_FILE or wire:PATH")
