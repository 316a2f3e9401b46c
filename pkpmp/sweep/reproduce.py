"""The paper's tables as studies: ``pkpmp reproduce`` runs the shipped ``table1`` / ``table2`` studies through
:func:`~pkpmp.sweep.runner.run_study` (on any engine, resumable) and turns their records back into
:class:`~pkpmp.paper.Row` s for :func:`~pkpmp.paper.format_table1` / :func:`~pkpmp.paper.format_table2`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pkpmp.paper import Row
from pkpmp.pmp.metrics import PMPMetrics
from pkpmp.pmp.plots import Tracking
from pkpmp.sweep.runner import StudyResult
from pkpmp.sweep.shipped import shipped_study_path
from pkpmp.sweep.spec import Study, study_from_dict

__all__ = ["paper_study", "paper_rows", "paper_tracking"]


def paper_study(
    table: str,
    recipe: str = "default",
    seed: int = 0,
    checkpoints: dict[str, str] | None = None,
    analytic_only: bool = False,
) -> Study:
    """The shipped study of ``table`` (``table1`` or ``table2``) with the learned schemas' recipe and seed, or
    their checkpoints (``{"ANN": path, "PINN": path}``), or the analytic schema only."""
    import yaml

    path = shipped_study_path(table)
    data = yaml.safe_load(path.read_text())
    data["fixed"].update(recipe=recipe, seed=seed)
    schemas = ["analytic"] if analytic_only else data["grid"]["schema"]
    for name, checkpoint in (checkpoints or {}).items():
        if checkpoint:
            data["fixed"][f"{name.lower()}_checkpoint"] = str(Path(checkpoint).resolve())
    data["grid"]["schema"] = schemas
    return study_from_dict(data, source=path.name, folder=Path.cwd())


def paper_rows(result: StudyResult) -> list[Row]:
    """The study's records as table rows (metrics of one sample; a failed cell is a ``refused`` row)."""
    rows = []
    for r in result.records:
        p, m = r["params"], r["metrics"]

        def one(name: str, m: dict[str, Any] = m) -> np.ndarray:
            return np.array([float(m.get(name, np.nan))])

        metrics = PMPMetrics(one("final_rmse_m"), one("final_mae_m"), np.full(1, np.nan), one("tracking_mae_m"),
                             one("tracking_rmse_m"), one("settling_time_s"))  # fmt: skip
        status = m.get("pmp_status", "ok") if r["status"] == "ok" else f"refused: {r['error']}"
        rows.append(Row(p["schema"], p["K"], p["target"], status, metrics, float(m.get("fk_disagreement_m", np.nan)),
                        bool(m.get("fk_same_mode", False)), None))  # fmt: skip
    return rows


def paper_tracking(result: StudyResult, out: str | Path) -> dict[float, dict[str, Tracking]]:
    """Per K, each schema's stored Fig. 5 tracking (``cells/KEY/tracking.npz`` under the study's folder)."""
    panels: dict[float, dict[str, Tracking]] = {}
    for r in result.records:
        if "tracking.npz" not in r.get("files", []):
            continue
        with np.load(Path(out) / "cells" / r["key"] / "tracking.npz") as z:
            t = Tracking(z["time"], z["q_ref"], z["q_a"], z["q_target"])
        panels.setdefault(r["params"]["K"], {})[r["params"]["schema"]] = t
    return panels
