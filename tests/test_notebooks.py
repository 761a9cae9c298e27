"""Each notebook runs top to bottom in a real Jupyter kernel (nbclient + ipykernel), with a
live meshcat server, and is committed with its outputs cleared."""

from __future__ import annotations

import os
import sys

import nbformat
import pytest
from conftest import REPO
from nbclient import NotebookClient

NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
pytestmark = pytest.mark.slow


def test_the_three_notebooks_exist():
    assert [p.name for p in NOTEBOOKS] == ["01_pick_from_image.ipynb", "02_tune_approach_pose.ipynb",
                                           "03_pick_sequence.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_outputs_are_cleared_in_git(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: outputs not cleared"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, tmp_path, monkeypatch):
    monkeypatch.setenv("SP_MOTION_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=240, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError with the failing cell and its traceback
    first = "".join(o.get("text", "") for o in nb.cells[1].outputs)
    # The kernel is this virtual environment's Python, not whatever `python` is on PATH.
    assert f"python: {sys.executable}" in first or f"python: {os.path.realpath(sys.executable)}" in first
    written = {p.name for p in tmp_path.iterdir()}
    expected = {"01_pick_from_image": {"01_pick.html", "01_positions.png"},
                "02_tune_approach_pose": {"tuned_plan_config.yaml", "02_sweep"},
                "03_pick_sequence": {"03_pick_sequence.html"}}[path.stem]
    assert expected <= written, f"{path.name} wrote {sorted(written)}"
