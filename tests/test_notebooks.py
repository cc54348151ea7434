"""Notebooks run top to bottom on a small budget (outputs are stripped in the repo)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from discover_configs import TINY_BC_STEPS
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
WRITES = {"reacher_discovery.ipynb": ["final_positions.png"],
          "grasp_then_push.ipynb": ["starts.png", "time_lapse.png", "switch.gif", "agent_episode.gif",
                                    "compose/agent/agent.json"]}
"""What each notebook must have written (into HIRL_NB_OUT) when it ran to the end."""


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
@pytest.mark.heavy
def test_notebook_runs_and_is_stripped(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{path.name}: strip outputs"
    monkeypatch.setenv("HIRL_NB_OUT", str(tmp_path))
    monkeypatch.setenv("HIRL_NB_STEPS", "512")
    monkeypatch.setenv("HIRL_NB_EPISODES", "4")
    monkeypatch.setenv("HIRL_NB_EVAL", "1")
    monkeypatch.setenv("HIRL_NB_BC_STEPS", str(TINY_BC_STEPS))
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    for name in WRITES[path.name]:
        assert os.path.exists(tmp_path / name), name
