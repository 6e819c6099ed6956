"""The Neural-ODE paper's experiment tables (host/experiments/node_experiment.py), quick mode
(the kinematic loop, through the firmware: each control step's rod set-points reached before the
mocap tip is measured): one thread, one quick run shared by the tests (~1076 control steps, ~390 s
simulated in lockstep with fw_emu; most of it the rows that lose control on the unseen task, whose
rods cross their range at every step).
The firmware loop itself is tested in tests/test_node.py."""

from __future__ import annotations

import json
import math

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")
pytest.importorskip("pybullet")
torch.set_num_threads(1)

from host.experiments.node_experiment import UNSEEN, run_node_experiment  # noqa: E402
from host.errors import SoftLoopError  # noqa: E402

STATUSES = {"ok", "unreachable", "saturated"}


#: the quick experiment (many lockstep round trips): 1.3 min alone, 4 min beside another test
pytestmark = pytest.mark.alone


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("node_exp")
    return out, run_node_experiment(out, seed=0, quick=True, progress=False)


def _numbers(row):
    return {k: v for k, v in row.items() if k.endswith(("_mm", "_s")) and not isinstance(v, list)}


def test_quick_run_writes_the_files_atomically(quick):
    out, res = quick
    assert sorted(p.name for p in out.iterdir()) == ["node.json", "node.md", "trajectories.png"]  # no temporary left
    assert (out / "trajectories.png").read_bytes()[:4] == b"\x89PNG"
    assert res["paths"]["trajectories"].endswith("trajectories.png")
    data = json.loads((out / "node.json").read_text())
    assert data["rows"] == json.loads(json.dumps(res["rows"]))
    assert res["paths"]["md"].endswith("node.md")


def test_rows_have_a_status_and_finite_numbers(quick):
    _, res = quick
    rows = res["rows"]
    tables = {r["table"] for r in rows}
    assert {"II", "III", "III-load", "IV"} <= tables
    for r in rows:
        assert r["status"] in STATUSES, r
        assert r["model"] in ("node", "fnn", "narx"), r
        if r["ran"]:
            nums = _numbers(r)
            metric = [k for k in nums if k.startswith(("rmse_", "sse_"))]
            assert metric, r
            for k in metric:
                assert nums[k] is not None and math.isfinite(nums[k]), (k, r)
            assert isinstance(r["lost_control"], bool), r
        else:
            assert r["status"] != "ok", r          # a row without numbers says why
    # the unseen task is always run (losing control is measured, not assumed)
    unseen = [r for r in rows if r["table"] == "IV" and r["task"].startswith("unseen")]
    assert len(unseen) == 3 and all(r["ran"] for r in unseen)
    # the NODE, trained on 25 points, tracks the seen square and holds a static target
    node_seen = next(r for r in rows if r["table"] == "IV" and r["task"].startswith("seen") and r["model"] == "node")
    assert node_seen["status"] == "ok" and node_seen["rmse_norm_mm"] < 1.0, node_seen
    node_static = next(r for r in rows if r["table"] == "II" and r["model"] == "node")
    assert node_static["n_ok"] >= 1 and max(node_static[f"sse_{a}_mm"] for a in "xyz") < 0.5, node_static


def test_markdown_has_the_tables_and_the_goal_line(quick):
    out, res = quick
    md = (out / "node.md").read_text()
    for h in ("## Table II: static targets", "## Table III: trajectory tracking", "## Table IV: seen vs unseen"):
        assert h in md
    assert "| model | status |" in md and "RMSE x" in md and "SSE x" in md
    assert "models that lost control (measured):" in md
    assert res["goal"] in md
    g = res["goal_check"]
    assert set(g["lost"]) | set(g["kept"]) == {"node", "fnn", "narx"} and isinstance(g["met"], bool)
    assert ("Goal MET" in res["goal"]) == g["met"] and ("Goal NOT MET" in res["goal"]) != g["met"]


def test_quick_mode_defaults_and_true_tip_scoring(quick):
    _, res = quick
    cfg = res["config"]
    assert cfg["loop"] == "kinematic" and set(cfg["feedback_per_table"].values()) == {"mocap"}
    assert cfg["unseen"][0] == "square_helix" == UNSEEN[0]
    for r in res["rows"]:
        if r["ran"]:
            assert r["scored_on"] == "true" and r["feedback"] == "mocap", r
            assert r["meas_rms_mm"] is not None and r["meas_rms_mm"] < 1e-6, r   # mocap: exact
    unseen = [r for r in res["rows"] if r["table"] == "IV" and r["task"].startswith("unseen")]
    assert all(r["task"] == "unseen (square_helix)" and r["outside_demo"] for r in unseen)
    # the goal line is computed from the rows: exactly the models whose row says lost_control
    assert set(res["goal_check"]["lost"]) == {r["model"] for r in unseen if r["lost_control"]}


@pytest.mark.parametrize("kw, match", [({"loop": "hardware"}, "loop"), ({"feedback": "lidar"}, "feedback"),
                                       ({"period_s": -3.0}, "period_s"), ({"period_s": float("nan")}, "period_s")])
def test_bad_options_are_refused_before_any_work(tmp_path, kw, match):
    with pytest.raises(SoftLoopError, match=match):
        run_node_experiment(tmp_path / "x", quick=True, progress=False, **kw)
    assert not (tmp_path / "x").exists()
