"""Bad input as a user types it, through the real command line: every case ends with one line on
stderr that names the culprit (the file or the option), exit 1 for a refused input or a failed
run, 2 for a usage error (argparse), and no traceback.

The table covers every command (run, collect, evaluate, train deepc / rom-mpc / visuo, codegen,
flash, experiment, bench, demo): corrupt, truncated and mistyped datasets and artifacts, a model
or header hash "zzzz", non-finite and out-of-range numbers, set-point CSVs outside the robot's
limits, missing files, directories given as files, outputs that cannot be written (a path under a
regular file, /proc, a device node, a FIFO, a directory). Almost every case is refused before
any simulation starts. A dozen cases run as real ``python -m host.cli`` subprocesses, the rest
through ``host.cli.main`` in-process (the same entry without an interpreter start each), all in
one module fixture, a subprocess beside the in-process cases (the machine has 2 cores).

We run as root, so a chmod 0555 folder does not stop a write: "cannot write" is a path under a
regular file (ENOTDIR) or under /proc (the kernel refuses), and a full disk (ENOSPC) is an
``os.replace`` / ``os.write`` monkeypatched in-process (tests/test_fileio.py has the writer's
own cases).
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest


SOFTLOOP = [sys.executable, "-m", "host.cli"]


def make_fixtures(d: Path) -> dict:
    """Good and broken inputs in ``d``; returns {name: path as str}."""
    from host.codegen import default as default_model
    from host.codegen.header import write_header
    from host.learn.datasets import save_dataset
    from host.learn.model import save_artifact

    d.mkdir(parents=True, exist_ok=True)
    f = {"tmp": str(d)}
    from host.learn.datasets import Trial

    syn = default_model.synthetic_dataset(T=120)
    val = default_model.synthetic_dataset(T=120, seed=7).trials[0]
    syn.trials.append(Trial(t=val.t, u=val.u, y=val.y, name="babble1", split="val"))
    ds = save_dataset(syn, d / "ds.npz")
    f["ds"] = str(ds)
    raw = ds.read_bytes()
    (d / "ds_notzip.npz").write_bytes(b"not a zip file at all")
    (d / "ds_trunc.npz").write_bytes(raw[: len(raw) // 2])
    with np.load(ds) as z:
        members = {k: z[k] for k in z.files}

    def npz(name, arrays, compressed=False):
        (np.savez_compressed if compressed else np.savez)(d / name, **arrays)
        f[name.split(".")[0]] = str(d / name)

    npz("ds_badjson.npz", {**members, "meta": np.array("{not json")})
    npz("ds_metalist.npz", {**members, "meta": np.array("[1, 2]")})
    meta = json.loads(str(members["meta"]))
    npz("ds_dtword.npz", {**members, "meta": np.array(json.dumps({**meta, "dt": "fast"}))})
    npz("ds_trialsint.npz", {**members, "meta": np.array(json.dumps({**meta, "trials": 3}))})
    npz("ds_nometa.npz", {k: v for k, v in members.items() if k != "meta"})
    npz("ds_shape.npz", {**members, "u_0": members["u_0"][:50]})
    npz("ds_objects.npz", {**members, "u_0": np.array([object()] * 3, dtype=object)})
    # a member whose bytes were damaged on disk: the zip's CRC no longer matches
    np.savez(d / "ds_crc.npz", **members)
    b = bytearray((d / "ds_crc.npz").read_bytes())
    with zipfile.ZipFile(d / "ds_crc.npz") as zf:
        info = zf.getinfo("u_0.npy")
    off = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    b[off:off + 16] = bytes(16)
    (d / "ds_crc.npz").write_bytes(bytes(b))
    f["ds_crc"] = str(d / "ds_crc.npz")
    (d / "ds_dir.npz").mkdir(exist_ok=True)
    f["ds_dir"] = str(d / "ds_dir.npz")
    (d / "ds.csv").write_text("t,u,y\n")
    f["ds_csv"] = str(d / "ds.csv")
    (d / "bad.mat").write_bytes(b"MATLAB garbage")
    f["ds_mat"] = str(d / "bad.mat")

    art = default_model.default_artifact()
    model = save_artifact(art, d / "model.npz")
    f["model"] = str(model)
    hdr = d / "model.h"
    write_header(art, hdr, source="model.npz", name="model")
    f["header"] = str(hdr)
    mraw = model.read_bytes()
    (d / "model_trunc.npz").write_bytes(mraw[: len(mraw) // 3])
    f["model_trunc"] = str(d / "model_trunc.npz")
    with np.load(model) as z:
        mm = {k: z[k] for k in z.files}
    mmeta = json.loads(str(mm["meta"]))
    npz("model_badjson.npz", {**mm, "meta": np.array("{\"format\": ")})
    npz("model_metalist.npz", {**mm, "meta": np.array("[]")})
    npz("model_zzzz.npz", {**mm, "meta": np.array(json.dumps({**mmeta, "hash": "zzzz"}))})
    npz("model_nohash.npz", {**mm, "meta": np.array(json.dumps({k: v for k, v in mmeta.items() if k != "hash"}))})
    npz("model_wrongsize.npz", {**mm, "H": mm["H"][:-1, :-1]})
    npz("model_objects.npz", {**mm, "H": np.array([object()], dtype=object)})
    npz("model_dimword.npz", {**mm, "meta": np.array(json.dumps({**mmeta, "horizon": "ten"}))})
    text = hdr.read_text()
    import re

    (d / "hdr_zzzz.h").write_text(re.sub(r"#define SL_MODEL_HASH\s+\S+", "#define SL_MODEL_HASH 0xzzzzu", text))
    f["hdr_zzzz"] = str(d / "hdr_zzzz.h")
    (d / "hdr_binary.h").write_bytes(bytes(range(256)) * 4)
    f["hdr_binary"] = str(d / "hdr_binary.h")
    (d / "hdr_dir.h").mkdir(exist_ok=True)
    f["hdr_dir"] = str(d / "hdr_dir.h")

    def csv(name, text):
        (d / name).write_text(text)
        f[name.split(".")[0]] = str(d / name)

    csv("sp_2000.csv", "t_s,chamber_0_kpa\n0.0,0\n0.1,2000\n")
    csv("sp_neg.csv", "t_s,chamber_0_kpa\n0.0,0\n0.1,-30\n")
    csv("sp_nan.csv", "t_s,chamber_0_kpa\n0.0,0\n0.1,nan\n")
    csv("sp_short.csv", "t_s,chamber_0_kpa,chamber_1_kpa\n0.0,0,0\n0.1,20\n")
    csv("sp_word.csv", "t_s,chamber_0_kpa\n0.0,0\n0.1,twenty\n")
    csv("sp_colname.csv", "t_s,chamber_x_kpa\n0.0,0\n")
    csv("sp_col9.csv", "t_s,chamber_9_kpa\n0.0,0\n")
    csv("sp_blankfirst.csv", "\nt_s,chamber_0_kpa\n0.0,0\n")
    csv("sp_empty.csv", "")
    csv("sp_time.csv", "t_s,chamber_0_kpa\n0.5,0\n0.1,20\n")
    csv("sp_tneg.csv", "t_s,chamber_0_kpa\n-1,0\n")
    (d / "sp_binary.csv").write_bytes(b"\xff\xfe\x00garbage\x80\x81\n")
    f["sp_binary"] = str(d / "sp_binary.csv")
    (d / "sp_dir.csv").mkdir(exist_ok=True)
    f["sp_dir"] = str(d / "sp_dir.csv")
    (d / "afile").write_text("a regular file, not a folder\n")
    f["afile"] = str(d / "afile")
    (d / "robot_bad.toml").write_text("[robot\nname = 'x'\n")
    f["robot_bad"] = str(d / "robot_bad.toml")
    os.mknod(d / "devnode", 0o600 | 0o020000, os.makedev(1, 3))  # a character device like /dev/null
    f["devnode"] = str(d / "devnode")
    os.mkfifo(d / "fifo.h")
    f["fifo"] = str(d / "fifo.h")
    (d / "outdir.h").mkdir(exist_ok=True)
    f["outdir"] = str(d / "outdir.h")
    return f


# (id, argv, exit code, what the message must name). {name} is a fixture path; "under-file"
# outputs are paths below a regular file (ENOTDIR even for root).
R = ["--no-progress"]
S = ["--duration", "0.2", "--no-progress"]  # short, should a case ever start a run
C = ["--duration", "0.2", "--trials", "2", "--no-progress"]
CASES = [
    # run: numbers
    ("run-duration-nan", ["run", "--duration", "nan", *R], 2, "--duration"),
    ("run-duration-inf", ["run", "--duration", "inf", *R], 2, "--duration"),
    ("run-duration-neg", ["run", "--duration", "-1", *R], 2, "--duration"),
    ("run-duration-zero", ["run", "--duration", "0", *R], 2, "--duration"),
    ("run-duration-word", ["run", "--duration", "ten", *R], 2, "--duration"),
    ("run-seed-float", ["run", "--seed", "1.5", *R], 2, "--seed"),
    ("run-period-zero", ["run", "--controller", "deepc", "--period", "0", *R], 2, "--period"),
    ("run-period-nan", ["run", "--controller", "deepc", "--period", "nan", *R], 2, "--period"),
    # run: files
    ("run-robot-missing", ["run", "--robot", "{tmp}/nope.toml", *S], 1, "nope"),
    ("run-robot-bad-toml", ["run", "--robot", "{robot_bad}", *S], 1, "robot_bad.toml"),
    ("run-sp-missing", ["run", "--setpoints", "{tmp}/none.csv", *S], 1, "none.csv"),
    ("run-sp-dir", ["run", "--setpoints", "{sp_dir}", *S], 1, "sp_dir.csv"),
    ("run-sp-2000kpa", ["run", "--setpoints", "{sp_2000}", *S], 1, "sp_2000.csv:3"),
    ("run-sp-neg", ["run", "--setpoints", "{sp_neg}", *S], 1, "sp_neg.csv:3"),
    ("run-sp-nan", ["run", "--setpoints", "{sp_nan}", *S], 1, "sp_nan.csv:3"),
    ("run-sp-short-row", ["run", "--setpoints", "{sp_short}", *S], 1, "sp_short.csv:3"),
    ("run-sp-word", ["run", "--setpoints", "{sp_word}", *S], 1, "sp_word.csv:3"),
    ("run-sp-colname", ["run", "--setpoints", "{sp_colname}", *S], 1, "chamber_x_kpa"),
    ("run-sp-col9", ["run", "--setpoints", "{sp_col9}", *S], 1, "chamber_9_kpa"),
    ("run-sp-blank-first", ["run", "--setpoints", "{sp_blankfirst}", *S], 1, "sp_blankfirst.csv"),
    ("run-sp-empty", ["run", "--setpoints", "{sp_empty}", *S], 1, "sp_empty.csv"),
    ("run-sp-time-back", ["run", "--setpoints", "{sp_time}", *S], 1, "sp_time.csv:3"),
    ("run-sp-time-neg", ["run", "--setpoints", "{sp_tneg}", *S], 1, "sp_tneg.csv:2"),
    ("run-sp-binary", ["run", "--setpoints", "{sp_binary}", *S], 1, "sp_binary.csv"),
    ("run-out-under-file", ["run", "--duration", "0.2", "--out", "{afile}/run", *R], 1, "afile"),
    ("run-out-proc", ["run", "--duration", "0.2", "--out", "/proc/softloop-run", *R], 1, "/proc/softloop-run"),
    ("run-out-is-file", ["run", "--duration", "0.2", "--out", "{afile}", *R], 1, "afile"),
    # run --controller deepc: artifacts and headers
    ("run-deepc-model-missing", ["run", "--controller", "deepc", "--model", "{tmp}/none.npz", "--header", "{header}", *R],
     1, "none.npz"),
    ("run-deepc-model-trunc", ["run", "--controller", "deepc", "--model", "{model_trunc}", "--header", "{header}", *R],
     1, "model_trunc.npz"),
    ("run-deepc-model-badjson", ["run", "--controller", "deepc", "--model", "{model_badjson}", "--header", "{header}",
                                 *R], 1, "model_badjson.npz"),
    ("run-deepc-model-zzzz", ["run", "--controller", "deepc", "--model", "{model_zzzz}", "--header", "{header}", *R],
     1, "zzzz"),
    ("run-deepc-model-nohash", ["run", "--controller", "deepc", "--model", "{model_nohash}", "--header", "{header}",
                                *R], 1, "model_nohash.npz"),
    ("run-deepc-header-zzzz", ["run", "--controller", "deepc", "--model", "{model}", "--header", "{hdr_zzzz}", *R],
     1, "hdr_zzzz.h"),
    ("run-deepc-header-binary", ["run", "--controller", "deepc", "--model", "{model}", "--header", "{hdr_binary}", *R],
     1, "hdr_binary.h"),
    ("run-deepc-header-dir", ["run", "--controller", "deepc", "--model", "{model}", "--header", "{hdr_dir}", *R],
     1, "hdr_dir.h"),
    # collect
    ("collect-duration-nan", ["collect", "--duration", "nan", *R], 2, "--duration"),
    ("collect-sample-hz-zero", ["collect", "--sample-hz", "0", *C], 2, "--sample-hz"),
    ("collect-sample-hz-inf", ["collect", "--sample-hz", "inf", *C], 2, "--sample-hz"),
    ("collect-max-fraction-nan", ["collect", "--max-fraction", "nan", *C], 2, "--max-fraction"),
    ("collect-trials-one", ["collect", "--trials", "1", *R], 1, "trials"),
    ("collect-out-under-file", ["collect", "--duration", "0.2", "--trials", "2", "--out", "{afile}/d.npz", *R],
     1, "afile"),
    ("collect-out-suffix", ["collect", "--duration", "0.2", "--trials", "2", "--out", "{tmp}/d.txt", *R], 1, "d.txt"),
    # evaluate
    ("eval-ds-missing", ["evaluate", "--dataset", "{tmp}/none.npz", "--method", "era"], 1, "none.npz"),
    ("eval-ds-notzip", ["evaluate", "--dataset", "{tmp}/ds_notzip.npz", "--method", "era"], 1, "ds_notzip.npz"),
    ("eval-ds-trunc", ["evaluate", "--dataset", "{tmp}/ds_trunc.npz", "--method", "era"], 1, "ds_trunc.npz"),
    ("eval-ds-badjson", ["evaluate", "--dataset", "{ds_badjson}", "--method", "era"], 1, "ds_badjson.npz"),
    ("eval-ds-metalist", ["evaluate", "--dataset", "{ds_metalist}", "--method", "era"], 1, "ds_metalist.npz"),
    ("eval-ds-dtword", ["evaluate", "--dataset", "{ds_dtword}", "--method", "era"], 1, "ds_dtword.npz"),
    ("eval-ds-trialsint", ["evaluate", "--dataset", "{ds_trialsint}", "--method", "era"], 1, "ds_trialsint.npz"),
    ("eval-ds-nometa", ["evaluate", "--dataset", "{ds_nometa}", "--method", "era"], 1, "ds_nometa.npz"),
    ("eval-ds-shape", ["evaluate", "--dataset", "{ds_shape}", "--method", "era"], 1, "ds_shape.npz"),
    ("eval-ds-objects", ["evaluate", "--dataset", "{ds_objects}", "--method", "era"], 1, "ds_objects.npz"),
    ("eval-ds-crc", ["evaluate", "--dataset", "{ds_crc}", "--method", "era"], 1, "ds_crc.npz"),
    ("eval-ds-dir", ["evaluate", "--dataset", "{ds_dir}", "--method", "era"], 1, "ds_dir.npz"),
    ("eval-ds-csv", ["evaluate", "--dataset", "{ds_csv}", "--method", "era"], 1, "ds.csv"),
    ("eval-ds-mat", ["evaluate", "--dataset", "{ds_mat}", "--method", "era"], 1, "bad.mat"),
    ("eval-stride-zero", ["evaluate", "--dataset", "{ds}", "--method", "era", "--stride", "0"], 2, "--stride"),
    # a list option's bad item is a usage error (argparse checks --horizons, --ranks, --fractions: exit 2)
    ("eval-horizons-neg", ["evaluate", "--dataset", "{ds}", "--method", "era", "--horizons", "1,-5"], 2, "--horizons"),
    ("eval-save-under-file", ["evaluate", "--dataset", "{ds}", "--method", "era", "--save-model", "{afile}/m.npz"],
     1, "afile"),
    # train
    ("train-ds-crc", ["train", "deepc", "--dataset", "{ds_crc}", "--out", "{tmp}/m.npz"], 1, "ds_crc.npz"),
    ("train-ds-badjson", ["train", "rom-mpc", "--dataset", "{ds_badjson}", "--out", "{tmp}/m.npz"], 1, "ds_badjson.npz"),
    ("train-visuo-ds-trunc", ["train", "visuo", "--dataset", "{tmp}/ds_trunc.npz", "--tiny", "--out", "{tmp}/v"],
     1, "ds_trunc.npz"),
    ("train-lambda-y-nan", ["train", "deepc", "--dataset", "{ds}", "--lambda-y", "nan", "--out", "{tmp}/m.npz"],
     2, "--lambda-y"),
    ("train-lambda-g-neg", ["train", "deepc", "--dataset", "{ds}", "--lambda-g", "-1", "--out", "{tmp}/m.npz"],
     2, "--lambda-g"),
    ("train-horizon-zero", ["train", "deepc", "--dataset", "{ds}", "--horizon", "0", "--out", "{tmp}/m.npz"],
     2, "--horizon"),
    ("train-t-ini-neg", ["train", "deepc", "--dataset", "{ds}", "--t-ini", "-3", "--out", "{tmp}/m.npz"], 2, "--t-ini"),
    ("train-q-nan", ["train", "deepc", "--dataset", "{ds}", "--t-ini", "4", "--horizon", "10", "--q", "nan",
                     "--out", "{tmp}/m.npz"], 1, "--q"),
    ("train-umax-inf", ["train", "deepc", "--dataset", "{ds}", "--t-ini", "4", "--horizon", "10", "--u-max", "inf",
                        "--out", "{tmp}/m.npz"], 1, "--u-max"),
    ("train-out-under-file", ["train", "deepc", "--dataset", "{ds}", "--t-ini", "4", "--horizon", "10",
                              "--out", "{afile}/m.npz"], 1, "afile"),
    ("train-out-proc", ["train", "deepc", "--dataset", "{ds}", "--t-ini", "4", "--horizon", "10",
                        "--out", "/proc/softloop-m.npz"], 1, "/proc/softloop-m.npz"),
    # codegen
    ("codegen-model-missing", ["codegen", "{tmp}/none.npz", "--out", "{tmp}/m.h"], 1, "none.npz"),
    ("codegen-model-trunc", ["codegen", "{model_trunc}", "--out", "{tmp}/m.h"], 1, "model_trunc.npz"),
    ("codegen-model-badjson", ["codegen", "{model_badjson}", "--out", "{tmp}/m.h"], 1, "model_badjson.npz"),
    ("codegen-model-metalist", ["codegen", "{model_metalist}", "--out", "{tmp}/m.h"], 1, "model_metalist.npz"),
    ("codegen-model-zzzz", ["codegen", "{model_zzzz}", "--out", "{tmp}/m.h"], 1, "zzzz"),
    ("codegen-model-wrongsize", ["codegen", "{model_wrongsize}", "--out", "{tmp}/m.h"], 1, "H"),
    ("codegen-model-objects", ["codegen", "{model_objects}", "--out", "{tmp}/m.h"], 1, "model_objects.npz"),
    ("codegen-model-dimword", ["codegen", "{model_dimword}", "--out", "{tmp}/m.h"], 1, "horizon"),
    ("codegen-model-dir", ["codegen", "{ds_dir}", "--out", "{tmp}/m.h"], 1, "ds_dir.npz"),
    ("codegen-out-devnode", ["codegen", "{model}", "--out", "{devnode}"], 1, "devnode"),
    ("codegen-out-fifo", ["codegen", "{model}", "--out", "{fifo}"], 1, "fifo.h"),
    ("codegen-out-dir", ["codegen", "{model}", "--out", "{outdir}"], 1, "outdir.h"),
    ("codegen-out-under-file", ["codegen", "{model}", "--out", "{afile}/m.h"], 1, "afile"),
    ("codegen-out-proc", ["codegen", "{model}", "--out", "/proc/softloop.h"], 1, "/proc/softloop.h"),
    # flash
    ("flash-header-missing", ["flash", "--target", "emu", "--header", "{tmp}/none.h"], 1, "none.h"),
    ("flash-header-zzzz", ["flash", "--target", "emu", "--header", "{hdr_zzzz}"], 1, "hdr_zzzz.h"),
    ("flash-header-binary", ["flash", "--target", "emu", "--header", "{hdr_binary}"], 1, "hdr_binary.h"),
    ("flash-header-dir", ["flash", "--target", "emu", "--header", "{hdr_dir}"], 1, "hdr_dir.h"),
    ("flash-target-bad", ["flash", "--target", "z80", "--header", "{header}"], 2, "--target"),
    # experiment, bench, demo
    ("exp-duration-nan", ["experiment", "rom-sweep", "--duration", "nan", *R], 2, "--duration"),
    ("exp-ranks-word", ["experiment", "rom-sweep", "--dataset", "{ds}", "--ranks", "2,x", "--out", "{tmp}/rs", *R],
     2, "--ranks"),
    ("exp-fractions-big", ["experiment", "rom-sweep", "--dataset", "{ds}", "--fractions", "0.5,2", "--out",
                           "{tmp}/rs", *R], 2, "--fractions"),
    ("exp-ds-crc", ["experiment", "rom-sweep", "--dataset", "{ds_crc}", "--out", "{tmp}/rs", *R], 1, "ds_crc.npz"),
    ("exp-node-period-zero", ["experiment", "node", "--quick", "--period", "0", *R], 2, "--period"),
    ("exp-visuo-horizon-nan", ["experiment", "visuo-static", "--no-loop", "--horizon-s", "nan", *R], 2, "--horizon-s"),
    ("bench-duration-nan", ["bench", "hil", "--duration", "nan"], 2, "--duration"),
    ("bench-repeats-zero", ["bench", "hil", "--repeats", "0"], 2, "--repeats"),
    ("demo-duration-inf", ["demo", "--duration", "inf", "--no-progress"], 2, "--duration"),
]


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    return make_fixtures(tmp_path_factory.mktemp("bad"))


def _argv(argv, fx):
    return [a.format(**fx) for a in argv]


def run_case(argv, fx, timeout=120):
    """``python -m host.cli ARGV`` in the fixtures' folder (default outputs land there)."""
    env = dict(os.environ, TMPDIR=fx["tmp"])  # a rescue folder, if any, lands in the test's tmp
    return subprocess.run(SOFTLOOP + _argv(argv, fx), capture_output=True, text=True, cwd=fx["tmp"],
                          timeout=timeout, env=env)


def run_in_process(argv, fx):
    """``host.cli.main(ARGV)`` as the entry point runs it (``sys.exit(main())``), with stderr
    captured; an exception that escapes main is recorded as the traceback it would print."""
    import contextlib
    import io
    import traceback

    from host import cli

    err, out = io.StringIO(), io.StringIO()
    cwd, tmpdir = os.getcwd(), os.environ.get("TMPDIR")
    os.chdir(fx["tmp"])
    os.environ["TMPDIR"] = fx["tmp"]
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                rc = cli.main(_argv(argv, fx))
            except SystemExit as e:  # argparse
                rc = e.code
            except BaseException:  # noqa: BLE001 - what the user would see
                traceback.print_exc()
                rc = 1
    finally:
        os.chdir(cwd)
        if tmpdir is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = tmpdir
    return subprocess.CompletedProcess(argv, rc, out.getvalue(), err.getvalue())


#: run as real subprocesses (the installed entry point); the rest in-process, which is the same
#: main() without an interpreter start per case
SUBPROCESS = {"run-duration-nan", "run-sp-2000kpa", "run-out-under-file", "run-deepc-model-zzzz", "eval-ds-crc",
              "train-q-nan", "codegen-model-trunc", "codegen-out-devnode", "codegen-out-fifo", "flash-header-binary",
              "bench-repeats-zero", "demo-duration-inf"}


@pytest.fixture(scope="module")
def outcomes(fixtures):
    """Every case of the table: the subprocess ones, one at a time, beside the in-process ones."""
    sub = [c for c in CASES if c[0] in SUBPROCESS]
    with ThreadPoolExecutor(max_workers=1) as ex:
        futs = {c[0]: ex.submit(run_case, c[1], fixtures) for c in sub}
        res = {c[0]: run_in_process(c[1], fixtures) for c in CASES if c[0] not in SUBPROCESS}
        res.update({k: f.result() for k, f in futs.items()})
    return res


def _check(p, code, culprit):
    err = p.stderr
    assert "Traceback" not in err, err
    assert p.returncode == code, (p.returncode, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines, "no message at all"
    last = lines[-1]
    assert last.startswith("softloop") and "error:" in last, err
    assert culprit in last, (culprit, err)
    if code == 1:  # a refusal is the one line, nothing else
        assert len(lines) == 1, err


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_naming_it(case, outcomes):
    name, _, code, culprit = case
    _check(outcomes[name], code, culprit)


def test_the_table_covers_every_command():
    cmds = {c[1][0] if c[1][0] not in ("train", "experiment") else " ".join(c[1][:2]) for c in CASES}
    assert {"run", "collect", "evaluate", "train deepc", "train rom-mpc", "train visuo", "codegen", "flash",
            "bench", "demo", "experiment rom-sweep"} <= cmds
    assert len(CASES) >= 60


def test_codegen_leaves_a_device_node_and_a_fifo_alone(fixtures, outcomes):
    """The refusals above must also leave the targets as they were: still a character device and a
    FIFO (the old writer renamed a regular file over them)."""
    import stat

    assert outcomes["codegen-out-devnode"].returncode == 1
    assert stat.S_ISCHR(os.stat(fixtures["devnode"]).st_mode)
    assert stat.S_ISFIFO(os.stat(fixtures["fifo"]).st_mode)
    assert Path(fixtures["outdir"]).is_dir() and not any(Path(fixtures["outdir"]).iterdir())


def test_a_refused_model_writes_nothing(fixtures, outcomes):
    assert outcomes["train-q-nan"].returncode == 1
    assert not Path(fixtures["tmp"], "m.npz").exists()
    assert not Path(fixtures["tmp"], "m.h").exists()


# -- a full disk, in-process ------------------------------------------------------------------

def _fail_under(monkeypatch, folder: Path, err=errno.ENOSPC):
    """os.replace and os.write raise ``err`` for anything in ``folder`` (as a full or read-only
    disk would); everywhere else they work, so a rescue folder elsewhere can be written."""
    real_replace, real_open = os.replace, os.open
    folder = str(folder)

    def replace(src, dst, *a, **kw):
        if str(dst).startswith(folder):
            raise OSError(err, os.strerror(err), str(dst))
        return real_replace(src, dst, *a, **kw)

    def open_(path, *a, **kw):
        if str(path).startswith(folder) and a and a[0] & os.O_CREAT:
            raise OSError(err, os.strerror(err), str(path))
        return real_open(path, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(os, "open", open_)


def test_codegen_on_a_full_disk_is_one_line(fixtures, tmp_path, monkeypatch, capsys):
    from host import cli

    out = tmp_path / "full"
    _fail_under(monkeypatch, out)
    assert cli.main(["codegen", fixtures["model"], "--out", str(out / "m.h")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err and str(out) in err
    assert not out.exists() or not any(out.iterdir())


def test_train_on_a_full_disk_is_one_line(fixtures, tmp_path, monkeypatch, capsys):
    from host import cli

    out = tmp_path / "full"
    out.mkdir()
    _fail_under(monkeypatch, out)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    rc = cli.main(["train", "deepc", "--dataset", fixtures["ds"], "--t-ini", "4", "--horizon", "10",
                   "--out", str(out / "m.npz")])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "No space left on device" in err and str(out) in err, err


def test_a_run_on_a_disk_that_fills_keeps_its_results(tmp_path, monkeypatch, capsys):
    """The output folder passes the check before the run, then the disk fills during it: the log,
    plot and metrics go to a rescue folder in $TMPDIR, the message says where, exit 1."""
    from host import cli, fileio

    out = tmp_path / "out"
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    real_check = fileio.check_writable

    def check_then_fill(path, *a, **kw):
        r = real_check(path, *a, **kw)
        _fail_under(monkeypatch, out)
        return r

    monkeypatch.setattr(fileio, "check_writable", check_then_fill)
    rc = cli.main(["run", "--duration", "0.2", "--link", "serial-socket", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0] and str(out) in lines[0]
    rescue = [p for p in tmp_path.iterdir() if p.name.startswith("softloop-rescue-")]
    assert len(rescue) == 1 and str(rescue[0]) in lines[0]
    m = json.loads((rescue[0] / "metrics.json").read_text())
    assert m["duration_s"] == pytest.approx(0.2)
    log = (rescue[0] / "log.csv").read_text().splitlines()
    assert log[0].startswith("t_s,") and len(log) == 1 + 200  # a header, then 0.2 s of the planar arm's 1 ms ticks
    assert (rescue[0] / "pressure.png").read_bytes()[:4] == b"\x89PNG"


def test_run_checks_its_output_folder_before_simulating(tmp_path, monkeypatch, capsys):
    """An output folder that cannot be written is refused before the simulator starts."""
    from host import cli
    from host.loop import runner

    called = []
    monkeypatch.setattr(runner, "run_hil", lambda *a, **kw: called.append(1))
    _fail_under(monkeypatch, tmp_path / "ro")
    rc = cli.main(["run", "--duration", "5", "--out", str(tmp_path / "ro"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and called == [] and str(tmp_path / "ro") in err and err.count("\n") == 1


def test_a_model_without_a_hash_is_not_run_against_an_image(fixtures):
    """The predictive run itself (not only the CLI) refuses an artifact whose meta has no hash:
    nothing would tie it to the header and the image (the old check was skipped when it was
    missing)."""
    from host.errors import SoftLoopError
    from host.loop.predictive import run_tracking
    from host.learn.model import load_artifact

    meta = load_artifact(fixtures["model_nohash"])["meta"]
    assert "hash" not in meta
    with pytest.raises(SoftLoopError, match="has no hash, so it cannot be checked against the header"):
        run_tracking("planar_arm", "serial-socket", fixtures["header"], {**meta, "workspace": {"x_index": 0}})
    with pytest.raises(SoftLoopError, match="'zzzz' is not hexadecimal"):
        run_tracking("planar_arm", "serial-socket", fixtures["header"], {**meta, "hash": "zzzz"})
