"""Save and load learned schemas without executing pickled code.

A checkpoint is a ``torch.save`` dict of plain types only -- ``{"format": "pkpmp-schema",
"version": 1, "meta": <JSON text>, "state_dict": {name: tensor}}`` -- and is read back with
``torch.load(weights_only=True)``, which refuses anything but tensors and primitive
containers. The metadata records the robot name and geometry hash, the architecture, the
recipe, the validation metrics, the data source and the library version; loading refuses a
checkpoint made for another robot.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch

from pkpmp.errors import PkpmpError
from pkpmp.learn.models import LearnedSchema, build_model
from pkpmp.learn.train import TrainResult
from pkpmp.robot.description import Robot

__all__ = ["save_schema", "load_schema", "read_metadata"]

FORMAT = "pkpmp-schema"
VERSION = 1


def save_schema(result: TrainResult | LearnedSchema, path: str | Path, extra: dict | None = None) -> Path:
    """Write a trained schema (or a bare model) with its metadata."""
    from pkpmp import __version__

    model = result.model if isinstance(result, TrainResult) else result
    meta = {
        "robot": model.robot.name,
        "geometry_hash": model.robot.geometry_hash,
        "architecture": model.architecture,
        "library_version": __version__,
        "dtype": str(model.q_lo.dtype).replace("torch.", ""),
    }
    if isinstance(result, TrainResult):
        meta.update(
            {
                "recipe": asdict(result.recipe),
                "seed": result.seed,
                "data": result.data_source,
                "validation": {"q_rmse": result.val_rmse, "q_max": result.val_max, "J_rel_error": result.J_rel_error},
                "train_seconds": result.seconds,
                "history": result.history.tolist(),
            }
        )
    meta.update(extra or {})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save({"format": FORMAT, "version": VERSION, "meta": json.dumps(meta), "state_dict": state}, path)
    return path


def _read(path: Path) -> dict:
    if not path.is_file():
        raise PkpmpError(f"no checkpoint file {str(path)!r}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch.load raises many types on damaged input (EOFError, KeyError, ...)
        raise PkpmpError(
            f"{path} is not a readable pkpmp checkpoint (truncated or another format): "
            f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
        ) from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise PkpmpError(f"{path} is not a pkpmp schema checkpoint (expected format {FORMAT!r})")
    if blob.get("version") != VERSION:
        raise PkpmpError(f"{path}: checkpoint version {blob.get('version')} is not supported (this is {VERSION})")
    return blob


def read_metadata(path: str | Path) -> dict:
    """The JSON metadata of a checkpoint (robot, hash, architecture, recipe, validation, ...)."""
    return json.loads(_read(Path(path))["meta"])


def load_schema(path: str | Path, robot: Robot) -> LearnedSchema:
    """Load a schema for ``robot``.

    Raises:
        PkpmpError: missing, truncated or foreign file; a checkpoint for another robot or geometry.
    """
    path = Path(path)
    blob = _read(path)
    meta = json.loads(blob["meta"])
    if meta["geometry_hash"] != robot.geometry_hash:
        raise PkpmpError(
            f"{path} was trained for robot {meta['robot']!r} (geometry {meta['geometry_hash']}); this robot is "
            f"{robot.name!r} (geometry {robot.geometry_hash}); retrain for this robot"
        )
    arch = meta["architecture"]
    model = build_model(robot, arch["kind"], hidden=tuple(arch["hidden"]))
    try:
        model.load_state_dict(blob["state_dict"])
    except RuntimeError as e:
        raise PkpmpError(f"{path}: weights do not fit a {arch['kind']} model: {str(e).splitlines()[0]}") from e
    model.eval()
    model.metadata = meta
    return model
