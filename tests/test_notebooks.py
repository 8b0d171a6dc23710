"""Notebooks are jupytext scripts; each is executed as a real notebook on small data.

The data are made once per session: a 3-friction x 6-lap study on a stadium (the same
``quick_study`` the notebooks generate when they find no data; its mu = 0.4 instance
drifts at the nominal thresholds) and the hand-built run of ``test_metrics``; the
boundary notebook runs its own small boundary study and model-axis sweep. The sweep
explorer's callbacks are also called directly, to check that moving a threshold or
picking another lap changes what is drawn, without recompiling.
"""

import json
import re
from pathlib import Path

import jax
import matplotlib
import numpy as np
import pytest

nbclient = pytest.importorskip("nbclient")
jupytext = pytest.importorskip("jupytext")
pytest.importorskip("ipywidgets")

import nbformat  # noqa: E402
from jupytext.config import load_jupytext_config  # noqa: E402

import jaxdrift  # noqa: E402
from jaxdrift.analysis.explorer import NOMINAL, UNITS, SweepExplorer  # noqa: E402
from jaxdrift.analysis.study_view import track_of  # noqa: E402
from jaxdrift.notebook_data import (  # noqa: E402
    execute_notebook,
    quick_boundary_spec,
    quick_study,
    run_dataset,
    stored_points,
)
from jaxdrift.sim.metrics import run_to_dataset  # noqa: E402
from jaxdrift.storage.store import load_dataset, save_dataset  # noqa: E402

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
# Thresholds at which more laps of the quick study drift than at the nominal ones (its
# peaks: |beta| 2-13 deg, rho_r 0.2-0.97; at nominal only mu = 0.4 drifts, from lap 5).
LOOSE = {"beta_th_deg": 1.0, "r_th": 0.3, "rho_th": 0.3, "t_d": 0.3}
# Reprs a cell prints when its last line returns a matplotlib artist.
STRAY_REPR = re.compile(r"^\[?<matplotlib\.|^Text\(|^<Figure size|^<Axes")
# Tags of rendered Markdown and of a DataFrame's table, as a sanitized HTML export shows them
# (escaped into text: nbconvert's allow-list holds none of them).
ESCAPED_TAG = re.compile(r"&lt;(/?(?:p|h[1-6]|th|thead|tbody))\b")
PNG_IMG = re.compile(r'<img[^>]* src="data:image/png;base64,')
# What JupyterLab 4 writes into a notebook's metadata once ipykernel's python3 kernel runs.
JUPYTERLAB_KERNELSPEC = {"display_name": "Python 3 (ipykernel)", "language": "python",
                         "name": "python3"}  # fmt: skip


@pytest.fixture(scope="session")
def data(tmp_path_factory):
    from test_metrics import _synthetic_run

    base = tmp_path_factory.mktemp("notebook_data")
    study = quick_study(base / "quick_study", scheduler="serial")  # the loop loads once
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    run = save_dataset(run_to_dataset(_synthetic_run(track).batch, vp, cp, track), base / "run.nc")
    return {"study": study, "run": run}


def _execute(path: Path, cwd: Path):
    """Run a jupytext script as a notebook in ``cwd``; any cell error fails the test.

    Every cell takes seconds on this data, so the per-cell limit only bounds a stall.
    """
    nb = execute_notebook(path, cwd, timeout=120)  # the README's headless command
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    text = "".join(o.get("text", "") for o in outputs)
    # What each cell shows as text (streams, and results without a picture: a figure's
    # "<Figure size ...>" stands behind its image), to check none is a stray repr or raw HTML.
    plain = [
        o.get("text", "") or o.get("data", {}).get("text/plain", "")
        for o in outputs
        if "image/png" not in o.get("data", {})
    ]
    nb.metadata["_plain_outputs"] = plain
    nb.metadata["_outputs"] = outputs
    return nb, text


def test_every_notebook_is_numbered_and_paired():
    names = [p.name for p in NOTEBOOKS]
    assert names[:5] == [
        "00_quickstart.py",
        "01_main_case.py",
        "02_sweep_explorer.py",
        "03_reachability.py",
        "04_boundary.py",
    ]
    for p in NOTEBOOKS:
        nb = jupytext.read(p)
        assert nb.metadata["jupytext"]["formats"] == "ipynb,py:percent", p.name
        assert nb.metadata["kernelspec"]["name"] == "python3", p.name
        assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
        # Opened and saved in Jupyter (which stamps the jupytext version and writes the
        # running kernel's spec and language), a script is written back byte for byte,
        # under the checkout's config.
        rep = nb.metadata["jupytext"]["text_representation"]
        rep.update(format_version="1.3", jupytext_version=jupytext.__version__)
        nb.metadata["kernelspec"] = dict(JUPYTERLAB_KERNELSPEC)
        nb.metadata["language_info"] = {"name": "python", "version": "3.11.7"}
        config = load_jupytext_config(str(p))
        assert config is not None and config.formats == ["ipynb,py:percent"]
        assert jupytext.writes(nb, fmt="py:percent", config=config) == p.read_text(), p.name


def test_the_main_case_notebook_teaches_the_dataset_relabel():
    """The README's `relabel(ds, ...)`, not the array-level relabel_grid (ten arrays)."""
    nb = jupytext.read(NOTEBOOKS[1])
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "jaxdrift.relabel(ds," in code and "relabel_grid" not in code


# The first two run in the default suite; the explorer and reachability notebooks (~30-40 s
# each on 2 cores) and the boundary notebook (it runs a 12-point boundary study and a
# 2-instance sweep that compiles a second model: 90-172 s in this test on 2 shared cores,
# after the session's quick study) are opt-in (-m slow), their code paths covered by the
# report tests and, for the boundary notebook's live view, by
# test_the_boundary_notebook_reads_its_study_as_it_runs.
EXECUTED = [
    pytest.param(p, marks=pytest.mark.slow) if p.stem[:2] in ("02", "03", "04") else p
    for p in NOTEBOOKS
]


@pytest.mark.parametrize("path", EXECUTED, ids=lambda p: p.stem)
def test_notebook_executes(path, data, tmp_path, tmp_path_factory, monkeypatch):
    # The kernel's own default (inline), as in Jupyter: figures become images in the outputs.
    monkeypatch.delenv("MPLBACKEND", raising=False)
    monkeypatch.setenv("JAXDRIFT_STUDY", str(data["study"]))
    generated = tmp_path_factory.mktemp("generated")  # the studies a notebook runs itself
    monkeypatch.setenv("JAXDRIFT_NOTEBOOK_DATA", str(generated))
    # 03 falls back from JAXDRIFT_RUN to the study's mu = 0.6 instance (cwd has no results/).
    if path.stem.startswith("03"):
        monkeypatch.delenv("JAXDRIFT_RUN", raising=False)
    else:
        monkeypatch.setenv("JAXDRIFT_RUN", str(data["run"]))
    nb, text = _execute(path, tmp_path)
    assert not list(tmp_path.iterdir()), "a notebook wrote into its working directory"
    plain = nb.metadata["_plain_outputs"]
    assert not [p for p in plain if STRAY_REPR.search(p)], "a cell printed an artist's repr"
    assert not [p for p in plain if "<b>" in p], "raw HTML in a printed output"
    html = "".join(o.get("data", {}).get("text/html", "") for o in nb.metadata["_outputs"])
    images = [o for o in nb.metadata["_outputs"] if "image/png" in o.get("data", {})]
    if path.stem.startswith("00"):
        assert "rejected: VehicleParams.mu" in text
        assert "traces of the batched rollout after two calls: 1" in text
    elif path.stem.startswith("01"):
        assert str(data["run"]) in text
        assert "<table" in html and "max_abs_beta_deg" in html  # the lap table, rendered
        assert "T_d (s)" in html  # the relabelling grid, rendered
        assert "relabelled: {'beta_th': 4, 'rho_th': 3, 't_d': 3}" in text  # by relabel(ds)
    elif path.stem.startswith("02"):
        m = re.search(
            r"drift laps: (\d+) at the nominal thresholds, (\d+) at .*"
            r"back at nominal: (\d+)",
            text,
        )
        assert m is not None, text[-2000:]
        nominal, loose, back = (int(g) for g in m.groups())
        assert 0 < nominal < loose and back == nominal
        assert "panel (c) showed mu = 1, lap 6; now mu = 0.4, lap 6" in text
        assert "<table" in html and "first drift lap" in html
        assert images, "no static figure: an exported copy would show nothing"
        # Run All leaves the explorer at the nominal thresholds
        state = nb.metadata["widgets"]["application/vnd.jupyter.widget-state+json"]["state"]
        sliders = {
            m["state"]["description"]: m["state"]["value"]
            for m in state.values()
            if m["model_name"] == "FloatSliderModel"
        }
        assert sliders == {UNITS[k]: pytest.approx(v) for k, v in NOMINAL.items()}
        ring = [m["state"]["index"] for m in state.values() if m["model_name"] == "DropdownModel"]
        assert ring == [0]
    elif path.stem.startswith("03"):
        values = [float(v) for v in re.findall(r"mu = \d\.\d: R = ([\d.]+) \(", text)]
        assert len(values) == 4 and np.all(np.diff(values) < 0), text[-2000:]
        assert "(mu = 0.6); max R per corner and lap" in text and "<table" in html
    elif path.stem.startswith("04"):
        spec = quick_boundary_spec(generated / "quick_boundary")
        ds = load_dataset(generated / "quick_boundary" / "results.nc")
        n, rounds = ds.sizes["point"], int(ds["round"].max())
        assert rounds >= 2 and n == spec["boundary"]["batch"] * rounds  # full rounds
        # the live view redrew as chunks came in, before the study had ended
        m = re.search(r"points stored at each redraw while the study ran: ([\d, ]+)\n", text)
        assert m is not None, text[-2000:]
        live = [int(k) for k in m.group(1).split(", ")]
        assert len([k for k in live if 0 < k < n]) >= 1 and live == sorted(live), live
        assert f"done: {n} points in {rounds} rounds stored" in text
        # its rounds, read from the chunks, are the ones the study recorded
        stored = stored_points(spec)
        assert stored["round"].tolist() == ds["round"].values.tolist()
        np.testing.assert_array_equal(stored["target"], ds["target"].values)
        assert re.search(
            rf"method = be_lmpc: {n} points in {rounds} rounds; drift boundary "
            r"\(p = 0\.5\) at mu = 0\.\d+ \(bracket",
            text,
        ), text[-2000:]
        assert "first drift lap" in html and "decided on the last lap" in html  # the points
        assert "model.tire" in html and "magic_formula" in html  # the model axis's table
        assert re.search(r"magic-formula model: lap times [\d., ]+ s; first drift lap", text)
        assert len(images) >= 3  # the live view, the boundary's overview, the sweep's


def _chunk(points, mu, first, failure=None):
    """A stored chunk as the study writes one, in the variables a live view reads."""
    import xarray as xr

    n = len(points)
    failure = [0] * n if failure is None else failure
    return xr.Dataset(
        {
            "first_drift_lap": ("instance", np.array(first, np.int64)),
            "failure": ("instance", np.array(failure, np.int64)),
            "laps_done": ("instance", np.where(np.array(first) > 0, first, 6).astype(np.int64)),
        },
        coords={"instance": np.array(points, np.int64), "mu": ("instance", np.array(mu))},
    )


def test_the_boundary_notebook_reads_its_study_as_it_runs(tmp_path):
    """What the boundary notebook's live view rests on, without running its study (the run
    itself is test_notebook_executes[04_boundary], opt-in): its spec is a valid boundary
    study of one axis and one learner in full rounds, and stored_points reads the chunks
    stored so far, rounds and targets as the study has them, whatever order they came in."""
    from jaxdrift.sweep.boundary_study import learners
    from jaxdrift.sweep.spec import parse_spec

    nb = jupytext.read(NOTEBOOKS[4])
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "quick_boundary_spec(data_dir(root)" in code and "stored_points(spec)" in code
    spec = quick_boundary_spec(tmp_path / "quick_boundary")
    parsed = parse_spec(spec)
    b = parsed.boundary
    assert parsed.kind == "boundary" and list(b["ranges"]) == ["mu"] and not parsed.bound
    assert len(learners(parsed)[1]) == 1 and b["budget"] % b["batch"] == 0
    assert stored_points(spec).empty  # before the first chunk
    chunks = tmp_path / "quick_boundary" / "chunks"
    # round 2's second chunk is in before its first; a failed instance cannot answer
    save_dataset(_chunk([6, 7], [0.44, 0.49], [6, -1], failure=[0, 3]), chunks / "chunk_00003.nc")
    save_dataset(_chunk([0, 1], [0.3, 0.53], [5, -1]), chunks / "chunk_00000.nc")
    save_dataset(_chunk([2, 3], [0.77, 1.0], [-1, -1]), chunks / "chunk_00001.nc")
    (chunks / ".chunk_00002.nc.123.0123abcd.tmp").write_bytes(b"half")  # being written
    got = stored_points(spec)
    assert got["point"].tolist() == [0, 1, 2, 3, 6, 7]
    assert got["round"].tolist() == [1, 1, 1, 1, 2, 2]
    np.testing.assert_array_equal(got["target"], [1.0, 0.0, 0.0, 0.0, 1.0, np.nan])
    assert got["mu"].tolist() == [0.3, 0.53, 0.77, 1.0, 0.44, 0.49]
    save_dataset(_chunk([4, 5], [0.35, 0.4], [5, 5]), chunks / "chunk_00002.nc")
    assert stored_points(spec)["point"].tolist() == [0, 1, 2, 3, 4, 5, 6, 7]
    resolution = {"mu": 0.02, "lambda_x": 0.1}
    two = {**spec, "sweep": {"mu": {"range": [0.3, 1.0]}, "lambda_x": {"range": [0.0, 1.0]}},
           "boundary": {**spec["boundary"], "resolution": resolution}}  # fmt: skip
    with pytest.raises(ValueError, match="one axis and one learner"):
        stored_points(two)


@pytest.fixture(scope="module")
def explorer_view(data):
    from jaxdrift.plotting.explorer import ExplorerFigure

    ds = load_dataset(data["study"])
    ex = SweepExplorer(ds)
    return ex, ExplorerFigure(ex, track_of(ds))


class _TraceCounter:
    """Counts JAX traces (every compile starts with one) while active."""

    def __init__(self):
        self.active, self.count = False, 0
        jax.monitoring.register_event_duration_secs_listener(self)

    def __call__(self, event, duration, **kwargs):
        if self.active and event == "/jax/core/compile/jaxpr_trace_duration":
            self.count += 1


def _plane_colours(view):
    return np.concatenate([p.get_facecolors() for p in view.art["plane"]["points"]])


def test_threshold_sliders_change_what_is_shown(explorer_view):
    ex, view = explorer_view
    assert ex.dims == ["mu"] and ex.heat_y == "rho_th"
    nominal = view.update(**NOMINAL)
    heat_nom = np.ma.filled(view.art["heat"]["mesh"].get_array(), -1).copy()
    plane_nom = _plane_colours(view)
    ttl_nom = view.ax_heat.get_title(loc="left")
    view.update(**LOOSE)  # warm: the shapes every later setting reuses
    traces = _TraceCounter()
    traces.active = True
    loose = view.update(**LOOSE)
    assert 0 < nominal.n_drift_laps < loose.n_drift_laps
    assert nominal.first.tolist() == [5, -1, -1] and np.sum(loose.first > 0) > 1
    heat_loose = np.ma.filled(view.art["heat"]["mesh"].get_array(), -1)
    assert heat_loose.shape == heat_nom.shape and not np.array_equal(heat_loose, heat_nom)
    assert not np.array_equal(_plane_colours(view), plane_nom)  # drift laps are filled
    assert view.ax_heat.get_title(loc="left") != ttl_nom
    # a heatmap row is the relabelling at that grid value of rho_th
    row = int(np.searchsorted(ex.heat_grid, LOOSE["rho_th"], side="right")) - 1
    cells = np.asarray(loose.heat)[:, row]
    assert np.array_equal(cells, ex.relabel(**(LOOSE | {"rho_th": ex.heat_grid[row]})))

    view.update(**(LOOSE | {"beta_th_deg": 3.5, "t_d": 0.1}))
    view.update(**NOMINAL)
    traces.active = False
    assert traces.count == 0, "moving a threshold recompiled"
    assert np.array_equal(np.ma.filled(view.art["heat"]["mesh"].get_array(), -1), heat_nom)
    assert len(view.fig.axes) == 5  # three panels + two colour bars, however many redraws


def test_picking_an_instance_and_lap_changes_the_trajectory(explorer_view):
    ex, view = explorer_view
    view.update(**LOOSE)

    def segments():
        return np.concatenate(view.art["lap"]["path"].get_segments())

    first = view.select(0, 3)
    seg0, colour0 = segments(), view.art["lap"]["path"].get_array().copy()
    assert first["label"] == "mu = 0.4" and first["lap"] == 3 and len(first["X"]) > 10
    other = view.select(2, 3)
    assert other["label"] == "mu = 1" and not np.array_equal(segments(), seg0)
    assert not np.array_equal(view.art["lap"]["path"].get_array(), colour0)
    view.select(0, 1)
    assert not np.array_equal(segments(), seg0)
    assert view.ax_lap.get_title(loc="left").startswith("(c) mu = 0.4, lap 1")
    # the ring on the heatmap follows the picked instance
    ring_x = view.art["heat"]["selected"][0].get_xdata()[0]
    assert ring_x == pytest.approx(float(ex.coords["mu"][0]))
    # sustained drift of the picked lap is relabelled with the thresholds, too
    loose_drift = view.select(0, 3)["sustained"].sum()
    view.update(**NOMINAL)
    assert view.select(0, 3)["sustained"].sum() == 0 < loose_drift


def test_run_dataset_sources(data, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXDRIFT_STUDY", str(data["study"]))
    monkeypatch.setenv("JAXDRIFT_RUN", str(tmp_path / "missing.nc"))
    with pytest.raises(FileNotFoundError, match="JAXDRIFT_RUN"):
        run_dataset(tmp_path)
    monkeypatch.delenv("JAXDRIFT_RUN")
    ds, track, source = run_dataset(tmp_path)  # no results/main here: the study instance
    assert source.endswith("(mu = 0.6)") and track.name == "stadium"
    assert ds.attrs["mu"] == pytest.approx(0.6) and set(ds.sizes) == {"lap", "step"}
    assert json.loads(ds.attrs["config"])["vehicle"]["mu"] == pytest.approx(0.6)
    assert ds.sizes["lap"] == 6


def test_explorer_on_a_single_run_agrees_with_the_stored_labels(data):
    ds = load_dataset(data["run"])  # planted drift: lap 2 is the first accepted drift lap
    ex = SweepExplorer(ds)
    assert ex.n_instances == 1 and ex.dims == ["run"]
    labels = ex.labels(**NOMINAL)
    assert labels.first.tolist() == [int(ds.first_drift_lap)] == [2]
    assert labels.events[0].tolist() == [str(e) for e in ds.event.values]
    with pytest.raises(ValueError, match="heat_y"):
        SweepExplorer(ds, heat_y="run")  # already the x axis


def test_headless_command_writes_the_executed_notebook(tmp_path, capsys, monkeypatch):
    from jaxdrift.notebook_data import main

    pytest.importorskip("nbconvert")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline default, as in Jupyter
    script = tmp_path / "09_tiny.py"
    script.write_text(
        "# %% [markdown]\n# # Tiny\n\n# %%\nprint(6 * 7)\n\n# %%\n"
        "import matplotlib.pyplot as plt\n\nplt.plot([0, 1], [1, 0]);\n"
    )
    argv = [str(script), "--out", str(tmp_path / "out"), "--timeout", "60", "--html"]
    assert main(argv) == 0
    written = tmp_path / "out" / "09_tiny.ipynb"
    assert f"wrote {written}" in capsys.readouterr().out
    nb = json.loads(written.read_text())
    assert "".join(nb["cells"][1]["outputs"][0]["text"]) == "42\n"
    html = (tmp_path / "out" / "09_tiny.html").read_text()  # the export, figure included
    assert "42" in html and PNG_IMG.search(html)
    assert "<h1" in html and not ESCAPED_TAG.search(html), "the headless export sanitized"


def _executed_copy():
    """The quick start's own Markdown cells with the outputs an executed copy holds (a
    figure, a DataFrame, printed text) after its first code cell, built without a kernel."""
    import base64
    import io

    import matplotlib.pyplot as plt
    import pandas as pd
    from nbformat.v4 import new_output

    nb = jupytext.read(NOTEBOOKS[0])
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    png = io.BytesIO()
    fig.savefig(png, format="png")
    plt.close(fig)
    table = pd.DataFrame({"first drift lap": [5, None]}, index=["mu = 0.4", "mu = 1"])
    code = next(c for c in nb.cells if c.cell_type == "code")
    code.outputs = [
        new_output("stream", name="stdout", text="drift laps: 3\n"),
        new_output("display_data", data={"image/png": base64.b64encode(png.getvalue()).decode(),
                                         "text/plain": "<Figure size 200x200>"}),
        new_output("execute_result", data={"text/html": table.to_html(),
                                           "text/plain": str(table)}, execution_count=1),
    ]  # fmt: skip
    return nb


def test_html_export_escapes_the_markdown_only_when_sanitized():
    """The notebooks page: exported with "Sanitize HTML output" unticked (and headless) the
    Markdown and tables render; ticked, as JupyterLab's dialog has it by default, they show
    as literal tags and only code, text and figures come through. Should nbconvert's
    allow-list change, this fails and the page is to be rewritten."""
    nbconvert = pytest.importorskip("nbconvert")
    page = (ROOT / "docs" / "tutorials" / "notebooks.md").read_text()
    assert 'Untick "Sanitize HTML output"' in page and "does not sanitize" in page
    nb = _executed_copy()
    markdown = sum(c.cell_type == "markdown" for c in nb.cells)
    plain, _ = nbconvert.HTMLExporter(sanitize_html=False).from_notebook_node(nb)
    assert not ESCAPED_TAG.search(plain)
    assert plain.count("<h1") == 1 and plain.count("<h2") == markdown - 1 and "<th" in plain
    assert len(PNG_IMG.findall(plain)) == 1 and "drift laps: 3" in plain
    clean, _ = nbconvert.HTMLExporter(sanitize_html=True).from_notebook_node(nb)
    escaped = set(ESCAPED_TAG.findall(clean))
    assert {"h1", "/h1", "h2", "p", "/p", "th", "thead", "tbody"} <= escaped, escaped
    assert "<h1" not in clean and "<th" not in clean
    assert len(PNG_IMG.findall(clean)) == 1 and "drift laps: 3" in clean


class _JupyterServer:
    """A Jupyter server on a free loopback port, as ``jupyter lab`` starts one (jupytext's
    contents manager included), driven through the REST calls JupyterLab's UI makes."""

    def __init__(self, root: Path):
        import secrets
        import socket
        import subprocess
        import sys

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.token = secrets.token_hex(16)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "jupyter_server",
                "--no-browser",
                "--allow-root",
                "--ip=127.0.0.1",
                f"--port={self.port}",
                "--ServerApp.port_retries=0",
                f"--ServerApp.root_dir={root}",
                f"--IdentityProvider.token={self.token}",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )

    def request(self, method: str, path: str, body=None) -> bytes:
        import urllib.request

        data = None if body is None else json.dumps(body).encode()
        headers = {"Authorization": f"token {self.token}", "Content-Type": "application/json"}
        req = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}", data=data, method=method, headers=headers
        )
        with urllib.request.urlopen(req, timeout=60) as resp:
            return resp.read()

    def wait(self, limit_s: float = 90.0) -> None:
        import time

        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(self.proc.stderr.read().decode()[-2000:])
            try:
                self.request("GET", "/api/status")
                return
            except OSError:
                time.sleep(0.2)
        raise TimeoutError("the Jupyter server did not answer")

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except Exception:
            self.proc.kill()


def test_export_from_jupyterlab_keeps_the_figures(tmp_path, monkeypatch):
    """Open, Run All, "Save and Export Notebook As -> HTML", as JupyterLab does it: the HTML
    holds the figure (the server converts what it reads from disk), the script is written
    back byte for byte with JupyterLab's kernelspec, and the .ipynb beside it is ignored."""
    import subprocess

    pytest.importorskip("jupyter_server")
    pytest.importorskip("nbconvert")
    monkeypatch.delenv("MPLBACKEND", raising=False)
    # A checkout in small: its jupytext.toml and a notebook with the quick start's header.
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "jupytext.toml").write_text((ROOT / "jupytext.toml").read_text())
    text = NOTEBOOKS[0].read_text()
    header = text[: text.index("# ---\n", 4) + len("# ---\n")]
    script = tmp_path / "notebooks" / "09_figure.py"
    script.write_text(
        header + "\n# %% [markdown]\n# # A figure\n\n# %%\n"
        "import matplotlib.pyplot as plt\n\n"
        "fig, ax = plt.subplots()\nax.plot([0, 1, 2], [0, 1, 0])\n"
    )
    committed = script.read_bytes()
    server = _JupyterServer(tmp_path)
    try:
        server.wait()
        url = "/api/contents/notebooks/09_figure.py"
        model = json.loads(server.request("GET", url + "?type=notebook"))  # opened
        nb = nbformat.from_dict(model["content"])
        where = {"metadata": {"path": str(script.parent)}}
        client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3", resources=where)
        client.execute()  # Run All
        assert any("image/png" in o.get("data", {}) for o in nb.cells[-1].outputs)
        nb.metadata["kernelspec"] = dict(JUPYTERLAB_KERNELSPEC)
        nb.metadata["language_info"] = {"name": "python", "version": "3.11.7"}
        server.request("PUT", url, {"type": "notebook", "format": "json", "content": nb})  # saved
        export = "/nbconvert/html/notebooks/09_figure.py?download=true"
        html = server.request("GET", export).decode()
        # what the export dialog asks for with "Sanitize HTML output" ticked, its default
        sanitized = server.request("GET", export + "&sanitize_html=true").decode()
    finally:
        server.close()
    assert PNG_IMG.search(html), "no figure in the export"
    assert "<h1" in html and not ESCAPED_TAG.search(html)
    assert "&lt;h1" in sanitized and PNG_IMG.search(sanitized)
    assert script.read_bytes() == committed, "saving rewrote the script"
    paired = tmp_path / "notebooks" / "09_figure.ipynb"
    assert paired.is_file()
    assert nbformat.read(paired, as_version=4).metadata["kernelspec"] == JUPYTERLAB_KERNELSPEC
    # the paired copies of the real notebooks stay out of git
    for p in NOTEBOOKS:
        rel = p.with_suffix(".ipynb").relative_to(ROOT)
        ok = subprocess.run(["git", "check-ignore", "-q", str(rel)], cwd=ROOT)
        assert ok.returncode == 0, f"{rel} is not ignored by git"
