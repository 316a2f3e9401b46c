"""Fake-hardware bus: layout and DBC, lockstep streaming, faults, refusals, closed loop."""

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
    assert L.decode_setpoint(L.encode_setpoint(0x0F, 0.123456, 7)) == (0x0F, 0.123456, 7)
    for bad in (math.nan, math.inf, 2200.0):
        with pytest.raises(EncodingError):
            L.encode_setpoint(0x0F, bad, 1)
    with pytest.raises(EncodingError, match="sequence = 256 does not fit an unsigned 8-bit field"):
        L.encode_setpoint(0x0F, 0.1, 256)
    with pytest.raises(EncodingError, match="controlword"):
        L.encode_setpoint(-1, 0.1, 1)


def test_shipped_dbc_is_the_layout_and_cantools_decodes_it():
    assert DBC.read_text() == dbc_text(6)
    db = cantools.database.load_file(DBC)
    assert db.get_message_by_frame_id(L.REPLY_BASE + 4).decode(L.encode_reply(0x27, -0.25, 9, 0)) == {
        "Statusword_4": 0x27,
        "Actual_4": -250000,
        "SequenceEcho_4": 9,
        "ErrorRegister_4": 0,
    }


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


def test_independent_cantools_decoder_agrees_with_the_log(stewart, tmp_path):
    robot, _, q = stewart
    drives, streamer = _bus(robot)
    with drives, streamer:
        log = streamer.stream(q[:100], 0.004)
    path = tmp_path / "frames.log"
    log.write_candump(path)
    db = cantools.database.load_file(DBC)
    targets, actual, echo = {}, {}, {}
    for msg in can.LogReader(str(path)):
        m = db.get_message_by_frame_id(msg.arbitration_id)
        d = m.decode(msg.data)
        if m.name.startswith("SETPOINT_") and d[f"Controlword_{m.name[9:]}"] == 0x0F:
            targets.setdefault(d[f"Sequence_{m.name[9:]}"], {})[int(m.name[9:])] = d[f"Target_{m.name[9:]}"]
        elif m.name.startswith("REPLY_"):
            n = int(m.name[6:])
            echo.setdefault(n, []).append(d[f"SequenceEcho_{n}"])
            actual.setdefault(n, []).append(d[f"Actual_{n}"])
    for k in range(100):  # trajectory set-points carry sequence k + 1
        for n in range(1, 7):
            assert targets[k + 1][n] == round(log.commanded[k, n - 1] * 1e6)
    for n in range(1, 7):
        streamed = [round(a * 1e6) for a in log.actual[:, n - 1]]
        assert actual[n][-100:] == streamed and echo[n][-100:] == list(range(1, 101))


@pytest.mark.parametrize(
    "fault, check",
    [
        (Fault("drop_setpoint", 3, 60, 2), "lost2"),
        (Fault("drop_reply", 2, 60, 1), "lost1"),
        (Fault("drop_reply", 2, 60, 3), "watchdog"),
        (Fault("delay_reply", 1, 60, 2), "late2"),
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
    if check.startswith("lost"):
        n = int(check[-1])
        assert c["lost"] == n and c["not sent"] == 0 and (log.outcome[k0 : k0 + n, axis] == LOST).all()
    elif check == "late2":
        assert c["late"] == 2 and (log.outcome[k0 : k0 + 2, axis] == LATE).all() and log.stopped_at is None
    elif check == "watchdog":
        assert log.stopped_at == k0 + 2 and "no reply from leg2_actuator for 3 periods" in log.events[-1][1]
    elif check == "emcy":
        assert log.stopped_at == k0
        assert any("EMCY from node 4: 0xff01" in e for _, e in log.events)
        assert (log.outcome[k0 + 1 :] == NOT_SENT).all()
    elif check == "heartbeat":
        assert log.stopped_at is not None and "heartbeat lost from node(s) [5]" in log.events[-1][1]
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
