"""One bound status per instance, read everywhere: a sweep whose bound failed for one plant
says so in its tables (``failed: <reason>``), its figures (a note naming the case without a
line), its CSV files (bound, status and ratio columns) and its terminal summary; ``jaxdrift
bound`` on a failed solve shows no lap; the terminal names the plant being solved.

The sweeps are ``test_report``'s hand-built runs (no controller runs, no IPOPT)."""

import matplotlib

matplotlib.use("Agg")

import csv  # noqa: E402
import io  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from test_plot_sweeps import _grid, _panel, captured  # noqa: E402, F401
from test_report import make_run, spec_for  # noqa: E402

from jaxdrift.analysis.bound_status import bound_status  # noqa: E402
from jaxdrift.bound import gap  # noqa: E402
from jaxdrift.report import sweep as sweep_report  # noqa: E402
from jaxdrift.report.overview import overview  # noqa: E402

FAILED = "failed: IPOPT did not converge (Maximum_CpuTime_Exceeded)"
SHORT = "failed: IPOPT Maximum_CpuTime_Exceeded"  # what a cell or a figure's note shows
CACHED = "; cached from an earlier solve (JAXDRIFT_BOUND_RETRY=1 or ...)"


@pytest.fixture
def tyre_sweep(tmp_path):
    """mu x plant.tire, 2 x 2; the bound of (magic_formula, 0.8) failed (from the cache)."""
    ds = _grid(
        [
            [dict(lap_time0=30.0), dict(lap_time0=30.5)],
            [dict(lap_time0=31.0), dict(lap_time0=31.5)],
        ],
        x="plant.tire",
        xs=("fiala", "magic_formula"),
        y="mu",
        ys=(0.4, 0.8),
    )
    bound = np.array([[12.0, 11.0], [12.5, np.nan]])
    notes = np.array([["", ""], ["", FAILED + CACHED]], dtype=object)
    ds = gap.attach(ds, bound, notes, dims=("plant.tire", "mu"))
    spec = spec_for("sweep", tmp_path, {"mu": [0.4, 0.8], "plant.tire": ["fiala", "magic_formula"]})
    return spec, ds.transpose("mu", "plant.tire", ...)


def test_the_status_is_one_value_per_instance(tyre_sweep):
    _, ds = tyre_sweep
    status = ds["bound_status"].sel({"plant.tire": "magic_formula"}).values.tolist()
    assert status == ["solved", FAILED + CACHED]
    assert (ds["bound_status"].sel({"plant.tire": "fiala"}) == "solved").all()
    # a run: one scalar status
    run = gap.attach(make_run(), np.nan, ["not computed (JAXDRIFT_BOUND=off)"])
    assert str(run["bound_status"].values) == "not computed: JAXDRIFT_BOUND=off"


def test_a_file_written_before_the_status_derives_it_from_the_note(tyre_sweep):
    _, ds = tyre_sweep
    old = ds.drop_vars("bound_status")
    old["lap_time_bound"].attrs["note"] = FAILED
    status = bound_status(old)
    assert status.sel({"mu": 0.8, "plant.tire": "magic_formula"}).item() == FAILED
    assert status.sel({"mu": 0.4, "plant.tire": "magic_formula"}).item() == "solved"


def test_tables_and_csv_files_say_why_a_bound_is_missing(tyre_sweep, tmp_path, captured):  # noqa: F811
    spec, ds = tyre_sweep
    sweep_report.write(spec, ds, tmp_path)
    # one summary per tyre (the friction is the table's axis)
    md = (tmp_path / "sweep_summary_plant_tiremagic_formula.md").read_text()
    assert "plant.tire = magic_formula" in md
    row = next(line for line in md.splitlines() if line.startswith("| 0.8 |"))
    assert f"| {SHORT} |" in row  # the cell itself, not '-'
    assert "not computed" not in row and "-" not in row.split("|")[4]
    # the notes give the full reason, the retry hint included, naming the case
    assert f"- No minimum-time bound for mu = 0.8: {FAILED}{CACHED}." in md.splitlines()
    text = (tmp_path / "sweep_summary_plant_tiremagic_formula.csv").read_text()
    rows = list(csv.DictReader(io.StringIO(text)))
    bad = next(r for r in rows if r["mu"] == "0.8")
    assert bad["bound (s)"] == "" and bad["time / bound"] == ""  # numeric columns stay numbers
    assert bad["bound status"] == FAILED + CACHED
    assert {r["bound status"] for r in rows if r is not bad} == {"solved"}
    fine = (tmp_path / "sweep_summary_plant_tirefiala.md").read_text()
    assert "failed: IPOPT" not in fine and "No minimum-time bound" not in fine
    tidy = list(csv.DictReader(io.StringIO((tmp_path / "sweep_laps_tidy.csv").read_text())))
    assert {"lap_time_bound_s", "bound_status", "bound_ratio"} <= set(tidy[0])
    for r in tidy:
        if (r["mu"], r["plant.tire"]) == ("0.8", "magic_formula"):
            assert r["bound_status"] == FAILED + CACHED
            assert r["lap_time_bound_s"] == "" and r["bound_ratio"] == ""
        else:
            assert r["bound_status"] == "solved"
            want = float(r["lap_time_s"]) / float(r["lap_time_bound_s"])
            assert float(r["bound_ratio"]) == pytest.approx(want, rel=1e-6)


def test_the_terminal_summary_keeps_a_failed_bound_in_view(tyre_sweep):
    spec, ds = tyre_sweep
    text = sweep_report.summary_text(spec, ds)
    assert "bound (s)" in text and SHORT in text
    assert f"No minimum-time bound for mu = 0.8, plant.tire = magic_formula: {FAILED}" in text
    # one failed bound alone still shows the columns (they went when no bound was computed)
    one = ds.isel(mu=[1], **{"plant.tire": [1]})
    assert SHORT in sweep_report.summary_text(spec, one)


def _missing_note(fig):
    ratio = (
        _panel(fig, "(b)")
        if any(a.get_title(loc="left").startswith("(b) time") for a in fig.axes)
        else _panel(fig, "(c)")
    )
    return ratio, [t.get_text() for t in ratio.texts]


def test_the_sweep_figure_names_the_case_it_draws_no_ratio_line_for(tyre_sweep, tmp_path, captured):  # noqa: F811
    spec, ds = tyre_sweep
    sweep_report.write(spec, ds, tmp_path)
    fig = captured["fig_sweep_laps"]
    ratio, texts = _missing_note(fig)
    learning = 4  # laps 3-6
    drawn = [
        ln
        for ln in ratio.get_lines()
        if len(ln.get_xdata()) == learning and np.isfinite(ln.get_ydata()).any()
    ]
    assert len(drawn) == 3  # four cases, one without a bound
    note = next(t for t in texts if "no bound" in t)
    assert "0.8 / magic_formula" in note and SHORT in note and "cached" not in note


def test_overview_notes_the_missing_case_too(tyre_sweep):
    _, ds = tyre_sweep
    fig = overview(ds)["study_overview"]
    _, texts = _missing_note(fig)
    assert any("magic_formula" in t and "failed" in t for t in texts)
    plt.close(fig)


def test_a_run_whose_bound_failed_names_it_in_fig5():
    from test_metrics import _synthetic_run

    import jaxdrift
    from jaxdrift.plotting.laps import plot_lap_overview
    from jaxdrift.sim.metrics import run_to_dataset

    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    ds = run_to_dataset(_synthetic_run(track).batch, vp, cp, track, config={"study": "unit"})
    fig, axes, art = plot_lap_overview(gap.attach(ds, np.nan, [FAILED + CACHED]), track)
    texts = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert f"no minimum-time lap: {SHORT}" in texts and art["bound"] == []
    plt.close(fig)


def _failed_solve(track, vp, cp=None, n_mesh=400, **kw):
    """A Dataset as min_time_lap returns for a solve IPOPT stopped: its last iterate's peaks
    are in the attrs, and must not be reported as a lap."""
    return xr.Dataset(
        attrs={
            "success": 0,
            "lap_time_s": 7.777,
            "solve_time_s": 40.0,
            "ipopt_status": "Maximum_CpuTime_Exceeded",
            "mu_base": float(vp.mu),
            "peak_speed_mps": 9.876,
            "max_abs_beta_rad": 0.4321,
            "max_rho_r": 0.5432,
            "n_intervals": n_mesh,
            "replay_lap_time_error": 0.123,
            "model": vp.model.name,
            "from_cache": 0,
        }
    )


def test_bound_on_a_failed_solve_reports_no_lap(monkeypatch, tmp_path, capsys):
    from jaxdrift import cli

    monkeypatch.setattr("jaxdrift.bound.min_time_lap", _failed_solve)
    monkeypatch.setattr("jaxdrift.bound.report.store.save_dataset", lambda ds, p: p)
    rc = cli.main(
        [
            "bound",
            "--mu",
            "0.6",
            "--tire",
            "magic_formula",
            "--track",
            "stadium",
            "--mesh",
            "40",
            "--out",
            str(tmp_path),
        ]
    )
    out, err = capsys.readouterr()
    assert rc == 1
    # the iterate's peak speed, sideslip, utilisation and replay error are not a solution's
    for shown in ("9.88", "24.8", "0.543", "1.23e-01", "7.777"):
        assert shown not in out, shown
    assert "failed: Maximum_CpuTime_Exceeded" in out and "magic_formula" in out
    row = (tmp_path / "bound.csv").read_text().splitlines()[1].split(",")
    head = (tmp_path / "bound.csv").read_text().splitlines()[0].split(",")
    got = dict(zip(head, row, strict=True))
    assert got["peak_speed_mps"] == got["lap_time_s"] == got["max_rho_r"] == ""
    # the terminal says which plant, tyre included, is solved, then how it ended
    assert "mu = 0.6, tyre magic_formula (sliding 1), paper kinematics, stadium" in err
    assert "failed: IPOPT did not converge (Maximum_CpuTime_Exceeded) after" in err


def test_a_study_names_each_plant_it_solves_and_how_long_it_took(monkeypatch):
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track import load_track

    pytest.importorskip("casadi")
    monkeypatch.setenv(gap.BOUND_ENV, "on")
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", "off")

    def solve(track, vp, cp, n_mesh, init=None):
        if vp.model.tire == "magic_formula":
            return _failed_solve(track, vp, cp, n_mesh)
        return xr.Dataset(attrs={"success": 1, "lap_time_s": 10.0})

    monkeypatch.setattr("jaxdrift.bound.min_time_lap", solve)
    trk = load_track("stadium")
    cases = [
        (trk, VehicleParams.of(mu=0.6, tire=t), ControllerParams())
        for t in ("fiala", "magic_formula")
    ]
    lines = []
    times, notes = gap.lap_time_bounds(cases, log=lines.append)
    assert np.isfinite(times[0]) and np.isnan(times[1]) and notes[1].startswith("failed:")
    assert any("1/2: mu = 0.6, tyre fiala" in x for x in lines)
    assert any("2/2: mu = 0.6, tyre magic_formula" in x for x in lines)
    assert any("1/2: 10.00 s, solved in" in x for x in lines)
    assert any("2/2: failed: IPOPT did not converge" in x and "(after" in x for x in lines)
