"""Guard rails, one test per kind of failure a careless or hostile user provoked (issue 10):
interpreter crashes, memory exhaustion, tracebacks, data loss, silently wrong answers, path
traversal. The random search over the same entry points is ``tests/test_hostile_inputs.py``."""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
import torch
from conftest import ROOT

import pkpmp
from pkpmp import PMPConfig, run_pmp
from pkpmp.bus import DriveParams, FakeDrives, Fault, Streamer, StreamInterrupted
from pkpmp.bus import layout as L
from pkpmp.cli import main
from pkpmp.errors import BudgetError, ConfigError, InputFileError, PkpmpWarning
from pkpmp.learn import build_model, load_schema, save_schema
from pkpmp.learn.cache import cache_key, cached_schema
from pkpmp.learn.data import measured_dataset
from pkpmp.outputs import MANIFEST, atomic_write, written_by_pkpmp
from pkpmp.pmp.engine import UnstableGainError, stable_gain_limit
from pkpmp.robot import parse_robot


@pytest.fixture(scope="module")
def stewart():
    robot = pkpmp.load_robot("stewart_sim")
    cf = pkpmp.ClosedFormKinematics(robot)
    home = torch.as_tensor(robot.home_pose)
    T = home.clone()
    T[0] += 0.01
    return robot, cf, home, cf.q_a(T)


def _cli(capsys, *args) -> tuple[int, str, str]:
    try:
        rc = main([str(a) for a in args])
    except SystemExit as e:  # argparse
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


# --- crashes of the interpreter and hangs ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"mapping": "dls", "dls_lambda": float("nan")}, "dls_lambda must be a finite number"),
        ({"admittance": 1e308}, r"admittance = 1e\+308 is out of range"),
        ({"C": 1e308}, r"C = 1e\+308 is out of range"),
        ({"K": float("inf")}, "K must be a finite number"),
        ({"B_Q": 1.0}, r"B_Q = 1 is out of range: it must be a finite number in \[0, 1\)"),
        ({"K": 0.0}, "K is 0 for every actuator"),
        ({"mapping": "pseudo"}, "mapping must be one of 'admittance', 'transpose', 'dls'"),
        ({"duration": 0.001}, "shorter than half a step"),
    ],
)
def test_absurd_gains_are_refused_when_the_config_is_built(kw, match):
    with pytest.raises(ConfigError, match=match):
        PMPConfig(**kw)


class _ScaledJ:
    """A schema whose J_inv is the closed form's times ``scale`` (a badly scaled learned model)."""

    def __init__(self, cf, scale):
        self.cf, self.robot, self.scale = cf, cf.robot, scale

    def q_a(self, pose):
        return self.cf.q_a(pose)

    def J_inv(self, pose):
        return self.cf.J_inv(pose) * self.scale

    def q_a_and_J_inv(self, pose):
        return self.q_a(pose), self.J_inv(pose)


def test_linear_algebra_never_sees_nan_or_overflow(stewart):
    """LAPACK's eigenvalue routine crashed the interpreter on NaN (MKL DGEBAL) and never returned on inf:
    the stability check zeroes such matrices and reports them unstable instead."""
    robot, cf, home, q = stewart
    cfg = PMPConfig(mapping="dls")
    J = cf.J_inv(home.expand(3, 6)).clone()
    J[1] = float("nan")
    J[2] = 1e300
    one = torch.ones(6, dtype=torch.float64)
    limit = stable_gain_limit(cfg, J, None, 0 * one, one, 100 * one)
    assert limit[0] > 1 and limit[1] == 0 and limit[2] == 0
    with pytest.raises(UnstableGainError, match="overflows; lower K"):
        run_pmp(_ScaledJ(cf, 1e200), q, home, PMPConfig(mapping="dls", duration=0.1))
    for cfg in (PMPConfig(mapping="dls", duration=0.1, check_stability=False), PMPConfig(duration=0.1, D=1.0)):
        res = run_pmp(_ScaledJ(cf, 1e200), q, home, cfg)  # runs; the guard decides, nothing crashes
        assert torch.isfinite(res.pose).all()


# --- memory ----------------------------------------------------------------------------------------------------


def test_sizes_are_checked_before_allocation(stewart, tmp_path):
    robot, cf, home, q = stewart
    with pytest.raises(BudgetError, match=r"1 sample\(s\) x 6000000000 steps would need about .* TB"):
        run_pmp(cf, q, home, PMPConfig(dt=1e-9))
    with pytest.raises(BudgetError, match=r"100000 sample\(s\) x 1500 steps would need about 4\d\.\d GB"):
        run_pmp(cf, q.expand(100_000, 6), home)
    with pytest.raises(BudgetError, match="hidden layers \\[200000, 200000\\]"):
        build_model(robot, "pinn", hidden=(200_000, 200_000))
    with pytest.raises(BudgetError):
        pkpmp.sample_workspace(robot, 10**12)


def test_checkpoint_metadata_is_checked_before_the_model_is_built(stewart, tmp_path):
    robot = stewart[0]
    good = save_schema(build_model(robot, "ann", hidden=(8,)), tmp_path / "small.pt")
    blob = torch.load(good, weights_only=True)

    def variant(name, **meta_changes):
        meta = {**json.loads(blob["meta"]), **meta_changes}
        path = tmp_path / f"{name}.pt"
        torch.save({**blob, "meta": json.dumps(meta)}, path)
        return path

    huge = variant("huge", architecture={"kind": "ann", "hidden": [200_000, 200_000]})
    with pytest.raises(InputFileError, match="stored weights do not fit an? ann network with hidden layers"):
        load_schema(huge, robot)
    with pytest.raises(InputFileError, match="'geometry_hash' missing"):
        load_schema(variant("nohash", geometry_hash=None), robot)
    with pytest.raises(InputFileError, match="kind 'mlp' is not one of"):
        load_schema(variant("kind", architecture={"kind": "mlp", "hidden": [8]}), robot)
    torch.save({**blob, "meta": "{not json"}, tmp_path / "badjson.pt")
    with pytest.raises(InputFileError, match="metadata is not valid JSON"):
        load_schema(tmp_path / "badjson.pt", robot)
    (tmp_path / "empty.pt").write_bytes(b"")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:200])
    for path in (tmp_path / "empty.pt", truncated):
        with pytest.raises(InputFileError, match="not a readable pkpmp checkpoint"):
            load_schema(path, robot)
    assert load_schema(good, robot).hidden == (8,)


# --- tracebacks: every bad option is one line and exit code 2 ------------------------------------------------


MOVE = ("move", "stewart_sim", "--target-pose", "0.01", "0", "0.47", "0", "0", "0", "--duration", "0.5")


@pytest.mark.parametrize(
    "args, match",
    [
        (("--tau", "0"), "tau = 0 is out of range"),
        (("--tau", "-1"), "tau = -1 is out of range"),
        (("--tau", "nan"), "tau must be a finite number"),
        (("--tau", "inf"), "tau must be a finite number"),
        (("--dt", "inf"), "dt must be a finite number"),
        (("--duration", "inf"), "duration must be a finite number"),
        (("--dt", "1e-9"), "over the memory budget"),
        (("--K", "1e308"), "K = 1e\\+308 is out of range"),
    ],
)
def test_move_options_give_one_line_errors(capsys, tmp_path, args, match):
    rc, out, err = _cli(capsys, *MOVE, "--out", tmp_path / "mv", *args)
    assert rc == 2 and err.startswith("pkpmp: error: ") and err.count("\n") == 1, err
    assert re.search(match, err), err
    assert not (tmp_path / "mv").exists()  # refused before anything was written


@pytest.mark.parametrize(
    "args, match",
    [
        (("check", "stewart_sim", "--poses", "0"), "number of poses = 0 is out of range"),
        (("check", "stewart_sim", "--seed", "-1"), "seed = -1 is out of range"),
        (("train", "delta_kr3_legs", "--recipe", "quick", "--epochs", "0", "--out", "{tmp}/a.pt"), "epochs = 0"),
        (("train", "delta_kr3_legs", "--recipe", "quick", "--samples", "0", "--out", "{tmp}/a.pt"), "n_samples = 0"),
        (("evaluate", "stewart_sim", "{tmp}/zero.pt"), "not a readable pkpmp checkpoint"),
        (("demo", "--seed", "-1", "--out", "{tmp}/demo"), "seed = -1 is out of range"),
        (("demo", "--device", "garbage!", "--out", "{tmp}/demo"), "is not a torch device"),
        (("check", "{tmp}"), "is a folder"),
    ],
)
def test_bad_arguments_are_one_line(capsys, tmp_path, args, match):
    (tmp_path / "zero.pt").write_bytes(b"")
    rc, out, err = _cli(capsys, *(a.format(tmp=tmp_path) for a in args))
    assert rc == 2 and err.count("\n") == 1 and match in err, err


def test_evaluate_refuses_a_band_that_is_not_a_fraction(stewart, tmp_path, capsys):
    ckpt = save_schema(build_model(stewart[0], "ann", hidden=(8,)), tmp_path / "s.pt")
    for band, match in (("-1", "band = -1 is out of range"), ("nan", "band must be a finite number")):
        rc, out, err = _cli(capsys, "evaluate", "stewart_sim", ckpt, "--band", band, "--poses", "50")
        assert rc == 2 and match in err and "RMSE" not in out, (out, err)


@pytest.mark.parametrize(
    "content, match",
    [
        ("", "is empty"),
        ("x,y,z,roll,pitch,yaw,q1,q2,q3,q4,q5,q6\n", "has a header but no data rows"),
        ("x;y;z\n1;2;3\n", "separated by ';'"),
        ("x,y,z,roll,pitch,yaw,q1,q2,q3,q4,q5,q6\n0,0,0.45,0,0,0,a,b,c,d,e,f\n", "'a' is not a number"),
        ("x,y,z,roll,pitch,yaw,q1,q2,q3,q4,q5,q6\n0,0,0.45,0,0\n", "5 cells where the header has 12"),
        (b"\x00\xff\xfe binary", "binary data"),
    ],
)
def test_bad_data_files_are_one_line(capsys, tmp_path, content, match):
    data = tmp_path / "d.csv"
    (data.write_bytes if isinstance(content, bytes) else data.write_text)(content)
    for args in (("train", "stewart_sim", "--data", data, "--out", tmp_path / "x.pt"), ("stream", "stewart_sim", data)):
        rc, out, err = _cli(capsys, *args)
        assert rc == 2 and match in err and err.count("\n") == 1, err


def test_run_pmp_reads_any_numbers_and_refuses_the_rest(stewart):
    robot, cf, home, q = stewart
    cfg = PMPConfig(duration=0.2)
    ref = run_pmp(cf, q, home, cfg).final_pose
    for target in (q.tolist(), q.numpy()):
        torch.testing.assert_close(run_pmp(cf, target, home.numpy(), cfg).final_pose, ref, atol=1e-3, rtol=0)
    for half in (torch.float16, torch.bfloat16):  # promoted, with a warning stating half the spacing there
        x = q.to(half).abs().max()
        resolution = float(torch.nextafter(x, torch.tensor(float("inf"), dtype=half)) - x) / 2
        with pytest.warns(PkpmpWarning, match=f"is {str(half)[6:]}: its values carry only {resolution:.3g} "):
            got = run_pmp(cf, q.to(half), home.numpy(), cfg).final_pose
        torch.testing.assert_close(got, run_pmp(cf, q.to(half).double(), home.numpy(), cfg).final_pose)
    with pytest.raises(ConfigError, match="at least one target"):
        run_pmp(cf, q[None][:0], home, cfg)
    with pytest.raises(ConfigError, match=r"q0 must be \(6,\) or \(1, 6\); got \(3,\)"):
        run_pmp(cf, q, home, cfg, q0=torch.zeros(3))
    with pytest.raises(ConfigError, match="real numbers"):
        run_pmp(cf, q.to(torch.complex128), home, cfg)
    with pytest.raises(ConfigError, match="must be a body schema"):
        run_pmp(object(), q, home, cfg)


@pytest.mark.slow
def test_readme_benchmark_command_runs_without_a_checkpoint(tmp_path):
    """`python benchmarks/pmp.py` with no arguments used an untrained PINN that starts out of stroke."""
    env = {**os.environ, "PKPMP_CACHE": str(tmp_path / "cache")}
    p = subprocess.run(
        [sys.executable, "benchmarks/pmp.py", "--batch", "200", "--results", tmp_path],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert "pkpmp PINN (chain-rule J_inv)" in p.stdout and json.loads((tmp_path / "pmp.json").read_text())["machine"]


# --- data loss ------------------------------------------------------------------------------------------------


def test_outputs_never_replace_a_users_file(capsys, tmp_path):
    mine = tmp_path / "mv" / "trajectory.csv"
    mine.parent.mkdir()
    mine.write_text("my data")
    rc, _, err = _cli(capsys, *MOVE, "--out", tmp_path / "mv")
    assert rc == 2 and "trajectory.csv exists and pkpmp did not write it" in err and mine.read_text() == "my data"
    assert not (tmp_path / "mv" / "trajectory.npz").exists()  # refused before anything was written
    # train --out onto an unrelated file, and onto a name whose curve file is the user's
    (tmp_path / "notes.txt").write_text("keep")
    (tmp_path / "model_curve.csv").write_text("keep too")
    for out in ("notes.txt", "model.pt"):
        rc, _, err = _cli(capsys, "train", "delta_kr3_legs", "--recipe", "quick", "--out", tmp_path / out)
        assert rc == 2 and "pkpmp did not write it" in err
    assert (tmp_path / "notes.txt").read_text() == "keep" and (tmp_path / "model_curve.csv").read_text() == "keep too"
    assert not (tmp_path / "model.pt").exists()
    # --out naming a file where a folder is needed
    rc, _, err = _cli(capsys, *MOVE, "--out", tmp_path / "notes.txt")
    assert rc == 2 and "is a file; give a folder" in err


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_pkpmp_replaces_its_own_files_but_not_edited_ones(capsys, tmp_path):
    out = tmp_path / "mv"
    assert _cli(capsys, *MOVE, "--out", out)[0] == 0
    assert written_by_pkpmp(out / "trajectory.csv") and (out / MANIFEST).is_file()
    assert _cli(capsys, *MOVE, "--out", out)[0] == 0  # its own outputs: replaced
    with (out / "trajectory.csv").open("a") as f:
        f.write("# my note\n")  # now the user's
    rc, _, err = _cli(capsys, *MOVE, "--out", out)
    assert rc == 2 and "or it changed since" in err and "# my note" in (out / "trajectory.csv").read_text()
    assert _cli(capsys, *MOVE, "--out", out, "--force")[0] == 0
    assert "# my note" not in (out / "trajectory.csv").read_text()


def test_writes_are_atomic(tmp_path):
    target = tmp_path / "f.txt"
    with atomic_write(target) as f:
        f.write("complete")
    with pytest.raises(KeyboardInterrupt), atomic_write(target) as f:
        f.write("half of the new cont")
        raise KeyboardInterrupt
    assert target.read_text() == "complete" and sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST, "f.txt"]


def test_unwritable_output_folder_is_one_line(capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    rc, _, err = _cli(capsys, *MOVE, "--out", tmp_path / "file" / "sub")
    assert rc == 2 and "is a file, not a folder" in err
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc: no read-only location to try as root")
    rc, _, err = _cli(capsys, *MOVE, "--out", "/proc/pkpmp-test-out")  # read-only even for root
    assert rc == 2 and err.startswith("pkpmp: error: cannot write") and err.count("\n") == 1, err


def _long_trajectory(tmp_path, capsys) -> Path:
    """A 60 s trajectory at 50 Hz: slow enough that a loaded machine never stalls the wall-clock
    stream past its reply watchdog (3 periods) before the test interrupts it."""
    out = tmp_path / "long"
    # --no-limits: the stream itself checks the limits of what it sends
    args = ("move", "stewart_sim", "--target-pose", "0.01", "0", "0.46", "0", "0", "0", "--duration", "60",
            "--dt", "0.02", "--K", "20", "--no-limits")  # fmt: skip
    assert _cli(capsys, *args, "--out", out)[0] == 0
    return out / "trajectory.npz"


@pytest.mark.slow  # several seconds each: the slow suite (.ci/run runs it)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_wall_clock_stream_quick_stops_and_keeps_its_log(capsys, tmp_path, sig):
    traj = _long_trajectory(tmp_path, capsys)
    log = tmp_path / "frames.log"
    p = subprocess.Popen(
        [sys.executable, "-m", "pkpmp.cli", "stream", "stewart_sim", traj, "--clock", "wall", "--log", log],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a terminal leaves it
    )
    first = p.stdout.readline()  # printed (flushed) just before the drives are enabled
    assert first.startswith("streaming 3001 steps x 6 axes at 50 Hz"), first
    time.sleep(1.5)
    p.send_signal(sig)
    rest, err = p.communicate(timeout=60)
    assert p.returncode == 130, (rest, err)
    assert "Traceback" not in err and err.strip().startswith("pkpmp: interrupted")
    assert "interrupted (Ctrl-C or SIGTERM): quick stop sent to every axis" in rest
    summary = next(line for line in rest.splitlines() if line.startswith("bus: 18006 set-points"))
    c = {k: int(re.search(rf"(?<!not ){k} (\d+)", summary).group(1)) for k in ("sent", "not sent")}
    assert c["sent"] > 0 and c["not sent"] > 0 and c["sent"] + c["not sent"] == 18006  # every set-point counted
    frames = list(can.LogReader(str(log)))  # the log is complete: every frame parses
    setpoints = [m for m in frames if L.RPDO1_BASE < m.arbitration_id <= L.RPDO1_BASE + 6]
    last = {m.arbitration_id: struct.unpack("<H", bytes(m.data[:2]))[0] for m in setpoints}
    assert len(last) == 6 and set(last.values()) == {L.Controlword.QUICK_STOP}  # every axis stopped last


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_failed_recovery_keeps_the_log(capsys, tmp_path):
    traj = _long_trajectory(tmp_path, capsys)
    log = tmp_path / "rec.log"
    rc, out, err = _cli(
        capsys, "stream", "stewart_sim", traj, "--fault", "drive_fault:0:100", "--fault",
        "drop_reply:0:100:100000", "--recover", "--log", log,
    )  # fmt: skip
    assert rc == 1 and "recovery failed: drives not enabled" in out and log.stat().st_size > 0


# --- silently wrong -------------------------------------------------------------------------------------------


def test_fault_on_a_node_that_does_not_exist(stewart, capsys, tmp_path):
    robot = stewart[0]
    with pytest.raises(ConfigError, match=r"node 7: this bus has nodes 1..6 \(0 = every node\)"):
        FakeDrives(robot, channel="t-node7", faults=[Fault("drop_reply", 7, 10)])
    traj = _long_trajectory(tmp_path, capsys)
    rc, _, err = _cli(capsys, "stream", "stewart_sim", traj, "--fault", "drop_reply:7:100")
    assert rc == 2 and "this bus has nodes 1..6" in err


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_trajectories_are_checked_for_what_they_claim(capsys, tmp_path):
    src = _long_trajectory(tmp_path, capsys)
    z = dict(np.load(src))
    units = json.loads(str(z["units"]))
    cases = {
        "nonmono": ({"time": np.r_[z["time"][:10], z["time"][11], z["time"][10], z["time"][12:]]}, "not strictly"),
        "period": ({"time": np.r_[z["time"][:100], z["time"][100] + (z["time"][100:] - z["time"][100]) / 2]},
                   "the period changes at step 101 (0.01 s after 0.02 s)"),
        "robot": ({"units": json.dumps({**units, "geometry_hash": "0123456789abcdef"})}, "made for another robot"),
        "nan": ({"q_a": np.where(np.arange(len(z["time"]))[:, None, None] == 5, np.nan, z["q_a"])}, "non-finite"),
        "onedim": ({"q_a": z["q_a"][:, 0, 0]}, "q_a must be (steps, 6)"),
    }  # fmt: skip
    for name, (change, match) in cases.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **{**z, **change})
        rc, out, err = _cli(capsys, "stream", "stewart_sim", path)
        assert rc == 2 and match in err and "set-points" not in out, (name, err)
    rc, _, err = _cli(capsys, "stream", "sps6_prototype", src.with_suffix(".csv"))  # the CSV carries its hash too
    assert rc == 2 and "made for another robot" in err


def test_measured_data_must_be_this_robots(stewart):
    robot, cf, _, _ = stewart
    poses = pkpmp.sample_workspace(robot, 200, seed=3)
    q = cf.q_a(torch.as_tensor(poses)).numpy()
    assert len(measured_dataset(robot, poses, q)) == 200
    with pytest.raises(InputFileError, match="far outside the stroke .* check the units"):
        measured_dataset(robot, poses, q * 1e3)  # millimetres
    with pytest.raises(InputFileError, match="200 of 200 poses lie outside the workspace"):
        measured_dataset(robot, poses + 1.0, q)
    with pytest.warns(PkpmpWarning, match="slightly outside the nominal stroke"):
        measured_dataset(robot, poses, np.where(np.arange(200)[:, None] == 0, robot.stroke_upper + 1e-3, q))


def test_geometry_hash_separates_axes_that_the_old_hash_merged():
    """A universal-joint axis ``-x`` and ``(1, 1e-7, 0)`` are both Pinocchio "unaligned" revolutes: the old
    hash (joint type and placement only) gave them one hash, so a checkpoint of one loaded for the other."""
    text = pkpmp.load_robot("stewart_sim").urdf_xml
    start = text.index('<joint name="leg1_u1"')
    at = text.index('<axis xyz="1 0 0"/>', start)

    def with_axis(axis: str) -> pkpmp.Robot:
        return parse_robot(text[:at] + f'<axis xyz="{axis}"/>' + text[at + len('<axis xyz="1 0 0"/>') :])

    hashes = {axis: with_axis(axis).geometry_hash for axis in ("1 0 0", "-1 0 0", "1 1e-7 0", "1 1e-11 0")}
    assert len(set(hashes.values())) == 4
    assert with_axis("1 1e-13 0").geometry_hash == hashes["1 0 0"]  # below the stated resolution (1e-12)
    assert parse_robot(text.replace("\n", "\n  ")).geometry_hash == hashes["1 0 0"]  # formatting does not count


# --- cache: names from the hash, atomic entries ----------------------------------------------------------------


def test_cache_entries_are_named_by_hash_never_by_a_user_path(stewart, tmp_path):
    robot = stewart[0]
    sneaky = parse_robot(robot.urdf_xml.replace('<robot name="stewart_sim"', '<robot name="../../../outside"'))
    recipe = pkpmp.learn.RECIPES["quick"].with_overrides(n_samples=200, epochs=1, name="../x")
    model, path, trained = cached_schema(sneaky, "ann", recipe, folder=tmp_path / "cache", progress=False)
    assert trained and path.parent == tmp_path / "cache" and path.name.startswith(robot.geometry_hash)
    assert "/" not in cache_key(sneaky, "ann", recipe, 0) and ".." not in path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]


def _hammer_cache(path: str, robot_name: str, seconds: float) -> None:
    robot = pkpmp.load_robot(robot_name)
    model = build_model(robot, "ann", hidden=(256, 256))
    end = time.time() + seconds
    while time.time() < end:
        save_schema(model, path, force=True)


@pytest.mark.slow  # four processes for several seconds
def test_concurrent_cache_writers_never_give_a_reader_a_partial_file(stewart, tmp_path):
    robot = stewart[0]
    path = tmp_path / "entry.pt"
    save_schema(build_model(robot, "ann", hidden=(256, 256)), path)
    ctx = multiprocessing.get_context("spawn")
    writers = [ctx.Process(target=_hammer_cache, args=(str(path), "stewart_sim", 3.0)) for _ in range(2)]
    for w in writers:
        w.start()
    reads, end = 0, time.time() + 3.0
    while time.time() < end:
        assert load_schema(path, robot).hidden == (256, 256)
        reads += 1
    for w in writers:
        w.join()
    assert reads > 5 and all(w.exitcode == 0 for w in writers)
    assert not list(tmp_path.glob(".entry.pt.*"))  # no temporary file left behind


def test_streamer_options_are_checked(stewart):
    robot = stewart[0]
    with pytest.raises(ConfigError, match="max_velocity must be a finite number"):
        Streamer(robot, max_velocity=float("nan"), drives=object())
    with pytest.raises(ConfigError, match="lag_time = 0 is out of range"):
        DriveParams(lag_time=0)
    with pytest.raises(ConfigError, match="cannot open the CAN bus"):
        Streamer(robot, interface="no-such-interface", drives=object())
    with pytest.raises(StreamInterrupted.__mro__[1]):  # a StreamInterrupted is a KeyboardInterrupt
        raise StreamInterrupted(None)
