"""The serial-socket link spins briefly, then blocks, at both ends -- and lockstep is unchanged.

fw_emu's spin (``SOFTLOOP_EMU_SPIN_US``, link.h's SL_LINK_SPIN_NS_DEFAULT) and the host bus's
(``FramedSerialBus.spin_s``, at most ``SPIN_READS_MAX`` reads) only decide how each end waits
for the other: the runs are the same, tick for tick, whatever they are. No timing is asserted.
"""

from __future__ import annotations

import os
import socket
import subprocess
import threading

import numpy as np
import pytest

from host.errors import LinkError
from host.protocol import serial_bus
from host.protocol.framing import encode_frame
from host.protocol.serial_bus import SPIN_READS_MAX, SPIN_S_SOCKET, FramedSerialBus
from host.target.emulator import find_fw_emu


def _run(monkeypatch, fw_spin_us, host_spin_s):
    from host.loop.runner import RunConfig, run_hil

    monkeypatch.setenv("SOFTLOOP_EMU_SPIN_US", str(fw_spin_us))
    orig = FramedSerialBus.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        if self._sock is not None and host_spin_s is not None:
            self.spin_s = host_spin_s

    monkeypatch.setattr(FramedSerialBus, "__init__", init)
    res = run_hil(RunConfig(robot="planar_arm", link="serial-socket", duration_s=0.4, seed=3))
    monkeypatch.setattr(FramedSerialBus, "__init__", orig)
    return res


def test_lockstep_runs_are_the_same_whatever_either_end_spins(monkeypatch):
    base = _run(monkeypatch, 0, 0.0)  # both ends block at once
    for fw_us, host_s in ((5, None), (2000, 0.002)):  # a short spin; a long spin at both ends
        other = _run(monkeypatch, fw_us, host_s)
        assert other.metrics["frames_dropped"] == base.metrics["frames_dropped"] == 0
        assert set(other.log) == set(base.log)
        for k in base.log:  # bit for bit (NaN where the board had sent no telemetry yet)
            np.testing.assert_array_equal(np.asarray(other.log[k]), np.asarray(base.log[k]), err_msg=k)


@pytest.mark.parametrize("bad", ["abc", "-1", "1000001", "5us"])
def test_fw_emu_refuses_a_bad_spin_before_it_opens_the_link(bad):
    env = dict(os.environ, SOFTLOOP_EMU_SPIN_US=bad)
    p = subprocess.run([str(find_fw_emu()), "--serial", "socket", "--lockstep"], env=env,
                       capture_output=True, text=True, timeout=10)
    assert p.returncode == 2 and p.stdout == ""
    assert "SOFTLOOP_EMU_SPIN_US must be microseconds, 0..1000000" in p.stderr and bad in p.stderr


def test_host_spin_is_short_and_bounded_then_it_blocks(tmp_path, monkeypatch):
    path = str(tmp_path / "s.sock")
    lsock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    lsock.bind(path)
    lsock.listen(1)
    bus = FramedSerialBus(f"unix:{path}")
    peer, _ = lsock.accept()
    try:
        assert bus.spin_s == SPIN_S_SOCKET <= 20e-6  # a few microseconds by default
        bus.spin_s = 10.0  # a spin far longer than the wait: the read count still bounds it
        reads = []
        real_read = os.read

        def counting_read(fd, n):
            if fd == bus._fd:
                reads.append(fd)
            return real_read(fd, n)

        monkeypatch.setattr(serial_bus.os, "read", counting_read)
        t = threading.Timer(0.2, lambda: peer.sendall(encode_frame(0x101, bytes(8), 0)))
        t.start()
        got = bus.recv_frame(5.0)  # the spin gives up, select sleeps until the frame comes
        t.join()
        assert got == (0x101, bytes(8))
        assert len(reads) <= SPIN_READS_MAX + 1  # the spin's reads, then one after select
        # several frames in one write (the lockstep loop's batch) arrive as separate frames
        bus.spin_s = 0.0
        bus.send_frames([(0x100, b"\x01" * 7), (0x102, b"\x02" * 8)])
        data = b""
        while data.count(b"\x00") < 4:
            data += peer.recv(256)
        assert data == encode_frame(0x100, b"\x01" * 7, 0) + encode_frame(0x102, b"\x02" * 8, 1)
        bus.send_frame(0x100, b"\x03" * 7)
        assert peer.recv(256) == encode_frame(0x100, b"\x03" * 7, 2)  # the sequence runs on
    finally:
        bus.shutdown()
        peer.close()
        lsock.close()


def test_a_socket_bound_before_it_listens_is_connected_once_it_listens(tmp_path):
    # QEMU's -serial unix:...,server=on binds the file, then listens: a client that connects in
    # between is refused (the CI failure of stop 26). The bus retries "refused" until listen.
    path = str(tmp_path / "late.sock")
    lsock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    lsock.bind(path)
    t = threading.Timer(0.2, lambda: lsock.listen(1))
    t.start()
    try:
        bus = FramedSerialBus(f"unix:{path}", connect_timeout_s=5.0)
        peer, _ = lsock.accept()
        peer.sendall(encode_frame(0x101, bytes(range(8)), 0))
        msg = bus.recv(timeout=2.0)
        assert msg is not None and msg.arbitration_id == 0x101 and bytes(msg.data) == bytes(range(8))
        bus.shutdown()
        peer.close()
    finally:
        t.cancel()
        lsock.close()


def test_a_socket_that_never_listens_fails_after_the_timeout_and_a_missing_one_at_once(tmp_path):
    path = str(tmp_path / "deaf.sock")
    lsock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    lsock.bind(path)
    try:
        with pytest.raises(LinkError, match=r"deaf\.sock: Connection refused \(retried for 0.3 s\)"):
            FramedSerialBus(f"unix:{path}", connect_timeout_s=0.3)
    finally:
        lsock.close()
    with pytest.raises(LinkError, match=r"nowhere\.sock: No such file or directory$"):
        FramedSerialBus(f"unix:{tmp_path / 'nowhere.sock'}", connect_timeout_s=5.0)
