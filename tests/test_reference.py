"""The sine reference's static curve (issue 7, the DeePC comparison's reference): a static sweep
through the firmware, and X = f(Z), u = g(Z) through its settled points."""

from __future__ import annotations

import numpy as np
import pytest

from host.control.reference import SineReference, with_static_curve, workspace_from_data
from host.loop.sweep import static_sweep
from host.errors import SoftLoopError
from host.learn.errors import DataError

U_MAX = 6e5


def _z(u):  # the synthetic arm's settled z: linear in the input
    return -0.37 + 0.2 * (np.asarray(u, float) / U_MAX)


def _x(z):  # its settled x: a smooth curve in z
    d = np.asarray(z, float) + 0.37
    return 0.6 * d + 1.5 * d * d


def _babbling_ws(offset=0.002, n=2000, seed=0):
    """A workspace from 'babbling' whose tip is ``offset`` beside the settled curve in x (a moving
    arm's curve)."""
    u = np.random.default_rng(seed).uniform(0.0, U_MAX, (n, 1))
    z = _z(u[:, 0])
    y = np.column_stack([_x(z) + offset, z])
    return workspace_from_data([u], [y], ["tip_x", "tip_z"])


def _sweep(levels=13, u_hi=U_MAX, down_dx=1e-4):
    grid = np.linspace(0.0, u_hi, levels)
    us, ys, dirs = [], [], []
    for u, d in [(u, "up") for u in grid] + [(u, "down") for u in grid[-2::-1]]:
        z = float(_z(u))
        us.append([float(u)])
        ys.append([float(_x(z)) + (down_dx if d == "down" else 0.0), z])
        dirs.append(d)
    return {"u": us, "y": ys, "direction": dirs, "output_names": ["tip_x", "tip_z"], "settle_s": 4.0, "average_s": 1.0}


def test_static_curve_puts_the_reference_on_the_settled_points():
    ws = _babbling_ws(offset=0.002)
    out = with_static_curve(ws, _sweep(down_dx=1e-4))
    c = out["curve"]
    assert c["levels"] == 13 and c["source"] == "static sweep"
    assert c["hysteresis_max_m"] == pytest.approx(1e-4, rel=1e-6)  # the up / down difference
    # the babbling's cubic is the settled curve + 2 mm (a quadratic: the cubic fits it exactly),
    # the curve the mean of the up and down visits (+0.05 mm)
    assert c["cubic_offset_mean_m"] == pytest.approx(0.002 - 5e-5, abs=1e-5)
    assert c["cubic_offset_max_m"] == pytest.approx(0.002 - 5e-5, abs=1e-5)
    assert out["z_lo"] == ws["z_lo"] and out["z_hi"] == ws["z_hi"]  # the sinusoid's range is the data's
    ref, old = SineReference(out, period_s=100.0), SineReference(ws, period_s=100.0)
    # exact at the sweep's levels (the mean of each level's up and down visits; the top one is
    # visited once) ...
    z = np.asarray(c["z"])
    assert ref.x_of_z(z) == pytest.approx(_x(z) + np.r_[[5e-5] * 12, 0.0], abs=1e-12)
    # ... and close between them, over the whole sinusoid; the old reference is the cubic (+2 mm)
    for t in np.linspace(0.0, 100.0, 41):
        y, y_old = ref(t), old(t)
        assert y[1] == y_old[1]  # the same z(t)
        assert abs(y[0] - (_x(y[1]) + 5e-5)) < 1e-5
        assert y_old[0] - _x(y[1]) == pytest.approx(0.002, abs=1e-7)
        # the feed-forward is the sweep's input map: linear data, so pchip is exact
        assert ref.feedforward(t)[0] == pytest.approx((y[1] + 0.37) / 0.2 * U_MAX, rel=1e-9)
    assert "static sweep" in ref.describe()["curve"] and "cubic" in old.describe()["curve"]
    lo, hi = ref.z_span()
    zs = [ref.z(t) for t in np.linspace(0.0, 100.0, 401)]
    assert lo == pytest.approx(min(zs), abs=1e-6) and hi == pytest.approx(max(zs), abs=1e-6)


def test_static_curve_refuses_sweeps_it_cannot_use():
    ws = _babbling_ws()
    sw = _sweep()
    bad = dict(sw, y=[list(r) for r in sw["y"]])
    bad["y"][3][1], bad["y"][4][1] = bad["y"][4][1], bad["y"][3][1]  # z no longer rises with u
    with pytest.raises(DataError, match="not monotone"):
        with_static_curve(ws, bad)
    nan = dict(sw, y=[list(r) for r in sw["y"]])
    nan["y"][5][0] = float("nan")
    with pytest.raises(DataError, match="non-finite"):
        with_static_curve(ws, nan)
    with pytest.raises(DataError, match="at least 4"):
        with_static_curve(ws, _sweep(levels=3))
    with pytest.raises(DataError, match="widen the sweep"):  # up to 2e5 Pa: z stops short of the sinusoid
        with_static_curve(ws, _sweep(u_hi=2e5))
    with pytest.raises(DataError, match="do not fit"):
        with_static_curve(ws, dict(sw, y=[r + [0.0] for r in sw["y"]]))
    with pytest.raises(DataError, match="not a static sweep"):
        with_static_curve(ws, {"u": sw["u"]})


def test_static_sweep_through_the_firmware_measures_the_settled_curve():
    from host.loop.session import Session

    sw = static_sweep("planar_arm", u_range=(0.0, 6e5), levels=5, settle_s=3.0, average_s=0.5)
    assert sw["direction"] == ["up"] * 5 + ["down"] * 4
    u = np.asarray(sw["u"])[:, 0]
    y = np.asarray(sw["y"])
    assert u[:5] == pytest.approx(np.linspace(0.0, 6e5, 5)) and u[5:] == pytest.approx(u[3::-1])
    assert sw["output_names"] == ["tip_x", "tip_z"]
    assert np.all(np.diff(y[:5, 1]) > 0.005) and np.all(np.diff(y[:5, 0]) > 0.005)  # more pressure: higher, further
    for i in range(4):  # the up and the down visit of a level agree: the arm had settled
        assert np.hypot(*(y[i] - y[8 - i])) < 1e-3
    # the level at 300 kPa against a hold three times as long
    with Session("planar_arm") as s:
        s.set_inputs([3e5])
        s.advance(10.0)
        tip = np.asarray(s.tip_position())
    assert np.hypot(*(y[2] - tip)) < 5e-4
    with pytest.raises(DataError, match="at least 4 levels"):
        static_sweep("planar_arm", levels=3)
    with pytest.raises(SoftLoopError, match="one-input robot"):
        static_sweep("eight_chamber_arm", levels=4, settle_s=0.1, average_s=0.1)
