"""Tolerances, in one place, by what is compared.

- FLOAT64: two float64 methods on the same quantity (m, rad, or m/m, m/rad).
- DIFFERENCES: central differences with eps = 1e-6 in float64; truncation ~eps^2 * q''' and
  round-off ~1e-16 / eps give ~1e-10; we allow 1e-7.
- PK_FLOAT32_OFFSETS: pytorch-kinematics 0.10 stores URDF offsets in float32 even after
  ``.to(float64)``: relative error ~6e-8 on offsets of up to ~1.5 m, i.e. ~1e-7 m; 5e-7 m allowed.
"""

FLOAT64 = 1e-9
DIFFERENCES = 1e-7
PK_FLOAT32_OFFSETS = 5e-7
