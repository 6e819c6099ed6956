"""Motion capture through libmotioncapture (the ``motioncapture`` package): Vicon, OptiTrack,
Qualisys, VRPN, and its ``mock`` backend.

``--sensor mocap:TYPE:HOST:BODY[,k=v...]``: the rigid body BODY of the system TYPE at HOST (an
address or name; for ``mock`` anything, e.g. ``-``), e.g. ``mocap:qualisys:192.168.1.10:tip``.

A reader thread calls the library's ``waitForNextFrame()`` (it blocks until the system sends a
frame; the binding releases the GIL meanwhile) and reads ``rigidBodies``; each frame is stamped
``t_receive = time.monotonic()`` as it returns and ``t_capture = t_receive - latency`` (the
Python binding of motioncapture 1.1 exposes no frame number or capture time, so the system's
latency is an option: Vicon and Motive report theirs, typically a few ms). The frame number
``seq`` is the reader's count of frames. A frame without BODY, or with a non-finite position
(how Vicon and Qualisys report an occluded body), is a dropout: counted, never forwarded; after
``lost_s`` without the body a poll raises ``SensorError: mocap body BODY is not tracked by TYPE at
HOST``.

The body's position (m, the mocap system's frame) is mapped to the robot's world frame and its
outputs (``robot.outputs``: a planar arm's ``tip_x, tip_z``, a 3-D arm's ``tip_x, tip_y, tip_z``)::

    p_robot = Rz(yaw) @ U @ (p_mocap - origin)

Options:

- ``origin=X/Y/Z``: the robot's world origin in the mocap's coordinates, m (default 0/0/0);
- ``up=z|y``: the mocap's vertical axis (Vicon, Qualisys: z; OptiTrack Motive's default: y, then
  U maps (x, y, z) to (x, -z, y)); default z;
- ``yaw_deg=A``: the robot's x axis is the mocap's (up-converted) x turned by A about the vertical;
- ``latency_ms=L``: the system's latency, capture to arrival (default 0);
- ``connect_s=S``: how long the open waits for the library to connect (default 5);
- ``max_age_ms``, ``lost_s``, ``queue``: see :mod:`host.sense.source`;
- anything else goes to ``motioncapture.connect`` as is (``port=22222``, ``interface_ip=...``,
  ``enable_pointcloud=false``; for ``mock``: ``rigid_bodies=tip(x,y,z,qw,qx,qy,qz)``,
  ``frequency=100``).
"""

from __future__ import annotations

import atexit
import math
import threading
import time
import weakref

import numpy as np

from host.sense.measurement import MeasurementSource, SensorError, common_options, output_axes, take_float

__all__ = ["MocapSource", "KNOWN_TYPES"]

#: the systems libmotioncapture knows (a wheel may be built without some of them)
KNOWN_TYPES = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "nokov", "vrpn",
               "motionanalysis", "fzmotion", "mock")


#: open sources, closed at exit: a reader thread still inside the library when the interpreter
#: finalises aborts the process ("terminate called without an active exception")
_LIVE: "weakref.WeakSet[MocapSource]" = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for src in list(_LIVE):
        src.close()


def _library_connect():
    try:
        import motioncapture
    except ImportError as e:
        raise SensorError(f"mocap: the motioncapture package is not installed ({e}): "
                          f"pip install motioncapture==1.1") from None
    return motioncapture.connect


class MocapSource(MeasurementSource):
    """One rigid body of a motion-capture system, as the robot's measured outputs.

    Parameters
    ----------
    mocap_type, host, body : str
        libmotioncapture's system type, the system's address, the rigid body's name.
    cfg : robot config or None
        Its ``robot.outputs`` pick the components (None: x, y, z).
    origin : 3 floats
        The robot's world origin in the mocap's coordinates, m.
    up : {"z", "y"}
    yaw_deg : float
    latency_s : float
        Capture to arrival, s (``t_capture = t_receive - latency_s``).
    connect_timeout_s : float
    library_cfg : dict of str
        Extra configuration for ``motioncapture.connect``.
    connect : callable or None
        ``connect(type, cfg) -> object with waitForNextFrame() and rigidBodies``; None: the
        library's (tests pass a recorded stream with the same interface).
    max_age_s, lost_after_s, queue_size
        See :class:`~host.sense.source.MeasurementSource`.

    Raises
    ------
    SensorError
        The library is missing, does not know the type, or cannot connect within the timeout.
    """

    kind = "mocap"

    def __init__(self, mocap_type: str, host: str, body: str, cfg=None, *, origin=(0.0, 0.0, 0.0),
                 up: str = "z", yaw_deg: float = 0.0, latency_s: float = 0.0, connect_timeout_s: float = 5.0,
                 library_cfg: dict | None = None, connect=None, max_age_s: float = 0.1,
                 lost_after_s: float = 1.0, queue_size: int = 256):
        self.mocap_type, self.host, self.body = str(mocap_type), str(host), str(body)
        if not self.body:
            raise SensorError(f"mocap {mocap_type} at {host}: give the rigid body's name (mocap:TYPE:HOST:BODY)")
        outputs, self._axes = output_axes(cfg, f"mocap body {body}")
        super().__init__(f"mocap {mocap_type} at {host}", len(self._axes), max_age_s=max_age_s,
                         lost_after_s=lost_after_s, queue_size=queue_size, outputs=outputs)
        o = np.asarray(origin, dtype=float).ravel()
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise SensorError(f"{self.name}: origin must be 3 finite numbers, m (got {origin!r})")
        if up not in ("z", "y"):
            raise SensorError(f"{self.name}: up must be z or y (got {up!r})")
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise SensorError(f"{self.name}: latency must be >= 0 (got {latency_s!r})")
        U = np.eye(3) if up == "z" else np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        self._M = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ U
        self._origin = o
        self.latency_s = float(latency_s)
        self._seen: tuple = ()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._connect_error: BaseException | None = None
        lib = {str(k): str(v) for k, v in (library_cfg or {}).items()}
        lib.setdefault("hostname", self.host)
        connect = connect or _library_connect()
        self._thread = threading.Thread(target=self._run, args=(connect, lib), daemon=True,
                                        name=f"softloop-mocap-{body}")
        self._thread.start()
        _LIVE.add(self)
        if not self._ready.wait(connect_timeout_s):
            self.close()
            raise SensorError(f"{self.name}: no connection after {connect_timeout_s:g} s (is the system on, "
                              f"streaming, and is {host} its address?)")
        if self._connect_error is not None:
            self.close()
            msg = " ".join(str(self._connect_error).split()) or type(self._connect_error).__name__
            if "unknown motion capture type" in msg.lower():
                raise SensorError(f"mocap: unknown type {mocap_type!r} (libmotioncapture knows "
                                  f"{', '.join(KNOWN_TYPES)}; a wheel may lack some)") from None
            raise SensorError(f"{self.name}: cannot connect: {msg}") from None

    @classmethod
    def from_spec(cls, rest: str, opts: dict, cfg=None, connect=None) -> "MocapSource":
        """``TYPE:HOST:BODY`` and its options (see the module docstring). HOST may hold colons."""
        parts = rest.split(":")
        if len(parts) < 3 or not parts[0] or not parts[-1]:
            raise SensorError(f"--sensor mocap:{rest}: expected mocap:TYPE:HOST:BODY, e.g. "
                              f"mocap:qualisys:192.168.1.10:tip")
        typ, host, body = parts[0].lower(), ":".join(parts[1:-1]), parts[-1]
        what = f"--sensor mocap:{rest}"
        kw = common_options(opts, what)
        origin = (0.0, 0.0, 0.0)
        if "origin" in opts:
            raw = opts.pop("origin")
            try:
                origin = tuple(float(x) for x in raw.split("/"))
            except ValueError:
                origin = ()
            if len(origin) != 3 or not all(math.isfinite(x) for x in origin):
                raise SensorError(f"{what}: origin={raw!r} must be X/Y/Z in metres")
        up = opts.pop("up", "z").lower()
        yaw = take_float(opts, "yaw_deg", 0.0, what, low=-math.inf)
        lat = take_float(opts, "latency_ms", 0.0, what, open_low=False) / 1e3
        conn = take_float(opts, "connect_s", 5.0, what)
        return cls(typ, host, body, cfg, origin=origin, up=up, yaw_deg=yaw, latency_s=lat,
                   connect_timeout_s=conn, library_cfg=opts, connect=connect, **kw)

    # ------------------------------------------------------------------ reader thread

    def _run(self, connect, lib_cfg: dict) -> None:
        try:
            mc = connect(self.mocap_type, lib_cfg)
        except Exception as e:  # the library raises RuntimeError
            self._connect_error = e
            self._ready.set()
            return
        self._ready.set()
        seq = 0
        body, axes, M, o, lat = self.body, self._axes, self._M, self._origin, self.latency_s
        while not self._stop.is_set():
            try:
                mc.waitForNextFrame()
                t = time.monotonic()
                bodies = mc.rigidBodies
            except Exception as e:
                self._fail(SensorError(f"{self.name}: the stream failed: {' '.join(str(e).split())}"))
                return
            seq += 1
            self._seen = tuple(bodies)
            rb = bodies.get(body)
            if rb is None:
                self._dropout(seq, t)
                continue
            p = np.asarray(rb.position, dtype=float).ravel()
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                self._dropout(seq, t)
                continue
            w = M @ (p - o)
            self._offer(seq, t - lat, t, tuple(w[a] for a in axes))

    def _lost_message(self, silent_s: float) -> str:
        if self._frames == 0:
            why = f"no frame at all for {silent_s:.1f} s: is it streaming, and is {self.host} its address?"
        else:
            seen = ", ".join(self._seen) if self._seen else "none"
            why = f"not seen for {silent_s:.1f} s; bodies in its frames: {seen}"
        return f"mocap body {self.body} is not tracked by {self.mocap_type} at {self.host} ({why})"

    def close(self) -> None:
        """Stop the reader (it ends after the frame it waits for; a daemon thread if the system went
        silent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        _LIVE.discard(self)
        super().close()
