"""Bus benchmark: wall-clock streaming and the calibration story.

    python benchmarks/bus.py [--seconds 10] [--soaks 3] [--skip-calibration]

1. Wall clock, 6 axes over CANopen (python-canopen master, fake CiA 402 slaves in their own thread) on
   python-can's virtual bus: start-up time (NMT + SDO configuration of 6 nodes), 250 Hz for --seconds
   (--soaks times, each one's lost/late, p99 and start-up printed; the last in full):
   lost/late set-points, SYNC->reply latency p50/p99 beside a raw python-can exchange measured in the same
   run (the same frames with no CANopen stack on either side) and beside the custom stack this replaced,
   loop jitter p99, the host's CPU time per period (main + receive threads); then the highest rate (of
   250 ... 4000 Hz, 2 s each) that stays loss-free; the bus load per rate at 1 Mbit/s (and on a CAN FD bus
   at 1/5 Mbit/s, for planning).
2. Calibration: the "real" stewart_sim is a simulated truth (pkpmp.calibration.truth: joint centres and
   platform points +-2 mm, encoder zeros +-1 mm, tilts +-2 mrad). Data collected through the bus (tracker
   pose, reported actuator positions) trains a leg-wise schema on the measured-data path and, 300 of the
   pairs, the parametric calibration; closed-loop PMP on the bus then reaches the same targets with the
   nominal analytic schema, the learned one and the calibrated one; the tracker says how far each lands.
Results: benchmarks/results/bus.json.
"""

from __future__ import annotations

import argparse
import threading
import time

import can
import numpy as np
import torch
from record import write_results
from scan import calibrate_300, interior_targets, scan_path

from pkpmp import load_robot
from pkpmp.bus import FakeDrives, Streamer, StreamError, collect_calibration, run_pmp_on_bus
from pkpmp.calibration.truth import simulated_truth
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.learn import RECIPES, build_model, train_schema
from pkpmp.learn.data import Dataset
from pkpmp.pmp import PMPConfig

#: the custom (non-CANopen) stack this replaced, 250 Hz x 6 axes x 10 s on this machine:
#: benchmarks/results/bus.json at commit 23a8206 (2026-12-15 05:26 UTC)
CUSTOM_STACK = {"p50_ms": 0.200, "p99_ms": 0.479, "lost": 0, "late": 6}


def _trajectory(robot, hz: float, seconds: float) -> np.ndarray:
    q0 = ClosedFormKinematics(robot).q_a(torch.as_tensor(robot.home_pose)).numpy()
    t = np.arange(int(seconds * hz)) / hz
    return q0 + 0.005 * np.sin(2 * np.pi * 0.5 * t)[:, None]  # a gentle 5 mm, 0.5 Hz motion on all legs


def _thread_cpu(names: tuple[str, ...]) -> float:
    """CPU seconds used so far by the threads whose names start with one of ``names`` (Linux clocks)."""
    total = 0.0
    for t in threading.enumerate():
        if t.name.startswith(names) and t.ident is not None:
            try:
                total += time.clock_gettime(time.pthread_getcpuclockid(t.ident))
            except (OSError, AttributeError):
                pass
    return total


def wall_stream(robot, hz: float, seconds: float) -> tuple:
    """One wall-clock CANopen stream: the log, the start-up time [s], the host CPU per period [s]."""
    dt = 1.0 / hz
    q = _trajectory(robot, hz, seconds)
    ch = f"bench{hz}-{seconds}"
    drives = FakeDrives(robot, channel=ch, initial_reported=q[0])
    drives.start()
    try:
        with Streamer(robot, channel=ch, clock="wall", reply_timeout=0.8 * dt) as s:
            s.configure(dt)
            startup = s.master.startup_time
            main0, recv0 = time.thread_time(), _thread_cpu(("can.notifier",))
            log = s.stream(q, dt)
            cpu = (time.thread_time() - main0) + (_thread_cpu(("can.notifier",)) - recv0)
            return log, startup, cpu / len(q)
    finally:
        drives.shutdown()


def raw_exchange(n_axes: int, hz: float, seconds: float) -> np.ndarray:
    """The same period with no CANopen stack: 6-byte frames per axis and a SYNC from the host, a thread
    that answers each SYNC with one 6-byte frame per axis. Returns the SYNC->reply latencies [s]."""
    dt, ch = 1.0 / hz, f"raw{hz}"
    host, dev = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    stop = threading.Event()

    def device():
        while not stop.is_set():
            msg = dev.recv(timeout=0.01)
            if msg is not None and msg.arbitration_id == 0x80:
                for n in range(1, n_axes + 1):
                    dev.send(can.Message(arbitration_id=0x180 + n, data=bytes(6), is_extended_id=False))

    th = threading.Thread(target=device, daemon=True)
    th.start()
    lat, t_start = [], time.perf_counter()
    try:
        for k in range(int(seconds * hz)):
            while time.perf_counter() < t_start + k * dt:
                time.sleep(0.0005)
            for n in range(1, n_axes + 1):
                host.send(can.Message(arbitration_id=0x200 + n, data=bytes(6), is_extended_id=False))
            t_sync = time.perf_counter()
            host.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
            got = 0
            while got < n_axes and host.recv(timeout=0.8 * dt) is not None:
                got += 1
                lat.append(time.perf_counter() - t_sync)
    finally:
        stop.set()
        th.join(1.0)
        host.shutdown()
        dev.shutdown()
    return np.array(lat)


def calibration(n_waypoints: int, epochs: int) -> dict:
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=0)  # joint centres +-2 mm, encoder zeros +-1 mm, tilts +-2 mrad
    cf = ClosedFormKinematics(robot)
    with (
        FakeDrives(robot, channel="calib", real_robot=truth.true) as drives,
        Streamer(robot, channel="calib", drives=drives) as streamer,
    ):
        # A scanning path through random workspace poses (min-jerk segments of 1 s).
        path = scan_path(robot, drives.true_positions, n_waypoints, 1.0)
        poses, q_meas = collect_calibration(streamer, drives, path, 0.004, tracker_noise=1e-5)
        print(f"collected {len(poses)} (tracker pose, reported q) pairs through the bus")
        data = Dataset(torch.as_tensor(poses), torch.as_tensor(q_meas), None, "bus calibration")
        res = train_schema(
            robot,
            build_model(robot, "legwise"),
            RECIPES["quick"].with_overrides(epochs=epochs, batch_size=256),
            data=data,
            progress=False,
        )
        print(f"leg-wise schema trained on bus data: validation RMSE {res.val_rmse * 1e3:.3f} mm ({res.seconds:.0f} s)")
        cal, calibrated = calibrate_300(robot, poses, q_meas)
        print(f"parametric calibration from 300 bus pairs: {len(cal.parameters)} parameters, held-out residual "
              f"{cal.heldout_after * 1e6:.1f} um, {cal.seconds:.1f} s")  # fmt: skip
        targets = interior_targets(robot)
        schemas = (("nominal analytic", cf), ("learned (bus data)", res.model), ("calibrated (bus data)", calibrated))
        errs = {name: [] for name, _ in schemas}
        for T in targets:
            for name, schema in schemas:
                q_t = schema.q_a(torch.as_tensor(T))
                start = torch.as_tensor(drives.tracker_pose())  # PMP starts where the machine is
                pmp, log = run_pmp_on_bus(schema, q_t, start, PMPConfig(K=50.0, duration=3.0, B_Q=0.02), streamer)
                final = drives.tracker_pose()
                errs[name].append(np.linalg.norm(final[:3] - T[:3]))
        for name, e in errs.items():
            print(
                f"{name:22s}: tracker position error at the targets: mean {np.mean(e) * 1e3:.4f} mm, "
                f"max {np.max(e) * 1e3:.4f} mm"
            )
        return {
            "pairs_collected": len(poses),
            "legwise_val_rmse_mm": res.val_rmse * 1e3,
            "legwise_train_s": res.seconds,
            "parametric": {
                "parameters": len(cal.parameters),
                "heldout_um": cal.heldout_after * 1e6,
                "seconds": cal.seconds,
            },  # fmt: skip
            "closed_loop_target_error_mm": {
                name: {"mean": float(np.mean(e)) * 1e3, "max": float(np.max(e)) * 1e3} for name, e in errs.items()
            },
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--skip-calibration", action="store_true")
    ap.add_argument("--waypoints", type=int, default=60)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--soaks", type=int, default=3, help="how many times the 250 Hz soak runs (its spread)")
    args = ap.parse_args()
    robot = load_robot("stewart_sim")
    print(f"== 1. wall clock, 250 Hz x 6 axes, {args.seconds:g} s, CANopen, {args.soaks} runs ==")
    soaks = [wall_stream(robot, 250.0, args.seconds) for _ in range(args.soaks)]
    for k, (one, t_up, c) in enumerate(soaks):
        n, lat_k = one.counts(), np.array(one.latency) * 1e3
        jitter_max = np.abs(np.array(one.send_jitter)).max() * 1e3
        print(
            f"  soak {k + 1}: lost {n['lost']}, late {n['late']} of {n['total']}; "
            f"p99 {np.percentile(lat_k, 99):.3f} ms, max {lat_k.max():.3f} ms; loop jitter max {jitter_max:.3f} ms; "
            f"start-up {t_up * 1e3:.1f} ms; host CPU {c * 1e3:.3f} ms/period"
        )
    log, startup, cpu = soaks[-1]
    print("the last soak in full:")
    print(log.summary())
    lat, jit = np.array(log.latency) * 1e3, np.abs(np.array(log.send_jitter)) * 1e3
    raw = raw_exchange(robot.n_act, 250.0, args.seconds) * 1e3
    p99, raw_p99 = np.percentile(lat, 99), np.percentile(raw, 99)
    print(f"start-up (NMT reset, boot-up, SDO configuration, NMT start of 6 nodes): {startup * 1e3:.1f} ms")
    print(
        f"SYNC->reply p50 / p99: CANopen {np.percentile(lat, 50):.3f} / {p99:.3f} ms; raw python-can exchange "
        f"(same run) {np.percentile(raw, 50):.3f} / {raw_p99:.3f} ms (CANopen/raw p99 x{p99 / raw_p99:.2f}); the "
        f"custom stack it replaced {CUSTOM_STACK['p50_ms']:.3f} / {CUSTOM_STACK['p99_ms']:.3f} ms (recorded)"
    )
    print(f"host CPU per period (main + receive threads): {cpu * 1e3:.3f} ms = {cpu / 0.004 * 100:.1f} % of 4 ms")
    out = {
        "wall_250hz": {
            **log.counts(),
            "seconds": args.seconds,
            "startup_ms": startup * 1e3,
            "sync_reply_latency_ms": {"p50": np.percentile(lat, 50), "p99": p99},
            "raw_python_can_latency_ms": {"p50": np.percentile(raw, 50), "p99": raw_p99},
            "p99_ratio_canopen_over_raw": p99 / raw_p99,
            "custom_stack_recorded_ms": CUSTOM_STACK,
            "loop_jitter_p99_ms": np.percentile(jit, 99),
            "host_cpu_per_period_ms": cpu * 1e3,
            "host_cpu_fraction_of_period": cpu / 0.004,
        },
        "soaks": [
            {
                **one.counts(),
                "p99_ms": float(np.percentile(np.array(one.latency) * 1e3, 99)),
                "startup_ms": t_up * 1e3,
                "host_cpu_per_period_ms": c * 1e3,
            }
            for one, t_up, c in soaks
        ],
        "rates": {},
    }
    from pkpmp.bus.timing import bus_load, highest_rate

    out["load_1mbit_percent"], out["load_can_fd_1_5mbit_percent"] = {}, {}
    for hz in (250, 500, 1000, 2000, 4000):
        load, fd = bus_load(robot.n_act, float(hz)), bus_load(robot.n_act, float(hz), data_bitrate=5e6)
        out["load_1mbit_percent"][f"{hz} Hz"] = {"min": load.load_min * 100, "worst": load.load_worst * 100}
        out["load_can_fd_1_5mbit_percent"][f"{hz} Hz"] = {"min": fd.load_min * 100, "worst": fd.load_worst * 100}
        print(
            f"{hz:5d} Hz x {robot.n_act} axes: {load.load_min * 100:5.1f}-{load.load_worst * 100:5.1f} % of 1 Mbit/s; "
            f"{fd.load_min * 100:5.1f}-{fd.load_worst * 100:5.1f} % of CAN FD 1/5 Mbit/s (planning: the drives speak "
            "classical CANopen)"
        )
    out["highest_rate_within_80_percent_hz"] = highest_rate(robot.n_act)
    out["highest_rate_within_80_percent_can_fd_1_5mbit_hz"] = highest_rate(robot.n_act, data_bitrate=5e6)
    print(
        f"highest rate within 80 % (worst-case stuffing): {highest_rate(robot.n_act):.0f} Hz at 1 Mbit/s, "
        f"{highest_rate(robot.n_act, data_bitrate=5e6):.0f} Hz on CAN FD 1/5 Mbit/s"
    )
    best = None
    for hz in (250, 500, 1000, 2000, 4000):
        try:
            c = wall_stream(robot, float(hz), 2.0)[0].counts()
        except StreamError as e:  # the drives do not even enable: replies slower than the period
            print(f"{hz:5d} Hz: {e} -> NOT loss-free")
            out["rates"][f"{hz} Hz"] = {"error": str(e)}
            break
        out["rates"][f"{hz} Hz"] = c
        ok = c["lost"] == 0 and c["not sent"] == 0  # late = acknowledged one period later, still accounted for
        print(
            f"{hz:5d} Hz: acked {c['acked']}/{c['total']}, late {c['late']}, lost {c['lost']}, "
            f"not sent {c['not sent']} -> {'loss-free' if ok else 'NOT loss-free'}"
        )
        if ok:
            best = hz
        else:
            break
    print(f"highest loss-free rate on the virtual bus: {best} Hz")
    out["highest_loss_free_hz"] = best
    if not args.skip_calibration:
        print("\n== 2. calibration from bus data ==")
        out["calibration"] = calibration(args.waypoints, args.epochs)
    write_results("bus", out)


if __name__ == "__main__":
    main()
