"""Writing output files safely: never over a file pkpmp did not write, always atomically.

Every file pkpmp writes (trajectories, plots, checkpoints, logs, reports, cache entries) goes
through :func:`atomic_write`:

- the content is written to a temporary file in the same folder, flushed to disk, then renamed
  over the target (``os.replace`` is atomic on POSIX and Windows), so a failure or Ctrl-C leaves
  either the old file or the complete new one, never a partial file; a reader never sees one;
- before that, an existing target is replaced only if pkpmp wrote it and nobody changed it since:
  each folder pkpmp writes into has a manifest ``.pkpmp-manifest.json`` with the SHA-256 of every
  file it wrote there. A file that is not in the manifest, or whose content changed (the user
  edited it: it is theirs now), is refused unless ``force=True`` (the CLI's ``--force``).

:func:`check_writable` runs the same checks for a list of paths without writing anything, so a
command can refuse before a long computation rather than after it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING

from pkpmp.errors import OutputError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["MANIFEST", "atomic_write", "check_writable", "plan_outputs", "save_figure", "written_by_pkpmp"]

MANIFEST = ".pkpmp-manifest.json"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_manifest(folder: Path) -> dict[str, str]:
    try:
        data = json.loads((folder / MANIFEST).read_text())
        files = data.get("files", {}) if isinstance(data, dict) else {}
        return {k: v for k, v in files.items() if isinstance(k, str) and isinstance(v, str)}
    except (OSError, ValueError, UnicodeDecodeError):
        return {}  # no manifest, or a damaged one: nothing is known to be ours


def written_by_pkpmp(path: str | Path) -> bool:
    """``path`` is a file pkpmp wrote and nobody changed since (its manifest says so)."""
    path = Path(path)
    if not path.is_file():
        return False
    digest = _read_manifest(path.parent).get(path.name)
    try:
        return digest is not None and digest == _sha256(path)
    except OSError:
        return False


def _record(path: Path) -> None:
    folder = path.parent
    files = _read_manifest(folder)
    files[path.name] = _sha256(path)
    files = {name: digest for name, digest in files.items() if (folder / name).is_file()}
    text = json.dumps({"format": "pkpmp-manifest", "files": files}, indent=1, sort_keys=True)
    with _replaced(folder / MANIFEST, "w") as f:
        f.write(text)


def check_writable(paths: Iterable[str | Path], force: bool = False) -> None:
    """Refuse, before anything is written, paths that cannot be written safely.

    Raises:
        OutputError: a path is a folder, an existing file pkpmp did not write (without ``force``),
            or its folder cannot be created or written.
    """
    for p in map(Path, paths):
        if p.is_dir():
            raise OutputError(f"{p} is a folder; give a file name")
        if p.exists() and not force and not written_by_pkpmp(p):
            raise OutputError(
                f"{p} exists and pkpmp did not write it (or it changed since); choose another name, move it "
                "away, or pass --force (force=True) to replace it"
            )
        parent = p.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise OutputError(f"cannot write {p}: {parent} is a file, not a folder")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"cannot write {p}: the folder {parent} is not writable")


def plan_outputs(folder: str | Path, names: Iterable[str], force: bool = False) -> list[Path]:
    """The paths ``folder/name``, checked (nothing is created): ``folder`` is not a file, and each
    file can be written (:func:`check_writable`). Commands call this before their computation.

    Raises:
        OutputError: ``folder`` is an existing file, or one of the files cannot be written safely.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"--out {folder} is a file; give a folder (it is created if needed)")
    paths = [folder / n for n in names]
    check_writable(paths, force=force)
    return paths


@contextlib.contextmanager
def _replaced(path: Path, mode: str) -> Iterator[IO]:
    """A temporary file next to ``path``, flushed to disk and renamed over ``path`` on success,
    removed on any exception (``KeyboardInterrupt`` included)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the user's usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", force: bool = False) -> Iterator[IO]:
    """Open ``path`` for writing through a temporary file; rename it into place on success.

    Use as ``with atomic_write(path, "wb") as f: np.savez(f, ...)``. On an exception (including
    ``KeyboardInterrupt``) the temporary file is removed and ``path`` is left as it was.

    Args:
        path: the target file.
        mode: ``"w"`` (text) or ``"wb"`` (binary).
        force: replace an existing file even if pkpmp did not write it.

    Raises:
        OutputError: see :func:`check_writable`; or the write itself failed (disk full, permissions).
    """
    path = Path(path)
    check_writable([path], force=force)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with _replaced(path, mode) as f:
            yield f
        _record(path)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from e


def save_figure(fig: Figure, path: str | Path, dpi: int = 110, force: bool = False) -> Path:
    """Write a matplotlib figure as PNG through :func:`atomic_write`, then close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_write(path, "wb", force=force) as f:
            fig.savefig(f, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return Path(path)
