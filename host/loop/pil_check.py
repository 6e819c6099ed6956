"""Processor in the loop, checked: the board images in QEMU / simavr against fw_emu on the same
programs (``make demo`` prints :func:`pil_demo_lines`; tests/test_pil.py runs short ones).

Every target runs the same portable C (core/, control/, predict/) on the same HIL_SENSOR counts in
lockstep, so in a deterministic run (the simulator's seed fixed) the traces differ only where
the compilers' float32 arithmetic does: GCC for x86-64 (SSE), arm-none-eabi-gcc for the M4F
(FPv4-SP) and avr-gcc (avr-libc's soft float), all IEEE single precision without contraction
(ISO C mode: -ffp-contract=off), the libm functions each platform's own. :func:`compare` gives the
largest differences of the logged set-points, pressures and duties.
"""

from __future__ import annotations

import math
from pathlib import Path

from host.errors import SoftLoopError

__all__ = ["compare", "pressure_run", "deepc_run", "pressure_error_kpa", "pil_demo_lines"]

#: the demo's pressure program on the planar arm (the default steps and sine), simulated seconds
DEMO_PRESSURE_S = 5.0
#: the DeePC run after the predictor's first solved step, simulated seconds
DEMO_DEEPC_AFTER_S = 5.0


def _nan(v) -> bool:
    return isinstance(v, float) and math.isnan(v)


def compare(ref: dict, log: dict) -> dict:
    """The largest absolute differences between two run logs (:class:`~host.loop.runner.RunResult`'s
    ``log``, or a log CSV read back) of the same program: ``setpoint_pa`` (``sp_*``), ``pressure_pa``
    (the simulated ``p_*``), ``fw_pressure_pa`` (the firmware's telemetry ``fw_p_*``), ``duty_pct``
    (``duty_*``), for a motor robot ``position_m`` / ``fw_position_m`` (``x_*``, ``fw_x_*``; its
    ``setpoint_pa`` is then in m), over the rows both have; ``rows``; ``identical``: every column equal."""
    n = min(len(ref["t"]), len(log["t"]))
    if n == 0:
        raise SoftLoopError("no rows to compare")
    out = {"rows": n}
    groups = {"setpoint_pa": "sp_", "pressure_pa": "p_", "fw_pressure_pa": "fw_p_", "duty_pct": "duty_",
              "position_m": "x_", "fw_position_m": "fw_x_"}  # the last two: a motor robot's (sp_ in m)
    for key, prefix in groups.items():
        cols = [c for c in ref if c.startswith(prefix) and c[len(prefix):].isdigit() and c in log]
        worst = 0.0
        for c in cols:
            for a, b in zip(ref[c][:n], log[c][:n]):
                if _nan(a) and _nan(b):
                    continue
                worst = max(worst, abs(float(a) - float(b)))
        out[key] = worst
    out["identical"] = all(
        all((_nan(a) and _nan(b)) or a == b for a, b in zip(ref[c][:n], log[c][:n]))
        for c in ref if c in log and c != "t")
    return out


def pressure_error_kpa(log: dict) -> float:
    """Mean |pressure - set-point| over the run and its chambers (kPa): the pressure program's
    tracking error."""
    n = sum(1 for c in log if c.startswith("sp_"))
    errs = [abs(p - s) for c in range(n) for p, s in zip(log[f"p_{c}"], log[f"sp_{c}"])]
    return sum(errs) / len(errs) / 1e3


def pressure_run(target: str | None, duration_s: float, robot: str = "planar_arm", seed: int = 0,
                 image=None, link: str = "serial-socket"):
    """The default program of ``robot`` (steps and sine; a chain robot's own) for ``duration_s``
    on ``target`` (None: fw_emu); the :class:`~host.loop.runner.RunResult`."""
    from host.loop.runner import RunConfig, run_hil

    return run_hil(RunConfig(robot=robot, link=link, duration_s=duration_s, seed=seed, fw_binary=image,
                             target=target))


def _read_log(path: Path) -> dict:
    """A log CSV read back with its columns' names as the run's log has them (``t``, ``sp_0``:
    :func:`host.loop.runner.read_log_csv` takes the units off the header's names)."""
    from host.loop.runner import read_log_csv

    return read_log_csv(path)


def deepc_run(target: str | None, header, model_meta: dict, out: Path, after_s: float, image=None,
              link: str = "serial-socket", period_s: float = 100.0) -> tuple[dict, dict]:
    """The firmware's DeePC on the planar arm (:func:`host.loop.predictive.run_tracking`, no
    baseline) until ``after_s`` past its first solved step, on ``target`` (None: fw_emu; image:
    default the header's model build of that target); (metrics, log of the predictive run)."""
    from host.loop.predictive import run_tracking
    from host.target.flash import read_header

    hdr = read_header(header)
    dims = hdr.dims
    dt = hdr.dt_s if hdr.dt_s is not None else float(model_meta["dt"])
    t_first = 1.0 + (dims.get("t_ini", 0) + dims.get("incremental", 0)) * dt  # pre-roll + warm-up, upper bound
    kw = {} if target in (None, "fw_emu") else {"target": target}
    m = run_tracking("planar_arm", link, header, model_meta, duration_s=t_first + after_s, period_s=period_s,
                     baseline=False, out=out, fw_binary=image, **kw)
    return m, _read_log(Path(m["files"]["log_predictive"]))


def _pct(a, b) -> str:
    if a is None or b is None or b == 0:
        return "n/a"
    return f"{100.0 * (a - b) / b:+.1f} %"


def _diffs(c: dict) -> str:
    return (f"largest set-point difference {c['setpoint_pa']:.3g} Pa, duty difference {c['duty_pct']:.3g} %"
            + (" (traces identical)" if c["identical"] else ""))


def pil_demo_lines(out_dir, targets=None, pressure_s: float = DEMO_PRESSURE_S,
                   deepc_after_s: float = DEMO_DEEPC_AFTER_S, ref_pressure=None, build_root=None) -> list[str]:
    """One line per processor-in-the-loop check for ``make demo``: the pressure program on the
    planar arm on each board image (QEMU, simavr) against fw_emu, and the demo's paper-size DeePC
    (``out_dir/deepc/deepc_paper.{npz,h}``, from the demo's own steps) on the STM32 image in QEMU
    against fw_emu's model image. A target whose emulator, compiler or image cannot be had gets a
    line saying why (the checks are skipped, not failed). Images are built as needed
    (:func:`host.target.pil.build_image`: in ``build/<board>`` as ``make targets``, the model
    image in ``build/<board>-<hash>`` as ``softloop flash``; ``build_root``: under that folder
    instead). ``ref_pressure``: fw_emu's pressure RunResult of the same program, if the caller
    has one."""
    import os

    out_dir = Path(out_dir)
    env_before = os.environ.get("SOFTLOOP_SIMAVR_PIL")
    try:
        return _demo_lines(out_dir, targets, pressure_s, deepc_after_s, ref_pressure, build_root)
    finally:  # the harness built under build_root was pointed at for these runs only
        if env_before is None:
            os.environ.pop("SOFTLOOP_SIMAVR_PIL", None)
        else:
            os.environ["SOFTLOOP_SIMAVR_PIL"] = env_before


def _demo_lines(out_dir: Path, targets, pressure_s: float, deepc_after_s: float, ref_pressure,
                build_root) -> list[str]:
    import os

    from host.errors import EmulatorError
    from host.target.pil import PIL_TARGETS, build_harness, build_image, find_harness, missing_tools

    targets = list(PIL_TARGETS if targets is None else targets)
    lines = []
    ref = ref_pressure if ref_pressure is not None else pressure_run(None, pressure_s)
    e_ref = pressure_error_kpa(ref.log)
    for t in targets:
        missing = missing_tools(t)
        if missing:
            lines.append(f"PIL {t}: skipped, not installed: {', '.join(missing)}")
            continue
        try:
            board = t.split("-", 1)[1]
            image = build_image(t, build_dir=None if build_root is None else Path(build_root) / board)
            if t == "simavr-atmega2560":
                if build_root is not None:
                    os.environ["SOFTLOOP_SIMAVR_PIL"] = str(build_harness(Path(build_root) / "simavr_pil"))
                elif not find_harness().is_file():
                    build_harness()
            r = pressure_run(t, pressure_s, image=image)
        except (EmulatorError, SoftLoopError) as exc:
            lines.append(f"PIL {t}: pressure program failed: {exc}")
            continue
        c = compare(ref.log, r.log)
        e = pressure_error_kpa(r.log)
        wall = r.metrics["wall_s"] / pressure_s
        lines.append(f"PIL {t} pressure program ({pressure_s:g} s, planar arm): mean error {e:.3f} kPa vs fw_emu "
                     f"{e_ref:.3f} kPa ({_pct(e, e_ref)}), {_diffs(c)}; {r.metrics['final_state']}, "
                     f"{wall:.1f} s wall per simulated s")
    if "qemu-stm32f405" in targets and not missing_tools("qemu-stm32f405"):
        lines.append(_deepc_line(out_dir, deepc_after_s, build_root))
    return lines


def _deepc_line(out_dir: Path, after_s: float, build_root=None) -> str:
    from host.errors import EmulatorError
    from host.learn.model import load_artifact
    from host.target.flash import default_build_dir, read_header
    from host.target.pil import build_image

    model, header = out_dir / "deepc" / "deepc_paper.npz", out_dir / "deepc" / "deepc_paper.h"
    if not (model.is_file() and header.is_file()):
        return f"PIL qemu-stm32f405 DeePC: skipped, no {header} (the demo's DeePC steps make it)"
    try:
        meta = load_artifact(model)["meta"]
        emu = default_build_dir("emu", read_header(header)) / "fw_emu"
        if not emu.is_file():
            return f"PIL qemu-stm32f405 DeePC: skipped, no fw_emu model image {emu} (softloop flash --target emu)"
        bdir = None if build_root is None else Path(build_root) / f"stm32f405-{read_header(header).hash:08x}"
        image = build_image("qemu-stm32f405", build_dir=bdir, header=header)
        m_ref, log_ref = deepc_run(None, header, meta, out_dir / "pil" / "deepc_fw_emu", after_s, image=emu)
        m, log = deepc_run("qemu-stm32f405", header, meta, out_dir / "pil" / "deepc_qemu", after_s, image=image)
    except (EmulatorError, SoftLoopError) as exc:
        return f"PIL qemu-stm32f405 DeePC: failed: {exc}"
    c = compare(log_ref, log)
    e, e_ref = m["mean_tracking_error_mm"], m_ref["mean_tracking_error_mm"]
    counts = m["solver_status_counts"]
    solved = f"{counts.get('SOLVED', 0)} of {m['predictive_steps'] - counts.get('WARMUP', 0)} steps solved"
    return (f"PIL qemu-stm32f405 DeePC (paper's form, {after_s:g} s tracking): mean error {e:.2f} mm vs fw_emu "
            f"{e_ref:.2f} mm ({_pct(e, e_ref)}), {solved}, {_diffs(c)}; {m['final_state']}")
