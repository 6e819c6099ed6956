"""Files written whole or not at all: a temporary file beside the target, renamed into place.

Every writer of the host stack (datasets, logs, metrics, models, headers, plots) goes through
:func:`atomic_file`, so a failed or interrupted write never leaves a partial file, and the file
gets the permissions of an ordinary ``open`` (0666 less the umask; ``mkstemp`` alone would give
0600, unreadable by anyone else).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_file", "atomic_write_bytes", "atomic_write_text", "save_figure"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_file(path, mode: str = "wb", durable: bool = False, **open_kw):
    """``with atomic_file(path, "w") as f: ...``: ``f`` is a temporary file in ``path``'s folder
    (created if missing); on a clean exit it is renamed onto ``path``, on an exception removed.
    ``durable`` also fsyncs it before the rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **open_kw) as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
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
