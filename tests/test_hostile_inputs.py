"""Property-based robustness suite: random and hostile values for every numeric option of the CLI and
the API, random files (empty, truncated, binary, another format, another robot) for every file
argument. Whatever comes in:

- the command ends with exit code 0, 1 (done, result not good) or 2 (refused), in bounded time;
- nothing reaches the user as a traceback or an "internal error" (a bug in pkpmp);
- no file the user owns changes, and a refused command writes nothing;
- the API raises only :class:`~pkpmp.errors.PkpmpError` subclasses.

The memory budget (``PKPMP_MEMORY_BUDGET``) is set low here: it is the mechanism that refuses huge
requests, and with it every accepted request stays small enough to finish quickly.
Examples are derandomised (the same ones every run, so CI is reproducible); run with
``--hypothesis-seed=<n>`` to explore others.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import io
import os
import time
from pathlib import Path

import numpy as np
import probes
import pytest
import torch
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import pkpmp
from pkpmp.bus import DRIVE_EDS, Fault
from pkpmp.cli import main
from pkpmp.errors import PkpmpError
from pkpmp.learn import RECIPES, Recipe, build_model, load_measured, load_schema, save_schema
from pkpmp.outputs import MANIFEST, written_by_pkpmp
from pkpmp.pmp import PMPConfig
from pkpmp.pmp.export import read_trajectory

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],  # no shrinking: a failure shows its example at once
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
#: (command, exit code) -> count, to check that both the accepted and the refused paths were exercised
_COUNTS: collections.Counter = collections.Counter()
#: command -> the tests that ran it
_FUZZED: collections.defaultdict[str, set[str]] = collections.defaultdict(set)
#: the command each fuzz test drives with generated numbers
_FUZZ_TESTS = {"move": "test_move_with_hostile_numbers", "check": "test_check_with_hostile_numbers",
               "train": "test_train_with_hostile_numbers", "evaluate": "test_evaluate_with_hostile_numbers",
               "stream": "test_stream_with_hostile_faults"}  # fmt: skip
TIME_LIMIT = 60.0  # seconds per command, generous for two loaded cores

HOSTILE = ["nan", "inf", "-inf", "0", "-0", "-1", "1e308", "-1e308", "1e-308", "5e-324", "1e400", "abc", "", "1,5"]


def number(valid: st.SearchStrategy, invalid_beyond: int | None = None) -> st.SearchStrategy[str]:
    """Text of a number: a plausible valid value, a hostile spelling, any float (repr) or any integer --
    each branch about as likely, so both the accepted and the refused paths are exercised.

    A valid request may legitimately take long (1,741 epochs of training): for options whose cost grows
    with the value and that the memory budget does not bound, ``invalid_beyond`` replaces "any integer"
    by integers outside the valid range (``<= 0`` or ``> invalid_beyond``).
    """
    wide = st.integers(min_value=-(10**30), max_value=10**30)
    if invalid_beyond is not None:
        wide = st.one_of(st.integers(max_value=0), st.integers(min_value=invalid_beyond + 1))
    return st.one_of(
        valid.map(str),
        st.sampled_from(HOSTILE),
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        wide.map(str),
    )


#: option -> its valid values (small enough that an accepted command finishes quickly)
MOVE_OPTIONS = {
    "--K": st.floats(1.0, 300.0),
    "--D": st.floats(0.0, 2.0),
    "--B-Q": st.floats(0.0, 0.5),
    "--dt": st.floats(0.002, 0.01),
    "--tau": st.floats(0.05, 1.0),
    "--duration": st.floats(0.05, 0.5),
}


def _option_value(option: str) -> st.SearchStrategy[tuple[str, str]]:
    return number(MOVE_OPTIONS[option]).map(lambda v: (option, v))


GOOD_POSE = ("0.01", "0", "0.47", "0", "0", "0")
POSE = st.one_of(
    st.just(list(GOOD_POSE)),
    st.lists(st.floats(-0.03, 0.03).map(str), min_size=6, max_size=6).map(lambda v: [*v[:2], "0.47", *v[3:]]),
    st.lists(number(st.floats(-0.1, 0.5)), min_size=0, max_size=7),
)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Valid files of every kind (to truncate and corrupt) and a user's files that must never change."""
    root = tmp_path_factory.mktemp("hostile")
    robot = pkpmp.load_robot("stewart_sim")
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["move", "stewart_sim", "--target-pose", "0.01", "0", "0.47", "0", "0", "0", "--duration",
                     "0.4", "--out", str(root / "good")]) == 0  # fmt: skip
    ckpt = save_schema(build_model(robot, "ann", hidden=(16,)), root / "good" / "schema.pt")
    poses = pkpmp.sample_workspace(robot, 50, seed=0)
    q = pkpmp.ClosedFormKinematics(robot).q_a(torch.as_tensor(poses)).numpy()
    pkpmp.learn.save_measured(robot, root / "good" / "measured.csv", poses, q)
    user = root / "user"
    user.mkdir()
    for name in ("notes.txt", "trajectory.csv", "model.pt", "frames.log"):
        (user / name).write_text(f"the user's {name}\n")
    return {
        "root": root,
        "trajectory.npz": root / "good" / "trajectory.npz",
        "trajectory.csv": root / "good" / "trajectory.csv",
        "schema.pt": ckpt,
        "measured.csv": root / "good" / "measured.csv",
        "user": user,
    }


def _snapshot(folder: Path) -> dict[str, str]:
    """The user's files: every file in ``folder`` that pkpmp did not write (new outputs may appear beside them)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in folder.rglob("*")
        if p.is_file() and p.name != MANIFEST and not written_by_pkpmp(p)
    }


def _run(args: list[str], files) -> tuple[int, str, str]:
    """Run the CLI in-process and check the universal properties."""
    user_before = _snapshot(files["user"])
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(args)
        except SystemExit as e:  # argparse refusing an argument
            rc = e.code
    elapsed = time.perf_counter() - t0
    text = err.getvalue()
    assert rc in (0, 1, 2), (args, rc, text[-800:])
    assert "Traceback" not in text and "internal error" not in text, (args, text[-800:])
    assert elapsed < TIME_LIMIT, (args, elapsed)
    after = _snapshot(files["user"])
    assert {k: after.get(k) for k in user_before} == user_before, args  # nothing of the user's changed
    if rc == 2 and not text.startswith("usage:"):
        assert text.count("\n") == 1 and text.startswith("pkpmp: error: "), (args, text)
    _COUNTS[args[0], rc] += 1
    test = os.environ.get("PYTEST_CURRENT_TEST", "").split("::")[-1].split(" ")[0]
    _FUZZED[args[0]].add(test)
    return rc, out.getvalue(), text


def _fresh_out(files, name: str) -> Path:
    out = files["root"] / "outs" / name
    out.mkdir(parents=True, exist_ok=True)
    for p in out.iterdir():
        p.unlink()
    return out


@pytest.fixture(autouse=True)
def _small_budget(monkeypatch, tmp_path):
    monkeypatch.setenv("PKPMP_MEMORY_BUDGET", "48M")
    monkeypatch.setenv("PKPMP_CACHE", str(tmp_path / "cache"))


@pytest.mark.slow
@SETTINGS
@given(
    opts=st.lists(st.sampled_from(sorted(MOVE_OPTIONS)).flatmap(_option_value), max_size=3),
    pose=POSE,
    mapping=st.sampled_from(["admittance", "transpose", "dls"]),
)  # fmt: skip
def test_move_with_hostile_numbers(files, opts, pose, mapping):
    out = _fresh_out(files, "move")
    args = ["move", "stewart_sim", "--out", str(out), "--duration", "0.3", "--mapping", mapping]
    args += ["--target-pose", *pose]
    for opt, v in opts:
        args += [f"{opt}={v}"]  # '=' so that '-inf' is read as a value, not an option
    rc, stdout, _ = _run(args, files)
    written = {p.name for p in out.iterdir()}
    if rc == 2:
        assert not written, written  # refused: nothing written
    else:
        assert {"trajectory.csv", "trajectory.npz", "motion.png"} <= written
        assert "nan" not in stdout.split("J_inv conditioning")[0].lower()


@SETTINGS
@given(poses=number(st.integers(1, 20), invalid_beyond=100_000), seed=number(st.integers(0, 2**40)))
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_check_with_hostile_numbers(files, poses, seed):
    _run(["check", "delta_kr3_legs", f"--poses={poses}", f"--seed={seed}"], files)


@pytest.mark.slow
@SETTINGS
@given(
    epochs=number(st.integers(1, 2), invalid_beyond=1_000_000),
    samples=number(st.integers(10, 400)),
    seed=number(st.integers(0, 2**40)),
    model=st.sampled_from(["ann", "pinn", "legwise"]),
)
def test_train_with_hostile_numbers(files, epochs, samples, seed, model):
    out = _fresh_out(files, "train")
    args = ["train", "delta_kr3_legs", "--model", model, "--recipe", "quick", "--out", str(out / "m.pt")]
    rc, _, _ = _run([*args, f"--epochs={epochs}", f"--samples={samples}", f"--seed={seed}"], files)
    if rc == 2:
        assert not list(out.iterdir())


@SETTINGS
@given(band=number(st.floats(0.0, 1.0)), poses=number(st.integers(1, 300)))
def test_evaluate_with_hostile_numbers(files, band, poses):
    rc, stdout, _ = _run(["evaluate", "stewart_sim", str(files["schema.pt"]), f"--band={band}", f"--poses={poses}"],
                         files)  # fmt: skip
    if rc == 0:
        assert "nan" not in stdout.lower()


def _seconds(v: str) -> str:
    return v + "s"


FAULT_KINDS = ["drop_reply", "drop_setpoint", "delay_reply", "drive_fault", "heartbeat_loss", "frozen_feedback"]


@SETTINGS
@given(
    fault=st.one_of(
        st.text(max_size=30),
        st.tuples(st.sampled_from([*FAULT_KINDS, "explode"]), number(st.integers(0, 6)), number(st.integers(0, 120)),
                  number(st.integers(1, 5))).map(":".join),
        st.tuples(st.sampled_from(FAULT_KINDS), number(st.integers(0, 6)), number(st.floats(0, 0.5)).map(_seconds))
        .map(":".join),
    ),
    sample=number(st.integers(0, 0)),
    bitrate=number(st.floats(1e4, 1e6)),
)  # fmt: skip
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_stream_with_hostile_faults(files, fault, sample, bitrate):
    rc, stdout, _ = _run(["stream", "stewart_sim", str(files["trajectory.npz"]), f"--fault={fault}",
                          f"--sample={sample}", f"--bitrate={bitrate}"], files)  # fmt: skip
    if rc in (0, 1):
        assert "set-points" in stdout


@pytest.mark.slow
@SETTINGS
@given(
    line=st.integers(0, 10**4),
    how=st.sampled_from(["delete", "junk", "empty value", "bad number", "duplicate", "swap type"]),
    junk=st.text(max_size=16),
    node_ids=st.sampled_from([None, "1,2,3,4,5,6", "6,5,4,3,2,1", "1,2,3", "0,1,2,3,4,5", "1,1,2,3,4,5", "x,y",
                              "1,2,3,4,5,128", "", "10,20,30,40,50,60"]),
)  # fmt: skip
def test_stream_with_a_damaged_eds_and_hostile_node_ids(files, line, how, junk, node_ids):
    """The EDS describes both the fake drives and the host's view of them: a damaged one is refused in one
    line or works; it never crashes either side."""
    lines = DRIVE_EDS.read_text().splitlines()
    i = line % len(lines)
    key = lines[i].split("=")[0]
    lines[i] = {
        "delete": "",
        "junk": junk,
        "empty value": f"{key}=",
        "bad number": f"{key}=0x{junk.encode().hex() or 'zz'}g",
        "duplicate": lines[i] + "\n" + lines[i],
        "swap type": f"{key}=0x0008" if key == "DataType" else lines[i],
    }[how]
    bad = files["root"] / "damaged.eds"
    bad.write_text("\n".join(lines))
    ids = [] if node_ids is None else ["--node-ids", node_ids]
    rc, stdout, _ = _run(["stream", "stewart_sim", str(files["trajectory.npz"]), "--eds", str(bad), *ids], files)
    if rc in (0, 1):
        assert "set-points" in stdout


def _corrupt(data: bytes, how: str, at: int, junk: bytes) -> bytes:
    cut = at % (len(data) + 1)
    return {"truncate": data[:cut], "empty": b"", "junk": junk, "splice": data[:cut] + junk + data[cut + len(junk) :],
            "text": b"x,y\n1,2\n"}[how]  # fmt: skip


CORRUPTION = st.tuples(
    st.sampled_from(["truncate", "empty", "junk", "splice", "text"]), st.integers(0, 10**6), st.binary(max_size=300)
)


@pytest.mark.slow
@SETTINGS
@given(kind=st.sampled_from(["trajectory.npz", "trajectory.csv", "schema.pt", "measured.csv"]), corruption=CORRUPTION,
       suffix=st.sampled_from([".npz", ".csv", ".pt", ".txt", ""]))  # fmt: skip
def test_every_file_argument_with_damaged_files(files, kind, corruption, suffix):
    bad = files["root"] / f"bad{suffix}"
    bad.write_bytes(_corrupt(files[kind].read_bytes(), *corruption))
    out = _fresh_out(files, "damaged")
    for args in (
        ["stream", "stewart_sim", str(bad)],
        ["evaluate", "stewart_sim", str(bad), "--poses", "50"],
        ["train", "stewart_sim", "--data", str(bad), "--recipe", "quick", "--epochs", "1", "--out", str(out / "m.pt")],
        ["move", "stewart_sim", "--target-pose", "0.01", "0", "0.47", "0", "0", "0", "--duration", "0.2",
         "--schema", str(bad), "--out", str(out)],
        ["check", str(bad)],
    ):  # fmt: skip
        _run(args, files)


DATA = Path(__file__).parent / "data"


@SETTINGS
@given(kind=st.sampled_from(["robot.yaml", "robot.urdf", "rps3.xml"]), corruption=CORRUPTION,
       task=st.sampled_from([None, "effector:y,z", "effector", ":x", "nosuch:x", "effector:y,y", "effector:q"]),
       stroke=st.sampled_from([None, "mot1=-0.3:0.3", "mot1=1:-1", "mot1=nan:1", "mot9=0:1", "mot1", "=:"]),
       )  # fmt: skip
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_imports_with_damaged_sources_and_hostile_options(files, kind, corruption, task, stroke):
    folder = files["root"] / "import_src"
    folder.mkdir(exist_ok=True)
    urdf, yaml = probes.five_bar_urdf()  # pkpmp's own five-bar, as URDF + closure YAML
    src = {
        "robot.yaml": yaml.encode(),
        "robot.urdf": urdf.encode(),
        "rps3.xml": (DATA / "rps3" / "rps3.xml").read_bytes(),
    }
    for name, data in src.items():
        (folder / name).write_bytes(data)
    (folder / kind).write_bytes(_corrupt(src[kind], *corruption))
    options = [*(["--task", task] if task else []), *(["--stroke", stroke] if stroke else [])]
    out = _fresh_out(files, "import") / "robot.urdf"
    source = folder / ("rps3.xml" if kind == "rps3.xml" else "robot.urdf")
    rc, _, _ = _run(["import", str(source), *options, "--out", str(out)], files)
    assert out.exists() == (rc == 0)  # nothing written on failure
    _run(["check", str(source), "--poses", "5", *options], files)


@SETTINGS
@given(out=st.sampled_from(["notes.txt", "trajectory.csv", "model.pt", "frames.log", "sub/new.pt"]))
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_outputs_aimed_at_a_users_files(files, out):
    user = files["user"]
    _run(["train", "delta_kr3_legs", "--recipe", "quick", "--samples", "200", "--epochs", "1", "--out",
          str(user / out)], files)  # fmt: skip
    _run(["move", "stewart_sim", "--target-pose", "0.01", "0", "0.47", "0", "0", "0", "--duration", "0.2", "--out",
          str(user / out)], files)  # fmt: skip
    _run(["stream", "stewart_sim", str(files["trajectory.npz"]), "--log", str(user / out)], files)
    _run(["move", "stewart_sim", "--target-pose", "0.01", "0", "0.47", "0", "0", "0", "--duration", "0.2", "--out",
          str(user)], files)  # fmt: skip


@SETTINGS
@given(seed=st.one_of(st.integers(max_value=-1), st.integers(min_value=2**63)).map(str),
       device=st.sampled_from(["", "gpu", "cuda:99", "cpu:x", "tpu", "meta!"]))  # fmt: skip
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_demo_refuses_hostile_arguments_before_training(files, seed, device):
    for args in (["demo", f"--seed={seed}"], ["demo", f"--device={device}"]):
        rc, _, _ = _run([*args, "--out", str(_fresh_out(files, "demo"))], files)
        assert rc == 2


# --- the API -------------------------------------------------------------------------------------------------

RECIPE_FIELDS = ["n_samples", "epochs", "batch_size", "lr", "lr_final", "val_fraction", "weight_decay", "jac_weight",
                 "jac_fraction"]  # fmt: skip
VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.sampled_from([None, "x", "metric", (), (1.0, 2.0), [[1.0]], True]),
)


@SETTINGS
@given(kw=st.dictionaries(st.sampled_from(["dt", "duration", "tau", "K", "D", "B_Q", "C", "admittance", "dls_lambda",
                                           "divergence_factor", "mapping", "reference", "feedback"]), VALUE,
                          max_size=4))  # fmt: skip
def test_configs_validate_themselves(kw):
    try:
        cfg = PMPConfig(**kw)
    except PkpmpError:
        return
    assert 0 < cfg.dt <= 1 and cfg.steps >= 1 and 0 <= np.min(cfg.B_Q) < 1


@SETTINGS
@given(kw=st.dictionaries(st.sampled_from(RECIPE_FIELDS), VALUE, max_size=4))
def test_recipes_validate_themselves(kw):
    try:
        r = Recipe(**{"name": "t", "n_samples": 100, **kw})
    except PkpmpError:
        return
    assert r.epochs >= 1 and 0 < r.val_fraction < 1 and r.lr > 0


@SETTINGS
@given(text=st.text(max_size=40))
def test_fault_specs_parse_or_refuse(text):
    with contextlib.suppress(PkpmpError):
        Fault.parse(text)


@SETTINGS
@given(kind=st.sampled_from(["trajectory.npz", "trajectory.csv", "schema.pt", "measured.csv"]), corruption=CORRUPTION)
def test_api_readers_raise_only_pkpmp_errors(files, kind, corruption):
    robot = pkpmp.load_robot("stewart_sim")
    for suffix in (".npz", ".csv", ".pt", ".urdf"):
        bad = files["root"] / f"api_bad{suffix}"
        bad.write_bytes(_corrupt(files[kind].read_bytes(), *corruption))
        for read in (
            lambda path: read_trajectory(robot, path),
            lambda path: load_measured(robot, path),
            lambda path: load_schema(path, robot),
            pkpmp.load_robot,
        ):
            with contextlib.suppress(PkpmpError):
                read(bad)


def test_defaults_are_reachable():
    """The recipes and config the CLI uses by default are valid (the suite above would refuse a broken one)."""
    assert all(isinstance(r, Recipe) for r in RECIPES.values()) and PMPConfig().steps == 1500


def _both_paths_were_exercised() -> None:
    """The strategies above must reach accepted commands as well as refused ones, for every command that ran
    (the fast suite runs some of them, the slow suite the others)."""
    if not _COUNTS:
        pytest.skip("run with the rest of this file")
    for command in [c for c, test in _FUZZ_TESTS.items() if test in _FUZZED[c]]:
        accepted = _COUNTS[command, 0] + _COUNTS[command, 1]
        assert accepted > 0 and _COUNTS[command, 2] > 0, (command, dict(_COUNTS))


def test_zz_both_paths_were_exercised():
    """Runs last in the fast suite."""
    _both_paths_were_exercised()


@pytest.mark.slow
def test_zz_both_paths_were_exercised_by_the_slow_ones():
    """Runs last in the slow suite."""
    _both_paths_were_exercised()
