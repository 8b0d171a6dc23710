"""Notebooks are jupytext scripts; each is executed as a real notebook on a small run."""

import os
from pathlib import Path

import pytest

nbclient = pytest.importorskip("nbclient")
jupytext = pytest.importorskip("jupytext")

import jaxdrift  # noqa: E402
from jaxdrift.sim.metrics import run_to_dataset  # noqa: E402
from jaxdrift.sweep.store import save_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_explore_run_notebook_executes(tmp_path, monkeypatch):
    from test_metrics import _synthetic_run

    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    path = save_dataset(run_to_dataset(_synthetic_run(track), vp, cp, track), tmp_path / "run.nc")
    monkeypatch.setenv("JAXDRIFT_RUN", str(path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = jupytext.read(ROOT / "notebooks" / "explore_run.py")
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})  # fmt: skip
    client.execute()
    text = "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    assert "| lap |" in text and "first drift lap" in text
    assert os.environ["JAXDRIFT_RUN"] == str(path)
