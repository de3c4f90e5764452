"""The notebooks run top to bottom (with short flights) and produce their figures."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("QPDRAKE_NOTEBOOK_DURATION", "6")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    images = sum(1 for cell in nb.cells if cell.cell_type == "code"
                 for out in cell.get("outputs", []) if "image/png" in out.get("data", {})
                 or "image/svg+xml" in out.get("data", {}))
    assert images >= 2, f"{path.name} produced {images} figures"


def test_there_are_three_notebooks():
    assert {p.stem for p in NOTEBOOKS} == {"paper_experiment_rod", "paper_simulation_triangle",
                                           "diagram_tour"}
