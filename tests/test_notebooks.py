"""Notebooks run top to bottom on a small budget (outputs are stripped in the repo)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_and_is_stripped(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{path.name}: strip outputs"
    monkeypatch.setenv("HIRL_NB_OUT", str(tmp_path))
    monkeypatch.setenv("HIRL_NB_STEPS", "2048")
    monkeypatch.setenv("HIRL_NB_EPISODES", "6")
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert os.path.exists(tmp_path / "final_positions.png")
