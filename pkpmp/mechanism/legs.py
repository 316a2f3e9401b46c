"""Closed-form leg formulas shared by the design generators and the closed-form kinematics (numpy).

A rotary leg (a Delta's arm): a motor about a unit axis ``n`` at ``B`` turns an arm ``r0`` (orthogonal to
``n``), the elbow ``E(th) = B + cos th r0 + sin th (n x r0)``; a rigid forearm of length ``l_f`` joins it to
the anchor ``P``. With ``v = P - B``: ``A cos th + B sin th = c`` where ``A = 2 v.r0``, ``B = 2 v.(n x r0)``,
``c = |v|^2 + |r0|^2 - l_f^2``, so ``th = atan2(B, A) + s acos(c / hypot(A, B))`` with ``s`` the working
branch.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rotary_angle"]


def rotary_angle(
    v: np.ndarray, arm: np.ndarray, nxr: np.ndarray, forearm: float | np.ndarray, branch: float | np.ndarray
) -> np.ndarray:
    """Motor angle of rotary legs (numpy, vectorised over legs): the elbow ``E(th) = B + cos th r0 + sin th
    (n x r0)`` at distance ``forearm`` from the anchor, ``v = P_g - B``; ``A cos th + B sin th = c`` solved
    on the ``branch`` (+-1) of ``acos``. NaN where the anchor is out of reach. (The batched torch form, with
    its gradient-safe masking, is in :class:`pkpmp.kinematics.closed_form.ClosedFormKinematics`; a test proves
    them equal.)"""
    A, B = 2 * (v * arm).sum(-1), 2 * (v * nxr).sum(-1)
    c = (v * v).sum(-1) + (arm * arm).sum(-1) - np.asarray(forearm) ** 2
    with np.errstate(invalid="ignore"):
        return np.arctan2(B, A) + branch * np.arccos(c / np.sqrt(A * A + B * B))
