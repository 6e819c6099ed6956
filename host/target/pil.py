"""Processor in the loop: the board images that get flashed, run in an emulator in lockstep with
the HIL simulator (``softloop run --target qemu-stm32f405 | simavr-atmega2560``).

The images are the board builds with ``-DSL_BOARD_HIL`` (firmware/cmake/targets.cmake:
``softloop_<board>_hil.elf`` beside ``softloop_<board>.elf``; ``make targets`` builds them in
``build/<board>/``, a model build in ``build/<board>-<hash>/``): ``fw_init(SL_CLOCK_LOCKSTEP)``,
so each HIL_SENSOR frame with LAST=1 runs one tick on the simulator's counts and the image
answers with HIL_ACTUATOR, the valve on-times of fw_emu's PWM model (hal/hil/hil_pwm.c). The
same host code drives them as fw_emu (:class:`host.loop.session.Session`).

``qemu-stm32f405``
    ``qemu-system-arm -M netduinoplus2`` (an STM32F405): USART2, the image's framed serial link,
    on a Unix socket (QEMU maps the ``-serial`` options to USART1, USART2, ... in order, so
    USART1 gets ``null``). What QEMU 7.2 lacks (RCC/PLL, TIM1/TIM8, RNG, bxCAN, the USART's TXE
    interrupt) the HAL already survives (bounded waits: HSI 16 MHz, no CAN) or the HIL image works
    around (TX polled from the main loop; firmware/src/hal/stm32f4/hal_stm32f4.c).
``simavr-atmega2560``
    ``simavr_pil`` (firmware/pil/simavr_pil.c: libsimavr and its ``uart_pty`` part) with USART0 on
    a pty; it prints the pty's own path (not simavr's shared /tmp/simavr-uart0 link).

:class:`PilEmulator` has :class:`host.target.emulator.Emulator`'s surface (``path``,
``transport``, ``argv``, ``alive()``, ``stop()``), so a session starts either.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from host.errors import EmulatorError
from host.target.emulator import read_first_line
from host.protocol.dbc import REPO_ROOT

__all__ = ["PIL_TARGETS", "TARGET_CHOICES", "BOARD_OF", "PilEmulator", "default_image", "find_harness",
           "build_image", "build_harness", "missing_tools"]

#: the emulated boards, by ``--target`` name
PIL_TARGETS = ("qemu-stm32f405", "simavr-atmega2560")
#: ``softloop run --target`` (fw_emu: the firmware built for the host, the default)
TARGET_CHOICES = ("fw_emu", *PIL_TARGETS)
BOARD_OF = {"qemu-stm32f405": "stm32f405", "simavr-atmega2560": "atmega2560"}
#: where ``make targets`` builds the simavr harness
DEFAULT_HARNESS = REPO_ROOT / "build" / "simavr_pil" / "simavr_pil"
_TOOLCHAINS = {"atmega2560": ("toolchain-avr.cmake", "avr-gcc", "gcc-avr avr-libc"),
               "stm32f405": ("toolchain-stm32f405.cmake", "arm-none-eabi-gcc",
                             "gcc-arm-none-eabi libnewlib-arm-none-eabi")}


def _check_target(target: str) -> str:
    if target not in PIL_TARGETS:
        raise EmulatorError(f"unknown target {target!r}: one of {', '.join(TARGET_CHOICES)}")
    return BOARD_OF[target]


def default_image(target: str, header=None) -> Path:
    """The HIL image of ``target``: ``build/<board>/softloop_<board>_hil.elf`` (``make targets``),
    or with a model header (a path) the model build's ``build/<board>-<hash>/`` (:func:`build_image`;
    a model header for the ATmega2560 is refused: its image refuses predictive models, for the
    measured reason of firmware/src/models/avr_refusal.h)."""
    board = _check_target(target)
    if header is None:
        return REPO_ROOT / "build" / board / f"softloop_{board}_hil.elf"
    from host.target.flash import avr_refusal_message, default_build_dir, read_header

    hdr = read_header(header)
    if board == "atmega2560":
        raise EmulatorError(f"{avr_refusal_message(hdr)}: no {target} image for it")
    return default_build_dir(board, hdr) / f"softloop_{board}_hil.elf"


def find_harness() -> Path:
    """simavr_pil: $SOFTLOOP_SIMAVR_PIL, else build/simavr_pil/simavr_pil (``make targets``)."""
    env = os.environ.get("SOFTLOOP_SIMAVR_PIL")
    return Path(env) if env else DEFAULT_HARNESS


def missing_tools(target: str) -> list[str]:
    """What a run (and a build) of ``target`` needs that is not installed, each with its Debian
    package: empty when everything is there."""
    board = _check_target(target)
    out = []
    if shutil.which("cmake") is None:
        out.append("cmake (Debian: cmake)")
    _, cc, pkg = _TOOLCHAINS[board]
    if shutil.which(cc) is None:
        out.append(f"{cc} (Debian: {pkg})")
    if board == "stm32f405":
        if shutil.which("qemu-system-arm") is None:
            out.append("qemu-system-arm (Debian: qemu-system-arm)")
    else:
        if shutil.which("cc") is None and shutil.which("gcc") is None:
            out.append("a host C compiler (Debian: gcc)")
        inc = Path("/usr/include/simavr/parts/uart_pty.h")
        if not inc.is_file() and not (Path(sys.prefix) / "include" / "simavr" / "parts" / "uart_pty.h").is_file():
            out.append("libsimavr with its uart_pty part (Debian: libsimavr-dev libsimavrparts1)")
    return out


def _cmake(args: list, what: str) -> None:
    try:
        p = subprocess.run(["cmake", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           cwd=REPO_ROOT)
    except FileNotFoundError:
        raise EmulatorError(f"{what}: cmake not installed (Debian: cmake)") from None
    if p.returncode != 0:
        lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
        errs = [ln.strip() for ln in lines if "error" in ln.lower()] or lines
        raise EmulatorError(f"{what} failed: " + " | ".join(errs[-6:]))


def build_image(target: str, build_dir=None, header=None) -> Path:
    """Configure and build ``target``'s HIL image (incremental); returns its ELF.

    build_dir: default ``build/<board>`` (as ``make targets``), with ``header`` the model build
    ``build/<board>-<hash>`` (as ``softloop flash``; the image then carries that model). A model
    header for the ATmega2560 is refused (every predictive model), as ``softloop flash`` refuses it."""
    board = _check_target(target)
    missing = [m for m in missing_tools(target) if not m.startswith(("qemu", "libsimavr", "a host"))]
    if missing:
        raise EmulatorError(f"cannot build the {board} image: {', '.join(missing)} not installed")
    cfg = [f"-DCMAKE_TOOLCHAIN_FILE={REPO_ROOT / 'firmware' / 'cmake' / _TOOLCHAINS[board][0]}",
           f"-DSL_TARGET={board}", f"-DSL_PYTHON={sys.executable}"]
    if header is not None:
        from host.target.flash import avr_refusal_message, default_build_dir, read_header

        hdr = read_header(header)
        if board == "atmega2560":
            raise EmulatorError(f"{avr_refusal_message(hdr)}: no {target} image for it")
        bdir = Path(build_dir) if build_dir else default_build_dir(board, hdr)
        cfg.append(f"-DSL_MODEL_HEADER={hdr.path.resolve()}")
    else:
        bdir = Path(build_dir) if build_dir else REPO_ROOT / "build" / board
    from host.target.flash import build_lock

    name = f"softloop_{board}_hil"
    with build_lock(bdir):
        gen = ["-G", "Ninja"] if shutil.which("ninja") and not (bdir / "CMakeCache.txt").exists() else []
        _cmake(["-S", str(REPO_ROOT / "firmware"), "-B", str(bdir), *gen, *cfg], f"configuring {bdir}")
        _cmake(["--build", str(bdir), "--target", name], f"building {name} in {bdir}")
    return bdir / f"{name}.elf"


def build_harness(build_dir=None) -> Path:
    """Configure and build simavr_pil (firmware/pil/) with the host compiler; returns it."""
    bdir = Path(build_dir) if build_dir else DEFAULT_HARNESS.parent
    from host.target.flash import build_lock

    with build_lock(bdir):
        gen = ["-G", "Ninja"] if shutil.which("ninja") and not (bdir / "CMakeCache.txt").exists() else []
        _cmake(["-S", str(REPO_ROOT / "firmware" / "pil"), "-B", str(bdir), *gen], f"configuring {bdir}")
        _cmake(["--build", str(bdir)], f"building simavr_pil in {bdir}")
    return bdir / "simavr_pil"


class PilEmulator:
    """A board's HIL image running in its emulator (see the module's text).

    Parameters
    ----------
    target : ``"qemu-stm32f405"`` or ``"simavr-atmega2560"``
    image : the HIL ELF (default :func:`default_image`: ``make targets``' build)
    lockstep : must be True: the HIL image's clock is the simulator's
    start_timeout : seconds to wait for the serial endpoint
    harness : simavr_pil (default :func:`find_harness`)

    Attributes: ``target``, ``image``, ``path`` (the serial endpoint: QEMU's Unix socket or
    simavr's pty), ``transport`` (``"serial-socket"`` or ``"serial"``), ``argv``, ``proc``.
    """

    def __init__(self, target: str, image=None, lockstep: bool = True, start_timeout: float = 20.0,
                 harness=None):
        board = _check_target(target)
        if not lockstep:
            raise EmulatorError(f"{target} runs the HIL image, which ticks only in lockstep with the simulator "
                                "(a wall clock needs a board or fw_emu)")
        self.target = target
        self.proc = None
        self._tmp = None
        img = Path(image) if image is not None else default_image(target)
        if board == "stm32f405":
            exe = shutil.which("qemu-system-arm")
            if exe is None:
                raise EmulatorError("qemu-system-arm not installed (Debian: qemu-system-arm)")
        else:
            exe = Path(harness) if harness is not None else find_harness()
            if not (exe.is_file() and os.access(exe, os.X_OK)):
                raise EmulatorError(f"simavr_pil not built at {exe}: make targets (it needs Debian's "
                                    "libsimavr-dev libsimavrparts1), or point SOFTLOOP_SIMAVR_PIL at one")
        if not img.is_file():
            raise EmulatorError(f"image not built: {img} (make targets)")
        self.image = img
        # the socket and the emulator's stderr (a file: a pipe nobody reads would fill and stall it)
        self._tmp = tempfile.mkdtemp(prefix="softloop-pil-")
        if board == "stm32f405":
            sock = os.path.join(self._tmp, "usart2.sock")
            self.transport = "serial-socket"
            self.argv = [exe, "-M", "netduinoplus2", "-display", "none", "-monitor", "none", "-nodefaults",
                         "-serial", "null", "-serial", f"unix:{sock},server=on,wait=off", "-kernel", str(img)]
            self._start()
            self.path = self._wait_socket(sock, start_timeout)
        else:
            self.transport = "serial"
            self.argv = [str(exe), str(img)]
            self._start()
            self.path = self._first_line(start_timeout)

    def _start(self) -> None:
        try:
            with open(os.path.join(self._tmp, "stderr.log"), "wb") as err:
                self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=err,
                                             stdin=subprocess.DEVNULL)
        except OSError as e:
            self._cleanup()
            raise EmulatorError(f"cannot start {self.argv[0]}: {e}") from None

    def _died(self) -> EmulatorError:
        self.proc.wait()
        try:
            err = Path(self._tmp, "stderr.log").read_text(errors="replace").strip()
        except OSError:
            err = ""
        rc = self.proc.returncode
        self.stop()
        last = err.splitlines()[-1] if err else "no output"
        return EmulatorError(f"{Path(self.argv[0]).name} exited ({rc}) before its serial link was up: {last}")

    def _wait_socket(self, sock: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while not os.path.exists(sock):
            if self.proc.poll() is not None:
                raise self._died()
            if time.monotonic() > deadline:
                self.stop()
                raise EmulatorError(f"{self.target}: no serial socket within {timeout:.0f} s: {' '.join(self.argv)}")
            time.sleep(0.01)
        return sock

    def _first_line(self, timeout: float) -> str:
        try:
            line = read_first_line(self.proc.stdout, timeout)
        except TimeoutError:
            self.stop()
            raise EmulatorError(f"{self.target}: no pty within {timeout:.0f} s: {' '.join(self.argv)}") from None
        if line is None:
            raise self._died()
        return line

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> int | None:
        """Terminate the emulator; its exit code."""
        p = self.proc
        if p is not None:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            if p.stdout:
                p.stdout.close()
        self._cleanup()
        return p.returncode if p is not None else None

    def _cleanup(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
