"""The atomic writer and the rescue of results (host/fileio.py): only a regular file is ever
replaced (a device node, a FIFO or a folder at the target is refused and left as it was), a
symlink is written through, every OSError becomes one OutputError naming the file, and a set of
results that cannot be written where asked lands in a rescue folder that the error names.

We run as root, so permission bits do not stop a write: the failing paths are below a regular
file (ENOTDIR), under /proc, or an os.replace / os.open monkeypatched to raise ENOSPC."""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import pytest

from host.errors import OutputError
from host.fileio import atomic_file, atomic_write_text, check_target, check_writable, rescue_dir, write_results


def _fail_under(monkeypatch, folder: Path, err=errno.ENOSPC):
    """os.replace and os.open(O_CREAT) raise ``err`` for paths in ``folder``; elsewhere they work."""
    real_replace, real_open = os.replace, os.open

    def replace(src, dst, *a, **kw):
        if str(dst).startswith(str(folder)):
            raise OSError(err, os.strerror(err), str(dst))
        return real_replace(src, dst, *a, **kw)

    def open_(path, *a, **kw):
        if str(path).startswith(str(folder)) and a and a[0] & os.O_CREAT:
            raise OSError(err, os.strerror(err), str(path))
        return real_open(path, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(os, "open", open_)


def test_writes_whole_with_open_permissions(tmp_path):
    p = atomic_write_text(tmp_path / "a" / "f.txt", "hello\n")
    assert p.read_text() == "hello\n"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o666 & ~umask
    assert sorted(x.name for x in p.parent.iterdir()) == ["f.txt"]


def test_a_device_node_is_refused_and_left_alone(tmp_path):
    dev = tmp_path / "null"
    os.mknod(dev, 0o600 | stat.S_IFCHR, os.makedev(1, 3))  # our own /dev/null twin, never the real one
    before = os.stat(dev)
    with pytest.raises(OutputError, match=r"null: it is a device node, not a regular file"):
        atomic_write_text(dev, "x")
    after = os.stat(dev)
    assert stat.S_ISCHR(after.st_mode) and (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["null"]  # no temporary file left


def test_a_fifo_and_a_folder_are_refused(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    ino = os.stat(fifo).st_ino
    with pytest.raises(OutputError, match="it is a FIFO"):
        atomic_write_text(fifo, "x")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and os.stat(fifo).st_ino == ino
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="it is a folder"):
        atomic_write_text(tmp_path / "d", "x")
    with pytest.raises(OutputError, match="it is a FIFO"):
        check_target(fifo)  # the check before a long job says the same


def test_a_symlink_is_written_through(tmp_path):
    target = tmp_path / "real.txt"
    target.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new"
    dangling = tmp_path / "dangling.txt"
    dangling.symlink_to(tmp_path / "sub" / "made.txt")
    atomic_write_text(dangling, "made")
    assert (tmp_path / "sub" / "made.txt").read_text() == "made" and dangling.is_symlink()
    # a link to a device node is refused like the node
    os.mknod(tmp_path / "dev", 0o600 | stat.S_IFCHR, os.makedev(1, 3))
    (tmp_path / "devlink").symlink_to(tmp_path / "dev")
    with pytest.raises(OutputError, match="device node"):
        atomic_write_text(tmp_path / "devlink", "x")
    assert stat.S_ISCHR(os.stat(tmp_path / "dev").st_mode)


def test_a_path_below_a_file_and_proc_are_one_error_naming_the_path(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match=r"cannot write .*file/sub/out\.txt: Not a directory"):
        atomic_write_text(f / "sub" / "out.txt", "x")
    with pytest.raises(OutputError, match=r"cannot write .*file.*is a file, not a folder"):
        check_writable(f)
    with pytest.raises(OutputError, match="/proc/softloop-test"):
        check_writable("/proc/softloop-test")


def test_a_full_disk_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "m.h"
    p.write_text("old")
    _fail_under(monkeypatch, tmp_path / "m.h")
    with pytest.raises(OutputError, match=r"m\.h: No space left on device \(free some space"):
        with atomic_file(p, "w") as fh:
            fh.write("new")
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["m.h"]


def test_check_writable_leaves_nothing_behind(tmp_path):
    assert check_writable(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert list((tmp_path / "a" / "b").iterdir()) == []


def test_write_results_rescues_every_file_and_says_where(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    out = tmp_path / "out"
    _fail_under(monkeypatch, out)
    writers = {"log.csv": lambda p: atomic_write_text(p, "t,p\n0,1\n"),
               "metrics.json": lambda p: atomic_write_text(p, "{}\n")}
    with pytest.raises(OutputError) as ei:
        write_results(out, writers, "run's files")
    msg = str(ei.value)
    rescue = ei.value.rescued
    assert rescue is not None and rescue.parent == tmp_path and rescue.name.startswith("softloop-rescue-")
    assert "No space left on device" in msg and str(out) in msg and str(rescue) in msg and "\n" not in msg
    assert (rescue / "log.csv").read_text() == "t,p\n0,1\n" and (rescue / "metrics.json").read_text() == "{}\n"


def test_write_results_says_when_the_rescue_failed_too(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    _fail_under(monkeypatch, tmp_path)  # the output and $TMPDIR both full
    with pytest.raises(OutputError, match="could not be rescued either .* they are lost"):
        write_results(tmp_path / "out", {"a.txt": lambda p: atomic_write_text(p, "x")})


def test_write_results_writes_where_asked_when_it_can(tmp_path):
    got = write_results(tmp_path / "o", {"a.txt": lambda p: atomic_write_text(p, "a")})
    assert got == {"a.txt": tmp_path / "o" / "a.txt"} and got["a.txt"].read_text() == "a"


def test_rescue_dir_reads_tmpdir_now_and_never_reuses_a_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    d = rescue_dir()
    assert d.parent == tmp_path and not d.exists()
    d.mkdir()
    assert rescue_dir() != d
