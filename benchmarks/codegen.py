"""Generated C: the PMP step per period in a C loop and from Python, against the Python engine in the same run.

    python benchmarks/codegen.py [--calls 1000000]

For each closed-form robot (stewart_sim, delta_rotary), and a paper-size PINN (3 x 256, SiLU: ``pkpmp demo``'s,
demo recipe, seed 0; its weights as the export's constants, CasADi's own matrix loops, no BLAS) of stewart_sim,
the export (pkpmp export c, K 100, dt 4 ms) is built with gcc -O2, then:

1. **C loop**: a small C program (written here, linked with the export) calls ``pkpmp_one_step`` ``--calls`` times
   in a loop that feeds each step its own output back (a motion repeated from home), timing every call with
   ``clock_gettime(CLOCK_MONOTONIC)``: median, p99, p99.9 and max -- what a real-time controller cares about;
2. **from Python**: ``pkpmp move --backend c``'s path (``run_pmp_c``: the whole motion in C through ctypes), wall
   time per step;
3. **the Python engine**: ``run_pmp`` with the same schema (the one-robot numpy loop; the PINN's network in
   float32 as pkpmp runs it, so its trajectory differs by that rounding), per step, same motion.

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
from pkpmp.kinematics import ClosedFormKinematics, sample_workspace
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
    double T[PKPMP_N_POSE], q[PKPMP_N_ACT], J[PKPMP_N_ACT * PKPMP_N_POSE], q_ref[PKPMP_N_ACT], dq_ref[PKPMP_N_ACT];
    double Tn[PKPMP_N_POSE], qn[PKPMP_N_ACT], Jn[PKPMP_N_ACT * PKPMP_N_POSE], F[PKPMP_N_ACT], dT[PKPMP_N_POSE];
    double sum = 0.0;
    struct timespec a, b;
    memcpy(T, PKPMP_HOME, sizeof T);
    pkpmp_kin(T, q, J);
    for (i = 0; i < PKPMP_N_ACT; i++) { q_ref[i] = q[i] + 0.001; dq_ref[i] = 0.0; }
    for (k = 0; k < n; k++) {
        if (k % PKPMP_STEPS == 0) { memcpy(T, PKPMP_HOME, sizeof T); pkpmp_kin(T, q, J); }  /* the motion again */
        clock_gettime(CLOCK_MONOTONIC, &a);
        pkpmp_one_step(T, q, J, q_ref, dq_ref, Tn, qn, Jn, F, dT);
        clock_gettime(CLOCK_MONOTONIC, &b);
        dt[k] = (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
        memcpy(T, Tn, sizeof T); memcpy(q, qn, sizeof q); memcpy(J, Jn, sizeof J);
        sum += T[0];
    }
    qsort(dt, n, sizeof(double), cmp);
    printf("%.1f %.1f %.1f %.1f %.1f %g\n", dt[n / 2], dt[(long)(0.99 * n)], dt[(long)(0.999 * n)], dt[n - 1],
           dt[0], sum);
    free(dt);
    return 0;
}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=1_000_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = PMPConfig(K=100.0, dt=0.004, duration=3.0, tau=1.0)
    results: dict = {"calls": args.calls, "cfg": "K 100, dt 4 ms, 750 steps, min-jerk 1 s, no limits"}
    for name, kind in (("stewart_sim", None), ("delta_rotary", None), ("stewart_sim", "pinn")):
        robot = load_robot(name)
        target = sample_workspace(robot, 1, seed=3)[0]
        # the learned schema: pkpmp demo's PINN (demo recipe, seed 0), from the cache or trained now
        schema = ClosedFormKinematics(robot) if kind is None else cached_schema(robot, kind, "demo", progress=False)[0]
        label = name if kind is None else f"{name} {kind} (3 x 256)"
        calls = args.calls if kind is None else args.calls // 10
        with tempfile.TemporaryDirectory() as tmp:
            export_c(robot, cfg, tmp, schema=None if kind is None else schema.double())
            (Path(tmp) / "timer.c").write_text(TIMER_C)
            subprocess.run(["gcc", "-O2", "-std=c99", "-o", "timer", "timer.c", "pkpmp_loop.c", "pkpmp_gen.c", "-lm"],
                           cwd=tmp, check=True)  # fmt: skip
            out = subprocess.run([str(Path(tmp) / "timer"), str(calls)], capture_output=True, text=True,
                                 check=True).stdout.split()  # fmt: skip
            median, p99, p999, worst, best = (float(v) * 1e-9 for v in out[:5])
            export = load_export(tmp, robot)
            c_runs = []
            for _ in range(5):
                t0 = time.perf_counter()
                res_c = run_pmp_c(export, target)
                c_runs.append((time.perf_counter() - t0) / cfg.steps)
        py_runs = []
        for _ in range(5):  # the learned schema as pkpmp runs it (float32 network), the closed form in float64
            t0 = time.perf_counter()
            res_py = run_pmp(schema.float() if kind else schema, pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                             target_pose=torch.as_tensor(target))  # fmt: skip
            py_runs.append((time.perf_counter() - t0) / cfg.steps)
        same = float(np.abs(res_c.pose.numpy() - res_py.pose.numpy()).max())
        py, from_python = statistics.median(py_runs), statistics.median(c_runs)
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
        print(f"{label:13s} C step in a C loop: median {median * 1e6:.2f} us, p99 {p99 * 1e6:.2f}, p99.9 "
              f"{p999 * 1e6:.2f}, max {worst * 1e6:.1f} us over {calls} calls; the whole motion from Python "
              f"{from_python * 1e6:.2f} us/step; Python engine {py * 1e6:.1f} us/step ({py / median:.0f}x the C "
              f"step); trajectories equal to {same:.1e} m (a float32 network in Python: its rounding)")  # fmt: skip
    write_results("codegen", results)


if __name__ == "__main__":
    main()
