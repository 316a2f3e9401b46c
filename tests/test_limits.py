"""Stroke/workspace checks name what is out and by how much; conditioning detects singularity."""

from __future__ import annotations

import numpy as np
import pytest

from pkpmp import LimitError, check_stroke, check_workspace, inverse_condition_number, load_robot
from pkpmp.kinematics import stroke_violations, workspace_violations


def test_stroke_violation_names_actuator_and_excess():
    r = load_robot("stewart_sim")
    q = np.full((2, 6), 0.5)
    q[1, 3] = r.actuators[3].upper + 0.002
    v = stroke_violations(r, q)
    assert len(v) == 1 and v[0].sample == (1,) and v[0].name == "leg4_actuator"
    assert v[0].excess == pytest.approx(0.002)
    with pytest.raises(
        LimitError,
        match=r"sample \(1,\): leg4_actuator = 652\.0000 mm is outside "
        r"\[336\.0000, 650\.0000\] mm by 2\.0000 mm",
    ):
        check_stroke(r, q)


def test_workspace_violation_in_degrees_for_angles():
    r = load_robot("stewart_sim")
    T = r.home_pose.copy()
    T[4] = np.radians(20)
    with pytest.raises(LimitError, match=r"pitch = 20\.0000 deg is outside \[-15\.0000, 15\.0000\] deg by 5\.0000 deg"):
        check_workspace(r, T)
    assert workspace_violations(r, r.home_pose) == []


def test_inverse_condition_number():
    J = np.eye(3)
    assert inverse_condition_number(J, 1.0) == pytest.approx(1.0)
    J[2] = J[1]
    assert inverse_condition_number(J, 1.0) == pytest.approx(0.0, abs=1e-15)
