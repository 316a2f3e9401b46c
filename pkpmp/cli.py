"""The ``pkpmp`` command: parse arguments, call the public API, turn errors into exit codes.

Every command catches :class:`~pkpmp.errors.PkpmpError` and prints one line
(``pkpmp: error: ...``) with exit code 2; any other exception keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys

from pkpmp.errors import PkpmpError

__all__ = ["main"]


def _cmd_check(args: argparse.Namespace) -> int:
    from pkpmp.kinematics.crosscheck import cross_check
    from pkpmp.robot.loader import load_robot

    robot = load_robot(args.robot)
    print(robot.summary())
    report = cross_check(robot, n_poses=args.poses, seed=args.seed)
    for line in report.lines(robot):
        print(line)
    worst = max(v for v in (report.q_a_closed_vs_pinocchio, report.J_closed_vs_constraints,
                            report.J_frames_vs_constraints, report.fk_round_trip) if v is not None)
    agree = worst < 1e-9 and report.J_constraints_vs_differences < 1e-6 and report.fk_ok == args.poses
    print("result     " + ("all methods agree (float64 methods within 1e-9, differences within 1e-6)"
                           if agree else "METHODS DISAGREE: see the lines above"))
    return 0 if agree else 1


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pkpmp", description="Physics-informed Passive Motion Paradigm for parallel robots.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    c = sub.add_parser("check", help="load a robot and cross-check its kinematics",
                       description="Load a robot (URDF + pkpmp block, or a bundled name), print it, "
                       "and compare closed form, Pinocchio (frames, constraints), central "
                       "differences and CasADi FK over seeded workspace poses.")
    c.add_argument("robot", help="path to a .urdf file, or a bundled robot name (e.g. stewart_sim)")
    c.add_argument("--poses", type=int, default=200, help="sampled workspace poses (default 200)")
    c.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    c.set_defaults(func=_cmd_check)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pkpmp`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except PkpmpError as e:
        print(f"pkpmp: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
