"""Shared by the command handlers: default paths, --can-log paths, number parsing, a run's printout."""

from __future__ import annotations

import contextlib
import math
import os
import sys
from pathlib import Path

from host.errors import SoftLoopError

__all__ = ["DEFAULT_OUT", "DEFAULT_MODEL", "DEFAULT_CAN_LOG", "DEFAULT_HEADER", "can_log_path", "one_line",
           "load_model", "fmt_value", "print_run", "parse_floats", "parse_options",
           "import_pybullet_quietly", "stdout_to_stderr", "results_table"]


DEFAULT_OUT = Path("out")


DEFAULT_MODEL = DEFAULT_OUT / "models" / "deepc.npz"


#: --can-log's default: a trace in the run's output folder
DEFAULT_CAN_LOG = "default"


DEFAULT_HEADER = DEFAULT_OUT / "models" / "deepc.h"


def can_log_path(value, folder: Path, default_name: str = "can.log") -> Path | None:
    """--can-log: ``none`` records nothing; the default is ``folder / default_name``; else the
    path given (.asc / .blf / .log: the suffix picks the format)."""
    if value is None or str(value).lower() == "none":
        return None
    if value == DEFAULT_CAN_LOG:
        return Path(folder) / default_name
    path = Path(value)
    from host.protocol.trace import check_path

    check_path(path)  # a wrong suffix is refused before the run
    return path


def one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def load_model(path):
    """:func:`host.learn.model.load_artifact`, with a damaged file (truncated, a bad member, meta
    that is not a JSON object, an object array) refused as a ModelError naming it."""
    import zipfile
    import zlib

    from host.learn.errors import ModelError
    from host.learn.model import load_artifact

    path = Path(path)
    if path.is_dir():
        raise ModelError(f"{path} is a folder, not a model artifact (.npz, softloop train)")
    try:
        art = load_artifact(path)
    except SoftLoopError:
        raise
    except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile, zlib.error) as e:
        raise ModelError(f"{path}: not a readable model artifact ({type(e).__name__}: {one_line(e)}); write it "
                         "again with softloop train") from None
    if not isinstance(art.get("meta"), dict):
        raise ModelError(f"{path}: its 'meta' is not a JSON object: not a SoftLoop model artifact")
    return art


def fmt_value(v, spec=".3f"):
    return "n/a" if v is None else format(v, spec)


def print_run(m: dict) -> None:
    print(f"robot {m['robot']}  link {m['link']}  {m['duration_s']} {'wall' if m.get('live') else 'simulated'} s  "
          f"program {m['program']}")
    st = m["settle_step"]
    motor = m.get("actuator") == "motor"
    unit = "mm" if motor else "kpa"
    if st:
        print(f"  step {st['from_' + unit]:.{2 if motor else 0}f} -> {st['to_' + unit]:.{2 if motor else 0}f} "
              f"{'mm' if motor else 'kPa'} at {st['t_s']:.2f} s: "
              f"settled within {m['settle_band'] * 100:.0f} % in {fmt_value(m['settle_time_s'])} s")
    if motor:
        print("  position RMSE (mm): " + ", ".join(f"motor {i} {fmt_value(v, '.4f')}" for i, v in enumerate(m["position_rmse_mm"])))
        print(f"  travel exceeded: {m['travel_exceeded_samples']} samples; frames dropped: {m['frames_dropped']}; "
              f"final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}")
    else:
        print("  pressure RMSE (kPa): " + ", ".join(f"chamber {i} {fmt_value(v)}" for i, v in enumerate(m["pressure_rmse_kpa"])))
        print(f"  cap exceeded: {m['cap_exceeded_samples']} samples; frames dropped: {m['frames_dropped']}; "
              f"final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}")
    if "base_displacement_m" in m:
        print("  base displacement (mm): " + ", ".join(f"{v * 1e3:.1f}" for v in m["base_displacement_m"]))
    print(f"  real-time factor {m['real_time_factor']:.1f} (wall {m['wall_s']:.2f} s)")
    for k, v in m["files"].items():
        print(f"  {k}: {v}")


def parse_floats(text, name):
    """'0.1' or '1,0.5' -> a float or a list of floats (one per channel)."""
    if text is None:
        return None
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise SoftLoopError(f"--{name} takes a number or comma-separated numbers (one per channel), got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise SoftLoopError(f"--{name} takes finite numbers, got {text!r}")
    return vals[0] if len(vals) == 1 else vals


def parse_options(items) -> dict:
    """--option k=v pairs; values parsed as int, float, bool or left as strings."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SoftLoopError(f"--option takes KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        for conv in (int, float):
            try:
                out[k] = conv(v)
                break
            except ValueError:
                continue
        else:
            out[k] = {"true": True, "false": False, "none": None}.get(v.lower(), v)
    return out


def import_pybullet_quietly() -> None:
    """Import PyBullet (through the chain simulator) with its build banner kept off stdout, where
    it would precede a table or the JSON."""
    from host.loop.plant import quiet_c_output

    with quiet_c_output():
        import host.hil_sim.chain  # noqa: F401


@contextlib.contextmanager
def stdout_to_stderr():
    """Send everything written to stdout meanwhile -- Python's and C's (OSQP prints its
    polishing notes there, through sys.stdout and fd 1) -- to stderr, so that stdout holds only
    the command's own table or JSON."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def results_table(res: dict) -> str:
    units = res.get("units", "")
    lines = [f"{res['method']}: open-loop RMSE on {res['n_val_trials']} validation trials, "
             f"{res['n_windows']} windows ({units})",
             "| horizon | seconds | model | persistence | ARX |", "|---|---|---|---|---|"]
    for h in res["horizons"]:
        lines.append(f"| {h['steps']} | {h['seconds']:.3f} | {h['rmse']:.4g} | {h['persistence_rmse']:.4g} | "
                     f"{h['arx_rmse']:.4g} |")
    return "\n".join(lines)
