"""The notebooks run top to bottom (with short flights) and produce their figures."""

import shutil
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
# diagram_tour draws the block diagram (an SVG) with Graphviz's `dot` when it is on the PATH
# and prints the DOT text instead when it is not.
NEEDS_DOT = {"diagram_tour"}
NO_DOT = ("Graphviz 'dot' not found on PATH: {name} ran, but its block-diagram figure is drawn "
          "by dot and was not checked; install Debian's graphviz ('apt-get install graphviz', "
          "or run ./scripts/bootstrap.sh as root)")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("QPDRAKE_NOTEBOOK_DURATION", "6")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [out.get("data", {}) for cell in nb.cells if cell.cell_type == "code"
               for out in cell.get("outputs", [])]
    images = sum(1 for data in outputs if "image/png" in data or "image/svg+xml" in data)
    if path.stem in NEEDS_DOT:
        if shutil.which("dot") is None:
            assert images >= 1, f"{path.name} produced {images} figures (without dot)"
            pytest.skip(NO_DOT.format(name=path.name))
        svgs = sum(1 for data in outputs if "image/svg+xml" in data)
        assert svgs >= 1, f"{path.name} drew no block diagram although dot is on the PATH"
    assert images >= 2, f"{path.name} produced {images} figures"


def test_there_are_three_notebooks():
    assert {p.stem for p in NOTEBOOKS} == {"paper_experiment_rod", "paper_simulation_triangle",
                                           "diagram_tour"}
