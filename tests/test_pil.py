"""Processor in the loop: the board images that get flashed (built with -DSL_BOARD_HIL,
softloop_<board>_hil.elf) in lockstep with the simulator -- the STM32F405 image in
qemu-system-arm (netduinoplus2, USART2 on a Unix socket), the ATmega2560 image in simavr
(simavr_pil, USART0 on a pty) -- against fw_emu on the same programs (host/loop/pil_check.py).

The images are built into build/test-targets/<board> (test_targets.py's build dirs: the HIL image
is one more image of the same build) and the simavr harness into build/test-targets/simavr_pil.
A test is skipped, saying why, only where an emulator, a cross compiler or libsimavr is missing.

Tolerances. Every target runs the same portable C on the same HIL_SENSOR counts, deterministically
(fixed simulator seed, lockstep). The pressure path (core/, control/pid.c, valve_pwm.c, and the
HIL images' PWM model hal/hil/hil_pwm.c, fw_emu's model line for line) uses only + - * / in
float32 and functions whose results are exactly defined (fabsf, fminf, fmaxf, roundf, lroundf);
the host (SSE), the M4F (FPv4-SP) and avr-libc round those operations to nearest in IEEE single,
and ISO C mode (-std=c99) compiles without contraction (-ffp-contract=off: no fused multiply-add).
So the pressure traces must be identical, not close: the test asserts equality. The DeePC step
(predict/qp.c) is the same float32 C too; its set-points are compared within 1e-3 of the input
range (the bound test_predictive.py holds the firmware's float32 step to against a double
solve), and the mean tracking error within 5 % of fw_emu's (issue 17's check).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from host.errors import EmulatorError, SoftLoopError
from host.loop import pil_check
from host.target import pil

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "test-targets"
PRESSURE_S = 2.0     # simulated seconds of the default steps+sine program (a step at 0.5 s)
DEEPC_AFTER_S = 2.0  # DeePC tracking after its first solved step (16 steps at 8 Hz)

_images: dict = {}


def image(target: str, header=None) -> Path:
    """The target's HIL image (built once per session), or a skip naming what is missing."""
    key = (target, str(header))
    if key in _images:
        return _images[key]
    missing = pil.missing_tools(target)
    if missing:
        pytest.skip(f"{target}: not installed: {', '.join(missing)}")
    board = pil.BOARD_OF[target]
    bdir = BUILD / (board if header is None else f"{board}-pil-model")
    img = pil.build_image(target, build_dir=bdir, header=header)
    if target == "simavr-atmega2560":
        harness = BUILD / "simavr_pil"
        _images["harness"] = pil.build_harness(harness)
    _images[key] = img
    return img


@pytest.fixture(scope="module")
def fw_emu_pressure():
    return pil_check.pressure_run(None, PRESSURE_S)


@pytest.mark.parametrize("target", pil.PIL_TARGETS)
def test_pressure_program_traces_equal_fw_emu(target, fw_emu_pressure, monkeypatch):
    img = image(target)
    if "harness" in _images:
        monkeypatch.setenv("SOFTLOOP_SIMAVR_PIL", str(_images["harness"]))
    r = pil_check.pressure_run(target, PRESSURE_S, image=img)
    m = r.metrics
    assert m["final_state"] == "PRESSURE" and m["faults"] == [], m
    assert m["frames_dropped"] == 0 and m["lockstep_retransmits"] == 0
    ref = fw_emu_pressure.log
    c = pil_check.compare(ref, r.log)
    assert c["rows"] == len(ref["t"]) == round(PRESSURE_S * 1000)
    # the program moved the chambers (a step, then the sine): equal traces are not two idle ones
    assert max(ref["p_0"]) - min(ref["p_0"]) > 10e3
    assert max(abs(d) for d in ref["duty_0"]) > 10
    # identical by construction (the module's text): same float32 operations, no contraction
    assert c["identical"], c
    assert c["setpoint_pa"] == c["pressure_pa"] == c["duty_pct"] == 0.0
    assert pil_check.pressure_error_kpa(r.log) == pil_check.pressure_error_kpa(ref)


@pytest.fixture(scope="module")
def paper_deepc(tmp_path_factory):
    """DeePC at the paper's size (T_ini 30, N 45, r 200, 8 Hz, one input, two outputs: the demo's
    dims) trained on host.codegen.solver_bench's synthetic planar-arm babble (the demo's own data
    takes minutes to collect), its header, and fw_emu's model image."""
    from host.codegen import solver_bench
    from host.codegen.header import write_header
    from host.target import flash as flash_mod

    art, _, _ = solver_bench.train(solver_bench.babbling_dataset())
    d = tmp_path_factory.mktemp("pil_deepc")
    h = d / "paper_deepc.h"
    write_header(art, h, source="test_pil", name="paper_deepc")
    dims = flash_mod.read_header(h).dims
    assert (dims["t_ini"], dims["horizon"], dims["nu"], dims["ny"]) == (30, 45, 1, 2)
    return art, h, flash_mod.flash("emu", h)["image"], d


def test_paper_size_deepc_in_qemu_tracks_as_fw_emu(paper_deepc):
    img = image("qemu-stm32f405", header=paper_deepc[1])
    art, h, emu, d = paper_deepc
    m_ref, log_ref = pil_check.deepc_run(None, h, art["meta"], d / "fw_emu", DEEPC_AFTER_S, image=emu)
    m, log = pil_check.deepc_run("qemu-stm32f405", h, art["meta"], d / "qemu", DEEPC_AFTER_S, image=img)
    for mm in (m_ref, m):
        counts = mm["solver_status_counts"]
        assert mm["final_state"] == "PREDICTIVE" and mm["faults"] == [], mm
        assert counts.get("WARMUP") == 30  # T_ini steps
        assert counts.get("SOLVED", 0) == mm["predictive_steps"] - 30 >= 8, counts  # every step solved
    assert m["predictive_steps"] == m_ref["predictive_steps"]
    assert m["mean_tracking_error_mm"] == pytest.approx(m_ref["mean_tracking_error_mm"], rel=0.05)
    c = pil_check.compare(log_ref, log)
    u_range = float(art["arrays"]["u_max"][0] - art["arrays"]["u_min"][0])
    assert c["setpoint_pa"] <= 1e-3 * u_range, c
    # the DeePC moved its input (not a saturated, constant set-point both would share)
    sp = [v for t, v in zip(log_ref["t"], log_ref["sp_0"]) if t > m_ref["tracking_from_s"] - 1.0]
    assert max(sp) - min(sp) > 0.05 * u_range


def test_the_avr_image_refuses_a_deepc_model(paper_deepc):
    with pytest.raises(EmulatorError, match="DeePC models do not fit the ATmega2560"):
        pil.default_image("simavr-atmega2560", header=paper_deepc[1])
    with pytest.raises(EmulatorError, match="DeePC models do not fit the ATmega2560"):
        pil.build_image("simavr-atmega2560", build_dir=BUILD / "unused", header=paper_deepc[1])


def test_a_missing_image_is_one_clear_error(tmp_path):
    from host.loop.session import Session

    missing = tmp_path / "softloop_stm32f405_hil.elf"
    if shutil.which("qemu-system-arm") is None:
        with pytest.raises(EmulatorError, match=r"qemu-system-arm not installed \(Debian: qemu-system-arm\)"):
            pil.PilEmulator("qemu-stm32f405", image=missing)
        return
    with pytest.raises(EmulatorError, match=r"^image not built: .*softloop_stm32f405_hil\.elf \(make targets\)$"):
        pil.PilEmulator("qemu-stm32f405", image=missing)
    with pytest.raises(EmulatorError, match="image not built"):
        Session("planar_arm", "serial-socket", target="qemu-stm32f405", fw_binary=str(missing))
    with pytest.raises(EmulatorError, match="unknown target 'qemu-avr'"):
        pil.PilEmulator("qemu-avr")
    with pytest.raises(EmulatorError, match="only in lockstep"):
        pil.PilEmulator("qemu-stm32f405", image=missing, lockstep=False)
    with pytest.raises(SoftLoopError, match="takes no device link"):
        Session("planar_arm", "serial:/dev/ttyACM9", target="qemu-stm32f405", fw_binary=str(missing))


def test_softloop_run_target_runs_the_board_image(monkeypatch, tmp_path, capsys):
    """``softloop run --target qemu-stm32f405``: the CLI's pass-through (RunConfig.target ->
    Session -> PilEmulator), on the test build's image instead of make targets' default one."""
    import json

    from host.cli import main

    img = image("qemu-stm32f405")
    monkeypatch.setattr(pil, "default_image", lambda target, header=None: img)
    capsys.readouterr()
    rc = main(["run", "--target", "qemu-stm32f405", "--duration", "0.8", "--out", str(tmp_path / "run"),
               "--json", "--no-progress"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)
    assert m["final_state"] == "PRESSURE" and m["faults"] == [] and m["frames_dropped"] == 0
    assert m["settle_step"] is not None  # the program's 30 kPa step at 0.5 s ran
