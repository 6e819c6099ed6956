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
    _built[target] = bdir
    return bdir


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
    assert out["cycles_per_tick"] > 0
