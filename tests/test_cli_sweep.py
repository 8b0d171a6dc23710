"""`jaxdrift sweep` is a study of kind 'sweep': it prints a per-instance summary table and
writes the files `jaxdrift study` writes for the same grid. The simulation is a stand-in
(hand-made laps, see test_dataset), so this checks the command and its report only."""

from pathlib import Path

import matplotlib
import pytest
from test_dataset import _study
from test_metrics import _synthetic_run

import jaxdrift
from jaxdrift import cli, commands

matplotlib.use("Agg")


@pytest.fixture
def stand_in(monkeypatch):
    batch = _synthetic_run(jaxdrift.paper80()).batch
    seen = []

    def run_study(spec, progress=None, log=print, executor=None, recompute=False, bounds=None):
        seen.append(spec)
        Path(spec.output).mkdir(parents=True, exist_ok=True)
        ds = _study(batch, spec.sweep)
        ds.attrs["failed_instances"] = "[]"
        ds.attrs["wall_time_s"] = 12.34
        return ds

    monkeypatch.setattr("jaxdrift.sweep.study.run_study", run_study)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    return seen


def _written(out: str) -> set[str]:
    return {line.split("/")[-1] for line in out.splitlines() if line.startswith("wrote ")}


def test_sweep_prints_a_summary_per_instance(capsys, stand_in, tmp_path):
    rc = cli.main(
        [
            "sweep",
            "--mu",
            "0.6,0.8",
            "--laps",
            "3",
            "--scheduler",
            "serial",
            "--out",
            str(tmp_path / "sw"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    assert stand_in[0].kind == "sweep"
    lines = out.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.split()[:1] == ["mu"] and "first drift" in ln)
    assert set(lines[head + 1]) == {"-", " "}
    rows = lines[head + 2 : head + 4]
    assert [r.split()[0] for r in rows] == ["0.6", "0.8"]
    assert "\\|" not in "".join(lines[head : head + 4]) and " | " not in lines[head + 2]
    # columns line up: the first drift lap sits under its heading, right-aligned
    end = lines[head].index("first drift lap") + len("first drift lap")
    assert [r[:end].split()[-1] for r in rows] == ["2", "-"]  # mu 0.8 does not drift
    assert {
        "sweep_summary.md",
        "sweep_summary.csv",
        "sweep_laps.md",
        "fig_sweep_laps.png",
        "fig_sweep_laps.pdf",
    } <= _written(out)
    # the runtime line's simulation time is the one results.nc and run_record.json keep
    # (it printed the command's wall time alone, which also holds bounds and the report)
    runtime = next(ln for ln in lines if ln.startswith("runtime "))
    assert "simulation 12.3 s over every run of this study" in runtime, runtime


def test_sweep_writes_what_the_same_study_writes(capsys, stand_in, tmp_path):
    assert (
        cli.main(
            [
                "sweep",
                "--mu",
                "0.6,0.8",
                "--laps",
                "3",
                "--scheduler",
                "serial",
                "--out",
                str(tmp_path / "sw"),
            ]
        )
        == 0
    )
    swept = _written(capsys.readouterr().out)
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'name = "sweep"\nkind = "sweep"\ntrack = "paper80"\nlaps = 3\n'
        'backend = "daqp"\nscheduler = "serial"\n'
        f'output = "{tmp_path / "st"}"\n[sweep]\nmu = [0.6, 0.8]\n'
    )
    assert cli.main(["study", str(spec)]) == 0
    out = capsys.readouterr().out
    assert _written(out) == swept and swept
    assert "first drift lap" in out  # a study of kind sweep prints the summary too
    assert stand_in[0].sweep == stand_in[1].sweep == {"mu": [0.6, 0.8]}


def test_a_long_summary_is_cut_in_the_terminal(tmp_path, monkeypatch):
    from jaxdrift.report import sweep
    from jaxdrift.sweep.spec import parse_spec

    monkeypatch.setattr(sweep, "SUMMARY_ROWS_SHOWN", 1)
    spec = parse_spec(
        dict(
            name="sweep",
            kind="sweep",
            track="paper80",
            laps=3,
            output=str(tmp_path),
            sweep={"mu": [0.6, 0.8]},
        )
    )
    ds = _study(_synthetic_run(jaxdrift.paper80()).batch, spec.sweep)
    text = sweep.summary_text(spec, ds).splitlines()
    assert len(text) == 2 + 1 + 1 and "1 more instances" in text[-1]


def test_the_summary_keeps_its_columns_and_a_tidy_table_holds_every_lap(tmp_path):
    """Issue 24 item 7: the terminal summary has the same columns whether or not anything
    drifts, and one tidy CSV holds every instance's laps with the axes as columns."""
    import csv

    from jaxdrift.report import sweep
    from jaxdrift.sweep.spec import parse_spec

    grid = {"mu": [0.8], "lambda_x": [0.0, 1.0]}
    spec = parse_spec(
        dict(name="sweep", kind="sweep", track="paper80", laps=3, output=str(tmp_path), sweep=grid)
    )
    ds = _study(_synthetic_run(jaxdrift.paper80()).batch, spec.sweep)
    head = sweep.summary_text(spec, ds).splitlines()[0]
    assert "first drift lap" in head and "final state" in head  # mu 0.8: nothing drifts
    sweep.write(spec, ds, tmp_path)
    with open(tmp_path / "sweep_laps_tidy.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:3] == ["mu", "lambda_x", "lap"]
    assert len(rows) == 2 * 3  # every instance, every lap driven
    assert {(r["lambda_x"], r["lap"]) for r in rows} == {
        (a, str(k)) for a in ("0", "1") for k in (1, 2, 3)
    }


def test_a_track_axis_is_described_per_track_and_its_report_is_written(tmp_path):
    """Issue 26 item 5: a track axis kept the first chunk's track in every attribute, and
    the sweep report ended in a traceback (a track path through float)."""
    from jaxdrift.analysis.study_view import track_of
    from jaxdrift.report import sweep
    from jaxdrift.sweep.run import with_track_axis
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.track import load_track

    (tmp_path / "short.toml").write_text('name = "short"\nbase = "stadium"\n')
    grid = {"track": ["paper80", str(tmp_path / "short.toml")], "mu": [0.6]}
    spec = parse_spec(
        dict(
            name="sweep",
            kind="sweep",
            track="paper80",
            laps=3,
            output=str(tmp_path / "out"),
            sweep=grid,
        )
    )
    ds = with_track_axis(_study(_synthetic_run(jaxdrift.paper80()).batch, spec.sweep), load_track)
    assert list(ds.track_name.values) == ["paper80", "short"]
    assert ds.track_length.sel(track=grid["track"][1]) == pytest.approx(
        float(load_track("stadium").length)
    )
    assert ds.attrs["track"] == "swept: paper80, short" and "track_length" not in ds.attrs
    assert track_of(ds.sel(track=grid["track"][1])).name == "short"
    with pytest.raises(ValueError, match="select one first"):
        track_of(ds)
    paths = sweep.write(spec, ds, tmp_path / "out")
    assert any(p.name == "sweep_laps_tidy.csv" for p in paths)
    text = sweep.summary_text(spec, ds)
    assert "short.toml" in text and "paper80" in text


def test_every_axis_keeps_the_grid_order():
    """Issue 26 item 14: with two axes or more each was sorted (unstack's order), while a
    single axis kept the order the grid lists."""
    grid = {"mu": [1.0, 0.6], "lambda_x": [1.0, 0.0, 0.5]}
    ds = _study(_synthetic_run(jaxdrift.paper80()).batch, grid)
    assert ds.mu.values.tolist() == [1.0, 0.6]
    assert ds.lambda_x.values.tolist() == [1.0, 0.0, 0.5]
    one = _study(_synthetic_run(jaxdrift.paper80()).batch, {"mu": [1.0, 0.6]})
    assert one.mu.values.tolist() == [1.0, 0.6]
    # each instance keeps its values: the plant's mu in the config of instance (0.6, 0.5)
    assert float(ds.plant_mu.sel(mu=0.6, lambda_x=0.5)) == 0.6


def test_the_runtime_line_counts_a_boundary_studys_points_not_its_budget():
    import numpy as np
    import xarray as xr

    from jaxdrift.sweep.spec import parse_spec

    spec = parse_spec(
        {
            "name": "b",
            "kind": "boundary",
            "sweep": {"mu": {"range": [0.4, 1.2]}},
            "boundary": {"target": "drift_within", "budget": 24, "resolution": {"mu": 0.01}},
        }
    )
    ran = xr.Dataset({"failure": (("point",), np.zeros(16, int))})
    assert spec.n_instances == 24 and commands.instances_run(spec, ran) == 16
    reps = xr.Dataset({"failure": (("point", "replicate"), np.zeros((5, 4), int))})
    assert commands.instances_run(spec, reps) == 20
    sweep = parse_spec({"name": "s", "kind": "sweep", "sweep": {"mu": [0.6, 0.8]}})
    assert commands.instances_run(sweep, ran) == 2
