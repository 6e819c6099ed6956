"""A noisy wire for the fault-injection tests: a relay between the host and fw_emu's pty.

    python tests/fault_link_proxy.py FW_PTY RATE_BYTES_PER_S SEED [MAX_S [QUIET_S]]

opens a new pty pair, prints the path the host should open on its first stdout line, and
relays bytes both ways between it and FW_PTY. Between the chunks it relays it writes random
garbage into each direction at RATE bytes per second of wall time (a noise burst on an idle
line: garbage lands between the sender's writes, as on a UART between frames). It exits when
stdin closes (the test ends) or after MAX_S seconds (default 120: bounded whatever happens);
the noise starts after QUIET_S seconds (default 0). On exit it prints ``garbage_to_fw garbage_to_host`` (bytes written) on stderr. Local only: two ptys.
"""

from __future__ import annotations

import os
import random
import select
import sys
import time
import tty


def main(argv: list[str]) -> int:
    fw_path, rate, seed = argv[0], float(argv[1]), int(argv[2])
    max_s = float(argv[3]) if len(argv) > 3 else 120.0
    quiet_s = float(argv[4]) if len(argv) > 4 else 0.0
    rng = random.Random(seed)
    fw = os.open(fw_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fw)
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    print(os.ttyname(slave), flush=True)
    t0 = time.monotonic()
    owed = {fw: 0.0, master: 0.0}  # garbage owed to each destination
    sent = {fw: 0, master: 0}
    last = t0
    stdin = sys.stdin.fileno()

    def write_all(fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(fd, view):]
            except BlockingIOError:
                select.select([], [fd], [], 0.01)

    def noise(fd: int) -> None:
        n = int(owed[fd])
        if n > 0:
            n = min(n, 4096)
            write_all(fd, rng.randbytes(n))
            owed[fd] -= n
            sent[fd] += n

    while time.monotonic() - t0 < max_s:
        r, _, _ = select.select([master, fw, stdin], [], [], 0.002)
        now = time.monotonic()
        for fd in owed:
            if now - t0 >= quiet_s:
                owed[fd] += rate * (now - last)
        last = now
        if stdin in r and not os.read(stdin, 1024):
            break
        for src, dst in ((master, fw), (fw, master)):
            if src in r:
                try:
                    data = os.read(src, 65536)
                except (BlockingIOError, OSError):
                    data = b""
                if data:
                    noise(dst)  # the garbage goes before this chunk: between two writes
                    write_all(dst, data)
        if not r:
            noise(fw)
            noise(master)
    print(sent[fw], sent[master], file=sys.stderr, flush=True)
    os.close(slave)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
