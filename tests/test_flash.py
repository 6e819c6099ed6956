"""softloop flash: model images for the emulator and the boards (host/target/flash.py).

- ``flash --target emu`` with the default DeePC header builds fw_emu in build/emu-<hash>/ (never
  build/host), and that fw_emu reports MODEL_INFO KIND=DEEPC, NU=1, NY=2, HASH=0x3E986345 over
  the framed serial link, also to a host that connects after boot (it repeats every 1000 ms);
  FirmwareLink.require_model passes for that model and raises, naming both, for another hash
  or other dims, and for an image without a model.
- A header whose macros or arrays disagree is refused before anything is built (naming the
  mismatch), the firmware build itself stops on it (CMake's check, and models/model_check.h at
  compile time), and a header without SL_MODEL_HASH does not parse.
- ``--target stm32f405`` builds the image, prints its size report and, with no ST-Link attached,
  the openocd command it would run; ``--target atmega2560`` refuses a DeePC and a ROM-MPC model,
  explaining why with the measured numbers (firmware/src/models/avr_refusal.h).
Build dirs are reused between runs (build/emu-3e986345, build/stm32f405-3e986345).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host import cli
from host.target import flash as flash_mod
from host.errors import LinkError

ROOT = Path(__file__).resolve().parents[1]
HEADER = ROOT / "firmware" / "src" / "models" / "default_deepc.h"
HASH = 0x3E986345

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("cc") is None,
                                reason="cmake and a host C compiler are needed to build fw_emu")


def run_flash(capsys, *args) -> tuple[int, str, str]:
    rc = cli.main(["flash", *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def emu_build():
    """flash --target emu with the default header (JSON summary)."""
    s = flash_mod.flash("emu", HEADER)
    return s


def corrupted(tmp_path: Path, old: str, new: str, name: str = "bad.h") -> Path:
    text = HEADER.read_text()
    assert old in text, old
    p = tmp_path / name
    p.write_text(text.replace(old, new, 1))
    return p


# ------------------------------------------------------------------------------ emu

def test_emu_cli_builds_its_own_dir_and_says_how_to_use_it(capsys, emu_build):
    before = (ROOT / "build" / "host" / "fw_emu").stat().st_mtime_ns if (ROOT / "build/host/fw_emu").exists() else None
    rc, out, _ = run_flash(capsys, "--target", "emu", "--header", str(HEADER))
    assert rc == 0
    image = ROOT / "build" / f"emu-{HASH:08x}" / "fw_emu"
    assert f"built {image}" in out and f"SOFTLOOP_FW_EMU={image}" in out
    assert "0x3E986345" in out
    if before is not None:  # the image without a model is untouched
        assert (ROOT / "build" / "host" / "fw_emu").stat().st_mtime_ns == before
    rc, out, _ = run_flash(capsys, "--target", "emu", "--header", str(HEADER), "--json")
    s = json.loads(out)
    assert rc == 0 and s["image"] == str(image) and s["hash"] == "0x3E986345" and s["ran"] is False
    assert s["dims"]["nu"] == 1 and s["dims"]["ny"] == 2 and s["kind"] == "deepc"


def test_emu_reports_model_info_and_require_model(emu_build):
    from host.protocol.bus import open_bus
    from host.protocol.codec import Codec
    from host.target.emulator import Emulator
    from host.target.firmware import FirmwareLink

    codec = Codec()
    # real-time clock, and the host opens the pty after boot: MODEL_INFO must repeat to be seen
    with Emulator("serial", lockstep=False, binary=emu_build["image"]) as emu:
        bus = open_bus("serial", emu.path)
        try:
            fw = FirmwareLink(bus, codec)
            got = fw.require_model(emu_build, timeout=3.0)
            assert got["kind"] == 1 and got["nu"] == 1 and got["ny"] == 2 and got["nx"] == 0
            assert got["hash"] == HASH
            # the KIND value as the DBC names it
            m = codec.db.get_message_by_name("MODEL_INFO")
            raw = m.encode({k.upper(): v for k, v in got.items()})
            assert str(m.decode(raw, decode_choices=True)["KIND"]) == "DEEPC"
            assert fw.require_model(HASH)["hash"] == HASH
            assert fw.require_model("0x3E986345", timeout=1.0)["hash"] == HASH
            with pytest.raises(LinkError, match=r"0x3E986345.*0x12345678"):
                fw.require_model(0x12345678, timeout=1.0)
            with pytest.raises(LinkError, match=r"hash 0x3E986345 \(NU 1, NY 2, NX 0\).*NU 2.*differ: nu"):
                fw.require_model({"hash": "0x3E986345", "nu": 2, "ny": 2, "nx": 0})
            # a fresh MODEL_INFO a second later (every 1000 ms)
            fw.tm.model = {}
            assert fw.require_model(HASH, timeout=2.5)["hash"] == HASH
        finally:
            bus.shutdown()


def test_require_model_fails_on_an_image_without_a_model():
    from host.protocol.bus import open_bus
    from host.target.emulator import Emulator
    from host.target.firmware import FirmwareLink

    plain = ROOT / "build" / "host" / "fw_emu"
    if not plain.is_file():
        pytest.skip("build/host/fw_emu not built (make firmware)")
    with Emulator("serial", lockstep=False, binary=plain) as emu:
        bus = open_bus("serial", emu.path)
        try:
            with pytest.raises(LinkError, match=r"no model.*KIND NONE.*0x3E986345"):
                FirmwareLink(bus).require_model(HASH, timeout=3.0)
        finally:
            bus.shutdown()


# ------------------------------------------------------------------------------ bad headers

def test_corrupted_sizes_are_refused_naming_the_mismatch(capsys, tmp_path):
    bad = corrupted(tmp_path, "#define SL_MODEL_HORIZON 10u", "#define SL_MODEL_HORIZON 11u")
    rc, out, err = run_flash(capsys, "--target", "emu", "--header", str(bad), "--build-dir", str(tmp_path / "b"))
    assert rc == 1 and out == ""
    assert "SL_QP_N = 10 but SL_MODEL_HORIZON * SL_MODEL_NU = 11 * 1 = 11" in err
    assert "sl_model_F_ref" in err and "220" in err
    assert not (tmp_path / "b").exists()  # refused before configuring

    # one value short in H: an initializer C zero-fills silently, counted here
    text = HEADER.read_text()
    h0 = re.search(r"sl_model_H\[[^\]]*\] = \{\n    /\* \[0\] \*/ (\S+), ", text)
    short = tmp_path / "short.h"
    short.write_text(text.replace(h0.group(0), h0.group(0).replace(h0.group(1) + ", ", ""), 1))
    with pytest.raises(flash_mod.FlashError, match=r"sl_model_H has 99 values, but SL_QP_N \* SL_QP_N = 100"):
        flash_mod.read_header(short)

    # a value changed after codegen: the hash names both
    edited = tmp_path / "edited.h"
    edited.write_text(text.replace(h0.group(0), h0.group(0).replace(h0.group(1), "1.5f"), 1))
    with pytest.raises(flash_mod.FlashError, match=r"SL_MODEL_HASH = 0x3E986345, but its dims and arrays hash to 0x"):
        flash_mod.read_header(edited)

    nohash = corrupted(tmp_path, "#define SL_MODEL_HASH", "#define SL_MODEL_HASH_X", "nohash.h")
    with pytest.raises(flash_mod.FlashError, match=r"does not parse \(no SL_MODEL_HASH\)"):
        flash_mod.read_header(nohash)


def test_firmware_build_stops_on_a_mismatched_header(tmp_path, emu_build):
    bad = corrupted(tmp_path, "#define SL_MODEL_HORIZON 10u", "#define SL_MODEL_HORIZON 11u")
    # 1. compile time (models/model_check.h, included by core/firmware.c)
    gen = Path(emu_build["build_dir"]) / "generated"
    cc = subprocess.run(["cc", "-std=c99", "-fsyntax-only", f"-I{ROOT / 'firmware' / 'src'}", f"-I{gen}",
                         f'-DSL_MODEL_HEADER="{bad}"', str(ROOT / "firmware" / "src" / "core" / "firmware.c")],
                        capture_output=True, text=True)
    assert cc.returncode != 0
    assert "SL_QP_N != SL_MODEL_HORIZON * SL_MODEL_NU" in cc.stderr
    assert "SL_MODEL_NZ_INI" not in cc.stderr  # only what is wrong
    # ... and the good header compiles the same way
    ok = subprocess.run(["cc", "-std=c99", "-fsyntax-only", f"-I{ROOT / 'firmware' / 'src'}", f"-I{gen}",
                         f'-DSL_MODEL_HEADER="{HEADER}"', str(ROOT / "firmware" / "src" / "core" / "firmware.c")],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    # 2. a plain cmake build with that header stops at the build's header check (hash, sizes)
    b = tmp_path / "build"
    cfg = subprocess.run(["cmake", "-S", str(ROOT / "firmware"), "-B", str(b), f"-DSL_PYTHON={sys.executable}",
                          f"-DSL_MODEL_HEADER={bad}", "-DSL_BUILD_TESTS=OFF"], capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stdout + cfg.stderr
    build = subprocess.run(["cmake", "--build", str(b), "--target", "fw_emu"], capture_output=True, text=True)
    assert build.returncode != 0
    assert "SL_QP_N = 10 but SL_MODEL_HORIZON * SL_MODEL_NU = 11 * 1 = 11" in build.stdout + build.stderr
    assert not (b / "fw_emu").exists()


def test_model_image_never_goes_into_the_default_build_dirs(capsys):
    rc, _, err = run_flash(capsys, "--target", "emu", "--header", str(HEADER), "--build-dir", str(ROOT / "build" / "host"))
    assert rc == 1 and "build/host, the image without a model" in err


# ------------------------------------------------------------------------------ boards

@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_stm32f405_builds_and_says_it_would_run_openocd(capsys, monkeypatch):
    monkeypatch.setattr(flash_mod, "find_stlink", lambda: None)  # whatever is plugged in here
    rc, out, _ = run_flash(capsys, "--target", "stm32f405", "--header", str(HEADER))
    assert rc == 0
    elf = ROOT / "build" / f"stm32f405-{HASH:08x}" / "softloop_stm32f405.elf"
    assert re.search(r"^\s*text\s+data\s+bss\s+dec\s+hex\s+filename", out, re.M)
    assert (f"no board attached; would run: openocd -f interface/stlink.cfg -f target/stm32f4x.cfg "
            f"-c 'program {elf} verify reset exit'") in out
    rc, out, _ = run_flash(capsys, "--target", "stm32f405", "--header", str(HEADER), "--json")
    s = json.loads(out)
    assert rc == 0 and s["ran"] is False and s["image"] == str(elf) and s["hash"] == "0x3E986345"
    assert s["command"].startswith("openocd ") and s["status"] == "no board attached"
    assert s["sizes"]["text"] > 0 and s["sizes"]["ram"] < 192 * 1024
    assert elf.is_file()


def test_program_commands():
    hexf = Path("/x/softloop_atmega2560.hex")
    assert flash_mod.program_command("atmega2560", hexf, "/dev/ttyUSB0") == [
        "avrdude", "-p", "m2560", "-c", "wiring", "-P", "/dev/ttyUSB0", "-b", "115200", "-D",
        "-U", "flash:w:/x/softloop_atmega2560.hex:i"]


@pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="avr-gcc not installed")
def test_atmega2560_refuses_a_deepc_model_explaining_why(capsys):
    rc, out, err = run_flash(capsys, "--target", "atmega2560", "--header", str(HEADER))
    assert rc == 1 and out == ""
    assert ("DeePC models do not fit the ATmega2560 (model arrays in PROGMEM, N x N Hessian in RAM), and the "
            "ATmega2560 image refuses predictive models: its 1 kHz pressure tick takes") in err
    assert flash_mod.AVR_REFUSAL in err and "the build stopped as it should" in err


def _refusal_numbers() -> dict:
    text = flash_mod.AVR_REFUSAL_HEADER.read_text()
    return {k: int(v) for k, v in re.findall(r"^#define (SL_AVR_\w+) (\d+)u", text, re.M)}


def test_the_avr_refusal_states_its_measured_numbers():
    """firmware/src/models/avr_refusal.h: the reason (SL_AVR_REFUSAL, read by flash and targets.cmake)
    is the #error's text, and it states the macros' numbers: the tick, the free cycles per period
    ((16000 - tick) x period), the measured ROM-MPC step (mean, max), which exceeds them."""
    text = flash_mod.AVR_REFUSAL_HEADER.read_text()
    (err,) = re.findall(r'^#error "(.*)"$', text, re.M)
    assert err == flash_mod.AVR_REFUSAL
    n = _refusal_numbers()
    assert n["SL_AVR_FREE_CYCLES"] == (n["SL_AVR_TICK_BUDGET_CYCLES"] - n["SL_AVR_TICK_CYCLES"]) * n["SL_AVR_PERIOD_MS"]
    assert n["SL_AVR_ROM_STEP_CYCLES_MEAN"] > n["SL_AVR_FREE_CYCLES"]
    for k in ("SL_AVR_TICK_CYCLES", "SL_AVR_TICK_BUDGET_CYCLES", "SL_AVR_FREE_CYCLES", "SL_AVR_ROM_STEP_CYCLES_MEAN",
              "SL_AVR_ROM_STEP_CYCLES_MAX"):
        assert re.search(rf"\b{n[k]}\b", err), k
    assert f"x {n['SL_AVR_PERIOD_MS']} = {n['SL_AVR_FREE_CYCLES']} cycles per {n['SL_AVR_PERIOD_MS']} ms" in err


@pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="avr-gcc not installed")
def test_atmega2560_refuses_a_rom_mpc_model_with_the_measured_reason(capsys, tmp_path):
    """The ATmega2560 image refuses a ROM-MPC model too (its pressure tick leaves too few cycles per
    period for any predictive step): the build's own refusal (targets.cmake), explained with the numbers."""
    from host.codegen.header import write_header
    from host.codegen.rom_artifact import rom_artifact
    from host.learn.lti import DiscreteLTI

    sys_ = DiscreteLTI(np.array([[0.9, 0.1], [0.0, 0.7]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]),
                       np.zeros((1, 1)), 0.05)
    art, _ = rom_artifact(sys_, horizon=4, Wy=1.0, Wu=0.1, u_max=1.0, observer_poles=[0.3, 0.4])
    h = tmp_path / "rom.h"
    write_header(art, h, "rom.npz")
    rc, out, err = run_flash(capsys, "--target", "atmega2560", "--header", str(h), "--build-dir",
                             str(tmp_path / "b"))
    assert rc == 1 and out == ""
    assert ("The ATmega2560 image refuses predictive models: its 1 kHz pressure tick takes "
            f"{_refusal_numbers()['SL_AVR_TICK_CYCLES']} of the 16000 cycles per ms") in err
    assert flash_mod.AVR_REFUSAL[1:] in err and "the build stopped as it should" in err
    assert "DeePC" not in err


def test_two_builds_of_one_build_dir_run_one_after_the_other(tmp_path):
    """flash() holds an exclusive flock beside the build dir while it configures and builds: two
    flashes of the same model (two shells, tests in parallel) never run cmake in one folder at once
    (flock excludes separate open file descriptions, so threads show it as processes would)."""
    import threading
    import time

    from host.target import flash as fl

    order = []

    def build(i):
        with fl.build_lock(tmp_path / "emu-0000abcd"):
            order.append(("in", i))
            time.sleep(0.2)
            order.append(("out", i))

    ts = [threading.Thread(target=build, args=(i,)) for i in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert [e for e, _ in order] == ["in", "out", "in", "out"]
    assert order[0][1] == order[1][1] and order[2][1] == order[3][1]
