"""The tendon arm on CiA 402 drives (maxon EPOS4, profile position) instead of the firmware's motor loop.

Four simulated drives (``canopen.LocalNode`` s, :mod:`host.loop.cia402_sim`) on python-can's
virtual bus, commanded by the CANopen master of :mod:`host.target.cia402` through a
:class:`~host.loop.session.Session` (``link="epos4"``), the simulated arm moving under them in
lockstep. Checked: the SDO configuration read back (the master's reads and the drives' own
dictionaries), the state machine's statusword sequence, a position run against the same run
through the firmware's motor loop (fw_emu), a drive whose heartbeat stops and one whose EMCY
arrives (the run stops with one line naming the node and the cause, the other drives quick
stopped, then disabled when the session closes), and the CLI's exit status for a failed run.
Real EPOS4 drives are not tested here (no CAN hardware on this machine).
"""

from __future__ import annotations

import numpy as np
import pytest

from host.loop.session import Session
from host.target.cia402 import SW, DriveFault, DriveSettings, DriveSilent, state_name

#: the inputs (extension, bend_x, bend_y) of the position run: rods px 0.5, py 3.0, mx 3.5, my 1.0 mm
TARGET_U = [2.0e-3, 1.5e-3, -1.0e-3]
RUN_S = 2.5        # the longest rod move (3.5 mm) takes ~1.5 s at 2.50 mm/s (drives) / ~1.4 s at 2.55 (firmware)
#: the drives' position window (0x6067, DriveSettings.position_window_m): "target reached" means the
#: encoder stayed within it for 10 ms; the encoder's increment is 6.5 nm
WINDOW_M = 2.0e-6


def _position_run(link: str) -> dict:
    """The TARGET_U run on ``link``: final rod errors (true rod positions), the tip, the time from
    which every rod stays within WINDOW_M, and the session's drive objects (drives only)."""
    with Session("tendon_arm", link=link) as s:
        rods = np.array(s.space.to_channels(TARGET_U))
        out = {"drives": getattr(s.fw, "master", None), "bank": getattr(s.plant, "drives", None)}
        s.set_inputs(TARGET_U)
        t_in = None
        for _ in range(int(round(RUN_S / 0.05))):
            s.advance(0.05)
            err = float(np.abs(np.array(s.plant.channel_values()) - rods).max())
            t_in = (t_in or s.t) if err <= WINDOW_M else None
        true = np.array(s.plant.channel_values())
        out.update(rod_err_m=np.abs(true - rods), true=true, tip=np.array(s.tip_position()),
                   reported=np.array([s.fw.tm.position_m[c] for c in range(4)]), rods=rods, t_within=t_in,
                   state=s.fw.tm.state)
        if out["drives"] is not None:
            out["report"] = s.fw.report()
            out["statusword"] = list(out["drives"].statusword)
            out["sim_od"] = {d.id: {(i, sub): d.get(i, sub) for i, sub, _, _ in out["drives"].settings.objects()}
                             for d in out["bank"].drives}
            out["pdo"] = {d.id: (d.rpdos, [(c, t, m) for c, t, m, _ in d.tpdos]) for d in out["bank"].drives}
    return out


@pytest.fixture(scope="module")
def drive_run():
    return _position_run("epos4")


def test_sdo_configuration_read_back(drive_run):
    master = drive_run["drives"]
    want = {(i, sub): v for i, sub, _, v in master.settings.objects()}
    assert want[(0x6060, 0)] == 1 and want[(0x6086, 0)] == 0   # profile position, trapezoidal
    for nid in (1, 2, 3, 4):
        back = master.config_readback[nid]
        assert {k: back[k] for k in want} == want                 # what the master read back by SDO
        assert drive_run["sim_od"][nid] == want                   # what the drive's own dictionary holds
        rpdos, tpdos = drive_run["pdo"][nid]
        assert rpdos == [(0x200 + nid, [(0x6040, 0, 16), (0x607A, 0, 32)])]
        assert tpdos == [(0x180 + nid, 1, [(0x6041, 0, 16), (0x6064, 0, 32)]),
                         (0x280 + nid, 10, [(0x606C, 0, 32), (0x60F4, 0, 32)])]
    # the profile at 98 % of the rod's no-load speed at 24 V (2.546 mm/s = 11,459 rpm of the motor)
    st = master.settings
    assert want[(0x607F, 0)] == 11459 and abs(want[(0x6081, 0)] - 0.98 * 11459) <= 1
    assert st.inc(1e-3) == 153600      # 2048 increments a turn, 150:1, 2 mm lead: 6.5 nm each


def test_state_machine_sequence(drive_run):
    seq = drive_run["drives"].sequence
    for nid in (1, 2, 3, 4):
        # (controlword sent, statusword read back): remote bit 0x200 set throughout
        assert [(cw, sw) for cw, sw, _ in seq[nid]] == [(None, 0x0240), (0x06, 0x0221), (0x07, 0x0233), (0x0F, 0x0237)]
        assert [s for _, _, s in seq[nid]] == ["SWITCH_ON_DISABLED", "READY_TO_SWITCH_ON", "SWITCHED_ON",
                                               "OPERATION_ENABLED"]
    for sw in drive_run["statusword"]:   # at the end: enabled, target reached, no fault
        assert state_name(sw) == "OPERATION_ENABLED" and sw & SW.TARGET_REACHED and not sw & SW.FAULT
    rep = drive_run["report"]
    # one SYNC per 1 ms tick, a TPDO1 from every drive for each; one set-point each (the targets)
    assert rep["syncs"] == int(round(RUN_S / 1e-3)) and rep["tpdo1_received"] == [rep["syncs"]] * 4
    assert rep["setpoints_sent"] == 4 and rep["emcy"] == [] and rep["failure"] is None
    # the drives' own position loop follows the profile closely (a window of 0.5 mm would fault)
    assert max(rep["following_error_max_m"]) < 0.05e-3


def test_position_run_reaches_targets_as_the_firmware_does(drive_run):
    fw = _position_run("serial-socket")
    d = drive_run
    tip_diff = float(np.linalg.norm(d["tip"] - fw["tip"]))
    print(f"\ntargets (rods, mm) {np.round(d['rods'] * 1e3, 3).tolist()} after {RUN_S} s:\n"
          f"  EPOS4 drives (CiA 402 over the virtual bus): max rod error {d['rod_err_m'].max() * 1e6:.3f} um, "
          f"within {WINDOW_M * 1e6:g} um from t = {d['t_within']} s, tip {np.round(d['tip'] * 1e3, 4).tolist()} mm\n"
          f"  firmware motor loop (fw_emu):                max rod error {fw['rod_err_m'].max() * 1e6:.3f} um, "
          f"within {WINDOW_M * 1e6:g} um from t = {fw['t_within']} s, tip {np.round(fw['tip'] * 1e3, 4).tolist()} mm\n"
          f"  tip difference between the two: {tip_diff * 1e6:.3f} um")
    # every rod within the drives' position window (their "target reached" rule) on both back-ends
    assert d["rod_err_m"].max() <= WINDOW_M and fw["rod_err_m"].max() <= WINDOW_M
    assert d["t_within"] is not None and fw["t_within"] is not None
    # what the drives report (TPDO1) is their encoder: the true rod to one increment (6.5 nm; the
    # rods are still, so the tick between the SYNC's sample and the end adds nothing measurable)
    assert np.abs(d["reported"] - d["true"]).max() <= d["drives"].settings.m_per_inc
    # the tip: both arms' rods within 2 um of the same targets and still for > 0.4 s, and the tip
    # follows its rods within ~0.1 s (host.loop.node_rig, measured) with a gain of order one
    assert tip_diff <= 5 * WINDOW_M
    assert d["state"] == "PRESSURE" and fw["state"] == "PRESSURE"


def _stopped_states(bank):
    return {d.id: d.state for d in bank.drives}


def test_heartbeat_loss_stops_the_run():
    from host.loop import cia402_sim as sim

    s = Session("tendon_arm", link="epos4")
    bank = s.plant.drives
    try:
        s.set_inputs(TARGET_U)
        s.advance(0.2)
        t_fail = s.t
        bank.fail(3, "silent")
        with pytest.raises(DriveSilent) as err:
            s.advance(1.0)
        msg = str(err.value)
        print("\n" + msg)
        assert "\n" not in msg and msg.startswith("EPOS4 node 3 (rod mx) stopped answering: no heartbeat for")
        assert "consumer time 0.3 s" in msg and "quick stop sent to the other drives" in msg
        # found within the consumer time after its last heartbeat (100 ms period) went out
        assert t_fail < s.t <= t_fail + 0.3 + 0.1 + 2 * s.dt
        # the silent node is sent quick stop by its RPDO as well, which nothing can confirm
        assert s.fw.master.stopped == {1: "QUICK_STOP_ACTIVE", 2: "QUICK_STOP_ACTIVE", 4: "QUICK_STOP_ACTIVE",
                                       3: "QUICK_STOP_SENT_UNCONFIRMED"}
        assert s.fw.tm.state == "FAULT"
    finally:
        s.close()
    # closing the session disabled the drives that answer (disable voltage); node 3, whose
    # transmitter died, heard nothing either in this failure and still holds its last target
    states = _stopped_states(bank)
    assert states[1] == states[2] == states[4] == sim._SOD and states[3] == sim._OE


def test_emcy_following_error_stops_the_run():
    from host.loop import cia402_sim as sim

    s = Session("tendon_arm", link="epos4")
    bank = s.plant.drives
    try:
        bank.fail(2, "motor_open")     # rod py's motor leads cut: its demand runs away from it
        s.set_inputs(TARGET_U)
        with pytest.raises(DriveFault) as err:
            s.advance(1.5)
        msg = str(err.value)
        print("\n" + msg)
        assert "\n" not in msg and msg.startswith("EPOS4 node 2 (rod py) sent EMCY 0x8611 (following error")
        assert err.value.node == 2 and err.value.code == 0x8611
        # the demand leaves the stopped rod at the profile's 2.5 mm/s: 0.5 mm (the window) after ~0.27 s
        assert 0.2 < s.t < 0.5
        assert s.fw.master.stopped == {1: "QUICK_STOP_ACTIVE", 3: "QUICK_STOP_ACTIVE", 4: "QUICK_STOP_ACTIVE"}
        assert bank.drive(2).state == sim._FAULT and bank.drive(2).get(0x603F) == 0x8611
    finally:
        s.close()
    assert _stopped_states(bank)[1] == sim._SOD


def test_a_silent_host_faults_the_drives():
    """The other way round: the drives consume the master's heartbeat (0x1016, 300 ms); a host
    that stops sending it finds every drive in Fault (EMCY 0x8130) and stops the run."""
    from host.loop import cia402_sim as sim

    with Session("tendon_arm", link="epos4") as s:
        s.advance(0.15)
        s.heartbeat_on = False        # (the session's fault-test switch) the last one went at 0.1 s
        with pytest.raises(DriveFault) as err:
            s.advance(1.0)
        assert str(err.value).startswith("EPOS4 node 1 (rod px) sent EMCY 0x8130 (CANopen heartbeat error")
        assert 0.4 < s.t <= 0.1 + 0.3 + 0.002
        assert all(d.state == sim._FAULT for d in s.plant.drives.drives)
        assert set(s.fw.master.stopped.values()) == {"FAULT"}


def test_a_drive_that_does_not_answer_its_configuration_is_named():
    from host.hil_sim.robot_config import load_robot
    from host.loop.cia402_sim import SimDriveBank
    from host.loop.plant import make_simulator
    from host.protocol.bus import open_bus
    from host.target.cia402 import Cia402Master, DriveConfigError

    cfg = load_robot("tendon_arm")
    sim = make_simulator(cfg)
    bank = SimDriveBank(cfg, sim, "test-cia402-config")
    master = None
    try:
        bank.fail(3, "silent")
        master = Cia402Master(open_bus("virtual", "test-cia402-config"), DriveSettings.from_robot(cfg))
        with pytest.raises(DriveConfigError, match=r"^EPOS4 node 3 \(rod mx\) did not answer the SDO read of "
                                                   r"0x1000:00 device type on epos4:virtual"):
            master.configure()
        assert master.config_readback.keys() == {1, 2}   # configured (and read back) before it
    finally:
        if master is not None:
            master.close()
        bank.close()
        sim.close()


def test_cli_run_on_drives_stops_with_exit_1_on_an_emcy(tmp_path, monkeypatch, capsys):
    """``softloop run --drives epos4`` as a user calls it; an EMCY (thermal overload, injected into
    node 4 at 0.3 s) ends it with exit 1 and one line naming the node and the cause."""
    from host.cli import main
    from host.loop import cia402_sim as sim
    from host.loop.cia402_sim import DrivePlant

    step = DrivePlant.step

    def step_with_fault(self, dt):
        step(self, dt)
        if self.sim.time >= 0.3 and self.drives.drive(4).state != sim._FAULT:
            self.drives.fail(4, "emcy", code=0x4210)

    monkeypatch.setattr(DrivePlant, "step", step_with_fault)
    rc = main(["run", "--robot", "tendon_arm", "--drives", "epos4", "--duration", "1", "--out", str(tmp_path / "r"),
               "--can-log", "none", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert err[-1].startswith("softloop: error: EPOS4 node 4 (rod my) sent EMCY 0x4210 (thermal overload")
    assert "quick stop sent to the other drives (node 1 quick stop active, 2 quick stop active, 3 quick stop active)" \
        in err[-1]
    # bad input: a robot without motors, and an unknown drive family
    assert main(["run", "--robot", "planar_arm", "--drives", "epos4", "--duration", "1",
                 "--out", str(tmp_path / "p")]) == 1
    assert "planar_arm has no motors" in capsys.readouterr().err
    assert main(["run", "--robot", "tendon_arm", "--drives", "epos5", "--out", str(tmp_path / "q")]) == 1
    assert "--drives epos5: use epos4" in capsys.readouterr().err


def test_node_rig_runs_on_the_drives():
    """The Neural-ODE rig (softloop experiment node --drives epos4) on the drives: it settles on
    the drives' reported rod positions and reads the inputs back from them."""
    from host.loop.node_rig import NodeRig, motor_loop

    with motor_loop("epos4"), NodeRig("tendon_arm") as rig:
        assert rig.session.link == "epos4" and rig.session.fw.tm.state == "PRESSURE"
        u = np.array([1.0e-3, 0.5e-3, -0.5e-3])
        rig.set_inputs(u)
        took = rig.settle()
        # 1.5 mm on the longest rod at 2.5 mm/s: ~0.7 s, then the settle window (0.1 s)
        assert 0.6 < took < 1.2
        # every rod within the drives' position window: each input (a sum of +-1 rod maps) within it too
        assert np.abs(rig.measured_inputs() - u).max() <= WINDOW_M


def test_settings_follow_the_robot_file():
    from host.hil_sim.robot_config import load_robot

    st = DriveSettings.from_robot(load_robot("tendon_arm"))
    assert st.node_ids == [1, 2, 3, 4] and st.names == ["px", "py", "mx", "my"]
    assert st.consumer_ms == 300 and st.rpm(2e-3) == 9000
    # metres -> increments -> metres: to half an increment (6.5e-9 m / 2)
    assert st.metres(st.inc(3.5e-3)) == pytest.approx(3.5e-3, abs=3.3e-9)
