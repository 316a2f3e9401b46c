"""Generated C: the PMP step per period in a C loop and from Python, against the Python engine in the same run.

    python benchmarks/codegen.py [--calls 1000000]

For each robot kind -- closed form (stewart_sim, delta_rotary), the generic path (five_bar: the closure equations by
3 Newton iterations per step), a paper-size PINN (3 x 256, SiLU: ``pkpmp demo``'s, demo recipe, seed 0) of
stewart_sim with CasADi's own matrix loops and with BLASFEO (``--blas blasfeo``) -- the export (pkpmp export c,
K 100, dt 4 ms, no limits) is built with gcc -O2, then:

1. **C loop**: a small C program (written here, linked with the export) calls ``pkpmp_one_step`` ``--calls`` times
   in a loop that feeds each step its own output back (a motion repeated from home), timing every call with
   ``clock_gettime(CLOCK_MONOTONIC)``: median, p99, p99.9 and max -- what a real-time controller cares about;
2. **from Python**: ``pkpmp move --backend c``'s path (``run_pmp_c``: the whole motion in C through ctypes), wall
   time per step;
3. **the Python engine**: ``run_pmp`` with the same schema (the one-robot numpy loop; the PINN's network in
   float32 as pkpmp runs it, so its trajectory differs by that rounding), per step, same motion.

Then **the closed loop on the bus** (stewart_sim, five_bar): ``run_pmp_on_bus`` (Python's step) and
``run_compiled_on_bus`` (the export's ``pkpmp_loop_setpoint`` / ``pkpmp_loop_feedback``) on the same fake CANopen
drives (python-canopen, lockstep clock, 250 Hz): the host time each period spends outside the bus exchange (the
step, the set-point's checks, the bookkeeping: from the end of one ``Streamer.cycle`` to the start of the next),
median / p99 / max, and the trajectories' difference.

The ratios are against the Python engine of the same run. This 2-core VM is shared: the max includes the host's
preemptions (the p99.9 is the figure to compare). Results: benchmarks/results/codegen.json.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from record import write_results

from pkpmp import load_robot
from pkpmp.codegen import export_c, load_export
from pkpmp.codegen.compiled import run_pmp_c
from pkpmp.codegen.export import link_libraries
from pkpmp.kinematics import geometric_schema, sample_workspace
from pkpmp.learn.cache import cached_schema
from pkpmp.pmp import PMPConfig, run_pmp

TIMER_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "pkpmp_loop.h"

static int cmp(const void* a, const void* b) {
    double x = *(const double*)a, y = *(const double*)b;
    return (x > y) - (x < y);
}

int main(int argc, char** argv) {
    long n = atol(argv[1]), k;
    int i;
    double* dt = malloc(sizeof(double) * n);
    double q_ref[PKPMP_N_ACT], dq_ref[PKPMP_N_ACT], F[PKPMP_N_ACT], dT[PKPMP_N_POSE], sum = 0.0;
    pkpmp_state s, next;
    struct timespec a, b;
    pkpmp_init(PKPMP_HOME, &s);
    for (i = 0; i < PKPMP_N_ACT; i++) { q_ref[i] = s.q[i] + 0.001; dq_ref[i] = 0.0; }
    for (k = 0; k < n; k++) {
        if (k % PKPMP_STEPS == 0) pkpmp_init(PKPMP_HOME, &s);  /* the motion again */
        clock_gettime(CLOCK_MONOTONIC, &a);
        pkpmp_one_step(&s, q_ref, dq_ref, &next, F, dT);
        clock_gettime(CLOCK_MONOTONIC, &b);
        dt[k] = (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
        s = next;
        sum += s.T[0];
    }
    qsort(dt, n, sizeof(double), cmp);
    printf("%.1f %.1f %.1f %.1f %.1f %g\n", dt[n / 2], dt[(long)(0.99 * n)], dt[(long)(0.999 * n)], dt[n - 1],
           dt[0], sum);
    free(dt);
    return 0;
}
"""


def bus_periods(robot, cfg: PMPConfig, export) -> dict:
    """The closed loop on the fake CANopen drives with Python's step and with the C export's: host time per period
    outside the bus exchange, and the trajectories' difference."""
    from pkpmp.bus import FakeDrives, Streamer, run_pmp_on_bus
    from pkpmp.bus.closed_loop import run_compiled_on_bus
    from pkpmp.kinematics import geometric_schema

    schema = geometric_schema(robot)
    q_t = schema.q_a(torch.as_tensor(sample_workspace(robot, 1, seed=3))).reshape(-1)
    out, runs = {}, {}
    for backend in ("python", "c"):
        channel = f"bench-codegen-{robot.name}-{backend}"
        drives = FakeDrives(robot, channel=channel)
        streamer = Streamer(robot, channel=channel, drives=drives, check_limits=False)
        marks: list[tuple[float, float]] = []
        cycle = streamer.cycle

        def timed(*a, _cycle=cycle, _marks=marks, **kw):
            t0 = time.perf_counter()
            result = _cycle(*a, **kw)
            _marks.append((t0, time.perf_counter()))
            return result

        streamer.cycle = timed
        with drives, streamer:
            if backend == "python":
                runs[backend] = run_pmp_on_bus(schema, q_t, torch.as_tensor(robot.home_pose), cfg, streamer)[0]
            else:
                runs[backend] = run_compiled_on_bus(export, q_t.numpy(), streamer)[0]
        host = np.array([b[0] - a[1] for a, b in zip(marks[:-1], marks[1:])])
        bus = np.array([b - a for a, b in marks])
        out[backend] = {"host_per_period_s": {"median": float(np.median(host)), "p99": float(np.quantile(host, 0.99)),
                                              "max": float(host.max())},
                        "bus_exchange_per_period_s": float(np.median(bus)), "periods": len(marks),
                        "status": runs[backend].status[0]}  # fmt: skip
    out["speedup_host_time"] = out["python"]["host_per_period_s"]["median"] / out["c"]["host_per_period_s"]["median"]
    out["max_pose_difference_m"] = float(np.abs(runs["c"].pose.numpy() - runs["python"].pose.numpy()).max())
    return out


#: (label, robot, learned kind or None, BLAS or None)
CASES = (
    ("stewart_sim", "stewart_sim", None, None),
    ("delta_rotary", "delta_rotary", None, None),
    ("five_bar (generic, 3 Newton iterations)", "five_bar", None, None),
    ("stewart_sim pinn (3 x 256)", "stewart_sim", "pinn", None),
    ("stewart_sim pinn (3 x 256) blasfeo", "stewart_sim", "pinn", "blasfeo"),
)
#: the robots whose closed loop on the bus is timed with each step
ON_BUS = ("stewart_sim", "five_bar (generic, 3 Newton iterations)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=1_000_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = PMPConfig(K=100.0, dt=0.004, duration=3.0, tau=1.0)
    results: dict = {"calls": args.calls, "cfg": "K 100, dt 4 ms, 750 steps, min-jerk 1 s, no limits", "bus": {}}
    for label, name, kind, blas in CASES:
        robot = load_robot(name)
        target = sample_workspace(robot, 1, seed=3)[0]
        # the learned schema: pkpmp demo's PINN (demo recipe, seed 0), from the cache or trained now
        schema = geometric_schema(robot) if kind is None else cached_schema(robot, kind, "demo", progress=False)[0]
        calls = args.calls if kind is None else args.calls // 10
        with tempfile.TemporaryDirectory() as tmp:
            export_c(robot, cfg, tmp, schema=None if kind is None else schema.double(), blas=blas, without_limits=True)
            (Path(tmp) / "timer.c").write_text(TIMER_C)
            subprocess.run(["gcc", "-O2", "-std=c99", "-o", "timer", "timer.c", "pkpmp_loop.c", "pkpmp_gen.c",
                            *link_libraries(blas)], cwd=tmp, check=True)  # fmt: skip
            out = subprocess.run([str(Path(tmp) / "timer"), str(calls)], capture_output=True, text=True,
                                 check=True).stdout.split()  # fmt: skip
            median, p99, p999, worst, best = (float(v) * 1e-9 for v in out[:5])
            export = load_export(tmp, robot)
            c_runs = []
            for _ in range(5):
                t0 = time.perf_counter()
                res_c = run_pmp_c(export, target)
                c_runs.append((time.perf_counter() - t0) / cfg.steps)
            if label in ON_BUS:
                results["bus"][label] = bus = bus_periods(robot, cfg, export)
                print(f"{label}: closed loop on the bus, host time per period outside the exchange: Python's step "
                      f"median {bus['python']['host_per_period_s']['median'] * 1e6:.0f} us (p99 "
                      f"{bus['python']['host_per_period_s']['p99'] * 1e6:.0f}), the C export's "
                      f"{bus['c']['host_per_period_s']['median'] * 1e6:.0f} us (p99 "
                      f"{bus['c']['host_per_period_s']['p99'] * 1e6:.0f}): {bus['speedup_host_time']:.1f}x; the "
                      f"exchange itself {bus['c']['bus_exchange_per_period_s'] * 1e6:.0f} us; trajectories equal to "
                      f"{bus['max_pose_difference_m']:.1e} m")  # fmt: skip
        py_runs = []
        for _ in range(5):  # the learned schema as pkpmp runs it (float32 network), the others in float64
            t0 = time.perf_counter()
            res_py = run_pmp(schema.float() if kind else schema, pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                             target_pose=torch.as_tensor(target))  # fmt: skip
            py_runs.append((time.perf_counter() - t0) / cfg.steps)
        same = float(np.abs(res_c.pose.numpy() - res_py.pose.numpy()).max())
        py, from_python = statistics.median(py_runs), statistics.median(c_runs)
        why = " (Python runs the network in float32)" if kind else " (Python's Newton stops at 1e-11 m)" if (
            "generic" in label) else ""  # fmt: skip
        results[label] = {
            "c_loop_step_s": {"median": median, "p99": p99, "p99_9": p999, "max": worst, "min": best},
            "c_from_python_per_step_s": from_python,
            "c_loop_inside_run_per_step_s": res_c.step_time,
            "python_engine_per_step_s": py,
            "speedup_c_loop_vs_python": py / median,
            "speedup_c_from_python_vs_python": py / from_python,
            "max_pose_difference_m": same,
            "calls": calls,
        }
        print(f"{label}: C step in a C loop: median {median * 1e6:.2f} us, p99 {p99 * 1e6:.2f}, p99.9 "
              f"{p999 * 1e6:.2f}, max {worst * 1e6:.1f} us over {calls} calls; the whole motion from Python "
              f"{from_python * 1e6:.2f} us/step; Python engine {py * 1e6:.1f} us/step ({py / median:.2f}x the C "
              f"step); trajectories equal to {same:.1e} m{why}")  # fmt: skip
    write_results("codegen", results)


if __name__ == "__main__":
    main()
