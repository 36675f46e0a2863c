"""The demo notebook runs top to bottom (its last cell asserts the speeds and misfits)."""
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("dolfinx")

ROOT = Path(__file__).resolve().parents[1]


def test_lamb_hybrid_notebook_executes(tmp_path):
    nb = nbformat.read(ROOT / "demos" / "lamb_hybrid.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "symmetry_error_uy" in text
