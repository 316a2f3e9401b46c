"""A study: one task kind run over a grid or a seeded random sample of named axes (docs/sweeps.md).

A study file is YAML::

    study: stiffness            # the name of the results files (letters, digits, _ and -)
    task: pmp                   # what one cell does: pmp, paper, train, calibrate, workspace
    fixed:                      # parameters every cell shares (the task's defaults fill the rest)
      robot: stewart_sim
    grid:                       # every combination of these values (a Cartesian product); a list of such
      K: [20, 100, 300]         # mappings is the union of their products
      D: [0, 2]
    sample:                     # and/or seeded random values, combined with every grid cell
      n: 4
      seed: 0
      axes:
        B_Q: {uniform: [0.0, 0.05]}
        target_seed: {integers: [0, 1000]}
    batch: 2                    # cells per engine task (cheap cells batched: an engine's overhead per task)

Each cell is the task's parameters: its defaults, then ``fixed``, then the cell's axis values. A parameter
is checked by the task (:mod:`pkpmp.sweep.tasks`) when the study is loaded, so a typo fails in one line
before anything runs. Paths (a robot file, a checkpoint) are relative to the study file's folder.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pkpmp.errors import ConfigError, InputFileError

__all__ = ["Study", "load_study", "study_from_dict"]

_KEYS = ("study", "task", "fixed", "grid", "sample", "batch", "description")
_DISTRIBUTIONS = ("uniform", "loguniform", "integers", "choice")


@dataclass(frozen=True)
class Study:
    """A validated study: its cells are :attr:`cells` (each a complete parameter dict of the task).

    Attributes:
        name: the results files' stem.
        task: the task kind (a key of :data:`pkpmp.sweep.tasks.TASKS`).
        axes: the parameters that vary, in the order the study names them (grid first, then sampled).
        cells: one dict per cell: every parameter of the task, resolved (defaults, fixed, axes).
        batch: cells per engine task.
        folder: where relative paths in the study resolve.
        description: the study's own words (optional).
    """

    name: str
    task: str
    axes: tuple[str, ...]
    cells: tuple[dict[str, Any], ...]
    batch: int = 1
    folder: Path = field(default_factory=Path.cwd)
    description: str = ""


def _where(source: str, key: str) -> str:
    return f"{source}: {key}"


def _sampled(name: str, spec: object, n: int, rng: np.random.Generator, source: str) -> list[Any]:
    if not (isinstance(spec, Mapping) and len(spec) == 1 and next(iter(spec)) in _DISTRIBUTIONS):
        raise ConfigError(f"{_where(source, f'sample.axes.{name}')} must be one of {{uniform: [lo, hi]}}, "
                          f"{{loguniform: [lo, hi]}}, {{integers: [lo, hi]}}, {{choice: [a, b, ...]}}; got "
                          f"{spec!r}")  # fmt: skip
    kind, values = next(iter(spec.items()))
    if kind == "choice":
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{_where(source, f'sample.axes.{name}.choice')} must be a non-empty list")
        return [values[int(i)] for i in rng.integers(0, len(values), n)]
    ok = isinstance(values, list) and len(values) == 2 and all(isinstance(v, (int, float)) for v in values)
    if not ok or not all(math.isfinite(v) for v in values) or values[0] > values[1]:
        raise ConfigError(f"{_where(source, f'sample.axes.{name}.{kind}')} must be [lo, hi] with finite lo <= hi; "
                          f"got {values!r}")  # fmt: skip
    lo, hi = values
    if kind == "integers":
        if not all(float(v).is_integer() for v in values):
            raise ConfigError(f"{_where(source, f'sample.axes.{name}.integers')} must be two integers; got {values!r}")
        return [int(v) for v in rng.integers(int(lo), int(hi) + 1, n)]
    if kind == "loguniform":
        if lo <= 0:
            raise ConfigError(f"{_where(source, f'sample.axes.{name}.loguniform')} needs lo > 0; got {lo!r}")
        return [float(v) for v in np.exp(rng.uniform(math.log(lo), math.log(hi), n))]
    return [float(v) for v in rng.uniform(lo, hi, n)]


def study_from_dict(data: object, source: str = "study", folder: Path | None = None) -> Study:
    """Validate a study given as a mapping (the parsed YAML) and expand its cells.

    Raises:
        ConfigError: in one line, naming the key, what it holds and what would be valid.
    """
    from pkpmp.sweep.tasks import TASKS

    if not isinstance(data, Mapping):
        raise ConfigError(f"{source} must be a mapping with keys {', '.join(_KEYS)}; got {type(data).__name__}")
    unknown = [k for k in data if k not in _KEYS]
    if unknown:
        raise ConfigError(f"{source}: unknown key {unknown[0]!r}; valid: {', '.join(_KEYS)}")
    name = data.get("study")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name):
        raise ConfigError(f"{_where(source, 'study')} must be a name of letters, digits, _ and - (the results "
                          f"files' stem); got {name!r}")  # fmt: skip
    task_name = data.get("task")
    if task_name not in TASKS:
        raise ConfigError(f"{_where(source, 'task')} must be one of {', '.join(TASKS)}; got {task_name!r}")
    task = TASKS[str(task_name)]
    fixed = data.get("fixed") or {}
    raw_grid = data.get("grid") or {}
    grids: list[Any] = raw_grid if isinstance(raw_grid, list) and raw_grid else [raw_grid]
    sample = data.get("sample")
    if not isinstance(fixed, Mapping):
        raise ConfigError(f"{_where(source, 'fixed')} must be a mapping of parameter: value; got {fixed!r}")
    for g in grids:
        if not isinstance(g, Mapping):
            raise ConfigError(f"{_where(source, 'grid')} must be a mapping of parameter: [values], or a list of such "
                              f"mappings (their union); got {g!r}")  # fmt: skip
        for axis, values in g.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{_where(source, f'grid.{axis}')} must be a non-empty list of values; got "
                                  f"{values!r}")  # fmt: skip
    sampled: dict[str, list[Any]] = {}
    n_sample = 1
    if sample is not None:
        if not isinstance(sample, Mapping) or set(sample) - {"n", "seed", "axes"} or "axes" not in sample:
            raise ConfigError(f"{_where(source, 'sample')} must be a mapping with n, seed and axes; got {sample!r}")
        n_sample = sample.get("n", 1)
        seed = sample.get("seed", 0)
        for key, v, lo in (("n", n_sample, 1), ("seed", seed, 0)):
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(f"{_where(source, f'sample.{key}')} must be an integer >= {lo}; got {v!r}")
        axes = sample["axes"]
        if not isinstance(axes, Mapping) or not axes:
            raise ConfigError(f"{_where(source, 'sample.axes')} must map parameters to distributions")
        rng = np.random.default_rng(seed)
        sampled = {str(a): _sampled(str(a), spec, n_sample, rng, source) for a, spec in axes.items()}
    batch = data.get("batch", 1)
    if not isinstance(batch, int) or isinstance(batch, bool) or not 1 <= batch <= 10_000:
        raise ConfigError(f"{_where(source, 'batch')} must be an integer in [1, 10000] (cells per engine task); "
                          f"got {batch!r}")  # fmt: skip
    names = list(dict.fromkeys(str(a) for g in grids for a in g)) + list(sampled)
    repeated = [a for a in names if names.count(a) > 1] + [a for a in names if a in fixed]
    if repeated:
        raise ConfigError(f"{source}: parameter {repeated[0]!r} is given twice (fixed, grid and sample must not "
                          "share a parameter)")  # fmt: skip
    for key in [*fixed, *names]:
        if key not in task.parameters:
            raise ConfigError(f"{source}: task {task.name} has no parameter {key!r}; valid: "
                              f"{', '.join(task.parameters)}")  # fmt: skip
    folder = folder or Path.cwd()
    cells = []
    combos = [dict(zip(map(str, g), combo)) for g in grids for combo in itertools.product(*g.values())]
    for combo in combos:
        for i in range(n_sample):
            values = {**task.defaults(), **fixed, **combo}
            values.update({a: v[i] for a, v in sampled.items()})
            cells.append(task.check(values, folder, source))
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{_where(source, 'description')} must be text; got {description!r}")
    return Study(str(name), task.name, tuple(names), tuple(cells), batch, folder, description.strip())


def load_study(path: str | Path) -> Study:
    """Read and validate a study file (YAML), or a shipped study by name (``pkpmp sweep --list``).

    Raises:
        InputFileError: missing or unreadable file, not YAML.
        ConfigError: the study is not valid (:func:`study_from_dict`).
    """
    import yaml

    from pkpmp.sweep.shipped import shipped_study_path

    p = Path(path)
    if not p.exists() and not p.suffix:
        p = shipped_study_path(str(path))
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputFileError(f"study file {p} not found (pkpmp sweep --list shows the shipped studies)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError(f"study file {p} cannot be read: {e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        line = f" at line {where.line + 1}" if where is not None else ""
        raise InputFileError(f"study file {p} is not valid YAML{line}: {getattr(e, 'problem', e)}") from None
    return study_from_dict(data, source=p.name, folder=p.resolve().parent)
