"""The robustness study (host.experiments.robustness): one cell on a changed arm, and a 2-cell
grid through the sweep engine. The models are prepared once per module at settings far shorter
than deepc-table's --quick (seconds of data, a 4 s period): the errors are large, but they are
measured on the changed plant, which is what these tests check."""

import json
import math

import pytest

from host.errors import SoftLoopError
from host.experiments import robustness as rb
from host.hil_sim.robot_config import load_robot

#: the shortest settings the pipeline runs at (data for the PCC identification, a 4-level sweep)
TINY = dict(period_s=4.0, trials=2, duration_s=10.0, id_trials=2, id_duration_s=8.0, sweep_levels=4,
            sweep_settle_s=1.5, sweep_average_s=0.5)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """The models in STUDY/prepared, where run_robustness(STUDY) finds them."""
    d = tmp_path_factory.mktemp("robustness") / "prepared"
    man = rb.prepare(d, quick=True, controllers=["model-based"], settings=TINY, progress=False)
    return d, man


def test_prepare_is_computed_once(prepared):
    d, man = prepared
    stamp = (d / rb.MANIFEST).stat().st_mtime_ns
    again = rb.prepare(d, quick=True, controllers=["model-based"], settings=TINY, progress=False)
    assert again == man and (d / rb.MANIFEST).stat().st_mtime_ns == stamp
    # the identified model was fitted on the nominal arm and keeps its masses
    q = json.loads((d / "model-based" / "pcc.json").read_text())
    assert q["tip_mass_kg"] == load_robot("planar_arm").arm.tip_mass_kg


def test_one_cell_runs_on_the_changed_plant(prepared, tmp_path):
    d, man = prepared
    m = rb.robustness_point({"controller": "model-based", "stiffness": 0.7, "payload_kg": 0.03, "noise": 5.0,
                             "prepared": str(d)}, tmp_path)
    assert m["outcome"] == "tracked"
    assert math.isfinite(m["mean_error_mm"]) and math.isfinite(m["max_error_mm"])
    assert 0 < m["mean_error_mm"] <= m["max_error_mm"]
    # the robot file the run used is the changed one
    cfg = load_robot(tmp_path / "planar_arm.toml")
    nominal = load_robot("planar_arm")
    assert cfg.arm.tip_mass_kg == pytest.approx(nominal.arm.tip_mass_kg + 0.03, rel=1e-11)  # 12 digits written
    assert cfg.arm.bending_stiffness_nm2 == pytest.approx(0.7 * nominal.arm.bending_stiffness_nm2, rel=1e-11)
    assert cfg.mocap.noise_m == pytest.approx(5 * nominal.mocap.noise_m, rel=1e-11)
    assert cfg.sensor.noise_pa == pytest.approx(5 * nominal.sensor.noise_pa, rel=1e-11)
    assert m["tip_mass_kg"] == cfg.arm.tip_mass_kg and m["robot_file"] == str(tmp_path / "planar_arm.toml")
    assert json.loads((tmp_path / "metrics.json").read_text())["mean_error_mm"] == m["mean_error_mm"]
    assert (tmp_path / "log.csv").is_file()


def test_grid_through_the_engine(prepared):
    """Two cells (nominal, +30 g) through host.sweep.engine.run_points on local Ray: finite errors
    both, and the payload measurably moves the arm held at the reference's start pressure (the
    extra weight at the tip pulls the bent, hanging arm back toward vertical: tip x smaller, lower)."""
    from host.sweep.engine import run_points

    d, man = prepared
    study = d.parent
    stamp = (d / rb.MANIFEST).stat().st_mtime_ns
    res = rb.run_robustness(study, run_points=run_points, quick=True, controllers=["model-based"],
                            stiffness=(1.0,), payload_kg=(0.0, 0.03), noise=(1.0,), settings=TINY,
                            progress=False, num_cpus=2, floor=False)
    assert (d / rb.MANIFEST).stat().st_mtime_ns == stamp  # the prepared models, not trained again
    assert res["cells"] == [{"stiffness": 1.0, "payload_kg": 0.0, "noise": 1.0},
                            {"stiffness": 1.0, "payload_kg": 0.03, "noise": 1.0}]
    sweep = json.loads((study / "sweep" / "results.json").read_text())
    assert [r["status"] for r in sweep["rows"]] == ["done", "done"], [r["error"] for r in sweep["rows"]]
    nom, heavy = (r["metrics"] for r in sweep["rows"])
    for m in (nom, heavy):
        assert m["outcome"] == "tracked" and math.isfinite(m["mean_error_mm"])
        assert math.isfinite(m["mean_error_settled_mm"])
    assert heavy["tip_mass_kg"] == pytest.approx(nom["tip_mass_kg"] + 0.03, rel=1e-11)
    assert heavy["hold_tip_mm"][0] < nom["hold_tip_mm"][0] and heavy["hold_tip_mm"][1] < nom["hold_tip_mm"][1]
    assert heavy["static_offset_mm"] > nom["static_offset_mm"]
    # the study's table, JSON and map from those rows
    entries = res["summary"]["entries"]
    assert [e["mean_error_mm"] for e in entries] == [nom["mean_error_mm"], heavy["mean_error_mm"]]
    assert res["summary"]["per_controller"]["model-based"]["nominal_mm"] == nom["mean_error_mm"]
    md = (study / "robustness.md").read_text()
    assert (f"| 1 | 30 | x1 | {heavy['static_offset_mm']:.2f} | {heavy['mean_error_mm']:.2f} / "
            f"{heavy['mean_error_settled_mm']:.2f} (max {heavy['max_error_mm']:.1f}) |") in md
    assert json.loads((study / "robustness.json").read_text())["summary"]["entries"][1]["mean_error_mm"] == \
        heavy["mean_error_mm"]
    assert (study / "heatmap_model-based.png").stat().st_size > 0


def test_bad_input_refused(prepared, tmp_path):
    d, _ = prepared
    with pytest.raises(SoftLoopError, match="unknown robustness controller"):
        rb.grid_points([{"stiffness": 1.0, "payload_kg": 0.0, "noise": 1.0}], ["pid"], d)
    with pytest.raises(SoftLoopError, match="no prepared model for kmpc"):
        rb.robustness_point({"controller": "kmpc", "stiffness": 1.0, "payload_kg": 0.0, "noise": 1.0,
                             "prepared": str(d)}, tmp_path)
    with pytest.raises(SoftLoopError, match="stiffness value -1"):
        rb.grid_cells(stiffness=(-1,))
    with pytest.raises(SoftLoopError, match="missing parameter"):
        rb.robustness_point({"controller": "kmpc"}, tmp_path)


def test_grid_cells_two_maps():
    cells = rb.grid_cells()
    # stiffness x payload at noise x1 (15), stiffness x the two other noise levels at payload 0 (10)
    assert len(cells) == 25 and len({tuple(c.values()) for c in cells}) == 25
    assert sum(c["noise"] == 1.0 for c in cells) == 15
    assert all(c["payload_kg"] == 0.0 for c in cells if c["noise"] != 1.0)


def test_distance_to_polyline():
    import numpy as np

    poly = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    pts = np.array([[0.5, 0.2], [2.0, 0.5], [-1.0, 0.0], [1.0, 2.0], [0.9, 0.5]])
    assert rb._to_polyline(pts, poly) == pytest.approx([0.2, 1.0, 1.0, 1.0, 0.1], abs=1e-12)


def test_floor_point(prepared, tmp_path):
    """The reachable-curve floor of a cell: a static sweep of the changed arm (4 short levels here)
    and the reference's distance to it, over the period and from its settled part on."""
    d, man = prepared
    m = rb.robustness_point({"controller": rb.FLOOR, "stiffness": 1.0, "payload_kg": 0.03, "noise": 1.0,
                             "prepared": str(d), "floor_levels": 4, "floor_settle_s": 0.8,
                             "floor_average_s": 0.2}, tmp_path)
    assert m["outcome"] == "measured" and m["model_hash"] is None
    assert 0 <= m["mean_error_mm"] <= m["max_error_mm"] and math.isfinite(m["max_error_mm"])
    assert m["mean_error_settled_mm"] <= m["max_error_settled_mm"] <= m["max_error_mm"]
    assert len(m["reachable_curve_mm"]) == 4 == len(m["reachable_u_pa"])
    sweep = json.loads((tmp_path / "static_sweep.json").read_text())
    assert sweep["robot"] == str(tmp_path / "planar_arm.toml") and sweep["levels"] == 4
