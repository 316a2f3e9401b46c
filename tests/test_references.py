"""References: VTGS vs min-jerk, the guarded terminal attractor, pose primitives and sequences."""

from __future__ import annotations

import math

import pytest
import torch

from pkpmp.pmp import min_jerk_reference, pose_primitive, primitive_sequence, terminal_attractor_gain, vtgs_reference

DT = 0.004
T = torch.arange(0, 2.0 + DT / 2, DT, dtype=torch.float64)


def test_vtgs_follows_min_jerk_and_lands_on_target():
    q0 = torch.tensor([1.0, 2.0], dtype=torch.float64)
    qT = torch.tensor([1.1, 1.7], dtype=torch.float64)
    qv, dqv = vtgs_reference(q0, qT, T, 1.5)
    qm, _ = min_jerk_reference(q0, qT, T, 1.5)
    # Explicit Euler of the continuous solution: agrees to O(dt) of the stroke.
    assert (qv - qm).abs().max() < 0.02 * (qT - q0).abs().max()
    torch.testing.assert_close(qv[-1], qT, atol=1e-12, rtol=0)
    assert torch.isfinite(dqv).all()


def test_terminal_attractor_gain_is_guarded():
    g = terminal_attractor_gain(T, 1.5, DT)
    assert torch.isfinite(g).all() and g.max() <= 1 / DT
    # Away from the end it equals s'/(1 - s) (check one interior point by hand).
    k = 100
    r = float(T[k]) / 1.5
    s = 10 * r**3 - 15 * r**4 + 6 * r**5
    ds = (30 * r**2 - 60 * r**3 + 30 * r**4) / 1.5
    assert float(g[k]) == pytest.approx(ds / (1 - s), rel=1e-12)
    with pytest.raises(ValueError, match="dt must be positive"):
        terminal_attractor_gain(T, 1.5, 0.0)


@pytest.mark.parametrize(
    "name, amp, wave",
    [("A", (0.02, 0.1), "sine"), ("B", (0.02, 0.1), "triangle"), ("C", (0.03,), "sine"), ("D", (0.02, 0.05), "sine")],
)
def test_primitive_rate_matches_differences_and_starts_at_center(name, amp, wave):
    center = torch.tensor([0.0, 0.0, 1.2, 0.0, 0.0, 0.0], dtype=torch.float64)
    t = torch.arange(0, 2.0, 1e-4, dtype=torch.float64)
    Tr, dTr = pose_primitive(name, center, t, 2.0, amp, wave=wave, cycles=1.0)
    torch.testing.assert_close(Tr[0], center)
    fd = torch.gradient(Tr, spacing=(t,), dim=0)[0]
    keep = torch.ones(len(t), dtype=torch.bool)
    if wave == "triangle":  # kinks at the quarter cycles
        for q in (0.25, 0.75):
            keep &= (t - 2.0 * q).abs() > 5e-4
    torch.testing.assert_close(dTr[5:-5][keep[5:-5]], fd[5:-5][keep[5:-5]], atol=1e-5, rtol=0)


def test_sequence_starts_each_segment_where_the_last_ended():
    start = torch.tensor([0.0, 0.0, 1.2, 0.0, 0.0, 0.0], dtype=torch.float64)
    amps = {"A": (0.02, 0.1), "B": (0.02, 0.1), "C": (0.03,)}
    t, Tr, dTr = primitive_sequence("CBA", start, DT, 1.0, amps, cycles=0.25)
    n = int(round(1.0 / DT))
    assert len(t) == 3 * n + 1
    steps = (Tr[1:] - Tr[:-1]).abs().max()
    omega = 2 * math.pi * 0.25 / 1.0
    assert steps < 1.5 * 0.1 * omega * DT  # largest amplitude x rate x dt: no jump anywhere
    # After C (quarter cycle) z is at its peak; B then A start from there.
    assert float(Tr[n, 2]) == pytest.approx(1.23, abs=1e-9)
    assert float(Tr[-1, 2]) == pytest.approx(1.23, abs=1e-9)
    with pytest.raises(ValueError, match="unknown primitive 'Z'"):
        primitive_sequence("Z", start, DT, 1.0, amps)
