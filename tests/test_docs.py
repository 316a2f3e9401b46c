"""The robot-format guide cannot drift from the code: its complete example loads, checks and moves,
the blocks it quotes from ``urdf/examples`` are in those files verbatim, and its schema sketch names
exactly the elements and attributes the loader accepts."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch

import pkpmp
from pkpmp import PMPConfig, run_pmp
from pkpmp.kinematics import PinocchioKinematics
from pkpmp.kinematics.crosscheck import cross_check
from pkpmp.robot import parse_robot
from pkpmp.robot.block import BLOCK_ELEMENTS, COORDINATE_ATTRIBUTES
from pkpmp.robot.limits import LIMIT_ELEMENTS

ROOT = Path(__file__).resolve().parents[1]
GUIDE = (ROOT / "docs" / "robot-format.md").read_text()
BLOCKS = re.findall(r"```xml\n(.*?)```", GUIDE, flags=re.S)


def _complete_examples() -> list[str]:
    return [b for b in BLOCKS if "<robot" in b and "legs 2 and 3 alike" not in b]


def test_the_complete_general_example_loads_checks_and_moves():
    (text,) = _complete_examples()
    robot = parse_robot(text, "tiny_five_bar.urdf")
    mob = robot.mobility
    assert (mob.actuated, mob.task, mob.idle, mob.closure_rank, mob.closure_rows) == (2, 2, 0, 2, 3)
    np.testing.assert_allclose(robot.home_pose, [0.0, -0.1929], atol=1e-4)  # as the guide says
    assert cross_check(robot, n_poses=20, seed=1).agrees
    res = run_pmp(
        PinocchioKinematics(robot),
        target_pose=torch.tensor([0.01, -0.2], dtype=torch.float64),
        cfg=PMPConfig(duration=4.0),
    )
    assert res.status == ("ok",) and pkpmp.fk_cross_check(res).position_disagreement[0] < 1e-8


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.startswith("<!-- from urdf/examples/")])
def test_quoted_blocks_are_in_the_example_files_verbatim(block):
    first, rest = block.split("\n", 1)
    path = ROOT / re.match(r"<!-- from (\S+) -->", first).group(1)
    assert rest.rstrip() in path.read_text(), f"{path.name}'s block differs from docs/robot-format.md"


def test_the_schema_sketch_names_what_the_loader_accepts():
    sketch = ET.fromstring(BLOCKS[0])
    assert sketch.tag == "pkpmp"
    seen: dict[str, set[str]] = {}
    for el in sketch:
        seen.setdefault(el.tag, set()).update(el.attrib)
    for el in sketch.iter("limits"):  # the limits' own elements (docs/limits.md)
        for child in el:
            assert set(child.attrib) <= LIMIT_ELEMENTS[child.tag], child.tag
    # every general-model element appears with attributes the loader knows (pose_chain has its own section)
    assert set(seen) == set(BLOCK_ELEMENTS) - {"pose_chain"}
    for tag, attrs in seen.items():
        assert attrs <= BLOCK_ELEMENTS[tag], tag
    assert {a for c in sketch.iter("coordinate") for a in c.attrib} <= COORDINATE_ATTRIBUTES


def _site_builder():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "docs" / "build_site.py"
    spec = importlib.util.spec_from_file_location("build_site", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_docstring_parses_as_the_api_reference_reads_it():
    """The site's API reference (mkdocstrings, griffe's Google parser): no parameter documented that the signature
    lacks, no section that does not parse (the site build fails on these too)."""
    assert _site_builder().check_docstrings() == []


def test_the_sites_links_point_at_its_pages_and_repository_files_become_code(tmp_path):
    site = _site_builder()
    root = site.ROOT
    pages = {
        root / "README.md": site.STAGE / "index.md",
        (root / "docs" / "physics.md").resolve(): site.STAGE / "physics.md",
    }
    text = (
        "see [physics](docs/physics.md#re-import), [the test](tests/test_sim.py), "
        "[results](benchmarks/results/physics.json), [web](https://mujoco.org)"
    )
    out = site._rewrite_links(text, root / "README.md", site.STAGE / "index.md", pages)
    assert "[physics](physics.md#re-import)" in out and "the test (`tests/test_sim.py`)" in out
    assert "[results](benchmarks/physics.md)" in out and "[web](https://mujoco.org)" in out
    api = site._api_modules()
    assert {"pkpmp", "pmp", "bus", "sim", "learn", "calibration", "robot", "kinematics", "errors"} <= set(api)
    assert "cli" not in api
    targets = site.api_targets(api)
    assert targets["run_pmp"] == "pkpmp.pmp.run_pmp"  # the subpackage, not the top level's re-export
    guide = "`run_pmp(..., wrench=f)` and `robot.home_q`\n```python\nrun_pmp(schema)\n```\n[`run_pmp`](x.md)\n"
    linked = site._link_api_names(guide, targets)
    assert linked.startswith("[`run_pmp(..., wrench=f)`][pkpmp.pmp.run_pmp] and `robot.home_q`")
    assert "```python\nrun_pmp(schema)\n```" in linked and "[`run_pmp`](x.md)" in linked  # code, links untouched
