"""Board images: both cross builds configure and link, fit their parts, and run the control tick.

Builds firmware/ for the ATmega2560 and the STM32F405 (cmake/targets.cmake) into
build/test-targets/<target> (incremental), reads the size report, and runs each bench image
(-DSL_BENCH_TICKS=1000: pressure mode, synthetic sensor readings, one JSON line):
the STM32 image in qemu-system-arm (netduinoplus2, semihosting, -icount shift=0 so the run is
deterministic), the AVR image in simavr (it exits when the image sleeps with interrupts off).
A test is skipped, saying why, only where a cross compiler or emulator is not installed.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from host.target.flash import build_lock

ROOT = Path(__file__).resolve().parents[1]
BENCH_TICKS = 1000

TARGETS = {
    "atmega2560": {"toolchain": "toolchain-avr.cmake", "compiler": "avr-gcc",
                   "ram_max": 8 * 1024, "flash_max": 256 * 1024},
    "stm32f405": {"toolchain": "toolchain-stm32f405.cmake", "compiler": "arm-none-eabi-gcc",
                  "ram_max": 192 * 1024, "flash_max": 1024 * 1024},
}

# Sensor transfer of the default parameters (params.c): 10 % .. 90 % of supply over 0..100 psi.
P_MAX_PA, V_MIN, V_MAX = 689476.0, 0.1, 0.9


def expected_pressure(counts: int, bits: int) -> float:
    return (counts / ((1 << bits) - 1) - V_MIN) / (V_MAX - V_MIN) * P_MAX_PA


_built: dict[str, Path] = {}


def build(target: str) -> Path:
    """Configures and builds one target once per session; returns the build dir."""
    if target in _built:
        return _built[target]
    spec = TARGETS[target]
    if shutil.which(spec["compiler"]) is None:
        pytest.skip(f"{spec['compiler']} is not installed (Debian: gcc-avr avr-libc / "
                    f"gcc-arm-none-eabi libnewlib-arm-none-eabi): cannot build {target}")
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed")
    bdir = ROOT / "build" / "test-targets" / target
    with build_lock(bdir):  # tests/test_pil.py builds its HIL images in the same folders
        _build_in(bdir, target, spec)
    _built[target] = bdir
    return bdir


def _build_in(bdir: Path, target: str, spec: dict) -> None:
    gen = ["-G", "Ninja"] if shutil.which("ninja") else []
    cfg = subprocess.run(
        ["cmake", "-S", str(ROOT / "firmware"), "-B", str(bdir), *gen,
         f"-DCMAKE_TOOLCHAIN_FILE={ROOT / 'firmware' / 'cmake' / spec['toolchain']}",
         f"-DSL_TARGET={target}", f"-DSL_PYTHON={sys.executable}",
         f"-DSL_BENCH_TICKS={BENCH_TICKS}"],
        capture_output=True, text=True)
    assert cfg.returncode == 0, f"configure {target} failed:\n{cfg.stdout}\n{cfg.stderr}"
    b = subprocess.run(["cmake", "--build", str(bdir)], capture_output=True, text=True)
    assert b.returncode == 0, f"build {target} failed:\n{b.stdout}\n{b.stderr}"


def size_report(bdir: Path, target: str) -> dict[str, int]:
    """text/data/bss of the firmware image from the build's `size` target (Berkeley format)."""
    r = subprocess.run(["cmake", "--build", str(bdir), "--target", "size"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+\S*softloop_%s\.elf\s*$" % target,
                  r.stdout, re.M)
    assert m, f"no size line for {target} in:\n{r.stdout}"
    text, data, bss = (int(g) for g in m.groups())
    return {"text": text, "data": data, "bss": bss}


def bench_json(output: str) -> dict:
    m = re.search(r"\{.*\}", output)
    assert m, f"the bench image printed no JSON line:\n{output}"
    return json.loads(m.group(0))


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_image_fits(target):
    bdir = build(target)
    for suffix in (".elf", ".hex"):
        assert (bdir / f"softloop_{target}{suffix}").is_file()
    if target == "stm32f405":
        assert (bdir / "softloop_stm32f405.bin").is_file()
    s = size_report(bdir, target)
    ram, flash = s["data"] + s["bss"], s["text"] + s["data"]
    spec = TARGETS[target]
    assert ram < spec["ram_max"], f"{target}: RAM {ram} B (data {s['data']} + bss {s['bss']})"
    assert flash < spec["flash_max"], f"{target}: flash {flash} B"
    assert flash > 4096, f"{target}: a {flash}-byte image cannot hold the firmware"


@pytest.mark.parametrize("image", ["hil", "motor"])
def test_the_other_stm32_images_fit(image):
    """The processor-in-the-loop image and the motor pin map's (four encoders) fit as the
    firmware does: the same sources with one define."""
    bdir = build("stm32f405")
    r = subprocess.run(["arm-none-eabi-size", str(bdir / f"softloop_stm32f405_{image}.elf")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    text, data, bss = (int(v) for v in r.stdout.splitlines()[1].split()[:3])
    spec = TARGETS["stm32f405"]
    assert data + bss < spec["ram_max"] and 4096 < text + data < spec["flash_max"], r.stdout


def test_stm32_bench_in_qemu():
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        pytest.skip("qemu-system-arm is not installed (Debian: qemu-system-arm)")
    bdir = build("stm32f405")
    r = subprocess.run(
        [qemu, "-M", "netduinoplus2", "-display", "none", "-monitor", "none", "-serial", "null",
         "-icount", "shift=0", "-semihosting-config", "enable=on,target=native",
         "-kernel", str(bdir / "softloop_stm32f405_bench.elf")],
        capture_output=True, text=True, timeout=60)
    out = bench_json(r.stdout + r.stderr)
    assert r.returncode == 0, f"SYS_EXIT reported a failure: {out}"
    assert out["target"] == "stm32f405"
    assert out["ticks"] == BENCH_TICKS
    assert out["state"] == "PRESSURE" and out["fault_bits"] == 0
    assert out["adc_bits"] == 12
    last = BENCH_TICKS - 1
    assert out["pressure_pa_0"] == pytest.approx(expected_pressure(410 + last % 200, 12), abs=1.0)
    # deterministic under -icount: a sanity band, not a timing assertion
    assert 100 < out["icount_insn_per_tick"] < 1_000_000


def test_avr_bench_in_simavr():
    simavr = shutil.which("simavr")
    if simavr is None:
        pytest.skip("simavr is not installed (Debian: simavr)")
    bdir = build("atmega2560")
    r = subprocess.run([simavr, "-m", "atmega2560", "-f", "16000000",
                        str(bdir / "softloop_atmega2560_bench.elf")],
                       capture_output=True, text=True, timeout=60)
    out = bench_json(r.stdout + r.stderr)  # simavr echoes USART0 lines on stderr
    assert r.returncode == 0, r.stdout + r.stderr
    assert out["target"] == "atmega2560"
    assert out["ticks"] == BENCH_TICKS
    assert out["state"] == "PRESSURE" and out["fault_bits"] == 0
    # the 10-bit ADC: SENSOR_ADC_BITS and the sensor band follow it (5 % .. 95 % of 1023)
    assert out["adc_bits"] == 10 and out["adc_max_counts"] == 972
    last = BENCH_TICKS - 1
    assert out["pressure_pa_0"] == pytest.approx(expected_pressure(103 + last % 50, 10), abs=1.0)
    # simavr counts cycles exactly (deterministic for the same image and inputs): a pressure tick
    # over 16,000 cycles overruns the 1 ms tick of a 16 MHz board, which is a failure of the
    # image, not a speed preference; under 1,000 cycles the bench measured no tick at all (two
    # chambers' soft-float PID alone take more)
    assert 1_000 <= out["cycles_per_tick"] <= 16_000
    # the Timer0 interrupt runs the tick while the main loop is busy: no tick skipped or late
    assert out["busy_ticks_run"] == out["busy_timer_interrupts"] and out["busy_overruns"] == 0, out
    # the AVR's refusal of predictive models (firmware/src/models/avr_refusal.h) rests on this
    # tick: what it leaves free per 50 ms period must still be less than the worst ROM-MPC step
    # measured (if the tick gets cheap enough for the step to fit, this fails: lift the refusal)
    n = _avr_refusal_numbers()
    free = (n["SL_AVR_TICK_BUDGET_CYCLES"] - out["cycles_per_tick"]) * n["SL_AVR_PERIOD_MS"]
    print(f"\n[avr bench] {out['cycles_per_tick']} cycles per tick (the refusal states "
          f"{n['SL_AVR_TICK_CYCLES']}): {free} free per 50 ms period, the worst ROM-MPC step "
          f"{n['SL_AVR_ROM_STEP_CYCLES_MAX']}")
    assert free < n["SL_AVR_ROM_STEP_CYCLES_MAX"]


# ------------------------------------------------------------------ images with a ROM-MPC model
# The planar arm's ROM-MPC (host/codegen/rom_artifact.py on host.codegen.default's synthetic
# dataset: ERA r 6, 1 input, 2 outputs, N 10, rate limit), written into build/test-targets/ (only
# when its text changes, so the builds stay incremental) and built as its own image dir
# (build/test-targets/<target>-rom; a model image never reuses a default build dir).

def rom_header() -> Path:
    from host.codegen import default as default_model
    from host.codegen.header import render_header
    from host.codegen.rom_artifact import train_rom

    art, _ = train_rom(default_model.synthetic_dataset(), method="era", r=6, horizon=10, Wy=1e5, Wu=1e-9,
                       Wdu=1e-9, u_max=5e4, du_max=2e4)
    text, _ = render_header(art, "planar_arm_rom.npz", name="planar_arm_rom")
    out = ROOT / "build" / "test-targets" / "rom_planar_arm.h"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.is_file() or out.read_text() != text:
        tmp = out.with_suffix(".h.tmp")
        tmp.write_text(text)
        tmp.replace(out)
    return out


def build_rom(target: str) -> Path:
    """The ROM-MPC build of ``target``: the STM32F405's image with the model; on the ATmega2560, which
    refuses predictive images (see test_avr_refuses_a_rom_mpc_image_with_the_measured_reason), the
    measurement build alone (-DSL_AVR_ROM_BENCH_ONLY=ON: softloop_atmega2560_rom_bench.elf)."""
    key = target + "-rom"
    if key in _built:
        return _built[key]
    spec = TARGETS[target]
    if shutil.which(spec["compiler"]) is None or shutil.which("cmake") is None:
        pytest.skip(f"{spec['compiler']} or cmake is not installed: cannot build {target}")
    header = rom_header()
    bdir = ROOT / "build" / "test-targets" / key
    gen = ["-G", "Ninja"] if shutil.which("ninja") else []
    only = ["-DSL_AVR_ROM_BENCH_ONLY=ON"] if target == "atmega2560" else []
    cfg = subprocess.run(
        ["cmake", "-S", str(ROOT / "firmware"), "-B", str(bdir), *gen,
         f"-DCMAKE_TOOLCHAIN_FILE={ROOT / 'firmware' / 'cmake' / spec['toolchain']}",
         f"-DSL_TARGET={target}", f"-DSL_PYTHON={sys.executable}", f"-DSL_MODEL_HEADER={header}",
         "-DSL_ROM_BENCH_STEPS=3", *only],
        capture_output=True, text=True)
    assert cfg.returncode == 0, f"configure {target} with a ROM-MPC header failed:\n{cfg.stdout}\n{cfg.stderr}"
    b = subprocess.run(["cmake", "--build", str(bdir)], capture_output=True, text=True)
    assert b.returncode == 0, f"build {target} with a ROM-MPC header failed:\n{b.stdout}\n{b.stderr}"
    _built[key] = bdir
    return bdir


def _avr_refusal_numbers() -> dict:
    text = (ROOT / "firmware" / "src" / "models" / "avr_refusal.h").read_text()
    return {k: int(v) for k, v in re.findall(r"^#define (SL_AVR_\w+) (\d+)u", text, re.M)}


def test_avr_refuses_a_rom_mpc_image_with_the_measured_reason(tmp_path):
    """The ATmega2560 image with the planar arm's ROM-MPC header (NX 6, N 10) is refused at configure
    time, with the measured reason (the tick's cycles, the free cycles per period, the step's cycles:
    firmware/src/models/avr_refusal.h). It used to build (6.3 KB of the 8 KB RAM), but its step took
    1.5-1.8 s against its 50 ms period inside the 1 ms tick (issue 20)."""
    spec = TARGETS["atmega2560"]
    if shutil.which(spec["compiler"]) is None or shutil.which("cmake") is None:
        pytest.skip(f"{spec['compiler']} or cmake is not installed: cannot configure atmega2560")
    gen = ["-G", "Ninja"] if shutil.which("ninja") else []
    cfg = subprocess.run(
        ["cmake", "-S", str(ROOT / "firmware"), "-B", str(tmp_path / "b"), *gen,
         f"-DCMAKE_TOOLCHAIN_FILE={ROOT / 'firmware' / 'cmake' / spec['toolchain']}",
         "-DSL_TARGET=atmega2560", f"-DSL_PYTHON={sys.executable}", f"-DSL_MODEL_HEADER={rom_header()}"],
        capture_output=True, text=True)
    out = " ".join((cfg.stdout + cfg.stderr).split())
    n = _avr_refusal_numbers()
    assert cfg.returncode != 0
    assert "the ATmega2560 image refuses predictive models" in out, out
    assert (f"its 1 kHz pressure tick takes {n['SL_AVR_TICK_CYCLES']} of the 16000 cycles per ms" in out
            and f"= {n['SL_AVR_FREE_CYCLES']} cycles per 50 ms period" in out
            and f"takes {n['SL_AVR_ROM_STEP_CYCLES_MEAN']} cycles per step on average" in out), out


@pytest.mark.parametrize("target", ["stm32f405"])
def test_rom_mpc_image_fits(target):
    """The board image with the planar arm's ROM-MPC header (NX 6, N 10) fits the STM32F405 (the
    ATmega2560 refuses it: test_avr_refuses_a_rom_mpc_image_with_the_measured_reason)."""
    bdir = build_rom(target)
    s = size_report(bdir, target)
    ram, flash = s["data"] + s["bss"], s["text"] + s["data"]
    spec = TARGETS[target]
    print(f"\n[rom-mpc image] {target}: RAM {ram} B (data {s['data']} + bss {s['bss']}), flash {flash} B")
    assert ram < spec["ram_max"], f"{target} with ROM-MPC: RAM {ram} B (data {s['data']} + bss {s['bss']})"
    assert flash < spec["flash_max"], f"{target} with ROM-MPC: flash {flash} B"
    assert (bdir / "model_check.stamp").is_file()        # the build ran the header check


def test_avr_rom_mpc_bench_in_simavr():
    """Cycles per ROM-MPC step on the ATmega2560 (simavr, 16 MHz; 3 steps, about 10 s of simulation), from
    the measurement build (the image refuses the model): reported, and checked against the refusal's
    reason only (simavr's cycle counts are exact and deterministic): the worst step still exceeds the
    cycles the pressure tick leaves free per period, so that refusing stays the right decision (if it
    ever fits, this fails: lift the refusal in firmware/src/models/avr_refusal.h)."""
    simavr = shutil.which("simavr")
    if simavr is None:
        pytest.skip("simavr is not installed (Debian: simavr)")
    bdir = build_rom("atmega2560")
    r = subprocess.run([simavr, "-m", "atmega2560", "-f", "16000000", str(bdir / "softloop_atmega2560_rom_bench.elf")],
                       capture_output=True, text=True, timeout=120)
    out = bench_json(r.stdout + r.stderr)
    assert r.returncode == 0, r.stdout + r.stderr
    print(f"\n[rom-mpc avr bench] {out['rom_steps']} steps: {out['cycles_per_step']} cycles per step (max "
          f"{out['cycles_per_step_max']}, {out['cycles_per_step'] / 16e3:.1f} ms at 16 MHz), observe "
          f"{out['cycles_per_observe']} cycles, ADMM iterations max {out['iter_max']}, workspace {out['ws_bytes']} B")
    assert out["init_err"] == 0 and out["solved"] == out["rom_steps"]
    assert out["cycles_per_step"] > 0 and out["cycles_per_observe"] > 0
    assert out["ws_bytes"] < 4096
    free = _avr_refusal_numbers()["SL_AVR_FREE_CYCLES"]
    print(f"[rom-mpc avr bench] the worst step is {out['cycles_per_step_max'] / free:.2f}x the {free} cycles the "
          "pressure tick leaves free per 50 ms period")
    assert out["cycles_per_step_max"] > free


@pytest.mark.parametrize("variant", ["paper", "offset-free"])
def test_paper_size_deepc_image_fits_the_stm32f405(tmp_path, variant):
    """DeePC at the paper's size (T_ini 30, N 45, one input, two outputs, r 200) built into the
    STM32F405 image: flash and RAM against the part's 1 MB / 192 KB (avr-size-style report); the
    same for the offset-free DeePC (one more past sample, F_prev)."""
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("arm-none-eabi-gcc is not installed (Debian: gcc-arm-none-eabi)")
    from host.codegen import solver_bench
    from host.codegen.deepc_artifact import train_deepc
    from host.target.flash import flash
    from host.codegen.header import write_header

    ds = solver_bench.babbling_dataset()
    art, _, scale = solver_bench.train(ds)
    if variant == "offset-free":
        art, _ = train_deepc(ds, **solver_bench._settings(scale), incremental=True)
        assert art["meta"]["incremental"] == 1 and art["arrays"]["F_prev"].shape == (45, 1)
    m = art["meta"]
    assert (m["t_ini"], m["horizon"], m["nu"], m["ny"], m["settings"]["r"]) == (30, 45, 1, 2, 200)
    h = tmp_path / "paper_deepc.h"
    write_header(art, h, source="paper-size test", name="paper_deepc")
    s = flash("stm32f405", h, build_dir=tmp_path / "build")
    sizes = s["sizes"]
    print(f"paper-size DeePC ({variant}) on the STM32F405: flash {sizes['flash']} B, RAM {sizes['ram']} B")
    assert 0 < sizes["flash"] < 1024 * 1024
    assert 0 < sizes["ram"] < 192 * 1024
    assert s["ran"] is False or s["board"] is not None
