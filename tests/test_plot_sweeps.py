"""Figures of small sweeps and grids: what a 2 x 2 study draws must read as two values per
axis, lap scales only over laps that happen, cell numbers that tell cells apart and axes
named with their units; the sweep's first figure is lap time (and time / bound) against
lap, one line per case; ``overview`` of a sweep is a figure, not a strip.

The studies are ``test_report``'s hand-built runs (drift planted at known laps), stacked
the way ``run_study`` stacks them and annotated with the schema's attributes.
"""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from test_report import make_run, spec_for, stack  # noqa: E402

from jaxdrift.analysis.study_view import StudyView  # noqa: E402
from jaxdrift.report import grid as grid_report  # noqa: E402
from jaxdrift.report import sweep as sweep_report  # noqa: E402
from jaxdrift.report.overview import overview  # noqa: E402
from jaxdrift.report.tables import instance_bounds  # noqa: E402
from jaxdrift.sim.results import annotate  # noqa: E402


def _grid_fields(run):
    """The per-sample and per-lap fields a grid report counts (nothing failed)."""
    n = run.sizes["lap"], run.sizes["step"]
    return run.assign(
        mode=(("lap", "step"), np.ones(n, np.int64)),
        qp_status=(("lap", "step"), np.zeros(n, np.int64)),
        reject_reason=("lap", np.where(run.accepted.values, "", "track margin")),
        min_track_margin=("lap", np.full(n[0], 0.2)),
    )


def _grid(cells, x="lambda_x", xs=(0.0, 1.0), y="mu", ys=(0.6, 0.8)):
    """A 2-D study over ``x`` (outer) and ``y`` from ``cells[i][j]`` = make_run kwargs."""
    rows = [stack([_grid_fields(make_run(**kw)) for kw in row], y, list(ys)) for row in cells]
    ds = xr.concat(rows, dim=x, join="outer", combine_attrs="override")
    return annotate(ds.assign_coords({x: list(xs)}), swept=(x, y))


@pytest.fixture
def captured(monkeypatch):
    """The figures a report saves, kept open (by stem name) instead of written."""
    figs = {}

    def keep(fig, stem):
        figs[stem.name] = fig
        return []

    for mod in (grid_report, sweep_report):
        monkeypatch.setattr(mod, "save_fig", keep)
    yield figs
    plt.close("all")


def _panel(fig, prefix):
    return next(a for a in fig.axes if a.get_title(loc="left").startswith(prefix))


def _ticks(ax, axis):
    get = ax.get_xticks if axis == "x" else ax.get_yticks
    labels = ax.get_xticklabels() if axis == "x" else ax.get_yticklabels()
    return np.asarray(get(), dtype=float), [t.get_text() for t in labels]


def test_two_by_two_grid_reads_as_its_values(tmp_path, captured):
    # four cells whose last laps differ by 0.03 s, none drifting: the drivetrain report
    t0 = [[30.0, 30.03], [30.06, 30.09]]
    ds = _grid([[dict(lap_time0=t) for t in row] for row in t0])
    spec = spec_for("drivetrain", tmp_path, {"lambda_x": [0.0, 1.0], "mu": [0.6, 0.8]})
    grid_report.write_grid(spec, ds, tmp_path, "drivetrain", "Drive split", "lambda_x", "mu")
    fig = captured["fig_drivetrain"]
    view = StudyView(ds, spec)
    for prefix in ("(a)", "(b)", "(c)", "(d)"):
        ax = _panel(fig, prefix)
        fig.canvas.draw()
        # ticks at the swept values and nowhere else (not -0.5 ... 1.5 in quarter steps)
        for axis, d in (("x", "lambda_x"), ("y", "mu")):
            pos, text = _ticks(ax, axis)
            np.testing.assert_allclose(pos, view.coords[d])
            assert [float(t) for t in text] == pytest.approx(list(view.coords[d]))
            assert len(set(text)) == len(text)
    # nothing drifted: no lap scale on (a), a note saying so
    a = _panel(fig, "(a)")
    assert not any(c.get_ylabel() == "first drift lap" for c in fig.axes)
    assert any("no drift lap" in t.get_text() for t in a.texts)
    # (b): the lap times differ, so do their labels, and each label is its cell's value
    b = _panel(fig, "(b)")
    last = view.lap_var("lap_time")[..., -1]
    labels = {
        (round(t.get_position()[0], 6), round(t.get_position()[1], 6)): t.get_text()
        for t in b.texts
    }
    assert len(set(labels.values())) == np.unique(last).size == 4
    for i, lx in enumerate(view.coords["lambda_x"]):
        for j, mu in enumerate(view.coords["mu"]):
            text = labels[(round(lx, 6), round(mu, 6))]
            decimals = len(text.split(".")[1])
            assert float(text) == pytest.approx(last[i, j], abs=0.51 * 10.0**-decimals)


def test_first_drift_scale_spans_the_laps_that_drift(tmp_path, captured):
    cells = [[dict(drift={5: 8}), dict()], [dict(drift={6: 8}), dict()]]
    ds = _grid(cells)
    spec = spec_for("drivetrain", tmp_path, {"lambda_x": [0.0, 1.0], "mu": [0.6, 0.8]})
    grid_report.write_grid(spec, ds, tmp_path, "drivetrain", "Drive split", "lambda_x", "mu")
    fig = captured["fig_drivetrain"]
    first = StudyView(ds, spec).first
    drifted = sorted(int(f) for f in first.ravel() if f > 0)
    assert drifted == [5, 6]
    bar = next(c for c in fig.axes if c.get_ylabel() == "first drift lap")
    assert list(bar.get_yticks()) == list(range(drifted[0], drifted[-1] + 1))


def test_axis_labels_carry_long_name_and_units(tmp_path, captured):
    # an axis the report has no label of its own for: the stored attributes name it
    ds = annotate(
        stack([make_run(lap_time0=t) for t in (30.0, 31.0)], "controller.beta_max", [0.5, 0.66]),
        swept=("controller.beta_max",),
    )
    spec = spec_for("sweep", tmp_path, {"controller.beta_max": [0.5, 0.66]})
    sweep_report.write(spec, ds, tmp_path)
    fig = captured["fig_sweep_laps"]
    attrs = ds["controller.beta_max"].attrs
    label = _panel(fig, "(b)").get_ylabel()  # the events: no bound, no time / bound panel
    assert attrs["long_name"] in label and f"({attrs['units']})" in label


@pytest.fixture(scope="module")
def friction():
    runs = [make_run(drift={4: 6, 5: 8, 6: 8}, lap_time0=30.0),
            make_run(drift={5: 3}, lap_time0=31.0), make_run(rejected=(6,), lap_time0=32.0),
            make_run(lap_time0=33.0)]  # fmt: skip
    ds = annotate(stack(runs, "mu", [0.6, 0.8, 1.0, 1.2]), swept=("mu",))
    # a minimum-time lap per friction value, as the study stores it (mu only)
    return ds.assign(lap_time_bound=("mu", 0.5 * ds.lap_time.isel(lap=-1).values))


def test_sweep_first_figure_is_lap_time_per_case(friction, tmp_path, captured):
    spec = spec_for("sweep", tmp_path, {"mu": [0.6, 0.8, 1.0, 1.2]})
    sweep_report.write(spec, friction, tmp_path)
    fig = captured["fig_sweep_laps"]
    view = StudyView(friction, spec)
    learning = np.isin(view.laps, view.learning_laps)
    lt = view.lap_var("lap_time")[:, learning]
    ratio = lt / instance_bounds(view)[:, None]
    for prefix, want in (("(a)", lt), ("(b)", ratio)):
        ax = _panel(fig, prefix)
        assert ax.get_xlabel() == "lap"
        lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == learning.sum()]
        assert len(lines) == view.n_instances  # one line per case
        for ln, y in zip(lines, want, strict=True):
            np.testing.assert_array_equal(ln.get_xdata(), view.laps[learning])
            np.testing.assert_allclose(ln.get_ydata(), y)
    # the drift laps are marked on the lines: one square per accepted drift lap shown
    marks = sum(len(c.get_offsets()) for c in _panel(fig, "(a)").collections)
    assert marks == int(np.sum(view.events[:, learning] == "D")) + int(
        np.sum(view.events[:, learning] == "X")
    )
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()][:4] == ["0.6", "0.8", "1", "1.2"]


def test_overview_of_a_sweep_is_not_a_strip(friction):
    fig = overview(friction)["study_overview"]
    w, h = fig.get_size_inches()
    assert h >= 0.28 * w  # was 16 x 2.84 in for four cases
    fig.canvas.draw()
    raster = fig.axes[0]
    legend = raster.get_legend().get_window_extent()
    xlabel = raster.xaxis.label.get_window_extent()
    assert legend.y1 <= xlabel.y0  # the legend under the x label, not over it
    # panels (b) and (c): lap time and time / bound against lap, one line per case
    assert _panel(fig, "(b)").get_xlabel() == "lap" and _panel(fig, "(c)").get_xlabel() == "lap"
    plt.close(fig)


def test_a_two_by_two_sweep_is_one_figure_of_four_lines(tmp_path, captured):
    ds = _grid(
        [
            [dict(lap_time0=30.0), dict(lap_time0=30.5)],
            [dict(lap_time0=31.0), dict(drift={5: 8}, lap_time0=31.5)],
        ]
    )
    spec = spec_for("sweep", tmp_path, {"lambda_x": [0.0, 1.0], "mu": [0.6, 0.8]})
    sweep_report.write(spec, ds, tmp_path)
    assert [k for k in captured if k.startswith("fig_sweep_laps")] == ["fig_sweep_laps"]
    view = StudyView(ds, spec)
    learning = np.isin(view.laps, view.learning_laps)
    a = _panel(captured["fig_sweep_laps"], "(a)")
    lines = [ln for ln in a.get_lines() if len(ln.get_xdata()) == learning.sum()]
    want = view.flat(view.lap_var("lap_time"))[:, learning]
    assert len(lines) == 4
    for ln, y in zip(lines, want, strict=True):
        np.testing.assert_allclose(ln.get_ydata(), y)
    texts = [t.get_text() for t in captured["fig_sweep_laps"].legends[0].get_texts()]
    assert texts[:4] == ["0 / 0.6", "0 / 0.8", "1 / 0.6", "1 / 0.8"]
