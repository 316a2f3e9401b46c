"""Every notebook runs top to bottom with small settings (PKPMP_NOTEBOOK_FAST=1)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("PKPMP_NOTEBOOK_FAST", "1")
    monkeypatch.setenv("PKPMP_CACHE", str(tmp_path / "cache"))
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:  # committed notebooks carry no outputs
        assert cell.cell_type != "code" or not cell.get("outputs"), f"{path.name}: strip outputs before committing"
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert os.listdir(tmp_path)
