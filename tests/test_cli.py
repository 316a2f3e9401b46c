"""The pkpmp command on good and bad input (exit codes, one-line errors, no traceback)."""

from __future__ import annotations

import math
import subprocess
import sys

from conftest import ROOT

from pkpmp.cli import main


def test_check_good_robot(capsys):
    assert main(["check", str(ROOT / "urdf" / "delta_kr3_legs.urdf"), "--poses", "20"]) == 0
    out = capsys.readouterr().out
    assert "delta_kr3_legs" in out and "all methods agree" in out
    L = f"{math.hypot(0.280 - 0.080, 0.5375) * 1e3:.3f}"  # pivot-anchor gap 200 mm, depth 537.5 mm
    assert f"home q_a   {L} {L} {L} mm" in out


def test_check_bad_robot_one_line_no_traceback(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/></robot>")
    p = subprocess.run([sys.executable, "-m", "pkpmp.cli", "check", str(bad)],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0
    assert "has no <pkpmp> block" in p.stderr and "Traceback" not in p.stderr
