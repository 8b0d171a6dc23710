"""The lap-budget band study (studies/lap_budget_band.py) on hand-made cells: the counts
table, one fitted band per budget with its width (or only a bound), the common-width test,
the figure and the table; and, slow, a tiny stored study read back from disk."""

from types import SimpleNamespace

import numpy as np
import pytest


@pytest.fixture(scope="module")
def lb():
    from stand_in import study_script

    return study_script("lap_budget_band")


def cell(mu, laps, y, first_lap=None, lambda_x=0.5):
    y = np.asarray(y, float)
    first = np.where(y > 0, first_lap or laps, 0)
    return dict(
        mu=mu,
        laps=laps,
        lambda_x=lambda_x,
        y=y,
        k=int(np.nansum(y)),
        n=int(np.isfinite(y).sum()),
        first=first,
        wall=None,
    )


def data():
    # 12 laps: mixed cells (a width resolved); 20 laps: none mixed (a bound only)
    d12 = {
        m: cell(m, 12, [1] * k + [0] * (16 - k))
        for m, k in [(0.78, 16), (0.795, 12), (0.805, 6), (0.815, 2), (0.83, 0)]
    }
    d20 = {m: cell(m, 20, [1] * k + [0] * (8 - k)) for m, k in [(1.0, 8), (1.025, 8), (1.05, 0)]}
    return {(12, 0.5): d12, (20, 0.5): d20}


def args(tmp_path):
    return SimpleNamespace(track="paper80", backend="daqp", size=1e-5, out=str(tmp_path))


def test_each_budget_gets_a_band_and_a_bound_where_no_cell_is_mixed(lb, tmp_path, capsys):
    rows = lb.report(args(tmp_path), data())
    out = capsys.readouterr().out
    r12, r20 = rows
    assert r12["laps"] == 12 and r12["instances"] == 80 and r12["width_lo"] > 0
    assert 0.01 < r12["width"] < 0.06 and 0.795 < r12["c"] < 0.815
    assert r20["width_lo"] == 0.0 and np.isfinite(r20["width_hi"])
    assert "| 12 | 0.5 | 0.805 | 6 / 16 | 0.38" in out
    assert "at most" in out and "width not resolved" in out
    assert "one width for every group (L = 12; L = 20)" in out and "likelihood-ratio p" in out


def test_a_second_drive_split_is_its_own_group_and_its_width_is_compared(lb, tmp_path, capsys):
    d = data()
    # the same counts at a shifted centre: the same width, so the test must not reject
    d[(12, 0.0)] = {
        round(m + 0.02, 4): cell(round(m + 0.02, 4), 12, c["y"], lambda_x=0.0)
        for m, c in d[(12, 0.5)].items()
    }
    rows = lb.report(args(tmp_path), d)
    out = capsys.readouterr().out
    r0 = next(r for r in rows if r["lambda_x"] == 0.0)
    r5 = next(r for r in rows if r["lambda_x"] == 0.5 and r["laps"] == 12)
    assert abs(r0["c"] - r5["c"] - 0.02) < 1e-4 and abs(r0["width"] - r5["width"]) < 1e-4
    assert "| 12 | 0 | 0.835 | 2 / 16 |" in out
    line = next(x for x in out.splitlines() if x.startswith("one width for the drive splits"))
    assert "L = 12, lambda_x 0; L = 12" in line and float(line.rsplit("=", 1)[1]) > 0.9
    # ... but not its centre: the copy is 0.02 (about a width) away
    line = next(x for x in out.splitlines() if x.startswith("one centre for the drive splits"))
    assert float(line.rsplit("=", 1)[1]) < 1e-3
    lb.figure(d, rows, tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 10_000


def test_a_drive_split_study_is_specified_and_stored_apart(lb, tmp_path):
    a = SimpleNamespace(
        out=str(tmp_path),
        laps=12,
        lambda_x=0.0,
        track="paper80",
        backend="daqp",
        replicates=4,
        size=1e-5,
        chunk_size=4,
    )
    spec = lb.spec_of(a, 0.81)
    assert spec["vehicle"] == {"lambda_x": 0.0}
    assert spec["output"] == str(tmp_path / "lambda_x_0.00" / "laps_12" / "mu_0.8100")
    a.lambda_x = 0.5
    assert lb.spec_of(a, 0.81)["vehicle"] == {}
    assert lb.spec_of(a, 0.81)["output"] == str(tmp_path / "laps_12" / "mu_0.8100")


def test_a_budget_whose_answers_are_all_alike_has_no_band(lb, tmp_path, capsys):
    d = data()
    d[(30, 0.5)] = {m: cell(m, 30, [0] * 8) for m in (1.2, 1.25)}
    rows = lb.report(args(tmp_path), d)
    assert rows[-1]["laps"] == 30 and "every answer is the same" in rows[-1]["error"]
    assert "| 30 | 0.5 | 2 | 16 | - | - | every answer is the same" in capsys.readouterr().out


def test_the_figure_and_table_are_written(lb, tmp_path):
    d = data()
    rows = lb.summary(d)
    lb.figure(d, rows, tmp_path / "fig.png")
    lb.write_table(rows, tmp_path / "band.csv")
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    text = (tmp_path / "band.csv").read_text().splitlines()
    assert text[0].startswith("laps,lambda_x,cells,instances,c,") and len(text) == 3


@pytest.mark.slow
def test_a_tiny_stored_study_is_run_resumed_and_read_back(lb, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--track", "stadium", "--laps", "3", "--replicates", "2", "--mu", "0.6",
            "--out", str(out), "--figure", str(tmp_path / "f.png"),
            "--table", str(tmp_path / "t.csv")]  # fmt: skip
    assert lb.main(argv) == 0
    stored = out / "laps_3" / "mu_0.6000"
    assert (stored / "results.nc").is_file() and (stored / "walls.json").is_file()
    d = lb.load(out)
    c = d[(3, 0.5)][0.6]
    assert c["n"] == 2 and c["y"].shape == (2,)
    # a second run reads the stored cell instead of running it again
    assert lb.run_cell(SimpleNamespace(out=str(out), laps=3), 0.6) == 0.0
    assert "| 3 | 0.6 |" in capsys.readouterr().out


def test_cells_of_another_perturbation_are_compared_cell_by_cell(lb):
    d = data()
    other = {(12, 0.5): {0.805: cell(0.805, 12, [1] * 15 + [0]), 0.9: cell(0.9, 12, [0] * 16)}}
    lines = lb.compare_lines(d, other, "size_1e-3")
    assert len(lines) == 1  # only the 12-lap group shares a cell
    line = lines[0]
    assert line.startswith("size_1e-3 against these cells, L = 12:")
    assert "mu 0.805: 15 / 16 against 6 / 16" in line and "0.9" not in line
    # 15 / 16 against 6 / 16 is a real difference
    assert float(line.rsplit("=", 1)[1]) < 0.01
