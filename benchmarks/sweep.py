"""Study engines: 20 equal cells run serially, in 2 local processes and as Ray tasks on 2 CPUs.

    python benchmarks/sweep.py [--cells 20] [--workers 2] [--repeats 3]

Each cell is a ``pmp`` task on stewart_sim (8 workspace targets drawn from the cell's seed, one batched 3 s
motion with the limits on, scored and cross-checked with CasADi FK): about 2 s of one core, so every engine's
overhead per task is small against it (Ray's guidance: tasks of 100 ms or more). Each engine runs the study
into a fresh folder, then once more into the same folder (every cell from the store). Reported: wall time
(engine start included: a local Ray starts for the run, the process pool's forkserver imports torch; and,
as ``ray_running``, on a Ray that was already up with its workers used once -- what ``--address`` finds on a
cluster), the speed-up against serial in the same run, and the overhead per cell, ``(wall x workers - sum of cell
times) / cells``, which holds the engine's start, scheduling, transfer and the driver's storing. Results:
benchmarks/results/sweep.json (medians over the repeats; each engine's runs interleaved with the others').
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path

from record import write_results

from pkpmp.sweep import run_study, study_from_dict

ENGINES = ("serial", "process", "ray", "ray_running")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    study = study_from_dict({
        "study": "equal_cells", "task": "pmp",
        "fixed": {"robot": "stewart_sim", "targets": 8, "duration": 3.0, "tau": 1.0, "K": 100},
        "grid": {"target_seed": list(range(args.cells))},
    })  # fmt: skip
    warm_up = study_from_dict({"study": "warm_up", "task": "pmp", "fixed": {"duration": 0.1, "tau": 0.1, "targets": 1},
                               "grid": {"target_seed": [0, 1]}})  # fmt: skip
    results: dict = {"cells": args.cells, "workers": args.workers, "cell": "pmp, stewart_sim, 8 targets, 3 s"}
    reference = None
    runs: dict[str, list[dict]] = {e: [] for e in ENGINES}
    with tempfile.TemporaryDirectory() as tmp:
        for engine in [e for e in ENGINES if e != "ray_running"] * args.repeats + ["ray_running"] * args.repeats:
            workers = 1 if engine == "serial" else args.workers
            if engine == "ray_running" and not runs["ray_running"]:  # a Ray already up, its workers used once:
                import ray  # what --address finds on a cluster

                ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
                run_study(warm_up, Path(tmp) / "warm_up", engine="ray")
            folder = Path(tmp) / f"{engine}_{len(runs[engine])}"
            t0 = time.perf_counter()
            res = run_study(study, folder, engine=engine.split("_")[0], workers=workers)
            wall = time.perf_counter() - t0
            t0 = time.perf_counter()
            rerun = run_study(study, folder, engine=engine.split("_")[0], workers=workers)
            rerun_wall = time.perf_counter() - t0
            assert res.failed == 0 and rerun.computed == 0
            metrics = [r["metrics"] for r in res.records]
            reference = reference or metrics
            cell_seconds = sum(r["seconds"] for r in res.records)
            runs[engine].append({"wall_s": wall, "cell_seconds_sum": cell_seconds,
                                 "overhead_per_cell_s": (wall * workers - cell_seconds) / args.cells,
                                 "rerun_wall_s": rerun_wall,
                                 "same_metrics_as_serial": metrics == reference})  # fmt: skip
            print(f"{engine:11s} {wall:6.1f} s wall ({cell_seconds:5.1f} s in cells; overhead "
                  f"{runs[engine][-1]['overhead_per_cell_s'] * 1e3:5.0f} ms per cell; rerun from the store "
                  f"{rerun_wall:.2f} s; same numbers as serial: {metrics == reference})")  # fmt: skip
    ray.shutdown()
    for engine, rows in runs.items():
        results[engine] = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k != "same_metrics_as_serial"}
        results[engine]["same_metrics_as_serial"] = all(r["same_metrics_as_serial"] for r in rows)
        results[engine]["wall_s_runs"] = [r["wall_s"] for r in rows]
    print(f"\nmedians of {args.repeats} runs, {args.cells} cells, {args.workers} workers:")
    for engine in ENGINES:
        x = results[engine]
        x["speedup_vs_serial"] = results["serial"]["wall_s"] / x["wall_s"]
        print(f"  {engine:11s} wall {x['wall_s']:6.1f} s  speed-up {x['speedup_vs_serial']:.2f}x  overhead "
              f"{x['overhead_per_cell_s'] * 1e3:5.0f} ms per cell  (target >= 1.7x for 2 workers)")  # fmt: skip
    write_results("sweep", results)


if __name__ == "__main__":
    main()
