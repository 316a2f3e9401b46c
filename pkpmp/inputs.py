"""Reading the numeric files users hand to pkpmp (CSV tables, NPZ archives) with one-line errors.

Both readers turn every way a file can be wrong -- missing, empty, binary, truncated, another
format, a text cell, a separator other than a comma -- into :class:`~pkpmp.errors.InputFileError`
naming the file and what was expected. What the columns *mean* is checked by the callers
(:func:`pkpmp.pmp.export.read_trajectory`, :func:`pkpmp.learn.data.load_measured`).

CSV: lines starting with ``#`` are comments; the column header is the first line that is not a
comment, or a comment line whose text starts with ``header_hint`` (pkpmp's own trajectories carry
their header as a comment so that ``numpy.loadtxt`` reads them as they are); cells are separated
by commas.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pkpmp.errors import InputFileError
from pkpmp.validation import check_memory

__all__ = ["CsvTable", "read_csv_table", "read_npz"]


@dataclass(frozen=True)
class CsvTable:
    """Columns by name, the data ``(rows, columns)`` float64, and the comment lines (without ``#``)."""

    columns: tuple[str, ...]
    data: np.ndarray
    comments: tuple[str, ...]

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


def _check_file(path: Path, what: str) -> None:
    if not path.is_file():
        raise InputFileError(f"no {what} file {str(path)!r}")
    check_memory(path.stat().st_size * 4, f"reading {path.name}", "split the file")


def read_csv_table(path: str | Path, what: str, header_hint: str | None = None) -> CsvTable:
    """Read a comma-separated table of numbers with a header line.

    Args:
        path: the file.
        what: what the file should be (``"trajectory"``, ``"measured data"``), for messages.
        header_hint: start of a comment line that holds the header (e.g. ``"t,"``).

    Raises:
        InputFileError: missing or unreadable file, no header, no data rows, a separator other
            than ``,``, a row with the wrong number of cells, or a cell that is not a number.
    """
    path = Path(path)
    _check_file(path, what)
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise InputFileError(f"{path.name} is not a text CSV file ({what}): it contains binary data") from e
    except OSError as e:
        raise InputFileError(f"cannot read {path}: {e.strerror or e}") from e
    comments, header, rows = [], None, []
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            body = line.lstrip("#").strip()
            comments.append(body)
            if header is None and header_hint and body.startswith(header_hint):
                header = body
            continue
        if header is None:
            header = line
            continue
        rows.append((n, line))
    if header is None:
        raise InputFileError(f"{path.name} is empty: a {what} CSV needs a header line and data rows")
    if "," not in header and any(sep in header for sep in (";", "\t")):
        sep = "';'" if ";" in header else "a tab"
        raise InputFileError(f"{path.name} is separated by {sep}; pkpmp reads comma-separated CSV ({what})")
    columns = tuple(c.strip() for c in header.split(","))
    if len(set(columns)) != len(columns) or "" in columns:
        raise InputFileError(f"{path.name}: the header {header[:80]!r} has empty or repeated column names")
    if not rows:
        raise InputFileError(f"{path.name} has a header but no data rows ({what})")
    try:
        data = np.loadtxt([line for _, line in rows], delimiter=",", ndmin=2)
        if data.shape[1] != len(columns):
            raise ValueError("column count")
    except ValueError:
        _raise_bad_cell(path.name, columns, rows)
    return CsvTable(columns, data, tuple(comments))


def _raise_bad_cell(name: str, columns: tuple[str, ...], rows: list[tuple[int, str]]) -> None:
    """Find the first row or cell numpy could not read and name it (the slow path, only on failure)."""
    for n, line in rows:
        cells = line.split(",")
        if len(cells) != len(columns):
            raise InputFileError(f"{name} line {n}: {len(cells)} cells where the header has {len(columns)} columns")
        for j, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                raise InputFileError(
                    f"{name} line {n}, column {columns[j]!r}: {cell.strip()[:30]!r} is not a number"
                ) from None
    raise InputFileError(f"{name}: the data rows could not be read as numbers")


def read_npz(path: str | Path, what: str, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read the arrays of an NPZ file (no pickled objects), refusing a damaged or foreign file.

    Raises:
        InputFileError: missing, not an NPZ archive, truncated, holding pickled objects, or
            lacking one of the ``required`` arrays.
    """
    path = Path(path)
    _check_file(path, what)
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            missing = [k for k in required if k not in names]
            if missing:
                raise InputFileError(
                    f"{path.name}: an NPZ {what} needs arrays {list(required)}; missing {missing}"
                    + (f" (it has {sorted(names)[:8]})" if names else "")
                )
            return {k: z[k] for k in names}
    except InputFileError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        first = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise InputFileError(f"{path.name} is not a readable NPZ {what} (truncated or another format): {first}") from e
