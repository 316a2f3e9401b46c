"""The pkpmp command on good and bad input (exit codes, one-line errors, no traceback)."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import pytest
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
    p = subprocess.run([sys.executable, "-m", "pkpmp.cli", "check", str(bad)], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0
    assert "has no <pkpmp> block" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_move_good_and_bad(tmp_path, capsys):
    out = tmp_path / "mv"
    assert (
        main(["move", "stewart_sim", "--target-pose", "0.01", "0.02", "0.47", "2", "-3", "4", "--out", str(out)]) == 0
    )
    text = capsys.readouterr().out
    assert "status ok" in text and "same mode True" in text
    worst = float(text.split("sigma_min/sigma_max, 0 = singular): worst ")[1].split(";")[0])
    assert 0.01 < worst < 1.0
    assert (out / "trajectory.csv").is_file() and (out / "motion.png").is_file()
    assert main(["move", "stewart_sim", "--target-pose", "0.01", "0.02", "0.47", "--out", str(out)]) == 2
    assert "--target-pose needs 6 values" in capsys.readouterr().err
    assert (
        main(["move", "stewart_sim", "--target-lengths", "0.5", "0.5", "0.5", "0.5", "0.5", "0.9", "--out", str(out)])
        == 2
    )
    assert "leg6_actuator = 900.0000 mm is outside" in capsys.readouterr().err
    assert (
        main(
            [
                "move",
                "stewart_sim",
                "--target-pose",
                "0.01",
                "0.02",
                "0.47",
                "2",
                "-3",
                "4",
                "--K",
                "900",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "largest stable gain for this dt is K < " in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_table2_analytic_only(tmp_path, capsys):
    assert main(["reproduce", "table2", "--analytic-only", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "Table II" in text and text.count("\n7 ") == 1 and "unstable, 0.3574" in text
    assert "limits: off (the paper's settings" in text


@pytest.mark.slow
def test_train_and_evaluate_commands(tmp_path, capsys):
    ckpt = tmp_path / "d.pt"
    assert (
        main(
            [
                "train",
                "delta_kr3_legs",
                "--model",
                "pinn",
                "--recipe",
                "quick",
                "--epochs",
                "2",
                "--samples",
                "3000",
                "--out",
                str(ckpt),
            ]
        )
        == 0
    )
    assert ckpt.is_file() and (tmp_path / "d_curve.png").is_file() and (tmp_path / "d_curve.csv").is_file()
    assert main(["evaluate", "delta_kr3_legs", str(ckpt), "--poses", "500"]) == 0
    text = capsys.readouterr().out
    assert "in workspace" in text and "outside (+20%)" in text
    assert main(["evaluate", "stewart_sim", str(ckpt)]) == 2
    assert "trained for robot 'delta_kr3_legs'" in capsys.readouterr().err


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_stream_good_and_bad(tmp_path, capsys):
    out = tmp_path / "mv"
    assert (
        main(
            [
                "move",
                "stewart_sim",
                "--target-pose",
                "0",
                "0.01",
                "0.46",
                "0",
                "2",
                "0",
                "--duration",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["stream", "stewart_sim", str(out / "trajectory.npz"), "--log", str(tmp_path / "f.log")]) == 0
    text = capsys.readouterr().out
    assert "sent 1506, acked 1506, late 0, lost 0, not sent 0" in text and (tmp_path / "f.log").is_file()
    assert main(["stream", "stewart_sim", str(out / "trajectory.csv"), "--fault", "drive_fault:2:100"]) == 1
    assert "quick stop: node 2 (leg2_actuator) in fault" in capsys.readouterr().out
    assert main(["stream", "stewart_sim", str(out / "trajectory.npz"), "--fault", "explode:1:2"]) == 2
    assert "unknown fault 'explode'; valid: drop_setpoint" in capsys.readouterr().err
    assert main(["stream", "stewart_sim", str(tmp_path / "none.npz")]) == 2
    capsys.readouterr()
    for extra, message in (  # the CANopen start-up's bad input: one line each, exit 2, nothing streamed
        (["--eds", str(tmp_path / "none.eds")], "EDS file"),
        (["--fault", "sdo_abort:2:0"], "SDO abort 0x08000022"),
        (["--fault", "never_boots:4:0"], "node 4 (leg4_actuator): no boot-up message within 5 s"),
        (["--node-ids", "1,2,3"], "give 6 distinct node ids in 1..127"),
        (["--node-ids", "a,b"], "--node-ids takes integers"),
    ):
        assert main(["stream", "stewart_sim", str(out / "trajectory.npz"), *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


def test_demo_bad_device_is_one_line(capsys):
    assert main(["demo", "--device", "cuda:7"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pkpmp: error: device 'cuda:7' is not available here; valid: cpu")


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, monkeypatch):
    from pkpmp.demo import run_demo
    from pkpmp.learn import RECIPES

    monkeypatch.setenv("PKPMP_CACHE", str(tmp_path / "cache"))
    lines = []
    out = run_demo(
        out=tmp_path / "demo", recipe=RECIPES["quick"].with_overrides(n_samples=8000, epochs=3), print_fn=lines.append
    )
    text = "\n".join(lines)
    assert "trained now" in text and text.count("analytic  ") == 5 and "outside" in text
    assert "learnable geometry" in text
    # the PINN's final error (through the robot's geometry) within 0.02 mm at every target it reached
    pinn = [m.groups() for m in re.finditer(r"^PINN\s+(in \d|outside)\s+(\S+)\s+(\S+)", text, re.M)]
    assert len(pinn) == 5 and all(status == "ok" and float(err) <= 0.02 for _, status, err in pinn), pinn
    for name in ("report.md", "robot_3d.png", "robot_3d.html", "training_curve.png", "trajectory_in1_PINN.csv",
                 "motion_in1_PINN.png"):  # fmt: skip
        assert (out / name).is_file(), name
    lines.clear()
    run_demo(
        out=tmp_path / "demo",
        recipe=RECIPES["quick"].with_overrides(n_samples=8000, epochs=3),
        print_fn=lines.append,
        plant="mujoco",
    )
    text = "\n".join(lines)
    assert "reused from cache" in text and "plant dp" in text
    # the PINN rows streamed onto the MuJoCo plant: its tracker ends within 0.1 mm of where the final set-points put a
    # rigid machine (the sag under the platform's weight is microns)
    rows = [line.split() for line in text.splitlines() if line.startswith("PINN ") and "ok" in line.split()]
    assert rows and all(0.0 < float(r[-1]) < 0.1 for r in rows), rows
    assert "plant dp" in (tmp_path / "demo" / "report.md").read_text()


def test_train_bad_input(tmp_path, capsys):
    assert main(["train", "nonexistent_robot", "--out", str(tmp_path / "x.pt")]) == 2
    assert "a bundled robot (stewart_sim" in capsys.readouterr().err
    bad = tmp_path / "m.csv"
    bad.write_text("x,y\n1,2\n")
    assert main(["train", "delta_kr3_legs", "--data", str(bad), "--out", str(tmp_path / "x.pt")]) == 2
    assert "missing columns ['z', 'q1', 'q2', 'q3']" in capsys.readouterr().err


def test_reproduce_bad_checkpoint(tmp_path, capsys):
    (tmp_path / "bad.pt").write_text("x")
    assert main(["reproduce", "table2", "--ann", str(tmp_path / "bad.pt"), "--pinn", str(tmp_path / "bad.pt")]) == 2
    assert "not a readable pkpmp checkpoint" in capsys.readouterr().err
