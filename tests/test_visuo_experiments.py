"""The visuo-dynamic pipeline as a user runs it: collect images, softloop train visuo (tiny),
softloop experiment visuo-* closing the loop through the firmware on the simulator."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("pybullet")

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "build" / "host" / "fw_emu"
pytestmark = pytest.mark.skipif(not FW.exists(), reason="fw_emu not built (make firmware)")


def _cli(*args, check=True):
    return subprocess.run([sys.executable, "-m", "host.cli", *map(str, args)], capture_output=True, text=True,
                          check=check, cwd=ROOT)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("visuo")
    ds = d / "images.npz"
    _cli("collect", "--robot", "six_input_arm", "--images", "--duration", "6", "--trials", "2", "--out", ds,
         "--no-progress")
    r = _cli("train", "visuo", "--dataset", ds, "--tiny", "--out", d / "model", "--json", "--no-progress")
    info = json.loads(r.stdout)
    return ds, Path(info["model"]), info


def test_train_visuo_cli_writes_model_history_and_frames(tiny_model):
    ds, model, info = tiny_model
    assert model.exists() and Path(info["frames_png"]).stat().st_size > 5_000
    hist = json.loads(Path(info["history"]).read_text())["history"]
    assert len(hist) == info["epochs"] >= 2
    assert all(np.isfinite(h["val_mse"]) for h in hist)
    assert info["val_mse"] < 0.05                      # the paper's satisfactory threshold
    assert info["baseline_mean_image_mse"] > 0


def test_train_visuo_refuses_a_dataset_without_images(tmp_path):
    ds = tmp_path / "noimg.npz"
    _cli("collect", "--robot", "six_input_arm", "--duration", "1", "--trials", "2", "--out", ds, "--no-progress")
    r = _cli("train", "visuo", "--dataset", ds, "--tiny", "--out", tmp_path / "m", check=False)
    assert r.returncode == 1 and "image" in r.stderr.lower()


def test_experiment_visuo_static_closes_the_loop_on_the_simulator(tiny_model, tmp_path):
    ds, model, _ = tiny_model
    out = tmp_path / "static"
    r = _cli("experiment", "visuo-static", "--model", model, "--dataset", ds, "--knots", "1", "--horizon-s", "0.5",
             "--maxiter", "1", "--maxfun", "10", "--out", out, "--json", "--no-progress")
    rows = json.loads(r.stdout)
    assert [rw["target"] for rw in rows] == ["held-out frame", "drawn shape (PNG)", "tip point",
                                             "held-out frame, input a1 disabled", "held-out frame, inputs <= 50 %"]
    details = json.loads((out / "details.json").read_text())
    for rw in rows:
        res, cmp = details[rw["target"]]["result"], details[rw["target"]]["comparison"]
        # the row's MSE is the goals' cost of the optimised prediction; the total adds penalties (>= 0)
        assert rw["predicted_mse"] == res["target_cost"] <= res["cost"]
        assert rw["n_evaluations"] == res["n_evaluations"] and rw["optimise_s"] == res["optimise_s"]
        # the trivial controller is the zero input (the arm at rest): a result is sent only if its
        # cost beats the zero input's by optimise_inputs' improvement_tol (1e-6 absolute, 1 % relative)
        tol = max(1e-6, 0.01 * abs(res["zero_cost"]))
        assert res["no_better_than_zero"] == (not res["cost"] < res["zero_cost"] - tol)
        sent = "not sent" not in rw["note"]
        assert sent == res["usable"] == (not res["no_better_than_zero"] and res["collision_frames"] == 0)
        assert (rw["achieved_mse"] is not None) == sent == (cmp is not None)   # only a usable result goes to the robot
        if not sent:
            assert "no better than the zero input" in rw["note"] or "obstacle" in rw["note"]
        else:   # what the simulator's camera saw, scored as the prediction was (penalties aside)
            assert rw["achieved_mse"] == pytest.approx(cmp["real_cost"] - sum(cmp["real_penalty"]))
    assert (out / "table.md").read_text().startswith("| target |")
    assert len(list(out.glob("[0-9]_*.png"))) == 5 and (out / "drawn_shape.png").exists()
    text = _cli("experiment", "visuo-static", "--model", model, "--dataset", ds, "--knots", "1", "--horizon-s",
                "0.5", "--maxiter", "1", "--maxfun", "10", "--out", out, "--no-loop", "--no-progress").stdout
    assert "| target | predicted MSE | achieved MSE |" in text


def test_experiment_visuo_refuses_zero_knots_and_a_missing_model(tiny_model, tmp_path):
    ds, model, _ = tiny_model
    r = _cli("experiment", "visuo-static", "--model", model, "--dataset", ds, "--knots", "0", check=False)
    assert r.returncode == 2 and "--knots" in r.stderr  # a usage error (argparse checks it, as --maxiter)
    r = _cli("experiment", "visuo-static", "--model", tmp_path / "none.pt", "--dataset", ds, check=False)
    assert r.returncode == 1 and "softloop train visuo" in r.stderr
