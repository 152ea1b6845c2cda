"""The notebooks execute top to bottom (shortened runs via QUADJAX_NB_FAST=1)."""

import os
import pathlib

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize(
    "name",
    [
        # ~30 s each (their cells' closed loops): the slow tier; the default tier runs the
        # notebooks' code paths through the library's own tests
        pytest.param("landing.ipynb", marks=pytest.mark.slow),
        pytest.param("sweeps.ipynb", marks=pytest.mark.slow),
        # compiles forward-mode closed loops (~2 min): in the slow tier
        pytest.param("tuning.ipynb", marks=pytest.mark.slow),
    ],
)
def test_notebook_runs(monkeypatch, name):
    NOTEBOOK = NOTEBOOKS / name
    monkeypatch.setenv("QUADJAX_NB_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},
    )
    client.execute()
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors
    assert os.environ["QUADJAX_NB_FAST"] == "1"
