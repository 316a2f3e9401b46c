"""Points of a box (a workspace, a stroke range): its corners and seeded uniform samples.

One implementation for the workspace sampler (:func:`pkpmp.kinematics.sampling.sample_workspace`), the
design generators (strokes from the workspace), the workspace inference and the learned schemas'
normalisation statistics.
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_corners", "sample_box"]


def box_corners(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``(2^n, n)`` corners of the box ``[lower, upper]`` (the first coordinate varies slowest)."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    grid = np.array(np.meshgrid(*[[a, b] for a, b in zip(lower, upper)], indexing="ij"))
    return grid.reshape(len(lower), -1).T


def sample_box(lower: np.ndarray, upper: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, len(lower))`` points uniform in the box, drawn from ``rng`` (one ``rng.random`` call, so a seeded
    generator gives the same points on every machine)."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    return lower + (upper - lower) * rng.random((n, len(lower)))
