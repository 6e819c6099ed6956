"""A rate-limited DeePC in closed loop through fw_emu: every step solved, the rate limit held.

The default synthetic plant and DeePC settings (host.codegen.default), with the input rate limited
to DU_MAX per model step (a quarter of the default's), so that the rate rows bind on most steps of
a reference that jumps beyond reach and then oscillates; the header is flashed into a fw_emu image
and run in lockstep. The firmware's qp.c solves the box + rate-row QP on its exact active-set path
(ADMM only as a fallback); the test counts the SOLVER_STATUS frames: after the DeePC window fills
(WARMUP) every step is SOLVED, and the inputs it applied (PREDICT_INPUT, float32) move by at most
DU_MAX per step (to float32 rounding of the input and of the bound: the exact path accepts only
points within eps_abs + eps_rel |u| of every row, and the applied input is within the box).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from host.codegen.default import SETTINGS, synthetic_dataset
from host.codegen.deepc_artifact import train_deepc
from host.codegen.header import write_header
from host.learn.synthetic import plant
from host.protocol.bus import open_bus
from host.protocol.codec import Codec
from host.target import flash as flash_mod
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

DU_MAX = 5.0e3           # Pa per model step (the default model's is 2e4)
N_STEPS = 60


def _wire(v: float) -> float:
    return round(float(v), 6)  # MEASUREMENT / REFERENCE carry 1e-6 m


@pytest.fixture(scope="module")
def rate_image(tmp_path_factory):
    settings = dict(SETTINGS, du_max=DU_MAX)
    art, _ = train_deepc(synthetic_dataset(), **settings)
    path = tmp_path_factory.mktemp("rate") / "deepc_rate.h"
    write_header(art, path, source="test_deepc_rate", name="rate-limited")
    return path, flash_mod.flash("emu", path)["image"]


def test_rate_limited_deepc_solves_every_step_through_the_emulator(rate_image):
    path, image = rate_image
    hdr = flash_mod.read_header(path)
    d = hdr.dims
    assert d["qp_m"] == d["qp_n"] > 0, "the model must carry rate rows"
    a = {k: np.asarray(v, dtype=float) for k, v in hdr.arrays.items()}
    du = float(a["du_max"][0])
    assert du == pytest.approx(DU_MAX)
    u_lo, u_hi = float(a["u_min"][0]), float(a["u_max"][0])
    N, window = d["horizon"], d["t_ini"]
    A, B, C = plant()
    P = 50  # 50 ms model steps of 1 ms ticks

    def ref(k):  # beyond reach (box), then a fast sine (rate)
        z = 0.03 if k < 15 else 0.16 if k < 30 else 0.08 + 0.06 * math.sin(0.6 * k)
        return [_wire(z), _wire(-z / 3.0)]

    codec = Codec()
    statuses, inputs, iters = [], [], []
    with Emulator("serial-socket", lockstep=True, binary=image) as emu:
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
            tick = 0
            counts = [410, 410]  # 0 Pa on the default sensor
            for j in range(N_STEPS):
                fw.send_measurement([_wire(v) for v in C @ x])
                while uploaded <= j + N + 1:
                    fw.send_reference(uploaded, ref(uploaded))
                    uploaded += 1
                for _ in range(P):
                    tick += 1
                    if tick % 100 == 0:
                        fw.heartbeat()
                    fw.lockstep_tick(tick, counts)
                st = [r for r in fw.tm.solver if r["step"] == j]
                assert len(st) == 1, f"step {j}: {st}"
                statuses.append(st[0]["status"])
                iters.append(st[0].get("iterations"))
                u = fw.tm.predict_u[j][0]
                inputs.append(u)
                x = A @ x + B[:, 0] * u
        finally:
            bus.shutdown()
    warm = [s for s in statuses if s == "WARMUP"]
    assert len(warm) <= window + 1 and all(s == "WARMUP" for s in statuses[:len(warm)]), statuses
    solved = statuses[len(warm):]
    assert solved and all(s == "SOLVED" for s in solved), f"not solved: {[(i, s) for i, s in enumerate(statuses) if s not in ('SOLVED', 'WARMUP')]}"
    u = np.array(inputs)
    steps = np.abs(np.diff(u))
    slack = 2.0 * np.finfo(np.float32).eps * max(abs(u_lo), abs(u_hi)) + 1e-5 * (du + u_hi)
    assert np.all(steps <= du + slack), f"largest input step {steps.max():.6g} Pa > du_max {du:g}"
    assert np.all((u >= u_lo) & (u <= u_hi))
    rate_bound = int(np.sum(steps >= du * (1.0 - 1e-4)))
    assert rate_bound >= 10, f"the rate limit must bind on many steps (bound on {rate_bound})"
    print(json.dumps({"steps": N_STEPS, "warmup": len(warm), "solved": len(solved), "rate_bound_steps": rate_bound,
                      "max_step_pa": float(steps.max()), "admm_iterations": iters[len(warm):]}))
