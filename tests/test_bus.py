"""Fake-hardware bus: encoding and DBC, lockstep streaming, faults, refusals, closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
import torch

from pkpmp import LimitError, load_robot
from pkpmp.bus import EncodingError, FakeDrives, Fault, Streamer, dbc_text, run_pmp_on_bus
from pkpmp.bus import layout as L
from pkpmp.bus.streamer import LATE, LOST, NOT_SENT
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.pmp import PMPConfig, run_pmp

DBC = Path(__file__).resolve().parents[1] / "pkpmp" / "bus" / "pkpmp.dbc"


@pytest.fixture(scope="module")
def stewart():
    robot = load_robot("stewart_sim")
    cf = ClosedFormKinematics(robot)
    T = torch.as_tensor(robot.home_pose).clone()
    T[0] += 0.02
    T[5] += 0.1
    res = run_pmp(cf, cf.q_a(T), torch.as_tensor(robot.home_pose), PMPConfig(K=100.0, duration=2.0))
    return robot, cf, res.q_a[:, 0].numpy()  # 501 steps at 250 Hz


_CH = iter(range(10_000))


def _bus(robot, **kw):
    ch = f"test{next(_CH)}"
    drives = FakeDrives(robot, channel=ch, **kw)
    return drives, Streamer(robot, channel=ch, drives=drives)


def test_encoding_refuses_instead_of_wrapping():
    assert L.position_to_counts(0.123456) == 123456 and L.counts_to_position(-250000) == -0.25
    for bad in (math.nan, math.inf, 2200.0, -2200.0):
        with pytest.raises(EncodingError):
            L.position_to_counts(bad, "target")


def test_shipped_dbc_is_generated_from_the_eds_and_cantools_decodes_it():
    assert DBC.read_text() == dbc_text(6)
    db = cantools.database.load_file(DBC)
    tpdo = (0x27).to_bytes(2, "little") + (-250000).to_bytes(4, "little", signed=True)
    assert db.get_message_by_frame_id(L.TPDO1_BASE + 4).decode(tpdo) == {
        "Statusword_4": 0x27,
        "Position_Actual_Value_4": -250000,
    }
    rpdo = db.get_message_by_name("RPDO1_2")
    assert [s.name for s in rpdo.signals] == ["Controlword_2", "Target_Position_2"] and rpdo.length == 6


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_lockstep_250hz_six_axes_is_loss_free_and_every_reply_checks_out(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot)
    with drives, streamer:
        log = streamer.stream(q, 0.004)
    assert log.counts() == {"acked": q.size, "late": 0, "lost": 0, "not sent": 0, "total": q.size, "sent": q.size}
    assert (log.statusword & L.Statusword.MASK == L.Statusword.OPERATION_ENABLED).all()
    # The drives follow with their first-order lag (8 ms at 250 Hz): within a fraction of a millimetre.
    assert np.nanmax(np.abs(log.actual[1:] - log.commanded[:-1])) < 5e-4
    assert log.stopped_at is None and log.events == []


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_a_whole_run_decodes_the_same_by_cantools_and_by_the_mapping_read_back(stewart, tmp_path):
    """The candump log decoded twice, independently: by cantools with the DBC generated from the EDS, and by
    the PDO mappings the host read back from the drives by SDO; both find every set-point and reply."""
    robot, _, q = stewart
    drives, streamer = _bus(robot)
    with drives, streamer:
        log = streamer.stream(q, 0.004)
    path = tmp_path / "frames.log"
    log.write_candump(path)
    db = cantools.database.load_file(DBC)
    by_dbc: dict[int, list] = {}
    for msg in can.LogReader(str(path)):
        if L.TPDO1_BASE < msg.arbitration_id <= L.RPDO1_BASE + 6 and msg.arbitration_id not in range(0x187, 0x201):
            values = db.get_message_by_frame_id(msg.arbitration_id).decode(msg.data)
            by_dbc.setdefault(msg.arbitration_id, []).append(list(values.values()))
    by_mapping = {cob: [list(v.values()) for _, _, v in rows] for cob, rows in log.decoded_pdos().items()}
    assert by_dbc == by_mapping and len(by_mapping) == 12  # 6 RPDO1 + 6 TPDO1
    for n in range(1, 7):
        # The trajectory's set-points are the last RPDOs of each node, with controlword "enable operation".
        targets = by_mapping[L.RPDO1_BASE + n][-len(q) :]
        assert [t for t in targets if t[0] == L.Controlword.ENABLE_OPERATION] == targets
        assert [t[1] for t in targets] == [round(x * 1e6) for x in log.commanded[:, n - 1]]
        replies = by_mapping[L.TPDO1_BASE + n][-len(q) :]
        assert [r[1] for r in replies] == [round(a * 1e6) for a in log.actual[:, n - 1]]


@pytest.mark.parametrize(
    "fault, check",
    [
        (Fault("drop_setpoint", 3, 60, 2), "unseen"),
        (Fault("drop_setpoint", 3, 60, 10), "drive_watchdog"),
        (Fault("drop_reply", 2, 60, 1), "lost1"),
        (Fault("drop_reply", 2, 60, 3), "watchdog"),
        (Fault("delay_reply", 1, 60, 1), "late1"),
        (Fault("drive_fault", 4, 80), "emcy"),
        (Fault("heartbeat_loss", 5, 0, 10_000), "heartbeat"),
        (Fault("frozen_feedback", 6, 10, 10_000), "frozen"),
    ],
)
def test_fault_reactions_leave_no_unaccounted_setpoint(stewart, fault, check):
    robot, _, q = stewart
    drives, streamer = _bus(robot, faults=[fault])
    with drives, streamer:
        log = streamer.stream(q, 0.004)
    c = log.counts()
    assert c["acked"] + c["late"] + c["lost"] + c["not sent"] == c["total"] == q.size
    axis = fault.node - 1
    k0 = fault.frame - 4  # the enable sequence takes 4 SYNCs before the first set-point
    if check == "unseen":  # the drive answers every SYNC; a CiA 402 reply does not say which set-point it follows
        assert c["acked"] == c["total"] and log.stopped_at is None
    elif check == "drive_watchdog":  # ... but the drive's own watchdog faults after 5 SYNCs without an RPDO
        assert log.stopped_at is not None and any(
            "EMCY from node 3 (leg3_actuator): 0x8130" in e for _, e in log.events
        )
    elif check.startswith("lost"):
        n = int(check[-1])
        assert c["lost"] == n and c["not sent"] == 0 and (log.outcome[k0 : k0 + n, axis] == LOST).all()
    elif check == "late1":  # the reply of SYNC k0 comes with that of k0 + 1: the earlier one is late
        assert c["late"] == 1 and log.outcome[k0, axis] == LATE and log.stopped_at is None
    elif check == "watchdog":
        assert log.stopped_at == k0 + 2 and "no reply from node 2 (leg2_actuator) for 3 periods" in log.events[-1][1]
    elif check == "emcy":
        assert log.stopped_at == k0
        assert any("EMCY from node 4 (leg4_actuator): 0xff01" in e for _, e in log.events)
        assert (log.outcome[k0 + 1 :] == NOT_SENT).all()
    elif check == "heartbeat":
        assert log.stopped_at is not None and "heartbeat lost from node 5 (leg5_actuator)" in log.events[-1][1]
    elif check == "frozen":
        assert log.stopped_at is not None
        assert "leg6_actuator" in log.events[-1][1] or any("0x8611" in e for _, e in log.events)
    assert (log.outcome[: (log.stopped_at or len(q)) - 1] != NOT_SENT).all()


def test_fault_reset_re_enables_at_the_actual_position_without_a_jump(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot, faults=[Fault("drive_fault", 2, 100)])
    with drives, streamer:
        log = streamer.stream(q, 0.004, recover=True)
        held = drives.true_positions.copy()
        streamer._command_all(L.Controlword.ENABLE_OPERATION, periods=20)
        assert np.abs(drives.true_positions - held).max() < 2e-6  # holds where it stopped
    assert "re-enabled holding the actual position" in log.events[-1][1]
    assert (streamer.status & L.Statusword.MASK == L.Statusword.OPERATION_ENABLED).all()


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda q: q.__setitem__((50, 1), np.nan), "not finite"),
        (lambda q: q.__setitem__((50, 2), 0.9), "leg3_actuator = 900.0000 mm is outside"),
        (lambda q: q.__setitem__((slice(50, None), 0), q[50:, 0] + 0.01), "trajectory too fast: leg1_actuator"),
    ],
)
def test_bad_trajectories_are_refused_before_anything_is_sent(stewart, mutate, match):
    robot, _, q = stewart
    q = q.copy()
    mutate(q)
    drives, streamer = _bus(robot)
    with drives, streamer:
        with pytest.raises(LimitError, match=match):
            streamer.stream(q, 0.004)
        assert streamer.frames == [] and drives.sync_count == 0


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_closed_loop_with_lag_quantisation_and_geometry_error(stewart):
    from pkpmp.robot import designs, parse_robot

    robot, cf, _ = stewart
    d = designs.BUNDLED["stewart_sim"]()
    real = parse_robot(designs.LinearLegDesign(**{**d.__dict__, "base_radius": d.base_radius + 0.002}).urdf())
    T = torch.as_tensor(robot.home_pose).clone()
    T[1] -= 0.03
    drives, streamer = _bus(robot, real_robot=real, encoder_offsets=np.full(6, 0.001))
    with drives, streamer:
        res, log = run_pmp_on_bus(
            cf, cf.q_a(T), torch.as_tensor(robot.home_pose), PMPConfig(K=50.0, duration=3.0), streamer
        )
        tracker = drives.tracker_pose()
    assert res.status == ("ok",) and log.counts()["lost"] == 0
    # The drives report the target to encoder resolution ...
    assert (res.q_a[-1, 0] - cf.q_a(T)).abs().max() < 2e-6
    # ... but the real machine is elsewhere: geometry and offset errors of ~1-2 mm show up in the pose.
    assert 2e-4 < np.abs(tracker[:3] - T[:3].numpy()).max() < 5e-3


def test_faults_scripted_by_time_equal_frame_counts():
    assert Fault.parse("drive_fault:4:1.2s", period=0.004) == Fault("drive_fault", 4, 300, 1)
    assert Fault.parse("drop_reply:2:0.4s:0.012s", period=0.004) == Fault("drop_reply", 2, 100, 3)
    assert Fault.at_time("heartbeat_loss", 1, 2.0, 1.0, 0.002) == Fault("heartbeat_loss", 1, 1000, 500)
    with pytest.raises(Exception, match="write kind:node:frame"):
        Fault.parse("drive_fault:4")
