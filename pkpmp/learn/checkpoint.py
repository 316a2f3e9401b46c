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
from typing import Any

import torch

from pkpmp.errors import InputFileError, PkpmpError
from pkpmp.learn.models import MODELS, LearnedSchema, build_model
from pkpmp.learn.train import TrainResult
from pkpmp.outputs import atomic_write
from pkpmp.robot.description import Robot
from pkpmp.validation import check_memory

__all__ = ["save_schema", "load_schema", "read_metadata"]

FORMAT = "pkpmp-schema"
VERSION = 1


def save_schema(
    result: TrainResult | LearnedSchema, path: str | Path, extra: dict | None = None, force: bool = False
) -> Path:
    """Write a trained schema (or a bare model) with its metadata, atomically.

    Raises:
        OutputError: ``path`` exists and pkpmp did not write it (without ``force``), or cannot be written.
    """
    from pkpmp.version import __version__

    model = result.model if isinstance(result, TrainResult) else result
    meta: dict[str, Any] = {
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
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    with atomic_write(path, "wb", force=force) as f:
        torch.save({"format": FORMAT, "version": VERSION, "meta": json.dumps(meta), "state_dict": state}, f)
    return path


def _read(path: Path) -> tuple[dict, dict]:
    """The checkpoint's metadata and state dict, every field checked before anything is built."""
    if not path.is_file():
        raise InputFileError(f"no checkpoint file {str(path)!r}")
    check_memory(2 * path.stat().st_size, f"loading {path.name}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch.load raises many types on damaged input (EOFError, KeyError, ...)
        first = str(e).splitlines()[0][:200] if str(e) else ""
        raise InputFileError(
            f"{path} is not a readable pkpmp checkpoint (empty, truncated or another format): {type(e).__name__}"
            + (f": {first}" if first else "")
        ) from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise InputFileError(f"{path} is not a pkpmp schema checkpoint (expected format {FORMAT!r})")
    if blob.get("version") != VERSION:
        raise InputFileError(f"{path}: checkpoint version {blob.get('version')!r} is not supported (this is {VERSION})")
    try:
        meta = json.loads(blob["meta"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputFileError(f"{path}: the checkpoint metadata is not valid JSON ({e})") from e
    state = blob.get("state_dict")
    if not isinstance(meta, dict) or not isinstance(state, dict):
        raise InputFileError(f"{path}: a checkpoint needs a metadata object and a state dict")
    arch = meta.get("architecture")
    problems = []
    for key, kind in (("robot", str), ("geometry_hash", str), ("architecture", dict)):
        if not isinstance(meta.get(key), kind):
            problems.append(f"{key!r} missing or not a {kind.__name__}")
    if isinstance(arch, dict):
        if arch.get("kind") not in MODELS:
            problems.append(f"architecture kind {arch.get('kind')!r} is not one of {', '.join(MODELS)}")
        hidden = arch.get("hidden")
        if not (
            isinstance(hidden, list)
            and 0 < len(hidden) <= 64
            and all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden)
        ):
            problems.append(f"architecture hidden {hidden!r} is not a list of positive layer widths")
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        problems.append("the state dict holds something other than named tensors")
    if problems:
        raise InputFileError(f"{path}: damaged checkpoint metadata: " + "; ".join(problems))
    return meta, state


def read_metadata(path: str | Path) -> dict:
    """The JSON metadata of a checkpoint (robot, hash, architecture, recipe, validation, ...)."""
    return _read(Path(path))[0]


def load_schema(path: str | Path, robot: Robot) -> LearnedSchema:
    """Load a schema for ``robot``.

    The architecture in the metadata is checked against the shapes of the stored weights before the
    model is built (a checkpoint claiming layers of 200,000 units is refused, not allocated).

    Raises:
        InputFileError: missing, truncated or foreign file; damaged metadata; weights that do not fit.
        PkpmpError: a checkpoint for another robot or geometry.
    """
    path = Path(path)
    meta, state = _read(path)
    if meta["geometry_hash"] != robot.geometry_hash:
        raise PkpmpError(
            f"{path} was trained for robot {meta['robot']!r} (geometry {meta['geometry_hash']}); this robot is "
            f"{robot.name!r} (geometry {robot.geometry_hash}); retrain for this robot"
        )
    arch = meta["architecture"]
    cls = MODELS[arch["kind"]]
    n_in, n_out = cls.network_io(robot)
    widths = [n_in, *arch["hidden"], n_out]
    expected: dict[str, tuple[int, ...]] = {}
    for i, (a, b) in enumerate(zip(widths, widths[1:])):
        expected[f"net.{2 * i}.weight"], expected[f"net.{2 * i}.bias"] = (b, a), (b,)
    stored = {k: tuple(v.shape) for k, v in state.items() if k.startswith("net.")}
    if stored != expected:
        diff = sorted(set(stored.items()) ^ set(expected.items()))[:3]
        raise InputFileError(
            f"{path}: the stored weights do not fit a {arch['kind']} network with hidden layers {arch['hidden']} "
            f"for {robot.name} (first differences: {diff})"
        )
    if bad := [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]:
        raise InputFileError(
            f"{path}: {len(bad)} stored tensor(s) hold NaN or infinity (first: {bad[0]}); the checkpoint is damaged "
            "or its training diverged: retrain"
        )
    model = build_model(robot, arch["kind"], hidden=tuple(arch["hidden"]))
    # The normalisation buffers are computed from the robot (strokes, workspace, output points): stored ones
    # that disagree would silently replace this robot's strokes or workspace with someone else's.
    for name, built in model.named_buffers():  # buffers only: a learned geometry's parameters are learned
        if name.startswith("net.") or name not in state:
            continue
        stored = state[name]
        if stored.shape != built.shape or not torch.allclose(stored.double(), built.double(), rtol=1e-5, atol=1e-7):
            gap = float((stored.double() - built.double()).abs().max()) if stored.shape == built.shape else float("inf")
            raise InputFileError(
                f"{path}: the stored normalisation {name!r} disagrees with {robot.name}'s (largest difference "
                f"{gap:.3g}): the checkpoint was edited or made for other strokes or another workspace; retrain"
            )
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise InputFileError(f"{path}: weights do not fit a {arch['kind']} model: {str(e).splitlines()[0]}") from e
    model.eval()
    model.metadata = meta
    return model
