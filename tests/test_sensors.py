"""Real sensors behind one interface (host.sense.source): the base's rules (never stale as fresh, never
twice, never a dropout), motion capture on libmotioncapture's mock backend and on a recorded stream,
the camera through a video file of the simulated tendon arm's camera (the same tip track as the
in-process camera), and the ChArUco calibration command on views of a known camera."""

from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np
import pytest

from host.errors import SoftLoopError
from host.sense.measurement import MeasurementSource
from host.sense.source import Sample, SensorError, open_sensor, parse_spec


class Fed(MeasurementSource):
    """A source fed by hand (what a reader thread does), to test the base's rules at given times."""

    kind = "mocap"


def _fed(**kw):
    return Fed("fed", 2, **({"max_age_s": 0.1, "lost_after_s": 1.0} | kw))


# ---------------------------------------------------------------------- the base's rules

def test_each_sample_once_oldest_first_with_its_latency():
    src = _fed()
    t0 = src._t_open
    for k in range(5):
        src._offer(k, t0 + 0.01 * k, t0 + 0.01 * k + 0.002, (k, -k))
    got = src.poll(now=t0 + 0.05)
    assert [s.seq for s in got] == [0, 1, 2, 3, 4]
    assert got[2] == Sample(t0 + 0.02, t0 + 0.022, (2.0, -2.0), 2)
    assert got[2].latency_s == pytest.approx(0.002)
    assert src.poll(now=t0 + 0.06) == []                       # never twice
    st = src.stats()
    assert st["samples"] == 5 and st["stale"] == st["repeats"] == st["dropouts"] == 0
    assert st["latency_mean_s"] == pytest.approx(0.002) and st["latency_max_s"] == pytest.approx(0.002)
    # (monotonic seconds are ~1e4 here: their doubles resolve ~2e-12 s)
    assert st["interval_mean_s"] == pytest.approx(0.01) and st["interval_std_s"] == pytest.approx(0.0, abs=1e-9)
    assert st["age_max_s"] == pytest.approx(0.05)              # capture of #0 to the poll


def test_a_stale_sample_is_dropped_and_counted_never_returned():
    src = _fed(max_age_s=0.1)
    t0 = src._t_open
    src._offer(1, t0, t0 + 0.001, (1, 1))
    src._offer(2, t0 + 0.15, t0 + 0.151, (2, 2))
    got = src.poll(now=t0 + 0.2)                               # #1 is 0.2 s old, #2 0.05 s
    assert [s.seq for s in got] == [2]
    assert src.stats()["stale"] == 1
    src._offer(1, t0, t0 + 0.001, (1, 1))                      # the stale one again: a repeat now
    assert src.poll(now=t0 + 0.2) == [] and src.stats()["repeats"] == 1


def test_a_repeated_frame_number_or_stamp_is_not_a_new_sample():
    src = _fed()
    t0 = src._t_open
    src._offer(7, t0 + 0.010, t0 + 0.011, (1, 1))
    assert len(src.poll(now=t0 + 0.02)) == 1
    src._offer(7, t0 + 0.012, t0 + 0.013, (1, 1))              # same frame number
    src._offer(6, t0 + 0.014, t0 + 0.015, (1, 1))              # an older one
    src._offer(8, t0 + 0.010, t0 + 0.016, (1, 1))              # same capture stamp
    assert src.poll(now=t0 + 0.03) == []
    assert src.stats()["repeats"] == 3
    src._offer(9, t0 + 0.020, t0 + 0.021, (2, 2))
    assert [s.seq for s in src.poll(now=t0 + 0.03)] == [9]


def test_a_sample_received_after_now_waits_for_a_later_poll():
    src = _fed()
    t0 = src._t_open
    src._offer(1, t0 + 0.01, t0 + 0.02, (1, 1))
    assert src.poll(now=t0 + 0.015) == []
    assert [s.seq for s in src.poll(now=t0 + 0.025)] == [1]


def test_dropouts_are_never_forwarded_and_a_lost_sensor_is_one_error():
    src = _fed(lost_after_s=0.5)
    t0 = src._t_open
    src._offer(1, t0 + 0.01, t0 + 0.01, (math.nan, 0.0))      # a NaN value: a dropout
    src._dropout(2, t0 + 0.02)                                 # a frame without the body
    assert src.poll(now=t0 + 0.03) == []
    assert src.stats()["dropouts"] == 2 and src.stats()["samples"] == 0
    src._offer(3, t0 + 0.1, t0 + 0.1, (1.0, 2.0))
    assert len(src.poll(now=t0 + 0.11)) == 1
    assert src.poll(now=t0 + 0.55) == []                       # 0.45 s since the last sample
    with pytest.raises(SensorError, match=r"^fed: no sample for 0\.5 s"):
        src.poll(now=t0 + 0.61)


def test_a_failure_comes_after_the_samples_before_it():
    src = _fed()
    t0 = src._t_open
    src._offer(1, t0 + 0.01, t0 + 0.01, (1, 1))
    src._fail(SensorError("fed: unplugged"))
    assert [s.seq for s in src.poll(now=t0 + 0.02)] == [1]
    with pytest.raises(SensorError, match="unplugged"):
        src.poll(now=t0 + 0.03)


def test_overruns_drop_the_oldest():
    src = _fed(queue_size=3)
    t0 = src._t_open
    for k in range(5):
        src._offer(k, t0 + 0.001 * k, t0 + 0.001 * k, (k, k))
    assert [s.seq for s in src.poll(now=t0 + 0.01)] == [2, 3, 4]
    assert src.stats()["overruns"] == 2


def test_specs():
    assert parse_spec("mocap:mock:-:tip,rigid_bodies=tip(0,0.1,2,1,0,0,0);b(1,2,3,1,0,0,0),frequency=50") == (
        "mocap", "mock:-:tip", {"rigid_bodies": "tip(0,0.1,2,1,0,0,0);b(1,2,3,1,0,0,0)", "frequency": "50"})
    assert parse_spec("camera:0,intrinsics=a.json") == ("camera", "0", {"intrinsics": "a.json"})
    for bad, match in [("nothing", "expected mocap"), ("gps:x", "unknown sensor kind 'gps'"),
                       ("mocap:qualisys:tip", "mocap:TYPE:HOST:BODY"),
                       ("mocap:mock:-:tip,max_age_ms=-1", "max_age_ms"),
                       ("mocap:mock:-:tip,origin=1/2", "origin"),
                       ("mocap:mock:-:tip,lost_s=0,lost_s=1", "twice"),
                       ("camera:0", "intrinsics=PATH"), ("wire:/x,a=1", "no options")]:
        with pytest.raises(SensorError, match=match):
            open_sensor(bad, None)


def test_wire_dispatches_to_the_live_helpers_source(monkeypatch):
    import host.sense.wire as wire

    seen = []
    monkeypatch.setattr(wire, "WireMocap", lambda path, cfg: seen.append((path, cfg)) or "the source")
    assert open_sensor("wire:/tmp/some wire", "CFG") == "the source"
    assert seen == [("/tmp/some wire", "CFG")]


# ---------------------------------------------------------------------- motion capture

@pytest.fixture(scope="module")
def robots():
    from host.hil_sim.robot_config import load_robot

    return {n: load_robot(n) for n in ("planar_arm", "tendon_arm", "swimmer")}


def _drain(src, seconds):
    got, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        now = time.monotonic()
        for s in src.poll(now=now):
            assert now - s.t_capture <= src.max_age_s          # never stale as fresh
            got.append(s)
        time.sleep(0.005)
    return got


MOCK = "mocap:mock:-:{body},rigid_bodies=tip(0.1,0.2,-0.3,1,0,0,0);occluded(nan,nan,nan,1,0,0,0),frequency=100"


def test_mocap_on_the_library_mock_backend(robots):
    pytest.importorskip("motioncapture")
    with open_sensor(MOCK.format(body="tip") + ",latency_ms=4", robots["planar_arm"]) as src:
        assert src.kind == "mocap" and src.dim == 2 and src.outputs == ("tip_x", "tip_z")
        got = _drain(src, 0.3)
    assert len(got) >= 3                                           # 100 Hz for 0.3 s
    assert all(s.value == pytest.approx((0.1, -0.3), abs=1e-7) for s in got)   # float32 in the library
    assert all(s.latency_s == pytest.approx(0.004, abs=1e-9) for s in got)
    seqs = [s.seq for s in got]
    assert seqs == sorted(set(seqs))
    assert src.stats()["dropouts"] == 0
    # the robot's frame: origin, a y-up system (x, y, z) -> (x, -z, y), a yaw of 90 degrees
    spec = MOCK.format(body="tip") + ",origin=0.1/0.1/0.0,up=y,yaw_deg=90"
    with open_sensor(spec, robots["tendon_arm"]) as src:
        assert src.outputs == ("tip_x", "tip_y", "tip_z")
        got = _drain(src, 0.1)
    # p - origin = (0, 0.1, -0.3); up y: (0, 0.3, 0.1); yaw 90: (-0.3, 0, 0.1)
    assert got and got[-1].value == pytest.approx((-0.3, 0.0, 0.1), abs=1e-7)


@pytest.mark.parametrize("body", ["missing", "occluded"])
def test_mocap_body_not_tracked_is_never_forwarded_then_one_error(robots, body):
    pytest.importorskip("motioncapture")
    src = open_sensor(MOCK.format(body=body) + ",lost_s=0.3", robots["planar_arm"])
    try:
        with pytest.raises(SensorError) as e:
            _drain(src, 5.0)
        assert src.stats()["samples"] == 0 and src.stats()["dropouts"] >= 3
    finally:
        src.close()
    msg = str(e.value)
    assert msg.startswith(f"mocap body {body} is not tracked by mock at - (") and "\n" not in msg
    assert "bodies in its frames: occluded, tip" in msg


def test_mocap_refusals(robots):
    pytest.importorskip("motioncapture")
    with pytest.raises(SensorError, match="unknown type 'nosuch'"):
        open_sensor("mocap:nosuch:host:tip", robots["planar_arm"])
    with pytest.raises(SensorError, match="centerline|c0_x"):
        open_sensor(MOCK.format(body="tip"), robots["swimmer"])


class RecordedMocap:
    """A recorded stream with motioncapture's interface (``waitForNextFrame()``, ``rigidBodies``):
    frame k at 100 Hz with the body at (k mm, 0, -k mm), except the frames in ``missing`` (no body)
    and ``nan`` (the body with a NaN position); after frame ``pause_at`` the system stalls
    ``pause_s`` (the consumer meanwhile gets nothing new); after the last frame, frames without the body."""

    class Body:
        def __init__(self, name, pos):
            self.name, self.position, self.rotation = name, np.array(pos, dtype=float), None

    def __init__(self, n, missing, nan, pause_at, pause_s):
        self.n, self.missing, self.nan, self.pause_at, self.pause_s = n, missing, nan, pause_at, pause_s
        self.k = 0
        self.frame: dict = {}

    def waitForNextFrame(self):
        time.sleep(self.pause_s if self.k == self.pause_at else 0.01)
        self.k += 1
        k = self.k
        if k > self.n or k in self.missing:
            self.frame = {"wand": self.Body("wand", (0, 0, 0))}
        else:
            pos = (math.nan, 0.0, 0.0) if k in self.nan else (k * 1e-3, 0.0, -k * 1e-3)
            self.frame = {"tip": self.Body("tip", pos), "wand": self.Body("wand", (0, 0, 0))}

    @property
    def rigidBodies(self):
        return dict(self.frame)


def test_mocap_recorded_stream_never_forwards_stale_or_missing_as_fresh(robots):
    """Through MocapSource's reader thread, as the library's frames come: the consumer stops
    polling for 0.3 s (its queued frames go stale), the system stalls 0.25 s once, frames lack
    the body or carry NaN; every returned sample is the recorded one of its frame, at most
    max_age old when returned, returned once; then the body is gone and the poll raises."""
    from host.sense.mocap import MocapSource

    n, missing, nan = 60, {5, 6, 7, 30}, {12, 40}
    rec = RecordedMocap(n, missing, nan, pause_at=20, pause_s=0.25)
    src = MocapSource.from_spec("vicon:10.0.0.1:tip", {"max_age_ms": "50", "lost_s": "0.6"},
                                robots["planar_arm"], connect=lambda typ, cfg: rec)
    assert src.name == "mocap vicon at 10.0.0.1"
    got, err = [], None
    try:
        t_start = time.monotonic()
        while True:
            if 0.1 < time.monotonic() - t_start < 0.4:
                time.sleep(0.3)                                # the consumer is late: 0.3 s
            now = time.monotonic()
            try:
                fresh = src.poll(now=now)
            except SensorError as e:
                err = e
                break
            for s in fresh:
                assert now - s.t_capture <= 0.05 + 1e-12       # never stale as fresh
                got.append(s)
            time.sleep(0.003)
            assert time.monotonic() - t_start < 60
    finally:
        src.close()
    st = src.stats()
    seqs = [s.seq for s in got]
    assert len(seqs) == len(set(seqs)) and seqs == sorted(seqs)        # once each, oldest first
    assert not set(seqs) & (missing | nan)                              # no dropout forwarded
    assert all(s.seq <= n for s in got)
    for s in got:                                                       # the recorded value of its frame
        assert s.value == pytest.approx((s.seq * 1e-3, -s.seq * 1e-3), abs=1e-12)
    assert st["stale"] >= 5                                             # the late consumer's queue
    assert st["samples"] + st["stale"] == n - len(missing) - len(nan)   # every good frame: one or the other
    assert st["dropouts"] >= len(missing) + len(nan) + 1                # and the frames after the end
    assert str(err).startswith("mocap body tip is not tracked by vicon at 10.0.0.1 (not seen for")
    assert "bodies in its frames: wand" in str(err)
    assert st["interval_mean_s"] > 0 and st["interval_std_s"] is not None  # jitter measured


# ---------------------------------------------------------------------- camera

N_FRAMES = 30
TRACK_BOUND_M = 0.5e-3   # the check: video-file track vs the in-process camera's


@pytest.fixture(scope="module")
def tendon_video(tmp_path_factory, robots):
    """The tendon arm's camera over 2 s of a tip force turning round (the tip moves ~24 mm), 15 Hz:
    the frames, the in-process track (the simulator's ArUco pipeline on the rendered frames, as
    node_rig runs it) and an FFV1 video of the frames (lossless: FFmpeg's FFV1 in AVI, which the
    headless OpenCV wheel writes and reads back bit-exact)."""
    from host.hil_sim.chain import make_simulator
    from host.sense.calibrate import write_intrinsics

    d = tmp_path_factory.mktemp("camera")
    mp = pytest.MonkeyPatch()
    mp.setenv("SOFTLOOP_CACHE", str(d / "cache"))
    try:
        with make_simulator("tendon_arm", camera=True) as sim:
            every = int(round(1.0 / (sim.cfg.camera.rate_hz * sim.dt)))
            tracker = sim.aruco_tracker()
            frames, track, track_bgr = [], [], []
            steps = N_FRAMES * every
            for k in range(steps):
                if k % every == 0:
                    f = sim.render()                              # RGB
                    frames.append(f)
                    det = tracker.detect(f)
                    track.append(sim.tip_from_marker(det))
                    track_bgr.append(sim.tip_from_marker(tracker.detect(np.ascontiguousarray(f[:, :, ::-1]))))
                w = 2 * math.pi * k / steps
                sim.apply_tip_force(5.0 * math.cos(w), 5.0 * math.sin(w), 0.0)
                sim.step([0.0] * sim.n_channels, [0.0] * sim.n_channels)
            intr = write_intrinsics(d / "intrinsics.json", sim.camera.intrinsics(), sim.camera.distortion(),
                                    (sim.cfg.camera.width, sim.cfg.camera.height),
                                    camera_pose=sim.camera.extrinsics())
            standoff_mm = sim.MARKER_STANDOFF_M * 1e3
            fps = sim.cfg.camera.rate_hz
    finally:
        mp.undo()
    video = d / "tendon.avi"
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), fps, (frames[0].shape[1], frames[0].shape[0]))
    assert wr.isOpened()
    for f in frames:
        wr.write(np.ascontiguousarray(f[:, :, ::-1]))             # VideoWriter takes BGR
    wr.release()
    return dict(dir=d, video=video, intr=intr, track=np.array(track), track_bgr=np.array(track_bgr),
                frames=frames, standoff_mm=standoff_mm, fps=fps)


def _read_all(src, limit_s=60):
    got, t0 = {}, time.monotonic()
    while True:
        try:
            for s in src.poll():
                assert s.seq not in got
                got[s.seq] = s
        except SensorError as e:
            return got, e
        time.sleep(0.005)
        assert time.monotonic() - t0 < limit_s


def test_video_file_track_matches_the_in_process_camera(tendon_video, robots):
    tv = tendon_video
    assert np.ptp(tv["track"][:, :2], axis=0).min() > 0.015      # it moved (~24 mm in x and y)
    spec = f"camera:{tv['video']},intrinsics={tv['intr']},standoff_mm={tv['standoff_mm']},max_age_ms=5000"
    src = open_sensor(spec, robots["tendon_arm"])
    try:
        assert src.kind == "camera" and src.outputs == ("tip_x", "tip_y", "tip_z")
        got, end = _read_all(src)
    finally:
        src.close()
    assert str(end) == f"camera {tv['video']} returned no frame (end of the video after {N_FRAMES} frames)"
    assert sorted(got) == list(range(1, N_FRAMES + 1))            # every frame, in order, once
    y = np.array([got[k + 1].value for k in range(N_FRAMES)])
    err = np.linalg.norm(y - tv["track"], axis=1)
    # measured 0.26 mm max (0.08 mean): the in-process pipeline hands the RGB render to a BGR tracker, the
    # file path decodes true BGR, so the grey frames differ on the arm's coloured pixels
    assert err.max() < TRACK_BOUND_M, err.max()
    # with the same colour order the file path is the in-process one exactly (FFV1 is lossless)
    np.testing.assert_allclose(y, tv["track_bgr"], atol=1e-9)
    st = src.stats()
    assert st["samples"] == N_FRAMES and st["dropouts"] == st["stale"] == st["outliers"] == 0
    # frame times from the file, played in real time: 1 / 15 s apart, and each result after its frame
    assert st["interval_mean_s"] == pytest.approx(1.0 / tv["fps"], rel=1e-6)
    assert all(s.latency_s >= 0 for s in got.values())


def test_camera_without_the_marker_counts_dropouts_then_one_error(tendon_video, robots, tmp_path):
    blank = tmp_path / "blank.avi"
    wr = cv2.VideoWriter(str(blank), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (480, 480))
    for _ in range(90):                                            # 3 s played in real time
        wr.write(np.full((480, 480, 3), 200, np.uint8))
    wr.release()
    src = open_sensor(f"camera:{blank},intrinsics={tendon_video['intr']},lost_s=0.5", robots["tendon_arm"])
    try:
        got, err = _read_all(src)
    finally:
        src.close()
    assert got == {}
    assert src.stats()["dropouts"] >= 1
    assert str(err).startswith(f"camera {blank}: marker 0 (DICT_4X4_50) not seen for 0.5 s")


def test_camera_that_returns_no_frame_is_one_line(tendon_video, robots, tmp_path):
    intr = tendon_video["intr"]
    junk = tmp_path / "junk.avi"
    junk.write_text("not a video\n")
    empty = tmp_path / "empty.avi"
    wr = cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"FFV1"), 15.0, (480, 480))
    wr.release()
    small = tmp_path / "small.avi"
    wr = cv2.VideoWriter(str(small), cv2.VideoWriter_fourcc(*"FFV1"), 15.0, (320, 240))
    wr.write(np.zeros((240, 320, 3), np.uint8))
    wr.release()
    for dev, match in [(tmp_path / "nofile.avi", r"returned no frame \(no such file\)$"),
                       (junk, "returned no frame"), (empty, "returned no frame"), (99, "returned no frame"),
                       (small, "gives 320x240 frames; the intrinsics file .* is for 480x480")]:
        with pytest.raises(SensorError, match=f"^camera {dev} {match}" if "gives" not in match else match) as e:
            open_sensor(f"camera:{dev},intrinsics={intr}", robots["tendon_arm"])
        assert "\n" not in str(e.value)
    with pytest.raises(SensorError, match="no ArUco|no \\[aruco\\]"):
        open_sensor(f"camera:{junk},intrinsics={intr}", robots["planar_arm"])
    with pytest.raises(SensorError, match="unknown option"):
        open_sensor(f"camera:{junk},intrinsics={intr},exposure=3", robots["tendon_arm"])
    with pytest.raises(SensorError, match="not found"):
        open_sensor(f"camera:{junk},intrinsics={tmp_path / 'none.json'}", robots["tendon_arm"])


# ---------------------------------------------------------------------- calibration

W, H = 640, 480
K_TRUE = np.array([[600.0, 0.0, 322.5], [0.0, 610.0, 236.0], [0.0, 0.0, 1.0]])
COLS, ROWS, SQ, MK = 7, 5, 0.030, 0.022


def _board_views(poses, noise=1.0, seed=1):
    """Views of the board by the camera K_TRUE (no distortion) at poses (R, t) board -> camera: the
    board image warped by the homography K [r1 r2 t], rendered 4x larger and area-averaged (a
    sensor integrates over its pixels), with Gaussian noise. Pixel centres at integers throughout."""
    from host.sense.calibrate import make_board

    board = make_board(COLS, ROWS, SQ, MK)
    pps, margin, ss = 80, 40, 4
    bimg = board.generateImage((COLS * pps + 2 * margin, ROWS * pps + 2 * margin), marginSize=margin, borderBits=1)
    A = np.array([[pps / SQ, 0, margin - 0.5], [0, pps / SQ, margin - 0.5], [0, 0, 1.0]])  # board m -> its px
    S = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1.0]])             # px -> 4x px
    rng = np.random.default_rng(seed)
    out = []
    for R, t in poses:
        Hm = S @ K_TRUE @ np.column_stack([R[:, 0], R[:, 1], t]) @ np.linalg.inv(A)
        big = cv2.warpPerspective(bimg, Hm, (W * ss, H * ss), flags=cv2.INTER_LINEAR, borderValue=128)
        img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA) + rng.normal(0, noise, (H, W))
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out


def _pose(rx, ry, rz, dist, dx=0.0, dy=0.0):
    R = cv2.Rodrigues(np.radians([rx, ry, rz]))[0]
    centre = np.array([COLS * SQ / 2, ROWS * SQ / 2, 0.0])
    return R, np.array([dx, dy, dist]) - R @ centre


TILTS = [(0, 0), (25, 0), (-25, 0), (0, 25), (0, -25), (20, 20), (-20, 20), (20, -20), (-20, -20),
         (30, 10), (-10, -30), (10, 30)]
POSES = [_pose(rx, ry, 10 * (k % 4) - 15, 0.35 + 0.05 * (k % 3), 0.03 * (k % 3 - 1), 0.02 * (k % 2 * 2 - 1))
         for k, (rx, ry) in enumerate(TILTS)]


@pytest.fixture(scope="module")
def board_images(tmp_path_factory):
    d = tmp_path_factory.mktemp("charuco")
    paths = []
    for k, img in enumerate(_board_views(POSES)):
        paths.append(d / f"view{k:02d}.png")
        cv2.imwrite(str(paths[-1]), img)
    return d, paths


def test_calibration_recovers_the_known_camera(board_images):
    from host.sense.calibrate import calibrate_charuco

    _, paths = board_images
    res = calibrate_charuco(paths, COLS, ROWS, SQ, MK)
    assert len(res.used) == len(paths) and res.image_size == (W, H)
    assert res.corners >= 20 * len(paths)                          # 24 inner corners per view
    assert res.rms_px < 0.3                                        # measured 0.075 px
    est = np.array([res.K[0, 0], res.K[1, 1], res.K[0, 2], res.K[1, 2]])
    true = np.array([600.0, 610.0, 322.5, 236.0])
    sd = np.array(res.std_px)
    # OpenCV's standard deviations of fx, fy, cx, cy from the corner residuals (0.6-0.9 px here);
    # the views determine them (sd < 1 px) and the estimate is within 3 sd of the truth
    # (measured errors 0.28, 0.16, 0.12, 0.41 px: 0.1-0.7 sd)
    assert np.all(sd < 1.0), sd
    assert np.all(np.abs(est - true) < 3 * sd), (est - true, sd)


def test_calibrate_camera_command_writes_the_file_the_camera_reads(board_images, tmp_path, capsys):
    from host import cli
    from host.sense.calibrate import R_WORLD_BOARD, board_axes, read_intrinsics

    np.testing.assert_array_equal(board_axes("x,-y,-z"), R_WORLD_BOARD)   # the default: flat, face up

    d, paths = board_images
    # the world image: the board seen from 0.4 m, tilted 15 degrees; said to lie face down
    # (--world-axes x,y,z: board x, y, z along the robot's x, y, z), its corner at (100, -50, 0) mm
    R_cb, t_cb = _pose(15, -10, 5, 0.4)
    world = tmp_path / "world.png"
    cv2.imwrite(str(world), _board_views([(R_cb, t_cb)], seed=9)[0])
    out = tmp_path / "cam" / "intrinsics.json"
    rc = cli.main(["calibrate-camera", str(d), "--board", "7x5", "--square", "30", "--marker", "22",
                   "--out", str(out), "--world-image", str(world), "--world-origin", "100,-50,0",
                   "--world-axes", "x,y,z"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "RMS reprojection error" in text and f"from {len(paths)} of {len(paths)} images" in text
    intr = read_intrinsics(out)
    assert intr.image_size == (W, H) and intr.K[0, 0] == pytest.approx(600, abs=3)
    doc = json.loads(out.read_text())
    assert doc["rms_reprojection_px"] < 0.3 and len(doc["images_used"]) == len(paths)
    # world points (the board's corners, placed at origin (100, -50, 0) mm) project where the true
    # camera sees them: the pose from one view of 24 corners, within 0.5 px (the corners' own
    # noise is ~0.1 px; the intrinsics' errors add ~0.5 sd)
    R, t = intr.camera_pose
    o = np.array([0.1, -0.05, 0.0])
    corners_b = np.array([[i * SQ, j * SQ, 0.0] for i in range(1, COLS) for j in range(1, ROWS)])
    pw = corners_b + o                                             # R_wb = identity
    proj = lambda P, R_, t_, K_: (P @ R_.T + t_) @ K_.T  # noqa: E731
    a = proj(pw, R, t, intr.K)
    b = proj(corners_b, R_cb, t_cb, K_TRUE)
    err = np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1)
    assert err.max() < 0.5, err.max()
    # and the robot's frame: the camera centre in the world, within 2 mm of the truth
    c_true = -R_cb.T @ t_cb + o
    assert np.linalg.norm(-R.T @ t - c_true) < 2e-3


def test_calibration_bad_input_is_one_line_and_writes_nothing(board_images, tmp_path, capsys):
    from host import cli

    blank = [tmp_path / f"blank{k}.png" for k in range(3)]
    for p in blank:
        cv2.imwrite(str(p), np.full((H, W), 128, np.uint8))
    _, paths = board_images
    out = tmp_path / "out" / "intrinsics.json"
    cases = [([*map(str, blank)], "no ChArUco board 7x5 (DICT_4X4_50, 30/22 mm) found in any of the 3 images"),
             ([*map(str, paths), "--dict", "DICT_5X5_100"], "no ChArUco board 7x5 (DICT_5X5_100"),
             ([str(paths[0]), str(blank[0])], "found in 1 of the 2 images; at least 3 views"),
             ([str(tmp_path / "nope.png")], "image " + str(tmp_path / "nope.png") + " not found"),
             ([str(paths[0]), "--marker", "35"], "must be smaller than the square"),
             ([str(paths[0]), "--world-axes", "x,x,z"], "board axes 'x,x,z'")]
    for extra, match in cases:
        argv = ["calibrate-camera", *extra, "--board", "7x5", "--square", "30", "--out", str(out)]
        if "--marker" not in extra:
            argv += ["--marker", "22"]
        assert cli.main(argv) == 1
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and err[0].startswith("softloop: error: ") and match in err[0], (match, err)
        assert not out.exists()
    assert not out.parent.exists() or list(out.parent.iterdir()) == []    # no partial or temporary file
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["calibrate-camera", "a.png", "--board", "7", "--square", "30",
                                       "--marker", "22", "--out", "x.json"])


def test_sensor_check_command(robots, capsys):
    pytest.importorskip("motioncapture")
    from host import cli

    assert cli.main(["sensor-check", MOCK.format(body="tip"), "--robot", "planar_arm", "--duration", "0.3",
                     "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["samples"] >= 3 and st["outputs"] == ["tip_x", "tip_z"]
    assert st["last"] == pytest.approx([0.1, -0.3], abs=1e-7)
    assert cli.main(["sensor-check", MOCK.format(body="nobody") + ",lost_s=0.2", "--duration", "2"]) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "mocap body nobody is not tracked by mock at -" in err[0]


def test_sensor_errors_are_softloop_errors():
    assert issubclass(SensorError, SoftLoopError)
    from host.sense.calibrate import CalibrationError

    assert issubclass(CalibrationError, SensorError)
