"""Start-up benchmark: how long ``import pkpmp``, ``pkpmp --help`` and ``pkpmp check`` take to start.

    python benchmarks/startup.py [--repeats 5] [--robot stewart_sim]

Each is a fresh process (what a user waits for), timed from its start to its first line of output
(``check``: the robot's summary, printed before the cross-check) and to its exit; medians over repeats,
beside a bare ``python -c pass`` measured in the same run (the interpreter's own start). Also what
``import pkpmp`` imports (torch, casadi, canopen, python-can: none, with the lazy package face) and, for
scale, ``import torch`` alone. Target: ``pkpmp --help`` and the start of ``pkpmp check`` under 1 s.
Results: benchmarks/results/startup.json.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from record import write_results

ROOT = Path(__file__).resolve().parents[1]


def _first_line_and_exit(cmd: list[str]) -> tuple[float, float]:
    """Seconds from the start of ``cmd`` to its first output line, and to its exit."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, cwd=ROOT)
    assert proc.stdout is not None
    proc.stdout.readline()
    first = time.perf_counter() - t0
    proc.stdout.read()
    if proc.wait() not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    return first, time.perf_counter() - t0


def _median(cmd: list[str], repeats: int) -> dict:
    runs = [_first_line_and_exit(cmd) for _ in range(repeats)]
    return {
        "first_line_s": statistics.median(r[0] for r in runs),
        "exit_s": statistics.median(r[1] for r in runs),
        "runs": [list(r) for r in runs],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--robot", default="stewart_sim")
    args = ap.parse_args()
    py = sys.executable
    pkpmp_cmd = [shutil.which("pkpmp") or "pkpmp"]
    heavy = "import sys, pkpmp; print(sorted(m for m in ('torch', 'casadi', 'canopen', 'can') if m in sys.modules))"
    loaded = subprocess.run([py, "-c", heavy], capture_output=True, text=True, check=True, cwd=ROOT).stdout.strip()
    cases = {
        "python -c pass": [py, "-c", "print()"],
        "import pkpmp": [py, "-c", "import pkpmp; print(pkpmp.__version__)"],
        "import torch": [py, "-c", "import torch; print()"],
        "pkpmp --help": [*pkpmp_cmd, "--help"],
        f"pkpmp check {args.robot}": [*pkpmp_cmd, "check", args.robot, "--poses", "20"],
    }
    results: dict = {"repeats": args.repeats, "import_pkpmp_loads": loaded}
    for name, cmd in cases.items():
        results[name] = _median(cmd, args.repeats)
        r = results[name]
        print(f"{name:<28s} first line {r['first_line_s'] * 1e3:7.0f} ms   exit {r['exit_s'] * 1e3:7.0f} ms")
    base = results["python -c pass"]["exit_s"]
    check = results[f"pkpmp check {args.robot}"]
    results["summary"] = {
        "help_s": results["pkpmp --help"]["exit_s"],
        "check_first_line_s": check["first_line_s"],
        "import_pkpmp_over_python_s": results["import pkpmp"]["exit_s"] - base,
        "target_s": 1.0,
        "met": results["pkpmp --help"]["exit_s"] < 1.0 and check["first_line_s"] < 1.0,
    }
    print(f"import pkpmp loads {loaded or 'none'} of torch, casadi, canopen, can")
    print(f"target: --help and the start of check under 1 s: {'met' if results['summary']['met'] else 'MISSED'}")
    write_results("startup", results)


if __name__ == "__main__":
    main()
