"""Run a sweep's points on Ray: a task per point, each in its own folder; gather the results.

:func:`run_points` runs ``points`` (a list of parameter dicts) through the point function of
``target`` (:mod:`host.sweep.points`), each as a Ray task (one CPU) in its own folder
``out_dir/point_NNNN`` (or the names given). A point function starts what it needs itself (a
run its own ``fw_emu`` and simulator: a pty or a socket named by the emulator's pid, so points in
parallel share no port, pty, socket or folder).

What the sweep leaves in ``out_dir``:

- each point's folder: what the point function wrote, ``point.log`` (everything the point
  printed, Python's and C's, and the ``host`` logger's records from INFO up), on failure
  ``error.txt`` (the traceback), and once it succeeded
  ``done.json`` -- the done marker: target, parameters, metrics, attempts, written whole
  (:func:`host.fileio.atomic_write_text`) after the point's own files;
- ``results.json`` (every point's row, see :func:`run_points`), ``results.md`` and
  ``results.csv`` (a table: a row per point, its parameters and its metrics), rewritten after
  every finished point, so even a killed sweep leaves a table of what was done.

Resume: a point whose folder holds a done marker with the same target and parameters is not run
again (its metrics are read from the marker); anything else in the folder (a log, a part of the
files of a point that was stopped, leftover ``*.tmp`` files of an interrupted atomic write) is
what an interruption leaves, and the point runs again over it. ``resume=False`` runs every point.

A failed point (its function raised, or its worker died) is retried ``retries`` times, then
reported: one line of error in its row, the traceback in its ``error.txt``. A failed point does
not stop the others.

Ray: local by default (``ray.init(address="local")``: a new local instance on ``num_cpus``
CPUs, default all, on 127.0.0.1, no dashboard, workers' output not forwarded, a small object
store), or a
running cluster at ``address`` -- or, where ``address`` is None, at ``$RAY_ADDRESS`` if that is
set (so the experiments that run through the engine go to a cluster without an option of their
own) -- (``ray.init(address=...)``: every node needs this checkout,
built, at the same path; a point that ran on another node sends its files back to the driver,
which writes them into ``out_dir``). If Ray is already initialised (a caller that runs several
sweeps on one instance), that instance is used and left running.

Ray's token authentication: for a local instance, unless ``RAY_AUTH_MODE`` is set, the sweep
sets ``RAY_AUTH_MODE=token`` with a random token of its own for the instance (in
``RAY_AUTH_TOKEN``, unless ``RAY_AUTH_TOKEN`` / ``RAY_AUTH_TOKEN_PATH`` or ``~/.ray/auth_token``
gives one): the instance is protected, nothing is written to ``~/.ray``, and Ray prints no
warning about it. For a cluster (``address``) Ray's own variables apply as set. Ray's
driver-side logging is set to warnings only (``logging_level=WARNING``).
"""

from __future__ import annotations

import contextlib
import copy
import csv
import importlib
import io
import logging
import os
import secrets
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

from host.errors import SoftLoopError
from host.fileio import atomic_write_text, check_writable
from host.sweep.errors import SweepError

__all__ = ["SweepError", "run_points", "ray_session", "point_names", "table_markdown", "plan_markdown", "MARKER",
           "OBJECT_STORE_BYTES"]

log = logging.getLogger(__name__)

#: the done marker in a finished point's folder
MARKER = "done.json"
#: the local instance's object store (Ray's minimum is 75 MiB; the points pass small results)
OBJECT_STORE_BYTES = 80 * 1024 * 1024


def point_names(n: int) -> list[str]:
    """The default point folders: ``point_0000``, ``point_0001``, ..."""
    return [f"point_{i:04d}" for i in range(n)]


def _dumps(obj, **kw) -> str:
    from host.jsonout import dumps

    return dumps(obj, **kw)


def _canon(obj) -> str:
    return _dumps(obj, sort_keys=True)


def _one_line(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    return msg if isinstance(e, SoftLoopError) else f"{type(e).__name__}: {msg}"


# ------------------------------------------------------------------ the worker's side

@contextlib.contextmanager
def _output_to(path: Path):
    """Python's and C's stdout and stderr into ``path`` (appended) meanwhile."""
    for s in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            s.flush()
    f = open(path, "a", buffering=1, encoding="utf-8", errors="replace")
    saved = [os.dup(1), os.dup(2)]
    old = sys.stdout, sys.stderr
    host_log = logging.getLogger("host")  # the package's progress lines (INFO) into the log too
    handler = logging.StreamHandler(f)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    old_level = host_log.level
    try:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        sys.stdout = sys.stderr = f
        host_log.addHandler(handler)
        if host_log.getEffectiveLevel() > logging.INFO:
            host_log.setLevel(logging.INFO)
        yield
    finally:
        host_log.removeHandler(handler)
        host_log.setLevel(old_level)
        with contextlib.suppress(Exception):
            f.flush()
        sys.stdout, sys.stderr = old
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        f.close()


def _load(spec: str):
    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)


def _replace_str(obj, old: str, new: str):
    if isinstance(obj, str):
        return obj.replace(old, new)
    if isinstance(obj, dict):
        return {k: _replace_str(v, old, new) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_replace_str(v, old, new) for v in obj]
    return obj


def execute_point(fn_spec: str, params: dict, folder: str, driver_node: str | None = None) -> dict:
    """Run one point (in a Ray worker): the point function on ``params`` in ``folder``, its output
    into ``point.log``; returns {"ok", "metrics" | "error" + "traceback", "wall_s", "files"}.
    ``files`` ({relative path: bytes}) is set where this worker is on another node than the driver
    (``driver_node``): the point then ran in a temporary folder here, whose files go back."""
    remote = False
    if driver_node is not None:
        try:
            import ray

            remote = ray.get_runtime_context().get_node_id() != driver_node
        except Exception:  # not in a Ray worker
            remote = False
    tmp = None
    if remote:
        tmp = Path(tempfile.mkdtemp(prefix="softloop-point-"))
        work = tmp
    else:
        work = Path(folder)
        work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res: dict = {"ok": False}
    try:
        with _output_to(work / "point.log"):
            print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {fn_spec} {_canon(params)}", flush=True)
            try:
                metrics = _load(fn_spec)(copy.deepcopy(params), work)
                from host.jsonout import to_jsonable

                metrics = to_jsonable({} if metrics is None else metrics, "metrics")
                if not isinstance(metrics, dict):
                    raise SweepError(f"the point function {fn_spec} returned {type(metrics).__name__}, "
                                     "not a dict of metrics")
                res = {"ok": True, "metrics": metrics}
            except (Exception, SystemExit) as e:  # a failed point, reported (Ctrl-C stops the worker)
                tb = traceback.format_exc()
                print(tb, flush=True)
                res = {"ok": False, "error": _one_line(e), "traceback": tb}
        res["wall_s"] = time.perf_counter() - t0
        if tmp is not None:
            res["files"] = {str(p.relative_to(tmp)): p.read_bytes() for p in sorted(tmp.rglob("*")) if p.is_file()}
            if res.get("ok"):
                res["metrics"] = _replace_str(res["metrics"], str(tmp), str(folder))
        return res
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


# ------------------------------------------------------------------ the driver's side

def _read_marker(folder: Path, target: str, params: dict) -> dict | None:
    p = folder / MARKER
    if not p.is_file():
        return None
    import json

    try:
        m = json.loads(p.read_text())
        if m.get("target") == target and _canon(m.get("params")) == _canon(params) and isinstance(m.get("metrics"), dict):
            return m
    except (OSError, ValueError, TypeError, AttributeError):
        pass
    return None


def _clear_leftovers(folder: Path) -> None:
    """What an interrupted or failed attempt leaves that a new attempt would not overwrite: a
    done marker of other parameters, the last error, temporary files of a write cut short."""
    for name in (MARKER, "error.txt"):
        with contextlib.suppress(FileNotFoundError):
            (folder / name).unlink()
    if folder.is_dir():
        for p in folder.glob("*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()


def _ray_env(local: bool) -> dict:
    """Environment variables to set for Ray (see the module's docstring); returns the old values."""
    old = {}

    def put(k, v):
        old[k] = os.environ.get(k)
        os.environ[k] = v

    if local and "RAY_AUTH_MODE" not in os.environ:
        put("RAY_AUTH_MODE", "token")
        have = (os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH")
                or (Path.home() / ".ray" / "auth_token").is_file())
        if not have:
            put("RAY_AUTH_TOKEN", secrets.token_hex(32))
    # the workers find this checkout's modules as the driver does
    prefixes = {str(Path(p).resolve()) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    paths = [str(Path(p).resolve()) for p in sys.path if p and Path(p).is_dir()
             and not any(str(Path(p).resolve()).startswith(pre) for pre in prefixes)]
    cur = os.environ.get("PYTHONPATH", "")
    extra = [p for p in paths if p not in cur.split(os.pathsep)]
    if local and extra:
        put("PYTHONPATH", os.pathsep.join([*extra, *([cur] if cur else [])]))
    if "RAY_AUTH_MODE" in old or "RAY_AUTH_TOKEN" in old:
        _reload_ray_auth()
    return old


def _reload_ray_auth() -> None:
    """Make an imported ``ray`` read ``RAY_AUTH_MODE`` / ``RAY_AUTH_TOKEN`` again (it caches both
    when imported; Ray's own ``_enable_token_auth`` does the same)."""
    with contextlib.suppress(Exception):
        from ray._raylet import AuthenticationTokenLoader, Config

        Config.initialize("")
        AuthenticationTokenLoader.instance().reset_cache()


def _restore_env(old: dict) -> None:
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@contextlib.contextmanager
def _ray(address: str | None, num_cpus: int | None):
    """A Ray connection for the sweep: the one already initialised, else a new local instance
    (or ``address``'s cluster), shut down afterwards."""
    try:
        import ray
    except ImportError:  # pragma: no cover - pinned in requirements.lock
        raise SweepError("sweeps run on Ray: install it (pip install 'ray==2.60.0')") from None
    if ray.is_initialized():
        yield ray
        return
    if address is None:
        address = os.environ.get("RAY_ADDRESS") or None
    local = address is None or address == "local"
    address = None if local else address
    old = _ray_env(local)
    try:
        kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        if local:
            kw.update(address="local", num_cpus=num_cpus or os.cpu_count() or 1,
                      object_store_memory=OBJECT_STORE_BYTES, _node_ip_address="127.0.0.1")
        else:
            kw.update(address=address)
        t0 = time.perf_counter()
        try:
            ray.init(**kw)
        except (ConnectionError, ValueError, RuntimeError) as e:
            with contextlib.suppress(Exception):
                ray.shutdown()
            raise SweepError(f"could not {'start a local Ray instance' if local else 'connect to the Ray cluster at ' + address}: "
                             f"{_one_line(e)}") from None
        except BaseException:  # Ctrl-C while Ray starts: what it started is stopped
            with contextlib.suppress(Exception):
                ray.shutdown()
            raise
        log.info("Ray %s in %.1f s", "started" if local else f"connected to {address}", time.perf_counter() - t0)
        try:
            yield ray
        finally:
            ray.shutdown()
    finally:
        _restore_env(old)
        if "RAY_AUTH_MODE" in old or "RAY_AUTH_TOKEN" in old:
            _reload_ray_auth()


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None):
    """One Ray instance (or cluster connection) for several sweeps: :func:`run_points` called
    inside uses it and leaves it running; it is shut down on leaving (as :func:`run_points` starts
    and stops its own otherwise). ``with ray_session(num_cpus=2): run_points(...); run_points(...)``"""
    with _ray(address, num_cpus) as ray:
        yield ray


def _flat(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return " ".join(_cell(x) for x in v) if len(v) <= 6 and all(not isinstance(x, (list, dict)) for x in v) else "..."
    return str(v).replace("|", "/").replace("\n", " ")


def _table(rows: list[dict], columns: list[str] | None) -> tuple[list[str], list[list]]:
    pkeys: list[str] = []
    mkeys: list[str] = []
    for r in rows:
        for k in _flat(r["params"]):
            if k not in pkeys:
                pkeys.append(k)
        if columns is None:
            for k, v in _flat(r["metrics"]).items():
                if k not in mkeys and (v is None or isinstance(v, (int, float, str, bool))):
                    mkeys.append(k)
    if columns is not None:
        present = set()
        for r in rows:
            present |= set(_flat(r["metrics"]))
        mkeys = [c for c in columns if c in present]
    head = ["point", "status", "attempts", *pkeys, *mkeys, "error"]
    body = []
    for r in rows:
        p, m = _flat(r["params"]), _flat(r["metrics"])
        body.append([r["point"], r["status"], r["attempts"], *[p.get(k) for k in pkeys], *[m.get(k) for k in mkeys],
                     r["error"]])
    return head, body


def table_markdown(rows: list[dict], columns: list[str] | None = None) -> str:
    """The sweep's table in markdown: a row per point, its parameters, its metrics (``columns``,
    dotted names; default every scalar one) and its error."""
    head, body = _table(rows, columns)
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def plan_markdown(points: list[dict], names: list[str] | None = None) -> str:
    """The points of a sweep before it runs (``softloop sweep --dry-run``): folder and parameters."""
    names = point_names(len(points)) if names is None else names
    keys: list[str] = []
    for p in points:
        keys += [k for k in _flat(p) if k not in keys]
    lines = ["| point | folder | " + " | ".join(keys) + " |", "|---" * (len(keys) + 2) + "|"]
    lines += ["| " + " | ".join([str(i), n] + [_cell(_flat(p).get(k)) for k in keys]) + " |"
              for i, (n, p) in enumerate(zip(names, points))]
    return "\n".join(lines) + "\n"


def _table_csv(rows: list[dict], columns: list[str] | None) -> str:
    head, body = _table(rows, columns)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for row in body:
        w.writerow(["" if v is None else _dumps(v) if isinstance(v, (list, dict)) else v for v in row])
    return buf.getvalue()


def _write(out: Path, summary: dict, columns) -> None:
    rows = summary["rows"]
    atomic_write_text(out / "results.md", table_markdown(rows, columns))
    atomic_write_text(out / "results.csv", _table_csv(rows, columns))
    atomic_write_text(out / "results.json", _dumps(summary, indent=1) + "\n")


def _say(msg: str) -> None:
    """A progress line: through logging (the ``host`` logger at INFO) where the CLI (or the
    caller) configured it, else on stderr."""
    if logging.getLogger("host").hasHandlers():
        log.info("sweep: %s", msg)
    else:
        print(f"sweep: {msg}", file=sys.stderr, flush=True)


def _describe(params: dict, varying: set) -> str:
    """The parameters that tell this point from the others (those that vary over the sweep)."""
    return " ".join(f"{k}={_cell(v)}" for k, v in _flat(params).items() if k in varying)


def _varying(rows: list[dict]) -> set:
    flat = [_flat(r["params"]) for r in rows]
    keys = {k for f in flat for k in f}
    return {k for k in keys if len({_canon(f.get(k)) for f in flat}) > 1}


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """A SIGTERM (``kill PID``) stops the sweep as Ctrl-C does: the finished points written,
    the workers stopped."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run_points(target: str, points: list[dict], out_dir: Path, *, address: str | None = None,
               resume: bool = True, retries: int = 1, progress: bool = True, num_cpus: int | None = None,
               max_parallel: int | None = None, names: list[str] | None = None,
               columns: list[str] | None = None) -> dict:
    """Run every point of ``points`` through ``target``'s point function on Ray; gather them.

    target : a name of :data:`host.sweep.points.POINTS` or ``"module:function"``
    points : a list of parameter dicts (JSON-able), one per point
    out_dir : the sweep's folder (created); a folder per point in it (``names``, default
        ``point_0000``, ...)
    address : a Ray cluster (``ray.init(address=...)``); None: a local instance on ``num_cpus``
        CPUs (default all)
    resume : keep the points already done in ``out_dir`` (same target and parameters)
    retries : how many times a failed point runs again before it is reported failed
    progress : a line on stderr per finished point
    max_parallel : at most this many points at once (default: as many as Ray's CPUs take)
    columns : the metrics the table shows (default :data:`~host.sweep.points.COLUMNS` of the target,
        else every scalar metric)

    Returns {"target", "rows": [{"point": i, "name", "dir", "params", "status": "done"|"failed",
    "metrics": {...} | None, "error": str | None, "attempts": n, "resumed": bool, "wall_s"}, ...],
    "out_dir", "points", "done", "failed", "resumed", "interrupted", "wall_s", "files"}; writes it
    as ``results.json`` beside ``results.md`` / ``results.csv``. Ctrl-C (or SIGTERM) stops it:
    what finished is written, the running points are stopped, KeyboardInterrupt propagates.
    """
    from host.sweep.points import COLUMNS, resolve

    fn_spec = resolve(target)
    if not isinstance(points, list) or not all(isinstance(p, dict) for p in points):
        raise SweepError("the points must be a list of parameter dicts")
    if not points:
        raise SweepError("the sweep has no points")
    for i, p in enumerate(points):
        try:
            _canon(p)
        except TypeError as e:
            raise SweepError(f"point {i}: {e}") from None
    if not isinstance(retries, int) or retries < 0:
        raise SweepError(f"retries must be a whole number >= 0, got {retries!r}")
    for what, v in (("num_cpus", num_cpus), ("max_parallel", max_parallel)):
        if v is not None and (not isinstance(v, int) or v < 1):
            raise SweepError(f"{what} must be a whole number >= 1, got {v!r}")
    names = point_names(len(points)) if names is None else [str(n) for n in names]
    if len(names) != len(points) or len(set(names)) != len(names) or any(
            not n or "/" in n or n in (".", "..") for n in names):
        raise SweepError("the point folders must be distinct plain names, one per point")
    if columns is None:
        columns = COLUMNS.get(target)
    out = check_writable(Path(out_dir).absolute())
    t_start = time.perf_counter()

    def say(msg):
        if progress:
            _say(msg)

    rows = [{"point": i, "name": names[i], "dir": str(out / names[i]), "params": p, "status": "pending",
             "metrics": None, "error": None, "attempts": 0, "resumed": False, "wall_s": None}
            for i, p in enumerate(points)]
    todo = []
    for r in rows:
        folder = out / r["name"]
        m = _read_marker(folder, target, r["params"]) if resume else None
        if m is not None:
            r.update(status="done", metrics=m["metrics"], attempts=m.get("attempts", 1), resumed=True,
                     wall_s=m.get("wall_s"))
        else:
            _clear_leftovers(folder)
            todo.append(r["point"])
    n_resumed = len(rows) - len(todo)
    summary = {"target": target, "function": fn_spec, "rows": rows, "out_dir": str(out), "points": len(rows),
               "done": n_resumed, "failed": 0, "resumed": n_resumed, "interrupted": False,
               "wall_s": None, "ray": None,
               "files": {k: str(out / f"results.{k}") for k in ("json", "md", "csv")}}
    if n_resumed:
        say(f"{n_resumed} of {len(rows)} points already done in {out} (kept; to run them again: softloop sweep "
            f"--fresh, or remove their {MARKER})")
    interrupted = False
    if todo:
        with _sigterm_as_interrupt():
            try:
                t_ray = time.perf_counter()
                with _ray(address, num_cpus) as ray:
                    summary["ray"] = {"address": address or os.environ.get("RAY_ADDRESS") or "local", "start_s": time.perf_counter() - t_ray,
                                      "cpus": ray.cluster_resources().get("CPU")}
                    _run_on_ray(ray, fn_spec, rows, todo, out, target, retries, max_parallel, say, summary,
                                columns)
            except KeyboardInterrupt:
                interrupted = True
    summary.update(done=sum(r["status"] == "done" for r in rows), failed=sum(r["status"] == "failed" for r in rows),
                   interrupted=interrupted, wall_s=time.perf_counter() - t_start)
    _write(out, summary, columns)
    if interrupted:
        say(f"interrupted: {summary['done']} of {len(rows)} points done (in {out}); run the sweep again "
            "to do the rest (finished points are kept)")
        raise KeyboardInterrupt
    say(f"{summary['done']} of {len(rows)} points done, {summary['failed']} failed, "
        f"{time.perf_counter() - t_start:.1f} s: {summary['files']['md']}")
    return summary


def _run_on_ray(ray, fn_spec, rows, todo, out: Path, target, retries, max_parallel, say, summary, columns):
    remote = ray.remote(num_cpus=1, max_retries=0)(execute_point)
    driver_node = _driver_node(ray)
    queue = list(todo)
    running: dict = {}
    n_total = len(rows)
    n_finished = summary["done"]
    limit = max_parallel or len(queue)
    varying = _varying(rows)

    def submit(i):
        r = rows[i]
        r["attempts"] += 1
        ref = remote.remote(fn_spec, r["params"], r["dir"], driver_node)
        running[ref] = i

    try:
        while queue or running:
            while queue and len(running) < limit:
                submit(queue.pop(0))
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)  # a signal is seen between waits
            if not ready:
                continue
            ref = ready[0]
            i = running.pop(ref)
            r = rows[i]
            folder = out / r["name"]
            try:
                res = ray.get(ref)
            except Exception as e:  # the worker died (killed, out of memory) or Ray lost the task
                msg = _one_line(e).split(" Traceback")[0][:300]
                res = {"ok": False, "error": f"the point's worker failed: {msg}", "traceback": str(e), "wall_s": None}
            for rel, data in (res.get("files") or {}).items():
                dst = folder / rel
                dst.parent.mkdir(parents=True, exist_ok=True)
                from host.fileio import atomic_write_bytes

                atomic_write_bytes(dst, data)
            r["wall_s"] = res.get("wall_s")
            if res.get("ok"):
                r.update(status="done", metrics=res["metrics"], error=None)
                with contextlib.suppress(FileNotFoundError):
                    (folder / "error.txt").unlink()
                atomic_write_text(folder / MARKER, _dumps({"target": target, "params": r["params"],
                                                           "metrics": r["metrics"], "attempts": r["attempts"],
                                                           "wall_s": r["wall_s"],
                                                           "finished": time.strftime("%Y-%m-%dT%H:%M:%S")},
                                                          indent=1) + "\n")
                n_finished += 1
                say(f"[{n_finished}/{n_total}] {r['name']} done ({_secs(r['wall_s'])}) {_describe(r['params'], varying)}")
            else:
                r["error"] = res["error"]
                folder.mkdir(parents=True, exist_ok=True)
                atomic_write_text(folder / "error.txt", f"attempt {r['attempts']}: {res['error']}\n\n"
                                                        f"{res.get('traceback') or ''}")
                if r["attempts"] <= retries:
                    say(f"{r['name']} failed (attempt {r['attempts']} of {retries + 1}): {r['error']}; running it again")
                    queue.append(i)
                else:
                    r["status"] = "failed"
                    n_finished += 1
                    say(f"[{n_finished}/{n_total}] {r['name']} FAILED after {r['attempts']} attempts: {r['error']} "
                        f"(traceback: {folder / 'error.txt'})")
            summary.update(done=sum(x["status"] == "done" for x in rows),
                           failed=sum(x["status"] == "failed" for x in rows))
            _write(out, summary, columns)  # a killed sweep still leaves the table of what finished
    except BaseException:
        for ref in running:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise


def _driver_node(ray) -> str:
    """The driver's Ray node: a point on another node sends its files back (execute_point)."""
    return ray.get_runtime_context().get_node_id()


def _secs(v) -> str:
    return "-" if v is None else f"{v:.1f} s"
