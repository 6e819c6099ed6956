"""The firmware's PREDICTIVE state through fw_emu: parity of its float32 DeePC against the host's
double, the HIL closed loop on the planar arm (train -> codegen -> flash -> run), and the
refusals (wrong model, no model, no image).

Parity: fw_emu built with the committed default header (DeePC, NU 1, NY 2, T_ini 4, N 10,
20 Hz) runs in lockstep; the host closes the loop with the synthetic plant the header was made
from (host.codegen.default.plant), streams its outputs as MEASUREMENT and a reference as
REFERENCE, and receives each step's input (PREDICT_INPUT, float32 as computed). For every
solved step the host solves the same condensed QP in double (OSQP, tight tolerances) from the
same data: the firmware's input and the host's differ by less than 1e-3 of the input range.
The same for the offset-free DeePC made from the default header's data and settings (its
increments, reference less y(t-1) and F_prev u_prev computed on the host from the same pairs).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from host.target import flash as flash_mod
from host.codegen.default import DEFAULT_HEADER
from host.learn.synthetic import plant
from host.errors import SoftLoopError
from host.protocol.bus import open_bus
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

ROOT = Path(__file__).resolve().parents[1]
HEADER = ROOT / DEFAULT_HEADER


@pytest.fixture(scope="module")
def emu_image():
    return flash_mod.flash("emu", HEADER)["image"]


@pytest.fixture(scope="module")
def inc_header(tmp_path_factory):
    """The offset-free DeePC made from the default header's data and settings (header, image)."""
    from host.codegen.default import SETTINGS, synthetic_dataset
    from host.codegen.deepc_artifact import train_deepc
    from host.codegen.header import write_header

    art, _ = train_deepc(synthetic_dataset(), **SETTINGS, incremental=True)
    path = tmp_path_factory.mktemp("inc") / "deepc_inc.h"
    write_header(art, path, source="test_predictive", name="offset-free")
    return path, flash_mod.flash("emu", path)["image"]


def _wire(v: float) -> float:
    return round(float(v), 6)  # MEASUREMENT / REFERENCE carry 1e-6 m


def _host_step(hdr, z_ini, y_ref, u_prev):
    """The condensed DeePC QP in double: min 1/2 U'HU + q'U, box and rate rows (header contract;
    for an offset-free header z_ini holds the increments, y_ref is y_ref - y(t-1), and q has
    F_prev u_prev)."""
    a = {k: np.asarray(v, dtype=float) for k, v in hdr.arrays.items()}
    d = hdr.dims
    n, m_rows, nu = d["qp_n"], d["qp_m"], d["nu"]
    H = a["H"].reshape(n, n)
    q = a["F_ini"].reshape(n, -1) @ z_ini + a["F_ref"].reshape(n, -1) @ y_ref
    if d.get("incremental"):
        q = q + a["F_prev"].reshape(n, nu) @ u_prev
    rows = [np.eye(n)]
    lo = [np.tile(a["u_min"], n // nu)]
    hi = [np.tile(a["u_max"], n // nu)]
    if m_rows:
        A = a["A_con"].reshape(m_rows, n)
        shift = np.zeros(m_rows)
        shift[:nu] = u_prev
        rows.append(A)
        lo.append(-np.tile(a["du_max"], m_rows // nu) + shift)
        hi.append(np.tile(a["du_max"], m_rows // nu) + shift)
    s = osqp.OSQP()
    s.setup(P=sp.csc_matrix(np.triu(H)), q=q, A=sp.csc_matrix(np.vstack(rows)), l=np.concatenate(lo),
            u=np.concatenate(hi), eps_abs=1e-11, eps_rel=1e-11, max_iter=200000, polishing=True, verbose=False)
    r = s.solve(raise_error=False)
    assert r.info.status in ("solved", "solved inaccurate"), r.info.status
    U = r.x
    active = bool(np.any(np.abs(U - lo[0]) < 1e-6 * (hi[0][0] - lo[0][0]))
                  or np.any(np.abs(U - hi[0]) < 1e-6 * (hi[0][0] - lo[0][0])))
    if m_rows:
        rate = rows[1] @ U
        active = active or bool(np.any(np.minimum(rate - lo[1], hi[1] - rate) < 1e-6 * a["du_max"][0]))
    return U[:nu], active


@pytest.mark.parametrize("variant", ["paper", "offset-free"])
def test_firmware_deepc_matches_the_host_double_step_through_the_emulator(emu_image, inc_header, variant):
    if variant == "paper":
        hdr = flash_mod.read_header(HEADER)
    else:
        hdr = flash_mod.read_header(inc_header[0])
        emu_image = inc_header[1]
        assert hdr.dims["incremental"] == 1
    d = hdr.dims
    nu, ny, t_ini, N = d["nu"], d["ny"], d["t_ini"], d["horizon"]
    inc = d.get("incremental", 0)
    window = t_ini + inc
    a = {k: np.asarray(v, dtype=float) for k, v in hdr.arrays.items()}
    u_lo, u_hi = float(a["u_min"][0]), float(a["u_max"][0])
    A, B, C = plant()
    P = 50  # 50 ms steps (SL_MODEL_DT_S) of 1 ms ticks
    n_steps = 70

    def ref(k):  # a step beyond reach (the box binds), then a fast sine (the rate limit binds)
        z = 0.03 if k < 20 else 0.16 if k < 40 else 0.08 + 0.05 * math.sin(0.5 * k)
        return [_wire(z), _wire(-z / 3.0)]

    codec = Codec()
    with Emulator("serial-socket", lockstep=True, binary=emu_image) as emu:
        bus = open_bus("serial-socket", emu.path)
        try:
            fw = FirmwareLink(bus, codec)
            fw.heartbeat()
            fw.require_model(hdr.summary())
            for j in range(N + 2):
                fw.send_reference(j, ref(j))
            uploaded = N + 2
            fw.set_mode("predictive")
            x = np.zeros(3)
            u_applied = 0.0
            hist = []  # (u, y) pairs the firmware pushed, step by step
            diffs, solved, active = [], 0, 0
            tick = 0
            counts = [410, 410]  # 0 Pa on the default sensor
            for j in range(n_steps):
                y = C @ x
                yw = [_wire(v) for v in y]
                fw.send_measurement(yw)
                while uploaded <= j + N + 1:
                    fw.send_reference(uploaded, ref(uploaded))
                    uploaded += 1
                for _ in range(P):
                    tick += 1
                    if tick % 100 == 0:
                        fw.heartbeat()
                    fw.lockstep_tick(tick, counts)
                # the step ran at this block's first tick; its messages are in
                st = [r for r in fw.tm.solver if r["step"] == j]
                assert len(st) == 1, f"step {j}: {st}"
                u_fw = fw.tm.predict_u[j][0]
                if st[0]["status"] == "SOLVED":
                    past = hist[-window:]
                    y_ref = np.array([v for k in range(j, j + N) for v in ref(k)])
                    if inc:  # increments of the window, the reference less y(t-1)
                        pu, py = np.array([p[0] for p in past]), np.array([p[1] for p in past])
                        z_ini = np.concatenate([np.diff(pu), np.diff(py, axis=0).reshape(-1)])
                        y_ref = y_ref - np.tile(py[-1], N)
                    else:
                        z_ini = np.array([p[0] for p in past] + [v for p in past for v in p[1]])
                    u_host, act = _host_step(hdr, z_ini, y_ref, np.array([u_applied]))
                    diffs.append(abs(u_fw - u_host[0]) / (u_hi - u_lo))
                    solved += 1
                    active += act
                else:
                    assert st[0]["status"] == "WARMUP" and j < window, st
                    assert u_fw == pytest.approx(u_applied)
                hist.append((u_fw, yw))
                u_applied = u_fw
                x = A @ x + B[:, 0] * u_fw  # the plant moves one model sample under the firmware's input
        finally:
            bus.shutdown()
    assert solved >= n_steps - window - 2
    assert active >= 5, "the draws must include active box or rate bounds"
    assert max(diffs) < 1e-3, f"largest input difference {max(diffs):.3g} of the input range"
    print(json.dumps({"variant": variant, "parity_steps": solved, "active_bound_steps": active,
                      "max_input_diff_rel": max(diffs)}))


def test_run_refuses_a_firmware_with_another_model(emu_image, tmp_path):
    """A header/artifact whose hash differs from the image's: refused before any control."""
    from host.loop.predictive import run_tracking

    meta = {"hash": "0x12345678", "dt": 0.05, "workspace": {"x_index": 0}}
    with pytest.raises(SoftLoopError, match="0x12345678.*0x3E986345"):
        run_tracking("planar_arm", "serial-socket", HEADER, meta)


def test_run_without_model_files_says_how_to_make_them(tmp_path, capsys):
    from host.cli import main

    rc = main(["run", "--controller", "deepc", "--model", str(tmp_path / "nope.npz"),
               "--header", str(tmp_path / "nope.h"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc != 0
    assert "no model artifact" in err and "softloop train deepc" in err


def test_predictive_mode_is_refused_by_an_image_without_a_model():
    codec = Codec()
    with Emulator("serial-socket", lockstep=True) as emu:
        bus = open_bus("serial-socket", emu.path)
        try:
            fw = FirmwareLink(bus, codec)
            fw.heartbeat()
            fw.set_mode("predictive")
            for k in range(1, 201):
                fw.lockstep_tick(k, [410, 410])
            assert fw.tm.state == "IDLE"
            assert fw.tm.solver == []
        finally:
            bus.shutdown()


@pytest.fixture(scope="module")
def small_deepc(tmp_path_factory):
    """softloop collect -> train deepc -> codegen -> flash --target emu, at a small size (10 Hz,
    T_ini 10, N 15) so that the closed-loop test stays short; the demo runs the paper's size."""
    from host.cli import main

    d = tmp_path_factory.mktemp("deepc")
    steps = [
        ["collect", "--robot", "planar_arm", "--duration", "30", "--trials", "3", "--sample-hz", "10",
         "--out", str(d / "data.npz"), "--no-progress"],
        ["train", "deepc", "--dataset", str(d / "data.npz"), "--t-ini", "10", "--horizon", "15", "--q", "1e11",
         "--r-weight", "2.1e-7", "--lambda-y", "1e15", "--lambda-g", "3e8", "--u-min", "0", "--u-max", "620528",
         "--out", str(d / "m.npz")],
        ["codegen", str(d / "m.npz"), "--out", str(d / "m.h")],
        ["flash", "--target", "emu", "--header", str(d / "m.h")],
    ]
    for argv in steps:
        assert main(argv) == 0, argv
    return d


def test_deepc_in_the_firmware_tracks_the_sine_on_the_planar_arm(small_deepc, capsys):
    from host.cli import main

    capsys.readouterr()
    d = small_deepc
    rc = main(["run", "--robot", "planar_arm", "--controller", "deepc", "--reference", "sine", "--period", "20",
               "--model", str(d / "m.npz"), "--header", str(d / "m.h"), "--link", "serial-socket",
               "--out", str(d / "run"), "--json", "--no-progress"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)
    counts = m["solver_status_counts"]
    assert counts.get("WARMUP") == 10  # T_ini steps
    assert m["predictive_steps"] == sum(counts.values())
    assert counts.get("SOLVED", 0) >= 0.95 * (m["predictive_steps"] - 10), counts
    assert m["final_state"] == "PREDICTIVE" and m["faults"] == []
    assert m["frames_dropped"] == 0 and m["cap_exceeded_samples"] == 0
    # the reference spans tens of mm (its amplitude is 28 % of the data's z range): a few mm of
    # error is tracking, not sitting still
    assert m["reference"]["pz_amplitude_m"] > 0.02
    assert 0 < m["mean_tracking_error_mm"] < 5.0
    assert m["max_tracking_error_mm"] < 15.0
    b = m["baseline"]
    assert b["mean_tracking_error_mm"] > 0 and b["final_state"] == "PRESSURE"
    assert m["error_ratio_vs_baseline"] == pytest.approx(m["mean_tracking_error_mm"] / b["mean_tracking_error_mm"])
    for k in ("log_predictive", "log_baseline", "plot", "metrics"):
        assert Path(m["files"][k]).is_file()


def test_run_refuses_a_header_the_image_was_not_built_with(small_deepc):
    """The model's header says one hash, the image another: refused with both hashes named."""
    from host.errors import LinkError
    from host.loop.predictive import run_tracking
    from host.learn.model import load_artifact

    d = small_deepc
    art = load_artifact(d / "m.npz")
    other = flash_mod.flash("emu", HEADER)["image"]  # the default model's image
    with pytest.raises((LinkError, SoftLoopError), match=r"0x3E986345.*" + art["meta"]["hash"]):
        run_tracking("planar_arm", "serial-socket", d / "m.h", art["meta"], duration_s=5.0, fw_binary=other,
                     baseline=False)
