"""Files written whole or not at all: a temporary file beside the target, renamed into place.

Every writer of the host stack (datasets, logs, metrics, models, headers, plots) goes through
:func:`atomic_file`, so a failed or interrupted write never leaves a partial file, and the file
gets the permissions of an ordinary ``open`` (0666 less the umask; ``mkstemp`` alone would give
0600, unreadable by anyone else).

The writer only ever replaces a regular file: a device node (``/dev/null``), a FIFO, a socket or
a folder at the target is refused (:class:`~host.errors.OutputError`), never renamed over. A
symbolic link is written through: the file it points to is replaced and the link stays, as an
ordinary ``open(path, "w")`` would do. Any ``OSError`` of a write (a full or read-only disk, a
path below a regular file) becomes an ``OutputError`` naming the file and what to do.

Results that took a simulation to measure are not lost on a failed write:
:func:`check_writable` tries the output folder before the work starts, and
:func:`write_results` writes a set of files to the output folder or, if that fails, to a rescue
folder ``$TMPDIR/softloop-rescue-<time>-<pid>/`` and says where in its error.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
import time
from pathlib import Path

from host.errors import OutputError

__all__ = ["atomic_file", "atomic_write_bytes", "atomic_write_text", "check_target", "check_writable",
           "rescue_dir", "save_figure", "write_results"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _hint(e: OSError) -> str:
    return {errno.ENOSPC: "free some space or choose another output path",
            errno.EDQUOT: "free some space or choose another output path",
            errno.EROFS: "the file system is read-only: choose another output path",
            errno.EACCES: "no permission: choose a folder you can write",
            errno.EPERM: "no permission: choose a folder you can write",
            errno.ENOTDIR: "a part of the path is a file, not a folder: choose another output path",
            errno.EISDIR: "it is a folder: give a file name"}.get(e.errno, "choose another output path")


def _error(path, e: OSError) -> OutputError:
    return OutputError(f"cannot write {path}: {e.strerror or e} ({_hint(e)})", path=path)


def _target(path) -> Path:
    """The file a write to ``path`` replaces: a symlink's target (followed to the end); refuses a
    target that exists and is not a regular file."""
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return path
    except OSError as e:  # ENOTDIR: a part of the path is a file; EACCES; ...
        raise _error(path, e) from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a device node" if stat.S_ISCHR(st.st_mode)
                or stat.S_ISBLK(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise OutputError(f"cannot write {path}: it is {kind}, not a regular file; only a regular file is "
                          "replaced: give a file path", path=path)
    return path


def check_target(path) -> Path:
    """Before a long job that ends in writing ``path``: the target is a regular file or absent and
    its folder can be written; raises :class:`OutputError` naming it otherwise."""
    target = _target(path)
    check_writable(target.parent, name=target)
    return target


def check_writable(folder, name=None) -> Path:
    """Create ``folder`` (with its parents) and write, sync and remove a probe file in it, so a
    read-only, full or misnamed output folder is refused before a run, not after it. ``name``:
    the file the caller means to write there, for the message."""
    folder = Path(folder)
    what = f"{name} (folder {folder})" if name is not None else f"into {folder}"
    try:
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"cannot write {what}: {folder} is a file, not a folder; choose another output "
                              "path", path=folder)
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".softloop-probe.", suffix=".tmp")
        try:
            os.write(fd, b"\0" * 4096)
            os.fsync(fd)
        finally:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    except OSError as e:
        raise OutputError(f"cannot write {what}: {e.strerror or e} ({_hint(e)})", path=folder) from None
    return folder


@contextlib.contextmanager
def atomic_file(path, mode: str = "wb", durable: bool = False, **open_kw):
    """``with atomic_file(path, "w") as f: ...``: ``f`` is a temporary file in ``path``'s folder
    (created if missing); on a clean exit it is renamed onto ``path``, on an exception removed.
    ``durable`` also fsyncs it before the rename. Refuses a target that is not a regular file
    (writes through a symlink); an ``OSError`` on the way becomes an :class:`OutputError`."""
    path = _target(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    except OSError as e:
        raise _error(path, e) from None
    try:
        with os.fdopen(fd, mode, **open_kw) as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _error(path, exc) from None
        raise


def atomic_write_bytes(path, data: bytes) -> Path:
    with atomic_file(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path, text: str, encoding: str = "utf-8", newline: str | None = None) -> Path:
    with atomic_file(path, "w", encoding=encoding, newline=newline) as f:
        f.write(text)
    return Path(path)


def save_figure(fig, path, dpi: int = 100) -> Path:
    """A matplotlib figure as a PNG, atomically; the figure is closed either way."""
    import matplotlib.pyplot as plt

    try:
        with atomic_file(path, "wb") as f:
            fig.savefig(f, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return Path(path)


def rescue_dir() -> Path:
    """A new folder for results that could not be written where asked:
    ``$TMPDIR/softloop-rescue-<YYYYmmdd-HHMMSS>-<pid>`` (``$TMPDIR`` read now, default /tmp)."""
    base = Path(os.environ.get("TMPDIR") or tempfile.gettempdir())
    d = base / f"softloop-rescue-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    n = 0
    while d.exists():
        n += 1
        d = d.with_name(f"{d.name.rsplit('.', 1)[0]}.{n}")
    return d


def write_results(folder, writers: dict, what: str = "results") -> dict:
    """Write a run's files: ``writers`` maps a file name to ``fn(path)``; each goes to
    ``folder / name``. If any write fails, every file is written again to a fresh
    :func:`rescue_dir` and an :class:`OutputError` says what failed and where the files are
    (``rescued`` set); if the rescue fails too, the error says that. Returns {name: path}."""
    folder = Path(folder)
    try:
        for name, fn in writers.items():
            fn(folder / name)
        return {name: folder / name for name in writers}
    except OutputError as e:
        first = str(e)
    rescue = rescue_dir()
    try:
        for name, fn in writers.items():
            fn(rescue / name)
    except OutputError as e2:
        raise OutputError(f"{first}; the {what} could not be rescued either ({e2}): they are lost",
                          path=folder) from None
    raise OutputError(f"{first}; the {what} ({', '.join(writers)}) were written to {rescue} instead",
                      path=folder, rescued=rescue) from None
