"""Studies (pkpmp.sweep): the study file's checks, the store, the engines, pkpmp sweep and reproduce on them."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pkpmp.errors import ConfigError, InputFileError, OutputError
from pkpmp.sweep import TASKS, load_study, run_study, shipped_studies, study_from_dict
from pkpmp.sweep.runner import cell_key

TINY = {
    "study": "tiny",
    "task": "pmp",
    "fixed": {"robot": "stewart_sim", "targets": 2, "duration": 0.6, "tau": 0.3},
    "grid": {"K": [50, 100]},
    "sample": {"n": 2, "seed": 0, "axes": {"B_Q": {"uniform": [0.0, 0.05]}}},
}


def _metrics(result) -> list[dict]:
    return [r["metrics"] for r in result.records]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"grdi": {}}, "unknown key 'grdi'"),
        ({"task": "fly"}, "task must be one of pmp, paper, train, calibrate, workspace"),
        ({"study": "a b"}, "study must be a name of letters"),
        ({"grid": {"k": [1]}}, "task pmp has no parameter 'k'; valid: robot, schema"),
        ({"grid": {"K": 5}}, "grid.K must be a non-empty list"),
        ({"grid": {"K": [-1]}}, "K must be in [0, 1e+09]; got -1"),
        ({"grid": {"K": ["x"]}}, "K must be a number; got 'x'"),
        ({"grid": {"B_Q": [0.1]}}, "parameter 'B_Q' is given twice"),
        ({"sample": {"n": 2, "axes": {"K": {"normal": [0, 1]}}}}, "sample.axes.K must be one of {uniform"),
        ({"sample": {"n": 2, "axes": {"K": {"uniform": [5, 1]}}}}, "must be [lo, hi] with finite lo <= hi"),
        ({"sample": {"n": 0, "axes": {"K": {"uniform": [1, 5]}}}}, "sample.n must be an integer >= 1"),
        ({"batch": 0}, "batch must be an integer in [1, 10000]"),
        ({"fixed": {"robot": "no_such.urdf"}}, "robot: no file"),
        ({"fixed": {"mapping": "inverse"}}, "mapping must be one of admittance, transpose, dls"),
    ],
)
def test_a_study_that_is_not_valid_is_refused_in_one_line_naming_the_key(change, message):
    with pytest.raises(ConfigError) as e:
        study_from_dict({**TINY, **change}, source="s.yaml")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_cells_are_the_grid_times_the_seeded_sample_with_every_parameter_resolved():
    study = study_from_dict(TINY)
    assert len(study.cells) == 4 and study.axes == ("K", "B_Q")
    assert [c["K"] for c in study.cells] == [50.0, 50.0, 100.0, 100.0]
    b_q = [c["B_Q"] for c in study.cells]
    assert b_q[:2] == b_q[2:] and all(0 <= v <= 0.05 for v in b_q) and b_q[0] != b_q[1]
    assert study_from_dict(TINY).cells == study.cells  # seeded
    assert set(study.cells[0]) == set(TASKS["pmp"].parameters)  # defaults fill the rest
    other = study_from_dict({**TINY, "sample": {**TINY["sample"], "seed": 1}})
    assert [c["B_Q"] for c in other.cells] != b_q


def test_a_list_of_grids_is_the_union_of_their_products():
    data = {**TINY, "sample": None, "grid": [{"K": [50, 100], "D": [0, 1]}, {"K": [300]}]}
    study = study_from_dict(data)
    assert study.axes == ("K", "D") and [(c["K"], c["D"]) for c in study.cells] == [
        (50, 0), (50, 1), (100, 0), (100, 1), (300, 0)]  # fmt: skip


def test_paths_in_a_study_file_are_relative_to_its_folder_and_their_content_is_part_of_the_key(tmp_path):
    from pkpmp.robot.designs import bundled_urdf

    (tmp_path / "robots").mkdir()
    robot = tmp_path / "robots" / "mine.urdf"
    robot.write_text(bundled_urdf("stewart_sim"))
    spec = tmp_path / "s.yaml"
    spec.write_text("study: mine\ntask: workspace\nfixed: {robot: robots/mine.urdf, samples: 50, grid: 3}\n")
    study = load_study(spec)
    assert study.cells[0]["robot"] == str(robot.resolve())
    key = cell_key("workspace", study.cells[0])
    robot.write_text(bundled_urdf("stewart_sim") + "<!-- edited -->\n")
    assert cell_key("workspace", study.cells[0]) != key  # an edited file is computed again


def test_a_study_file_that_is_missing_or_not_yaml_is_refused(tmp_path):
    with pytest.raises(InputFileError, match="no study file 'nothing' and no shipped study of that name"):
        load_study("nothing")
    bad = tmp_path / "bad.yaml"
    bad.write_text("study: [unclosed\n")
    with pytest.raises(InputFileError, match="is not valid YAML at line"):
        load_study(bad)


def test_every_shipped_study_loads():
    studies = shipped_studies()
    assert {"table1", "table2", "stiffness", "calibration", "learned_ablation", "workspace"} <= set(studies)
    for name in studies:
        assert load_study(name).cells


def test_a_study_runs_stores_every_cell_and_a_rerun_computes_nothing_new(tmp_path):
    study = study_from_dict(TINY)
    lines: list[str] = []
    first = run_study(study, tmp_path, progress=lines.append)
    assert (first.computed, first.reused, first.failed) == (4, 0, 0) and len(lines) == 4
    assert all(m["pmp_status"] == "ok" and m["final_error_max_m"] < 1e-6 for m in _metrics(first))
    again = run_study(study, tmp_path)
    assert (again.computed, again.reused) == (0, 4) and _metrics(again) == _metrics(first)
    with open(first.table) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {"K", "B_Q", "robot", "final_error_max_m", "machine", "finished"} <= set(rows[0])
    assert [float(r["K"]) for r in rows] == [50, 50, 100, 100] and first.plot and first.plot.is_file()
    # a cell the study did not ask for before: only it is computed
    more = run_study(study_from_dict({**TINY, "grid": {"K": [50, 100, 200]}}), tmp_path)
    assert (more.computed, more.reused) == (2, 4)


def test_the_same_cells_give_the_same_numbers_in_local_processes(tmp_path):
    study = study_from_dict(TINY)
    serial = run_study(study, tmp_path / "serial")
    process = run_study(study, tmp_path / "process", engine="process", workers=2)
    assert _metrics(process) == _metrics(serial)  # to the last digit
    assert {r["engine"] for r in process.records} == {"process"}


def test_a_failing_cell_is_recorded_with_its_error_and_the_others_run(tmp_path):
    data = {**TINY, "sample": None, "grid": {"target": [[0, 0, 0.5, 0, 0, 0], [0, 0, 0.5]]}}
    study = study_from_dict(data)
    result = run_study(study, tmp_path)
    assert result.failed == 1 and [r["status"] for r in result.records] == ["ok", "failed"]
    assert result.records[1]["error"].startswith("target needs 6 values")
    with open(result.table) as f:
        assert "target needs 6 values" in f.read()
    again = run_study(study, tmp_path)  # a failed cell is tried again; the finished one is not
    assert (again.computed, again.reused) == (1, 1)


def test_ctrl_c_keeps_the_finished_cells(tmp_path, monkeypatch):
    task = TASKS["workspace"]
    calls, interrupt = [], [True]

    def run(params):
        calls.append(params)
        if len(calls) == 2 and interrupt.pop():
            raise KeyboardInterrupt
        return {"safe_fraction": 0.5}, {"note.txt": b"cell files"}

    monkeypatch.setitem(TASKS, "workspace", dataclasses.replace(task, run=run))
    study = study_from_dict({"study": "ws", "task": "workspace", "grid": {"seed": [1, 2, 3]}})
    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path)
    stored = list((tmp_path / "cells").glob("[0-9a-f]*.json"))
    assert len(stored) == 1 and json.loads(stored[0].read_text())["params"]["seed"] == 1
    assert (tmp_path / "cells" / stored[0].stem / "note.txt").read_bytes() == b"cell files"
    assert not (tmp_path / "ws.csv").exists()
    calls.clear()
    result = run_study(study, tmp_path)
    assert (result.computed, result.reused) == (2, 1) and [c["seed"] for c in calls] == [2, 3]


def test_a_results_file_pkpmp_did_not_write_is_not_replaced(tmp_path):
    (tmp_path / "tiny.csv").write_text("mine\n")
    with pytest.raises(OutputError):
        run_study(study_from_dict(TINY), tmp_path)
    assert (tmp_path / "tiny.csv").read_text() == "mine\n"


def test_engine_options_that_are_not_valid_are_refused(tmp_path, monkeypatch):
    study = study_from_dict(TINY)
    with pytest.raises(ConfigError, match="unknown engine 'dask'"):
        run_study(study, tmp_path, engine="dask")
    with pytest.raises(ConfigError, match="--address names a Ray cluster"):
        run_study(study, tmp_path, engine="process", address="auto")
    with pytest.raises(ConfigError, match=r"--workers must be an integer in \[1, 4096\]"):
        run_study(study, tmp_path, engine="process", workers=0)
    monkeypatch.setitem(sys.modules, "ray", None)  # Ray not installed
    with pytest.raises(ConfigError, match=r'pip install "pkpmp\[cluster\]"'):
        run_study(study, tmp_path, engine="ray")


def _pkpmp(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pkpmp.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_pkpmp_sweep_lists_the_shipped_studies_and_refuses_a_bad_one_in_one_line(tmp_path):
    listed = _pkpmp("sweep", "--list", cwd=tmp_path)
    assert listed.returncode == 0 and "table1" in listed.stdout and "learned_ablation" in listed.stdout
    (tmp_path / "s.yaml").write_text("study: s\ntask: pmp\ngrid: {K: [1, oops]}\n")
    bad = _pkpmp("sweep", "s.yaml", "--out", "o", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.strip() == "pkpmp: error: s.yaml: K must be a number; got 'oops'"


def _table_without_run_columns(path: Path) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in ("seconds", "engine", "machine", "finished")}
                for r in csv.DictReader(f)]  # fmt: skip


def _reproduce(tmp_path: Path, engine: str, *extra: str) -> str:
    done = _pkpmp("reproduce", "table1", "--analytic-only", "--engine", engine, "--out", engine, *extra, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    return done.stdout.split("wrote Fig. 5")[0]


@pytest.mark.slow
def test_reproduce_table1_prints_the_same_table_in_processes_as_in_this_one(tmp_path):
    from pkpmp import paper
    from pkpmp.kinematics.closed_form import ClosedFormKinematics
    from pkpmp.robot.loader import load_robot

    robot = load_robot("sps6_prototype")
    today = paper.format_table1(paper.table1(robot, {"analytic": ClosedFormKinematics(robot)}))
    serial = _reproduce(tmp_path, "serial")
    assert today in serial and _reproduce(tmp_path, "process", "--workers", "2") == serial
    assert (tmp_path / "serial" / "fig5_K100.png").is_file()


@pytest.mark.slow
def test_on_a_local_ray_a_shipped_study_gives_the_same_table_and_reproduce_the_same_table1(tmp_path):
    tables = []
    for engine in ("serial", "process", "ray"):
        done = _pkpmp("sweep", "stiffness", "--engine", engine, "--workers", "2", "--out", engine, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        tables.append(_table_without_run_columns(tmp_path / engine / "stiffness.csv"))
    assert tables[0] == tables[1] == tables[2] and len(tables[0]) == 10
    again = _pkpmp("sweep", "stiffness", "--engine", "ray", "--workers", "2", "--out", "ray", cwd=tmp_path)
    assert "0 computed, 10 from the store" in again.stdout
    assert _reproduce(tmp_path, "ray", "--workers", "2") == _reproduce(tmp_path, "serial")


def test_docs_sweeps_names_every_task_and_parameter():
    text = (Path(__file__).resolve().parents[1] / "docs" / "sweeps.md").read_text()
    for task in TASKS.values():
        assert f"| `{task.name}` |" in text
        missing = [p for p in task.parameters if f"`{p}`" not in text]
        assert not missing, f"docs/sweeps.md does not describe {task.name}'s {missing}"
    for name in shipped_studies():
        assert f"`{name}`" in text


@pytest.mark.slow
def test_a_train_cell_with_table2_scores_the_schema_at_the_papers_targets(tmp_path):
    from pkpmp.learn import load_schema
    from pkpmp.robot.loader import load_robot

    fixed = {"recipe": "quick", "n_samples": 2000, "epochs": 2, "table2": True, "eval_poses": 200}
    study = study_from_dict({"study": "t", "task": "train", "fixed": fixed, "grid": {"model": ["pinn_paper"]}})
    result = run_study(study, tmp_path)
    m = result.records[0]["metrics"]
    assert result.failed == 0 and 0 <= m["table2_stable"] <= 7 and m["ood_rmse"] > 0 and m["target7"]
    schema = load_schema(tmp_path / "cells" / result.records[0]["key"] / "schema.pt", load_robot("sps6_prototype"))
    assert schema.kind == "pinn_paper"
