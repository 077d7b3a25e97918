"""The example notebook runs top to bottom (nbclient), in this venv's Python, so that the
documented API cannot rot without a test failing."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import ipykernel  # noqa: F401 - the kernel the client starts (the `test` extra)
import nbclient
import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "examples" / "tour.ipynb"


@pytest.fixture
def venv_kernel(tmp_path, monkeypatch):
    """A kernel spec that runs this very interpreter (not whatever `python3` a user's
    Jupyter would find), found first on JUPYTER_PATH."""
    spec = tmp_path / "kernels" / "modarm-test"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "modarm test venv", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    return "modarm-test"


@pytest.mark.slow
def test_the_tour_notebook_runs(venv_kernel):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "commit the notebook without outputs"
    client = nbclient.NotebookClient(nb, kernel_name=venv_kernel, timeout=300,
                                     resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()
    text = [o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs
            if o.output_type == "stream"]
    assert text[0].splitlines()[0] == sys.executable            # the venv's own Python
    joined = "".join(text)
    assert "ConfigError: unknown group 'torsion_3.twist+'" in joined
    assert "ConfigError: pmax_mpa: p_max must be at most 1 MPa, got 1e+300" in joined
    assert "optimum: ('(A11 A21, A12 C22)', '(A11 B21, A12 A22)')" in joined
    assert "cap removed" in joined
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if "image/png" in o.get("data", {})]
    assert len(images) == 3
