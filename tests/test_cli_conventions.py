"""The command line's conventions as a user meets them: ``--version``, the exit statuses (0 success,
1 a refused input or a failed run, 2 a usage error, 130 interrupted), ``-q`` / ``-v`` through
:mod:`logging`, and strict JSON (:mod:`host.jsonout`).

The commands run as a user types them: the installed ``softloop`` entry point beside the
interpreter (``python -m host.cli`` where there is none), in subprocesses; the cases that need a
fault no user can type (a value JSON cannot hold, a Ctrl-C) call ``host.cli.main`` in-process.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.jsonout import JSONValueError, dumps
from host.protocol.dbc import REPO_ROOT

_ENTRY = Path(sys.executable).with_name("softloop")
SOFTLOOP = [str(_ENTRY)] if _ENTRY.is_file() else [sys.executable, "-m", "host.cli"]


def softloop(*args, cwd=None):
    return subprocess.run([*SOFTLOOP, *map(str, args)], capture_output=True, text=True, timeout=120,
                          cwd=cwd or REPO_ROOT)


def strict_loads(text):
    """json.loads that refuses NaN / Infinity (which json.dumps writes by default and JSON has not)."""
    def refuse(token):
        raise ValueError(f"not JSON: {token}")
    return json.loads(text, parse_constant=refuse)


# -- --version ---------------------------------------------------------------------------------

def test_version_names_the_package_and_the_protocol():
    from importlib import metadata

    from host.protocol.dbc import load_db
    from host.protocol.framing import FRAME_VERSION

    p = softloop("--version")
    assert p.returncode == 0 and p.stderr == "", p.stderr
    want = (f"softloop {metadata.version('softloop')} (protocol {load_db().version}, "
            f"serial frame version {FRAME_VERSION})")
    assert p.stdout.strip() == want
    assert load_db().version == "softloop-1"  # the DBC's VERSION line
    # the firmware speaks the same frame version (its CAN code is generated from the same DBC)
    header = (REPO_ROOT / "firmware/src/comm/frame.h").read_text()
    assert re.search(r"#define SL_FRAME_VERSION (\d+)u", header).group(1) == str(FRAME_VERSION)


def test_help_documents_the_exit_statuses_and_the_global_options():
    p = softloop("--help")
    assert p.returncode == 0
    for word in ("--version", "-v, --verbose", "-q, --quiet", "exit status:", "0    success", "130"):
        assert word in p.stdout, word
    assert re.search(r"^\s+2\s+a usage error", p.stdout, re.M)


# -- exit statuses -------------------------------------------------------------------------------

def test_a_usage_error_exits_2_with_argparses_message(tmp_path):
    p = softloop("run", "--duration", "ten")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert lines[0].startswith("usage: softloop run")
    assert lines[-1].startswith("softloop run: error: argument --duration")
    # options checked together after parsing are usage errors too (parser.error), and -q / -v
    p = softloop("experiment", "deepc-table", "--seeds", "0,1", "--dataset", tmp_path / "d.npz")
    assert p.returncode == 2 and p.stderr.strip().splitlines()[-1] == \
        "softloop experiment: error: --seeds collects new babbling data for every seed: drop --dataset"
    p = softloop("-q", "robots", "-v")
    assert p.returncode == 2 and "-q/--quiet and -v/--verbose exclude each other" in p.stderr


def test_a_refused_input_exits_1_in_one_line(tmp_path):
    p = softloop("evaluate", "--dataset", tmp_path / "none.npz", "--method", "era")
    assert p.returncode == 1 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("softloop: error: ") and "none.npz" in lines[0], p.stderr


def test_ctrl_c_during_a_run_exits_130(tmp_path):
    """SIGINT (what Ctrl-C sends) once the collect's progress bar is up: 'softloop: interrupted',
    exit status 130, no traceback, no dataset."""
    import os
    import selectors
    import signal

    proc = subprocess.Popen([*SOFTLOOP, "collect", "--duration", "60", "--trials", "2", "--out", str(tmp_path / "d.npz")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO_ROOT)
    err = b""
    try:
        sel = selectors.DefaultSelector()
        sel.register(proc.stderr, selectors.EVENT_READ)
        while b"collect planar_arm" not in err:  # the bar is drawn when the first trial starts
            assert sel.select(timeout=120), err  # (a guard against a hang, not a timing)
            chunk = os.read(proc.stderr.fileno(), 4096)
            assert chunk, (proc.wait(), err)
            err += chunk
        proc.send_signal(signal.SIGINT)
        out, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = (err + rest).decode()
    assert proc.returncode == 130, err
    # (after the bar's \r-drawn line; the bar is drawn once more as the interpreter exits)
    assert "softloop: interrupted\n" in err and "Traceback" not in err, err
    assert not (tmp_path / "d.npz").exists()


def test_an_interrupt_exits_130(monkeypatch, capsys):
    from host import cli
    from host.commands import run

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(run, "robots_table", interrupted)
    assert cli.main(["robots"]) == 130
    assert capsys.readouterr().err == "softloop: interrupted\n"


# -- -q / -v ---------------------------------------------------------------------------------------

def test_quiet_prints_nothing_on_stderr_and_verbose_prints_debug_lines(tmp_path):
    """``collect`` draws a progress bar on stderr; -q (before or after the command) leaves stderr
    empty and stdout as it was; -v adds the host's debug lines (fw_emu's command line and pid)."""
    args = ["collect", "--duration", "0.3", "--trials", "2", "--out", tmp_path / "d.npz"]
    loud = softloop(*args, "-v", "--json")
    assert loud.returncode == 0, loud.stderr
    assert "collect planar_arm" in loud.stderr  # the progress bar (its \r-redrawn line, no newline)
    assert re.search(r"^softloop: debug: host\.cli: softloop \S+ \(protocol ", loud.stderr, re.M), loud.stderr
    started = re.findall(r"softloop: debug: host\.target\.emulator: fw_emu pid \d+: \S+ --serial socket --lockstep",
                         loud.stderr)
    assert len(started) == 2, loud.stderr  # one fw_emu per trial
    info = strict_loads(loud.stdout)  # a --json command's output is one strict JSON document
    assert (info["trials"], info["samples"]) == (2, 60)
    quiet = softloop("-q", *args)
    assert quiet.returncode == 0 and quiet.stderr == "", quiet.stderr
    assert quiet.stdout.startswith(f"wrote {tmp_path / 'd.npz'}: 1 train + 1 val trials")


def test_main_configures_logging_once_per_call(capsys):
    """main() can run many times in one process (the demo's steps, the tests): one handler, the
    level of the last call."""
    import logging

    from host import cli

    assert cli.main(["-v", "robots", "--json"]) == 0
    assert cli.main(["-v", "robots", "--json"]) == 0
    err = capsys.readouterr().err
    assert err.count("softloop: debug: host.cli: softloop ") == 2
    assert cli.main(["robots", "--json"]) == 0
    assert "debug" not in capsys.readouterr().err
    assert logging.getLogger("host").level == logging.INFO
    logging.getLogger("host.x").info("an info line")
    assert capsys.readouterr().err == "softloop: info: an info line\n"
    assert cli.main(["-q", "robots", "--json"]) == 0
    logging.getLogger("host.x").info("an info line")
    logging.getLogger("host.x").warning("a warning")
    assert capsys.readouterr().err == "softloop: warning: a warning\n"


# -- strict JSON -----------------------------------------------------------------------------------

def test_jsonout_writes_numpy_paths_tuples_and_nan_as_null():
    obj = {"f32": np.float32(1.5), "i64": np.int64(-3), "b": np.bool_(True), "arr": np.array([[1.0, np.nan], [np.inf, 2]]),
           "ints": np.arange(3, dtype=np.uint8), "t": (1, "a"), "p": Path("/x/y.csv"), "nan": math.nan,
           "inf": -math.inf, np.int32(7): "numpy key", "nested": [{"x": np.float64(0.25)}]}
    text = dumps(obj, sort_keys=True)
    assert strict_loads(text) == {"f32": 1.5, "i64": -3, "b": True, "arr": [[1.0, None], [None, 2.0]],
                                  "ints": [0, 1, 2], "t": [1, "a"], "p": "/x/y.csv", "nan": None, "inf": None,
                                  "7": "numpy key", "nested": [{"x": 0.25}]}
    assert dumps([1, 2], indent=1) == json.dumps([1, 2], indent=1)  # json.dumps' own keywords


@pytest.mark.parametrize("obj,where", [
    ({"metrics": {"files": {"log": object()}}}, "metrics.files.log: cannot write <class 'object'> as JSON"),
    ({"rows": [{"x": 1}, {"x": {1, 2}}]}, "rows[1].x: cannot write <class 'set'> as JSON"),
    ([b"bytes"], "[0]: cannot write <class 'bytes'> as JSON"),
    ({"z": np.array([1j])}, "z: cannot write a numpy array of dtype complex128 as JSON"),
    ({"o": np.array([1, object()], dtype=object)}, "o[1]: cannot write <class 'object'> as JSON"),
    ({(1, 2): 3}, "cannot write key (1, 2)"),
    (1j, "(top level): cannot write <class 'complex'> as JSON"),
])
def test_jsonout_refuses_what_json_cannot_hold_naming_where(obj, where):
    with pytest.raises(TypeError, match=re.escape(where)) as e:
        dumps(obj)
    assert isinstance(e.value, JSONValueError)


def test_jsonout_refuses_the_lenient_keywords():
    for kw in ({"default": str}, {"allow_nan": True}, {"cls": json.JSONEncoder}):
        with pytest.raises(TypeError, match="writes strict JSON"):
            dumps({"a": object()}, **kw)


def test_a_value_json_cannot_hold_is_a_one_line_error_exit_1(monkeypatch, capsys):
    """Through the CLI a --json value that cannot be written is a bug the user hears about: one
    line naming where it is, exit 1, nothing half-written on stdout (it used to become null)."""
    from host import cli
    from host.commands import run

    monkeypatch.setattr(run, "robots_table", lambda: [{"name": "arm", "file": Path("a.toml")},
                                                      {"name": "bad", "sensors": [object()]}])
    assert cli.main(["robots", "--json"]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert err == "softloop: error: [1].sensors[0]: cannot write <class 'object'> as JSON\n"
