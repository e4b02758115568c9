"""notebooks/exploration.ipynb runs top to bottom on the bundled campaign.

It is executed with nbclient in a temporary copy of the lab folder (``raw/``,
``labdata/``), so it cannot rot and never writes into the repository.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "exploration.ipynb"


def test_notebook_is_committed_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "the notebook has no code cells"
    for c in code:
        assert c.outputs == [] and c.execution_count is None, c.source[:60]
    # text cells explain what the engineer sees: at least one per code cell or two
    assert sum(c.cell_type == "markdown" for c in nb.cells) >= len(code) // 2


@pytest.mark.slow
def test_notebook_runs_top_to_bottom_on_the_bundled_data(tmp_path, monkeypatch):
    for folder in ("raw", "labdata"):
        shutil.copytree(ROOT / folder, tmp_path / folder)
    monkeypatch.setenv("SANDCAL_WORKDIR", str(tmp_path))
    monkeypatch.setenv("SANDCAL_NO_PROGRESS", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # one extra cell: which interpreter ran the notebook
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.prefix)"))
    client = nbclient.NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 4, "the notebook should show its plots inline"
    # the kernel is this interpreter's environment (the project's venv)
    assert nb.cells[-1].outputs[0]["text"].strip() == sys.prefix
    # it worked in the temporary copy, not in the repository
    assert (tmp_path / "processed" / "experiments.nc").is_file()
    assert not os.path.samefile(tmp_path, ROOT)
