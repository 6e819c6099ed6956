"""host.loop.lockstep: the lockstep HIL loop advanced by a host controller."""

from __future__ import annotations

import math

import pytest

from host.errors import SoftLoopError
from host.loop.lockstep import LockstepSession


def test_pressure_session_follows_setpoints_and_closes():
    with LockstepSession("planar_arm") as s:
        assert s.n == 2 and not s.motor and s.t == 0.0
        rest = s.mocap()
        s.set_setpoints([2.0e5, 0.0])
        s.advance(2.0)
        assert s.k == 2000 and s.t == pytest.approx(2.0)
        assert s.state == "PRESSURE"
        assert s.fw.tm.pressure_pa[0] == pytest.approx(2.0e5, rel=0.03)
        tip = s.tip_position()
        assert tip[0] > rest[0] + 0.02  # the actuated chamber bends the arm toward +x
        assert math.dist(s.mocap(), tip) < 2e-3  # mocap: the true tip plus sub-mm noise
        with pytest.raises(SoftLoopError, match="2 channels"):
            s.set_setpoints([1e5])
        with pytest.raises(SoftLoopError, match="finite"):
            s.set_setpoints([float("nan"), 0.0])
        emu = s._emu
    assert s.sim is None and emu.proc.poll() is not None  # the firmware process is gone


def test_motor_session_moves_the_rods_through_the_firmware():
    with LockstepSession("tendon_arm") as s:
        assert s.motor and s.n == 4
        s.advance(0.5)
        x0 = s.tip_position()[0]
        s.set_inputs([0.0, 2e-3, 0.0])  # bend_x 2 mm of rod travel
        s.advance(2.0)
        assert s.state == "PRESSURE"
        assert s.tip_position()[0] - x0 > 3e-3
        rods = s.space.to_channels([0.0, 2e-3, 0.0])
        got = [s.fw.tm.position_m.get(c) for c in range(4)]
        assert got == pytest.approx(rods, abs=5e-5)  # the motor PID reached its rod set-points
