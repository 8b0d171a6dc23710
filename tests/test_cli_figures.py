"""``jaxdrift figures RESULT`` redraws a stored result's tables and figures without
simulating: a study's report from the spec its results.nc stores, a run's from run.nc; a
folder without either is refused in one line. The study is ``test_report``'s hand-built
sweep (no controller runs)."""

import json

import pytest
from test_report import make_run, stack

from jaxdrift import cli
from jaxdrift.report import main_case
from jaxdrift.storage import store


@pytest.fixture
def sweep_dir(tmp_path):
    ds = stack([make_run(), make_run(lap_time0=41.0)], "mu", [0.6, 0.8])
    spec = {"name": "s", "kind": "sweep", "laps": ds.sizes["lap"], "sweep": {"mu": [0.6, 0.8]},
            "output": "/somewhere/else"}  # fmt: skip
    store.save_dataset(ds.assign_attrs(spec=json.dumps(spec)), tmp_path / "s" / "results.nc")
    return tmp_path / "s"


def test_a_study_is_redrawn_in_its_folder(sweep_dir, capsys, monkeypatch):
    # the figures are drawn; only their files are cheapened
    save = store.save_figure
    monkeypatch.setattr(
        store, "save_figure", lambda fig, stem: save(fig, stem, formats=("png",), dpi=30)
    )
    assert cli.main(["figures", str(sweep_dir)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {sweep_dir / 'instances.csv'}" in out
    assert (sweep_dir / "sweep_summary.md").is_file()
    assert (sweep_dir / "fig_sweep_laps.png").is_file()


def test_a_run_file_gets_the_run_report(tmp_path, monkeypatch, capsys):
    f = store.save_dataset(make_run(), tmp_path / "main" / "run.nc")
    seen = []
    monkeypatch.setattr(
        main_case, "write_run_report", lambda ds, track, out: seen.append(out) or [out / "laps.md"]
    )
    monkeypatch.setattr("jaxdrift.analysis.study_view.track_of", lambda ds: None)
    assert cli.main(["figures", str(f), "--out", str(tmp_path / "figs")]) == 0
    assert seen == [tmp_path / "figs"]
    assert f"wrote {tmp_path / 'figs' / 'laps.md'}" in capsys.readouterr().out


def test_a_folder_without_a_result_is_refused(tmp_path, capsys):
    assert cli.main(["figures", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"jaxdrift figures: {tmp_path}: holds no results.nc or run.nc"
