"""The CANopen stack: start-up (NMT, SDO configuration, PDO mapping) checked in the drives' own object
dictionaries, start-up failures (EDS, silent node, SDO abort, refused mapping), CANopen faults during
motion (reboot, bus-off), the closed loop's shared period, and the same code over SocketCAN (vcan)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import can
import numpy as np
import pytest
import torch

from pkpmp import load_robot
from pkpmp.bus import DRIVE_EDS, FakeDrives, Fault, Streamer, load_eds, run_pmp_on_bus, stream_trajectory
from pkpmp.bus import layout as L
from pkpmp.bus.dictionary import configured_layouts
from pkpmp.bus.master import AxisLimits, StreamError, interpolation_period
from pkpmp.bus.streamer import LOST
from pkpmp.errors import ConfigError, LimitError
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.pmp import PMPConfig, run_pmp

_CH = iter(range(10_000))


@pytest.fixture(scope="module")
def stewart():
    robot = load_robot("stewart_sim")
    cf = ClosedFormKinematics(robot)
    T = torch.as_tensor(robot.home_pose).clone()
    T[2] += 0.02
    res = run_pmp(cf, cf.q_a(T), torch.as_tensor(robot.home_pose), PMPConfig(K=100.0, duration=1.0))
    return robot, cf, res.q_a[:, 0].numpy()  # 251 steps at 250 Hz


def _bus(robot, drive_kw=None, **streamer_kw):
    ch = f"co{next(_CH)}"
    drives = FakeDrives(robot, channel=ch, **(drive_kw or {}))
    return drives, Streamer(robot, channel=ch, drives=drives, **streamer_kw)


def _sent_setpoints(frames) -> list:
    return [f for f in frames if f[1] == "tx" and L.RPDO1_BASE < f[2] <= L.RPDO1_BASE + 127]


def _edited_eds(tmp_path, old: str, new: str, name="vendor.eds") -> Path:
    text = DRIVE_EDS.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def test_start_up_configures_every_drive_as_its_dictionary_shows(stewart):
    """What the host wrote by SDO, read in each drive's own object dictionary (the slave side), and the
    mapping the host read back equal to the one computed from the EDS."""
    robot, _, _ = stewart
    drives, streamer = _bus(robot)
    with drives, streamer:
        streamer.configure(0.004)
        for d in drives.nodes:
            get = lambda i, s=0, d=d: drives._get(d, i, s)  # noqa: E731
            assert d.nmt == L.NMT.OPERATIONAL and get(0x6060) == L.CSP and get(0x1017) == 100
            assert (get(0x60C2, 1), get(0x60C2, 2)) == (4, -3) and drives.period(d) == pytest.approx(0.004)
            assert get(0x6065) == 10_000  # 10 mm following error window
            assert [get(0x1600, k) for k in range(3)] == [2, 0x60400010, 0x607A0020] and get(0x1400, 2) == 1
            assert [get(0x1A00, k) for k in range(3)] == [2, 0x60410010, 0x60640020] and get(0x1800, 2) == 1
            assert get(0x1401, 1) & 0x80000000 and get(0x1801, 1) & 0x80000000  # unused PDOs invalid
            rpdo, tpdo = configured_layouts(d.local.object_dictionary, d.node_id)
            assert streamer.master.layouts[rpdo.cob_id] == rpdo and streamer.master.layouts[tpdo.cob_id] == tpdo
        frames = streamer.frames
        # NMT reset of each node first, its boot-up, then SDO only, then NMT start; no PDO, no SYNC before.
        assert [(f[1], f[2], f[3]) for f in frames[:12]] == [
            frame for n in range(1, 7) for frame in (("tx", 0, bytes([0x81, n])), ("rx", 0x700 + n, b"\x00"))
        ]
        starts = [i for i, f in enumerate(frames) if f[2] == 0 and f[3][0] == L.NMT.START]
        assert len(starts) == 6 and not _sent_setpoints(frames) and drives.sync_count == 0
        assert all(f[2] == 0 or 0x700 < f[2] <= 0x77F or 0x580 < f[2] <= 0x67F for f in frames[: starts[0]])
        assert streamer.master.startup_time > 0


VENDOR_EDS = Path(__file__).parent / "data" / "eds" / "vendor_servo.eds"


def test_another_vendors_eds_per_node_is_configured_the_same_way(stewart):
    """Node 3 described by another layout (4 PDOs each way, all valid by default with other mappings,
    heartbeat off, more modes): the host maps it like the others and invalidates what it does not use."""
    robot, _, q = stewart
    eds = [DRIVE_EDS, DRIVE_EDS, VENDOR_EDS, DRIVE_EDS, DRIVE_EDS, DRIVE_EDS]
    drives, streamer = _bus(robot, {"eds": eds, "initial_reported": q[0]}, eds=eds)
    with drives, streamer:
        log = streamer.stream(q, 0.004)
        vendor = drives.nodes[2]
        assert len(vendor.local.rpdo.map) == 4 and drives._get(vendor, 0x1018, 1) == 0xABCD
        for k in (1, 2, 3):
            assert drives._get(vendor, 0x1400 + k, 1) & 0x80000000 and drives._get(vendor, 0x1800 + k, 1) & 0x80000000
        assert [drives._get(vendor, 0x1A00, k) for k in range(3)] == [2, 0x60410010, 0x60640020]
    c = log.counts()
    assert c["acked"] == c["total"] and log.stopped_at is None
    used = {f[2] for f in log.frames}
    assert not used & {base + 3 for base in (0x280, 0x300, 0x380, 0x400, 0x480, 0x500)}  # no PDO 2-4 of node 3


def test_interpolation_period_is_exact_or_refused():
    assert interpolation_period(0.004) == (4, -3) and interpolation_period(0.0025) == (25, -4)
    with pytest.raises(ConfigError, match="cannot be written as the interpolation time period"):
        interpolation_period(1e-7)


def test_nothing_is_sent_before_the_configuration_completes(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot)
    with drives, streamer:
        with pytest.raises(StreamError, match="not configured"):
            streamer.master.exchange(L.Controlword.ENABLE_OPERATION, q[0])
        assert streamer.frames == []


@pytest.mark.parametrize(
    "edit, match",
    [
        (None, "does not exist"),
        ("folder", "is a folder, not a file"),
        ("binary", "cannot be read as an EDS"),
        ("garbage", "cannot be read as an EDS"),
        ("empty", "describes no objects"),
        (("[6065]", "[6066]"), "lacks object 0x6065"),
        (
            (
                "[6041]\nParameterName=Statusword\nObjectType=0x7\nDataType=0x0006",
                "[6041]\nParameterName=Statusword\nObjectType=0x7\nDataType=0x0007",
            ),
            "0x6041 .*data type 0x0007",
        ),  # fmt: skip
    ],
)
def test_a_bad_eds_is_one_clear_error(tmp_path, stewart, edit, match):
    path = tmp_path / "drive.eds"
    if edit == "folder":
        path.mkdir()
    elif edit == "binary":
        path.write_bytes(bytes(range(256)) * 4)
    elif edit == "garbage":
        path.write_text("this is not\n an EDS [\n")
    elif edit == "empty":
        path.write_text("[FileInfo]\nFileName=x.eds\n")
    elif edit is not None:
        path = _edited_eds(tmp_path, *edit)
    with pytest.raises(ConfigError, match=match):
        load_eds(path, 1)
    with pytest.raises(ConfigError, match=match):
        Streamer(stewart[0], channel="bad-eds", drives=object(), eds=path)


def _start_up_refused(robot, q, match: str, drive_kw=None, **streamer_kw) -> None:
    """The stream fails at the start-up with ``match``, and not one set-point (nor a SYNC) went out."""
    drives, streamer = _bus(robot, drive_kw, **streamer_kw)
    with drives, streamer:
        with pytest.raises(ConfigError, match=match):
            streamer.stream(q, 0.004)
        assert not _sent_setpoints(streamer.frames) and drives.sync_count == 0


def test_an_eds_without_optional_objects_or_defaults_still_works_or_is_refused_up_front(tmp_path, stewart):
    """A drive whose EDS lacks the error code 0x603F still faults cleanly (EMCY); a PDO whose transmission
    type has no value is one the host invalidates; a TPDO1 mapping with one entry is refused by load_eds."""
    robot, _, q = stewart
    no_error_code = _edited_eds(tmp_path, "[603F]", "[2FFF]", "no_603f.eds")
    drives, streamer = _bus(robot, {"eds": no_error_code, "faults": [Fault("drive_fault", 2, 50)]}, eds=no_error_code)
    with drives, streamer:
        log = streamer.stream(q, 0.004)
    assert log.stopped_at == 46 and any("EMCY from node 2 (leg2_actuator): 0xff01" in e for _, e in log.events)
    text = DRIVE_EDS.read_text()
    at = text.index("[1801sub2]")
    no_value = tmp_path / "no_value.eds"
    no_value.write_text(text[:at] + text[at:].replace("DefaultValue=255", "DefaultValue=", 1))
    drives, streamer = _bus(robot, {"eds": no_value, "initial_reported": q[0]}, eds=no_value)
    with drives, streamer:
        assert streamer.stream(q, 0.004).counts()["acked"] == q.size
    one_entry = _edited_eds(tmp_path, "[1A00sub2]", "[1A00sub9]", "one_entry.eds")
    with pytest.raises(ConfigError, match="lacks object 0x1A00 sub 2 \\(TPDO1 second mapped object\\)"):
        load_eds(one_entry, 1)


def test_a_node_that_never_boots_or_another_node_id_stops_the_start_up(stewart):
    robot, _, q = stewart
    silent = {"faults": [Fault("never_boots", 4, 0)]}
    _start_up_refused(robot, q, r"node 4 \(leg4_actuator\): no boot-up message within 0.2 s", silent, boot_timeout=0.2)
    _start_up_refused(
        robot, q, r"node 9 \(leg6_actuator\): no boot-up .* node ids \[1, 2, 3, 4, 5, 9\]", node_ids=[1, 2, 3, 4, 5, 9]
    )


def test_an_sdo_abort_names_the_node_the_object_and_the_abort_code(stewart):
    robot, _, q = stewart
    match = (
        r"node 2 \(leg2_actuator\): writing the producer heartbeat time 0x1017 .*SDO abort 0x08000022 \(Data can "
        r"not be transferred or stored to the application because of the present device state\)"
    )
    _start_up_refused(robot, q, match, {"faults": [Fault("sdo_abort", 2, 0)]})


def test_a_mapping_the_drive_refuses_and_a_drive_without_csp(tmp_path, stewart):
    robot, _, q = stewart
    not_mappable = _edited_eds(
        tmp_path, "ParameterName=Target position\nObjectType=0x7\nDataType=0x0004\nAccessType=rww\nDefaultValue=0\n"
        "PDOMapping=1", "ParameterName=Target position\nObjectType=0x7\nDataType=0x0004\nAccessType=rww\n"
        "DefaultValue=0\nPDOMapping=0",
    )  # fmt: skip
    match = (
        r"node 1 .*mapping 0x6040 and 0x607A into RPDO1 .*SDO abort 0x06040041 \(Object cannot be mapped to the PDO\)"
    )
    _start_up_refused(robot, q, match, {"eds": not_mappable})  # the drive's dictionary, not the host's, refuses
    no_csp = _edited_eds(tmp_path, "DefaultValue=0x00000080", "DefaultValue=0x00000004", "no_csp.eds")
    _start_up_refused(robot, q, r"does not offer cyclic synchronous position .*0x00000004", {"eds": no_csp}, eds=no_csp)


def test_a_node_that_reboots_mid_run_is_stopped_and_reconfigured_on_recovery(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot, {"faults": [Fault("reboot", 3, 100)]})
    with drives, streamer:
        log = streamer.stream(q, 0.004, recover=True)
        events = [e for _, e in log.events]
        assert log.stopped_at == 96  # the enable sequence takes 4 SYNCs: SYNC 100 is step 96
        assert any("node 3 (leg3_actuator) rebooted (boot-up message)" in e for e in events)
        assert "quick stop: node 3 (leg3_actuator) rebooted" in events
        assert "re-enabled holding the actual position" in events[-1]
        c = log.counts()
        assert c["acked"] + c["late"] + c["lost"] + c["not sent"] == c["total"]
        # Recovery re-ran the start-up: node 3 is configured and operational again, every drive enabled.
        d = drives.nodes[2]
        assert d.nmt == L.NMT.OPERATIONAL and drives._get(d, 0x6060) == L.CSP
        assert (streamer.status & L.Statusword.MASK == L.Statusword.OPERATION_ENABLED).all()


def test_an_axis_whose_position_is_unknown_is_not_enabled(stewart):
    """Replies of node 2 missing during the enable sequence: it is held in switched on until it reports a
    position, then enabled at that position; nothing moves (the fallback target is never a set-point)."""
    robot, _, q = stewart
    drives, streamer = _bus(robot, {"faults": [Fault("drop_reply", 2, 0, 4)], "initial_reported": q[0]})
    with drives, streamer:
        start = streamer.enable(0.004)
        streamer._command_all(L.Controlword.ENABLE_OPERATION, periods=10)
        assert np.abs(drives.true_positions - q[0]).max() < 2e-6 and np.abs(start - q[0]).max() < 2e-6


def test_a_quick_stop_leaves_every_drive_in_quick_stop_active_holding(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot, {"faults": [Fault("drive_fault", 4, 80)], "initial_reported": q[0]})
    with drives, streamer:
        log = streamer.stream(q, 0.004)
        held = drives.true_positions.copy()
        states = [d.state for d in drives.nodes]
        for _ in range(20):  # nobody sends anything: quick stop active holds (no watchdog fault), fault stays
            streamer.master.network.sync.transmit()
        assert np.array_equal(drives.true_positions, held) and [d.state for d in drives.nodes] == states
    assert log.stopped_at == 76
    S = L.Statusword
    assert states == [S.QUICK_STOP_ACTIVE] * 3 + [S.FAULT] + [S.QUICK_STOP_ACTIVE] * 2


def test_a_node_gone_bus_off_trips_the_reply_watchdog(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot, {"faults": [Fault("bus_off", 2, 80, 10_000)]})
    with drives, streamer:
        log = streamer.stream(q, 0.004)
    assert log.stopped_at == 78 and "no reply from node 2 (leg2_actuator) for 3 periods" in log.events[-1][1]
    assert (log.outcome[76:79, 1] == LOST).all()


def test_the_host_adapter_failing_mid_run_is_one_clear_error(stewart):
    robot, _, q = stewart
    drives, streamer = _bus(robot)

    def pull_the_plug(k, actual):
        if k == 50:
            streamer.master.bus.shutdown()  # python-can refuses to send from now on, as a bus-off adapter does

    with drives, streamer:
        with pytest.raises(StreamError, match="the CAN adapter did not send a frame"):
            streamer.stream(q, 0.004, on_reply=pull_the_plug)


def test_the_closed_loop_shares_the_streamers_period_and_checks(stewart):
    """PMP on the bus stops on the same checks as a stream (here: a lost heartbeat, which the closed loop
    did not check before the two shared one period)."""
    robot, cf, _ = stewart
    T = torch.as_tensor(robot.home_pose).clone()
    T[0] += 0.01
    drives, streamer = _bus(robot, {"faults": [Fault("heartbeat_loss", 5, 0, 10_000)]})
    with drives, streamer:
        res, log = run_pmp_on_bus(
            cf, cf.q_a(T), torch.as_tensor(robot.home_pose), PMPConfig(K=50.0, duration=2.0), streamer
        )
    assert log.stopped_at is not None and "heartbeat lost from node 5 (leg5_actuator)" in log.events[-1][1]
    assert res.status != ("ok",)


def test_a_rate_over_the_bus_load_limit_is_refused_on_a_real_interface(stewart):
    robot, _, q = stewart
    with pytest.raises(ConfigError, match=r"6 axes at 1000 Hz .* highest rate that fits is 555 Hz"):
        stream_trajectory(robot, q, 0.001, interface="socketcan", channel="can0", clock="wall")
    with pytest.raises(ConfigError, match=r"6 axes at 500 Hz .* of a 0.5 Mbit/s CAN bus .* fits is 276 Hz"):
        stream_trajectory(robot, q, 0.002, interface="socketcan", channel="can0", clock="wall", bitrate=5e5)
    with pytest.raises(ConfigError, match="cannot open the CAN bus"):  # 250 Hz fits 500 kbit/s: on to the adapter
        stream_trajectory(robot, q, 0.004, interface="socketcan", channel="no-such-can", clock="wall", bitrate=5e5)
    with pytest.raises(ConfigError, match="bitrate"):
        Streamer(robot, drives=object(), bitrate=2e6)


def _vcan() -> str | None:
    """The name of a usable vcan interface, creating vcan0 if allowed; None with the reason printed."""
    try:
        can.Bus(interface="socketcan", channel="vcan0").shutdown()
        return "vcan0"
    except Exception:
        pass
    try:
        subprocess.run(["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, timeout=5)
        subprocess.run(["ip", "link", "set", "up", "vcan0"], capture_output=True, timeout=5)
        can.Bus(interface="socketcan", channel="vcan0").shutdown()
        return "vcan0"
    except Exception:
        return None


def test_host_and_fake_drives_over_socketcan_vcan(stewart):
    """The same code on a kernel CAN interface: needs the vcan module and root (ip link add dev vcan0 type vcan)."""
    channel = _vcan()
    if channel is None:
        pytest.skip("no vcan interface: the kernel has no vcan module or this user may not create one")
    robot, _, q = stewart
    with FakeDrives(robot, channel=channel, interface="socketcan", initial_reported=q[0]) as drives:
        drives.start()
        with Streamer(robot, channel=channel, interface="socketcan", clock="wall", reply_timeout=0.003) as streamer:
            log = streamer.stream(q, 0.004)
    c = log.counts()
    assert c["acked"] == c["total"] and log.stopped_at is None
    assert np.nanmax(np.abs(log.actual[1:] - log.commanded[:-1])) < 1e-3


def test_the_start_up_writes_each_drives_limits_and_the_drive_enforces_them(stewart):
    """0x607D (the strokes) and 0x607F (the velocity limit) read in each drive's own dictionary; a host that is
    wrong (its checks pass a trajectory beyond tighter drive limits) is stopped by the drive: EMCY 0x8612 for a
    target beyond 0x607D, EMCY 0x8400 for set-points faster than 0x607F, before the target is reached."""
    robot, _, q = stewart
    drives, streamer = _bus(robot, {"initial_reported": q[0]})
    with drives, streamer:
        streamer.configure(0.004)
        for d, lo, hi, dl in zip(drives.nodes, robot.stroke_lower, robot.stroke_upper, robot.limits.drives):
            assert drives._get(d, 0x607D, 1) == round(lo * 1e6) and drives._get(d, 0x607D, 2) == round(hi * 1e6)
            assert drives._get(d, 0x607F) == round(min(streamer.max_velocity, dl.velocity) * 1e6)
        assert streamer.master.startup_notes == []
    lim = AxisLimits
    rise = q[:, 0].max() - q[0, 0]  # leg 1 lengthens by this over the motion
    assert rise > 1e-3
    tight = [
        lim(lo, q[0, 0] + rise / 2 if i == 0 else hi, 0.5)
        for i, (lo, hi) in enumerate(zip(robot.stroke_lower, robot.stroke_upper))
    ]
    for limits, code, node in (
        (tight, "0x8612", 1),
        ([lim(lo, hi, 1e-3) for lo, hi in zip(robot.stroke_lower, robot.stroke_upper)], "0x8400", None),
    ):
        drives, streamer = _bus(robot, {"initial_reported": q[0]}, check_limits=False)
        streamer.axis_limits = limits  # the host is wrong: its own checks pass what the drives refuse
        with drives, streamer:
            log = streamer.stream(q, 0.004)
        assert log.stopped_at is not None and log.stopped_at < len(q) - 1
        emcy = [e for _, e in log.events if e.startswith("EMCY")]
        assert emcy and all(code in e for e in emcy), emcy
        if node is not None:  # only leg 1 was limited, and it stopped short of the software limit
            assert all(f"node {node} " in e for e in emcy)
            assert drives.true_positions[0] <= q[0, 0] + rise / 2 + 1e-6


def test_an_eds_without_limit_objects_is_run_with_a_note(stewart):
    """The other vendor's EDS has 0x607D but no 0x607F: the start-up writes what it has and says what it has not."""
    robot, _, q = stewart
    eds = [DRIVE_EDS, DRIVE_EDS, VENDOR_EDS, DRIVE_EDS, DRIVE_EDS, DRIVE_EDS]
    drives, streamer = _bus(robot, {"eds": eds, "initial_reported": q[0]}, eds=eds)
    with drives, streamer:
        log = streamer.stream(q, 0.004)
        assert drives._get(drives.nodes[2], 0x607D, 2) == round(robot.stroke_upper[2] * 1e6)
    notes = [e for _, e in log.events if e.startswith("start-up:")]
    assert notes == [
        "start-up: node 3 (leg3_actuator): its EDS has no 0x607F: the drive does not check those limits itself "
        "(the host's checks are the only barrier)"
    ]
    assert log.counts()["acked"] == q.size


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_a_trajectory_away_from_the_drives_is_refused_or_approached_under_the_limits(stewart):
    """Drives parked at home, a trajectory starting 10 mm away: refused (nothing streamed beyond the enable
    sequence, drives quick-stopped) without ``approach``; with it, a PMP motion first, checked against every
    limit, that ends within a count of the first set-point, then the trajectory, every set-point acknowledged."""
    from pkpmp.bus.approach import ARRIVED, approach_path
    from pkpmp.kinematics.safety import path_violation

    robot, cf, _ = stewart
    start = torch.as_tensor(robot.home_pose).clone()
    start[0] += 0.01
    start[4] += 0.03
    res = run_pmp(cf, cf.q_a(torch.as_tensor(robot.home_pose)), start, PMPConfig(K=100.0, duration=1.0))
    q = res.q_a[:, 0].numpy()  # from the offset start back home
    with pytest.raises(LimitError, match="move there first, or stream with approach"):
        stream_trajectory(robot, q, 0.004, drives_at=robot.home_q_a)
    log = stream_trajectory(robot, q, 0.004, drives_at=robot.home_q_a, approach=True)
    k = log.approach_steps
    assert k > 0 and np.array_equal(log.commanded[k:], q) and log.stopped_at is None
    assert np.abs(log.commanded[0] - robot.home_q_a).max() < 1e-6
    assert np.abs(log.commanded[k - 1] - q[0]).max() <= ARRIVED
    assert path_violation(robot, log.commanded, 0.004) is None
    assert log.counts()["acked"] == log.counts()["total"]
    assert "approach:" in log.summary()
    # Drives beyond their software position limits do not enable at all, and say why.
    with pytest.raises(StreamError, match="EMCY 0x8612 from node 1 .*target outside the position limits"):
        stream_trajectory(robot, q, 0.004, drives_at=robot.stroke_upper + 0.01, approach=True)
    with pytest.raises(LimitError, match="outside the stroke"):  # and the host would not plan from there
        approach_path(robot, robot.stroke_upper + 0.01, q[0], 0.004, 0.5)
