"""The paper reproduction on small settings: Table I shape (1/K), Table II with learned schemas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pkpmp import load_robot, paper
from pkpmp.kinematics import ClosedFormKinematics, check_stroke
from pkpmp.learn import RECIPES, build_model, train_schema


@pytest.fixture(scope="module")
def sps6():
    return load_robot("sps6_prototype")


def test_targets_are_reachable_and_table2_bounds(sps6):
    cf = ClosedFormKinematics(sps6)
    lo, hi = sps6.workspace_lower, sps6.workspace_upper
    for i, T in enumerate(paper.TABLE2_TARGETS):
        check_stroke(sps6, cf.q_a(torch.as_tensor(T, dtype=torch.float64)).numpy())
        excess = np.maximum(lo - T, T - hi)
        inside = (excess <= 0).all()
        assert inside == (i < 2)
        assert (excess[:2] <= 0.025 + 1e-12).all() and (excess[3:] <= np.radians(5) + 1e-12).all()
    q0 = cf.q_a(torch.as_tensor(sps6.home_pose))
    q1 = cf.q_a(torch.as_tensor(paper.TABLE1_TARGET, dtype=torch.float64))
    assert (q1 - q0).abs().mean().item() == pytest.approx(0.08406, abs=1e-4)  # 84 mm mean stroke


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_table1_analytic_matches_paper_tracking_shape(sps6):
    rows = paper.table1(sps6, {"analytic": ClosedFormKinematics(sps6)}, Ks=(5.0, 20.0, 100.0, 300.0))
    mae = {r.K: r.metrics.tracking_mae[0] for r in rows}
    # Our analytic tracking MAE is within 5 % of the paper's PINN column for K >= 20 ...
    for K in (20.0, 100.0, 300.0):
        assert mae[K] * 1e3 == pytest.approx(paper.PAPER_TABLE1[int(K)][6], rel=0.05)
    # ... and the final set-point error is far below the paper's 1e-4 mm (1e-9 mm for K >= 20;
    # at K = 5 the 6 s horizon leaves exp(-5 * 4.5) of the stroke, ~1e-9 mm too).
    assert max(r.metrics.final_mad[0] for r in rows if r.K >= 20) < 1e-12
    assert max(r.metrics.final_mad[0] for r in rows) < 1e-11
    assert all(r.fk_disagreement < 1e-9 and r.fk_same_mode for r in rows)
    assert "Table I" in paper.format_table1(rows)


@pytest.mark.slow
def test_table2_with_learned_schemas_small(sps6):
    recipe = RECIPES["quick"].with_overrides(n_samples=6000, epochs=2)
    pinn = train_schema(sps6, build_model(sps6, "pinn"), recipe, progress=False).model
    rows = paper.table2(sps6, {"PINN": pinn, "analytic": ClosedFormKinematics(sps6)})
    assert len(rows) == 14
    for r in rows:
        assert r.status == "ok" or r.status.startswith(("diverged", "refused"))
        assert r.result is None or torch.isfinite(r.result.pose).all()
    assert all(r.status == "ok" for r in rows if r.schema == "analytic")
    text = paper.format_table2(rows)
    assert text.count("\n") == 2 + 7
