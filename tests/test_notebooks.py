"""The notebooks run top to bottom (with their small default settings)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path):
    nb = nbformat.read(path, as_version=4)
    # nbclient raises CellExecutionError on the first cell that fails.
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    # Each notebook is a walk through pictures: one that drew nothing (a figure call
    # that no longer displays, a backend switched off inline) is broken all the same.
    figures = [o for o in outputs if "image/png" in o.get("data", {})]
    assert figures, f"{path.name} displayed no figure"
    assert all(len(o["data"]["image/png"]) > 1000 for o in figures), path.name


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_valid_and_every_cell_has_an_id(path):
    """nbformat 4.5 wants an id on every cell (a missing one is a warning now and an
    error in later nbformat versions); a cell added by hand can lack one."""
    import json

    raw = json.loads(path.read_text())
    assert (raw["nbformat"], raw["nbformat_minor"]) >= (4, 5)
    assert all("id" in cell for cell in raw["cells"]), path.name
    ids = [cell["id"] for cell in raw["cells"]]
    assert len(set(ids)) == len(ids), path.name
    nbformat.validate(nbformat.reads(path.read_text(), as_version=4))
