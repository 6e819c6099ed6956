"""A run's files read back with the tools a lab uses: the MCAP with mcap's reader (its schemas are
JSON Schemas and every message validates against its own), log.csv with its units, the CAN trace
decoded with cantools and the DBC; ``softloop log summary`` on each and on damaged files."""

from __future__ import annotations

import base64
import csv
import json
import math

import numpy as np
import pytest

from host.cli import main
from host.protocol.dbc import load_db

jsonschema = pytest.importorskip("jsonschema")
from mcap.reader import make_reader  # noqa: E402


def _read_mcap(path):
    """{topic: [(log_time_ns, publish_time_ns, message dict)]}, {topic: schema dict}, {topic:
    schema name}, the metadata records, and the log times in file order."""
    msgs, schemas, names, order = {}, {}, {}, []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for sc, ch, m in reader.iter_messages(log_time_order=False):
            assert sc.encoding == "jsonschema" and ch.message_encoding == "json"
            schemas.setdefault(ch.topic, json.loads(sc.data))
            names[ch.topic] = sc.name
            msgs.setdefault(ch.topic, []).append((m.log_time, m.publish_time, json.loads(m.data)))
            order.append(m.log_time)
        meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    return msgs, schemas, names, meta, order


def _csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(v) for v in r] for r in rows[1:]]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """``softloop run --duration 1`` on the planar arm (slcan, the default link)."""
    out = tmp_path_factory.mktemp("mcap_run")
    assert main(["run", "--duration", "1", "--out", str(out), "--no-progress", "--json"]) == 0
    return out


def test_a_run_leaves_its_mcap_csv_and_can_trace(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["files"]["mcap"] == str(run_dir / "run.mcap") and m["files"]["can_log"] == str(run_dir / "can.log")
    for f in ("log.csv", "run.mcap", "can.log"):
        assert (run_dir / f).stat().st_size > 0
    assert not list(run_dir.glob("*.tmp"))  # the writers' temporary files are gone


def test_the_csv_header_gives_each_column_its_unit(run_dir):
    from host.loop.runner import read_log_csv

    header, rows = _csv(run_dir / "log.csv")
    assert header == ["t_s", "sp_0_pa", "sp_1_pa", "p_0_pa", "p_1_pa", "fw_p_0_pa", "fw_p_1_pa", "duty_0_pct",
                      "duty_1_pct", "tip_x_m", "tip_z_m", "mocap_x_m", "mocap_z_m", "state"]
    assert len(rows) == 1000  # 1 s of 1 ms ticks
    log = read_log_csv(run_dir / "log.csv")  # back under the run's own names, units off
    assert list(log)[:3] == ["t", "sp_0", "sp_1"] and log["t"][-1] == pytest.approx(1.0, abs=1e-9)


def test_an_old_log_without_units_still_reads(tmp_path):
    from host.loop.runner import read_log_csv

    p = tmp_path / "old.csv"
    p.write_text("t,sp_0,p_0,tip_x,state\n0.001,0,5,0.1,-1\n0.002,20,6,0.1,3\n")
    assert read_log_csv(p) == {"t": [0.001, 0.002], "sp_0": [0.0, 20.0], "p_0": [5.0, 6.0], "tip_x": [0.1, 0.1],
                               "state": [-1.0, 3.0]}


def test_a_motor_robots_log_names_its_units_and_reads_back(tmp_path):
    """Rod positions in m (sp_, x_, fw_x_), duty in %; a column with no unit is refused."""
    from host.errors import SoftLoopError
    from host.loop.runner import log_csv_header, read_log_csv, write_log_csv

    log = {"t": [0.001, 0.002], "sp_0": [0.001, 0.002], "x_0": [0.0, 0.0011], "fw_x_0": [float("nan"), 0.001],
           "duty_0": [0.0, 12.0], "tip_x": [0.0, 0.0], "tip_y": [0.0, 0.0], "tip_z": [-0.2, -0.2],
           "mocap_tip_x": [0.0, 0.0], "mocap_tip_y": [0.0, 0.0], "mocap_tip_z": [-0.2, -0.2], "state": [-1, 3]}
    assert log_csv_header(log) == ["t_s", "sp_0_m", "x_0_m", "fw_x_0_m", "duty_0_pct", "tip_x_m", "tip_y_m",
                                   "tip_z_m", "mocap_tip_x_m", "mocap_tip_y_m", "mocap_tip_z_m", "state"]
    write_log_csv(log, tmp_path / "log.csv")
    back = read_log_csv(tmp_path / "log.csv")
    assert list(back) == list(log) and math.isnan(back["fw_x_0"][0]) and back["duty_0"] == [0.0, 12.0]
    with pytest.raises(SoftLoopError, match="'flow_0' has no unit"):
        log_csv_header({**log, "flow_0": [1.0, 2.0]})


def test_the_mcap_reads_back_with_valid_schemas_and_the_csvs_values(run_dir):
    msgs, schemas, names, meta, order = _read_mcap(run_dir / "run.mcap")
    assert names == {"/setpoints": "softloop.Setpoints", "/pressures": "softloop.Pressures",
                     "/valve_duties": "softloop.ValveDuties", "/tip": "softloop.Tip",
                     "/tip/pose": "foxglove.PoseInFrame", "/firmware_state": "softloop.FirmwareState"}
    assert meta["softloop.run"]["robot"] == "planar_arm" and meta["softloop.run"]["link"] == "slcan"
    assert order == sorted(order)  # written in time order across the channels
    for topic, sch in schemas.items():
        jsonschema.Draft202012Validator.check_schema(sch)
        v = jsonschema.Draft202012Validator(sch)
        for _, _, msg in msgs[topic]:
            v.validate(msg)
    header, rows = _csv(run_dir / "log.csv")
    col = {h: i for i, h in enumerate(header)}
    t_csv = [r[col["t_s"]] for r in rows]
    # every tick on /pressures, the other topics at the rows on multiples of 10 ms
    on_grid = [i for i, t in enumerate(t_csv) if abs(t * 100 - round(t * 100)) < 1e-6]
    assert len(on_grid) == 100
    for topic, idx in (("/pressures", range(len(rows))), ("/setpoints", on_grid), ("/valve_duties", on_grid),
                       ("/tip", on_grid), ("/tip/pose", on_grid), ("/firmware_state", on_grid)):
        got = msgs[topic]
        assert len(got) == len(idx), topic
        ts = [lt for lt, _, _ in got]
        assert ts == sorted(set(ts)), topic  # strictly increasing
        for (lt, pt, msg), i in zip(got, idx):
            stamp = msg["timestamp"]["sec"] + msg["timestamp"]["nsec"] * 1e-9
            # log.csv writes t to 9 significant digits: exact at 1 ms steps below 10^6 s
            assert lt == pt == msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"]
            assert stamp == pytest.approx(t_csv[i], abs=1e-9)

    def same(a, b):  # log.csv holds 6 significant digits of the MCAP's doubles; NaN is null
        if b is None or (isinstance(b, float) and math.isnan(b)):
            return a is None or (isinstance(a, float) and math.isnan(a))
        return a == pytest.approx(b, rel=1e-5, abs=1e-9)

    for (_, _, msg), r in zip(msgs["/pressures"], rows):
        assert all(same(r[col[f"p_{c}_pa"]], msg["values"][c]) for c in range(2))
        assert all(same(r[col[f"fw_p_{c}_pa"]], msg["firmware"][c]) for c in range(2))
    for k, i in enumerate(on_grid):
        r = rows[i]
        assert all(same(r[col[f"sp_{c}_pa"]], msgs["/setpoints"][k][2]["values"][c]) for c in range(2))
        assert all(same(r[col[f"duty_{c}_pct"]], msgs["/valve_duties"][k][2]["values"][c]) for c in range(2))
        tip = msgs["/tip"][k][2]
        assert same(r[col["tip_x_m"]], tip["true"]["x"]) and same(r[col["tip_z_m"]], tip["true"]["z"])
        assert same(r[col["mocap_x_m"]], tip["measured"]["x"]) and same(r[col["mocap_z_m"]], tip["measured"]["z"])
        pose = msgs["/tip/pose"][k][2]["pose"]
        assert pose["position"] == {"x": tip["true"]["x"], "y": 0.0, "z": tip["true"]["z"]}
        assert msgs["/firmware_state"][k][2]["code"] == r[col["state"]]
    assert msgs["/pressures"][0][2]["firmware"] == [None, None]  # no telemetry yet at the first tick
    assert msgs["/firmware_state"][-1][2]["state"] == "PRESSURE"


def test_the_can_trace_holds_the_frames_the_log_says_were_exchanged(run_dir):
    import can

    db = load_db()
    m = json.loads((run_dir / "metrics.json").read_text())
    header, rows = _csv(run_dir / "log.csv")
    col = {h: i for i, h in enumerate(header)}
    count: dict = {}
    tele = {0: set(), 1: set()}
    duty = {0: set(), 1: set()}
    sent_sp = {0: set(), 1: set()}
    for f in can.LogReader(str(run_dir / "can.log")):
        msg = db.get_message_by_frame_id(f.arbitration_id)  # every frame is a DBC message
        sig = msg.decode(bytes(f.data))
        key = (msg.name, "rx" if f.is_rx else "tx")
        count[key] = count.get(key, 0) + 1
        if msg.name == "PRESSURE_TELEMETRY" and sig["GROUP"] == 0:
            for c in (0, 1):
                tele[c].add(sig[f"PRESSURE_{c}"])
                duty[c].add(sig[f"DUTY_{c}"])
        if msg.name == "PRESSURE_SETPOINT" and sig["GROUP"] == 0:
            for c in (0, 1):
                sent_sp[c].add(sig[f"SETPOINT_{c}"])
    n = len(rows)
    assert count[("FW_HEARTBEAT", "rx")] == m["fw_heartbeats"]
    # one HIL_SENSOR out and one HIL_ACTUATOR back per logged tick (and the ticks until the last LINK_STATUS)
    assert count[("HIL_SENSOR", "tx")] >= n and count[("HIL_ACTUATOR", "rx")] >= n
    # the firmware counted at most the frames the host sent, and dropped none
    assert m["fw_rx_dropped"] == 0 and m["fw_rx_ok"] <= sum(v for (k, d), v in count.items() if d == "tx")
    for c in (0, 1):
        # the log's firmware pressures and duties are values the telemetry frames carried (6 digits
        # in the CSV against the DBC's exact scaled values: 20 Pa steps, whole percents)
        for v in {r[col[f"fw_p_{c}_pa"]] for r in rows if not math.isnan(r[col[f"fw_p_{c}_pa"]])}:
            assert min(abs(v - x) for x in tele[c]) <= 1e-5 * max(1.0, abs(v)), (c, v)
        heard = [r for r in rows if not math.isnan(r[col[f"fw_p_{c}_pa"]])]  # after the first telemetry
        assert len(heard) > 0.9 * n and {r[col[f"duty_{c}_pct"]] for r in heard} <= duty[c]
        # every set-point of the log went out, to the DBC's 20 Pa resolution (rounded: within 10 Pa)
        for v in {r[col[f"sp_{c}_pa"]] for r in rows}:
            assert min(abs(v - x) for x in sent_sp[c]) <= 10.0 + 1e-6, (c, v)


@pytest.mark.parametrize("name", ["run.mcap", "log.csv", "can.log"])
def test_log_summary_reads_each_file(run_dir, name, capsys):
    capsys.readouterr()
    assert main(["log", "summary", str(run_dir / name), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    if name == "run.mcap":
        counts = {c["topic"]: c["messages"] for c in d["channels"]}
        assert counts["/pressures"] == 1000 and counts["/setpoints"] == 100 and d["messages"] == sum(counts.values())
        assert d["start_s"] == pytest.approx(0.001) and d["end_s"] == pytest.approx(1.0)
    elif name == "log.csv":
        assert d["rows"] == 1000 and d["columns"][0] == {"name": "t_s", "unit": "s"}
        assert {"name": "p_0_pa", "unit": "Pa"} in d["columns"] and {"name": "state", "unit": None} in d["columns"]
        assert d["duration_s"] == pytest.approx(0.999)
    else:
        m = json.loads((run_dir / "metrics.json").read_text())
        assert d["messages"]["FW_HEARTBEAT"] == {"tx": 0, "rx": m["fw_heartbeats"]}
        assert d["messages"]["HIL_SENSOR"]["tx"] >= 1000 and not d["unknown_ids"] and d["undecodable"] == 0
        assert d["frames"] == sum(c["tx"] + c["rx"] for c in d["messages"].values())
    assert main(["log", "summary", str(run_dir / name)]) == 0
    text = capsys.readouterr().out
    assert text.startswith(str(run_dir / name) + ": ")
    assert ("/pressures" in text) if name == "run.mcap" else ("p_0_pa [Pa]" in text) if name == "log.csv" \
        else ("PRESSURE_TELEMETRY" in text)


@pytest.mark.parametrize("name,content", [
    ("cut.mcap", None),                       # the run's MCAP cut in half
    ("noise.mcap", b"\x89MCAP0\r\n" + bytes(range(256)) * 4),
    ("ragged.csv", b"t_s,p_0_pa\n0.001,1\n0.002\n"),
    ("binary.csv", bytes(range(128, 256)) * 8),
    ("cut.log", None),                        # the CAN trace cut inside a line
    ("noise.blf", bytes(range(256)) * 4),
    ("empty.asc", b"date Sun Dec 20 07:00:00 2026\n"),
    ("run.txt", b"hello"),
])
def test_log_summary_refuses_a_damaged_or_unknown_file_in_one_line(run_dir, tmp_path, name, content, capsys):
    p = tmp_path / name
    if name == "cut.mcap":
        data = (run_dir / "run.mcap").read_bytes()
        content = data[: len(data) // 2]
    elif name == "cut.log":
        content = (run_dir / "can.log").read_bytes()[:2000]
        assert not content.endswith(b"\n")
    p.write_bytes(content)
    capsys.readouterr()
    assert main(["log", "summary", str(p)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("softloop: error: ") and str(p) in err, err


def _validate_all(path):
    msgs, schemas, names, meta, order = _read_mcap(path)
    for topic, sch in schemas.items():
        jsonschema.Draft202012Validator.check_schema(sch)
        v = jsonschema.Draft202012Validator(sch)
        for _, _, msg in msgs[topic]:
            v.validate(msg)
    return msgs, names, meta, order


def test_a_camera_robots_frames_go_on_a_foxglove_image_channel(tmp_path):
    """six_input_arm renders its 128 x 128 camera at 30 Hz: 0.2 s of run, six frames, PNG in
    foxglove.CompressedImage, decoded back to the very pixels."""
    import cv2

    from host.hil_sim.robot_config import load_robot
    from host.loop.mcap_log import write_result_mcap
    from host.loop.runner import RunConfig, run_hil

    res = run_hil(RunConfig(robot="six_input_arm", link="serial-socket", duration_s=0.2, sample_hz=30.0, images=True))
    assert len(res.images) == 6
    cfg = load_robot("six_input_arm")
    p = write_result_mcap(tmp_path / "run.mcap", res, cfg)
    msgs, names, meta, order = _validate_all(p)
    assert names["/camera"] == "foxglove.CompressedImage" and len(msgs["/camera"]) == 6
    assert order == sorted(order)
    for (lt, _, msg), (t, *_), frame in zip(msgs["/camera"], res.samples, res.images):
        assert lt == round(t * 1e9) and msg["format"] == "png" and msg["frame_id"] == "camera"
        back = cv2.imdecode(np.frombuffer(base64.b64decode(msg["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(back, frame)  # PNG is lossless
    tip = msgs["/tip"][-1][2]
    assert set(tip["true"]) == {"x", "y", "z"} and set(tip["measured"]) == {"x", "y", "z"}
    assert msgs["/setpoints"][0][2]["unit"] == "Pa" and len(msgs["/setpoints"][0][2]["values"]) == len(cfg.chambers)


def test_a_predictive_runs_reference_and_solver_reports(run_dir, tmp_path):
    """The writer run_tracking calls, on the run's log with a solver report every 100 ms and a
    reference that moves: /solver_status holds each report at its time, /reference y_ref and
    the tip's distance to it; an RGB frame encodes too."""
    from host.loop.mcap_log import tracking_reference, write_run_mcap
    from host.loop.runner import read_log_csv

    log = read_log_csv(run_dir / "log.csv")
    solver = [{"step": j, "status": "WARMUP" if j < 3 else "SOLVED", "error": 0, "iterations": 5 + j,
               "fail_streak": 0, "held": False, "t_s": 0.1 * (j + 1)} for j in range(10)]

    def ref(tau):  # outputs (z, x): the x and z indices are 1 and 0
        return (-0.3 - 0.01 * tau, 0.002 * tau)

    rgb = (np.arange(4 * 5 * 3) % 256).astype(np.uint8).reshape(4, 5, 3)
    p = write_run_mcap(tmp_path / "log_predictive.mcap", log, solver=solver,
                       reference=tracking_reference(ref, 0.5, (1, 0)), images=[rgb], image_times=[0.5],
                       info={"robot": "planar_arm", "run": "predictive", "model_hash": "0x1234abcd"})
    msgs, names, meta, order = _validate_all(p)
    assert names["/solver_status"] == "softloop.SolverStatus" and names["/reference"] == "softloop.Reference"
    assert meta["softloop.run"] == {"robot": "planar_arm", "run": "predictive", "model_hash": "0x1234abcd"}
    assert order == sorted(order)
    got = msgs["/solver_status"]
    assert [m["step"] for _, _, m in got] == list(range(10))
    assert [lt for lt, _, _ in got] == [round(r["t_s"] * 1e9) for r in solver]
    assert [m["status"] for _, _, m in got][2:4] == ["WARMUP", "SOLVED"]
    refs = msgs["/reference"]
    assert len(refs) == 100
    for lt, _, m in refs:
        t = lt / 1e9
        i = round(t * 1000) - 1  # the row of tick t
        assert log["t"][i] == pytest.approx(t, abs=1e-9)
        tau = t - 0.5
        assert m["tau_s"] == pytest.approx(tau, abs=1e-9) and m["scored"] == (tau >= 0)
        assert m["x"] == pytest.approx(0.002 * max(0.0, tau)) and m["z"] == pytest.approx(-0.3 - 0.01 * max(0.0, tau))
        assert m["error_m"] == pytest.approx(math.hypot(log["tip_x"][i] - m["x"], log["tip_z"][i] - m["z"]))
    import cv2

    back = cv2.imdecode(np.frombuffer(base64.b64decode(msgs["/camera"][0][2]["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(back[:, :, ::-1], rgb)  # RGB in, the same RGB out (OpenCV reads BGR)


def test_an_interrupted_write_leaves_no_file(run_dir, tmp_path):
    from host.loop.mcap_log import write_run_mcap
    from host.loop.runner import read_log_csv

    log = read_log_csv(run_dir / "log.csv")

    def ref(t):
        if t > 0.5:
            raise KeyboardInterrupt
        return (0.0, -0.3, t)

    target = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt):
        write_run_mcap(target, log, reference=ref)
    assert list(tmp_path.iterdir()) == []  # neither the file nor its temporary


def test_a_motor_robots_run_has_its_own_topics(tmp_path):
    """The tendon arm: rod positions (m) on /positions, H-bridge duty on /motor_duties, its 3-D tip."""
    from host.hil_sim.robot_config import load_robot
    from host.loop.mcap_log import write_result_mcap
    from host.loop.runner import RunConfig, run_hil

    res = run_hil(RunConfig(robot="tendon_arm", link="serial-socket", duration_s=0.3))
    msgs, names, meta, order = _validate_all(write_result_mcap(tmp_path / "run.mcap", res, load_robot("tendon_arm")))
    assert names == {"/setpoints": "softloop.MotorSetpoints", "/positions": "softloop.RodPositions",
                     "/motor_duties": "softloop.MotorDuties", "/tip": "softloop.Tip",
                     "/tip/pose": "foxglove.PoseInFrame", "/firmware_state": "softloop.FirmwareState"}
    assert meta["softloop.run"]["actuator"] == "motor" and len(msgs["/positions"]) == 300
    last = msgs["/positions"][-1][2]
    assert last["unit"] == "m" and last["values"] == [pytest.approx(v) for v in (res.log[f"x_{c}"][-1] for c in range(4))]
    assert set(msgs["/tip"][-1][2]["true"]) == {"x", "y", "z"}
