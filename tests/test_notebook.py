"""The analysis notebook runs, top to bottom, on a tiny run made here."""
from __future__ import annotations

import nbformat
from nbclient import NotebookClient

from test_training import ROOT, SMALL, make_cfg


def test_analysis_notebook_executes_on_a_tiny_run(tmp_path, photo):
    from armnet_rl.training import run

    run(make_cfg("model=sigma_delta", "seq=variable", "train.frames=160", *SMALL, *photo), tmp_path / "run")
    nb = nbformat.read(ROOT / "notebooks" / "analysis.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit the notebook without outputs"
    at = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    nb.cells.insert(at + 1, nbformat.v4.new_code_cell(f"RUN_DIR = {str(tmp_path)!r}"))
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "1 finished runs" in text and "steps, success" in text
    images = sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))
    assert images >= 4
