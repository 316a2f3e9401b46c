"""Run a study: the stored cells reused, the others computed on an engine, one results table.

The study's folder ``OUT`` holds:

- ``cells/KEY.json`` -- one record per finished cell (its parameters, metrics or one-line error, seconds,
  machine, time, engine), ``KEY`` the SHA-256 of the task, its parameters, the content of every file it
  reads and pkpmp's version; ``cells/KEY/`` the cell's files (e.g. a checkpoint);
- ``STUDY.csv`` -- the results table: one row per cell, every parameter and metric a column;
- ``STUDY.png`` -- a summary plot (each numeric metric against the first numeric axis).

A record is written (atomically) the moment its cell finishes, so Ctrl-C or a crash keeps every finished
cell, and a rerun computes only the cells without a record: a study that finished computes nothing new. A
failed cell is recorded with its error and does not stop the others; a rerun tries it again.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pkpmp.outputs import atomic_write, check_writable, save_figure
from pkpmp.sweep.engines import run_batches
from pkpmp.sweep.spec import Study
from pkpmp.sweep.tasks import TASKS, input_digests
from pkpmp.version import __version__

__all__ = ["StudyResult", "cell_key", "run_study"]


def cell_key(task: str, params: dict[str, Any]) -> str:
    """The stored cell's name: SHA-256 of the task, its parameters, the files it reads and pkpmp's version."""
    payload = {"task": task, "params": params, "inputs": input_digests(TASKS[task], params), "pkpmp": __version__}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` did.

    Attributes:
        records: one per cell, in the study's order (``status`` ``ok`` or ``failed``).
        computed, reused, failed: how many cells were computed now, read from the store, failed.
        table: the results table's path; plot: the summary plot's (``None`` with nothing numeric to draw).
        seconds: wall time of the run.
    """

    records: tuple[dict[str, Any], ...]
    computed: int
    reused: int
    failed: int
    table: Path
    plot: Path | None
    seconds: float

    def summary(self) -> str:
        return (f"{len(self.records)} cells: {self.computed} computed, {self.reused} from the store, {self.failed} "
                f"failed; table {self.table}" + (f", plot {self.plot}" if self.plot else ""))  # fmt: skip


def _stored(path: Path, key: str) -> dict[str, Any] | None:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None  # none, or damaged: computed again
    ok = isinstance(record, dict) and record.get("key") == key and record.get("status") == "ok"
    return record if ok else None


def _scalar(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def _table(study: Study, records: list[dict[str, Any]]) -> str:
    params = list(study.axes) + [k for k in records[0]["params"] if k not in study.axes]
    metrics = list(dict.fromkeys(k for r in records for k in r["metrics"]))
    head = ["study", "cell", *params, "status", *metrics, "error", "seconds", "engine", "machine", "finished"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in records:
        w.writerow([study.name, r["key"][:16], *(_scalar(r["params"].get(p)) for p in params), r["status"],
                    *(_scalar(r["metrics"].get(m, "")) for m in metrics), r["error"] or "", f"{r['seconds']:.3f}",
                    r["engine"], r["machine"], r["finished"]])  # fmt: skip
    return buf.getvalue()


def _numeric(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _plot(study: Study, records: list[dict[str, Any]], path: Path, force: bool) -> Path | None:
    ok = [r for r in records if r["status"] == "ok"]
    metrics = [m for m in dict.fromkeys(k for r in ok for k in r["metrics"]) if all(
        _numeric(r["metrics"].get(m)) for r in ok)][:4]  # fmt: skip
    if not ok or not metrics:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_axis = next((a for a in study.axes if all(_numeric(r["params"][a]) for r in ok)), None)
    others = [a for a in study.axes if a != x_axis]
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        groups: dict[str, list[tuple[float, float]]] = {}
        for i, r in enumerate(ok):
            label = ", ".join(f"{a}={_scalar(r['params'][a])}" for a in others) or study.name
            groups.setdefault(label, []).append((r["params"][x_axis] if x_axis else i, r["metrics"][m]))
        for label, pts in list(groups.items())[:10]:
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3, label=label)
        values = [r["metrics"][m] for r in ok]
        if min(values) > 0 and max(values) > 100 * min(values):
            ax.set_yscale("log")
        ax.set(xlabel=x_axis or "cell", ylabel=m, title=m)
        if 1 < len(groups) <= 10:
            ax.legend(fontsize=6)
    fig.suptitle(f"study {study.name} ({study.task}, {len(ok)} of {len(records)} cells ok)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, force=force)


def run_study(
    study: Study,
    out: str | Path,
    engine: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    force: bool = False,
    progress: Callable[[str], None] | None = None,
) -> StudyResult:
    """Run ``study`` into the folder ``out`` (module docstring): stored cells reused, the rest computed.

    Args:
        engine: ``serial``, ``process`` or ``ray`` (:mod:`pkpmp.sweep.engines`).
        workers: processes or Ray CPUs (default: this machine's CPUs).
        address: an existing Ray cluster.
        force: replace result files pkpmp did not write (default: refuse).
        progress: called with one line per finished cell.

    Raises:
        OutputError: a results file is not pkpmp's (before anything runs).
        ConfigError: an engine option is not valid.
    """
    import time

    t0 = time.perf_counter()
    out = Path(out)
    cells_dir = out / "cells"
    table_path, plot_path = out / f"{study.name}.csv", out / f"{study.name}.png"
    check_writable([table_path, plot_path], force=force)
    keys = [cell_key(study.task, p) for p in study.cells]
    records: list[dict[str, Any] | None] = [_stored(cells_dir / f"{k}.json", k) for k in keys]
    todo = [i for i, r in enumerate(records) if r is None]
    first = {k: i for i, k in reversed(list(enumerate(keys)))}  # a cell given twice is computed once
    unique = [i for i in todo if first[keys[i]] == i]
    check_writable([cells_dir / f"{keys[i]}.json" for i in unique], force=force)
    batches = [unique[j : j + study.batch] for j in range(0, len(unique), study.batch)]
    failed = 0
    if batches:
        work = [[(study.task, study.cells[i]) for i in b] for b in batches]
        for b, outcomes in run_batches(work, engine=engine, workers=workers, address=address):
            for i, o in zip(batches[b], outcomes):
                record = {"key": keys[i], "task": study.task, "params": study.cells[i],
                          "status": "ok" if o["error"] is None else "failed", "metrics": o["metrics"],
                          "error": o["error"], "files": sorted(o["files"]), "seconds": o["seconds"],
                          "machine": o["machine"], "finished": o["finished"], "engine": engine,
                          "pkpmp": __version__}  # fmt: skip
                for name, data in o["files"].items():
                    with atomic_write(cells_dir / keys[i] / name, "wb", force=force) as f:
                        f.write(data)
                with atomic_write(cells_dir / f"{keys[i]}.json", force=force) as f:
                    f.write(json.dumps(record, indent=1, default=str))
                records[i] = record
                failed += record["status"] == "failed"
                if progress:
                    what = "ok" if o["error"] is None else f"failed: {o['error']}"
                    progress(f"cell {i + 1}/{len(keys)} {_label(study, study.cells[i])}: {what} ({o['seconds']:.1f} s)")
    done = [records[first[k]] for k in keys]
    final = [r for r in done if r is not None]
    with atomic_write(table_path, force=force) as f:
        f.write(_table(study, final))
    plot = _plot(study, final, plot_path, force)
    return StudyResult(tuple(final), len(unique), len(keys) - len(unique), failed, table_path, plot,
                       time.perf_counter() - t0)  # fmt: skip


def _label(study: Study, params: dict[str, Any]) -> str:
    return " ".join(f"{a}={_scalar(params[a])}" for a in study.axes) or study.name
