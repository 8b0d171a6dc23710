"""`jaxdrift run` prints the lap table as a plain aligned table and writes it to laps.md
as Markdown, with the bound column when the run knows its minimum-time lap. The closed
loop, the bound solve and the figures are stand-ins (the hand-made run of test_metrics),
so this checks the command's output only."""

import matplotlib
import pytest
from test_metrics import _synthetic_run

import jaxdrift
from jaxdrift import cli
from jaxdrift.sim.timings import Timings

matplotlib.use("Agg")


@pytest.fixture
def stand_ins(monkeypatch):
    batch = _synthetic_run(jaxdrift.paper80()).batch
    batch = batch._replace(timings=Timings(advance=0.5, prepare=0.25, steps=420, timed_steps=420))

    def run_batch(*args, **kwargs):
        return batch

    monkeypatch.setattr("jaxdrift.sim.driver.run_batch", run_batch)
    monkeypatch.setattr(
        "jaxdrift.bound.gap.attach_run", lambda ds, *a, **k: ds.assign(lap_time_bound=((), 8.0))
    )
    monkeypatch.setattr("jaxdrift.report.main_case.FIGURES", {})


def test_run_prints_a_plain_table_and_writes_markdown(capsys, stand_ins, tmp_path):
    rc = cli.main(["run", "--laps", "3", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    lines = out.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("lap "))
    assert "|" not in lines[head].replace("|beta|", "") and "\\|" not in out
    assert set(lines[head + 1]) == {"-", " "}
    rows = lines[head + 2 : head + 5]
    assert [r.split()[:3] for r in rows] == [
        ["1", "10.1000", "1.26"],
        ["2", "12.0500", "1.51"],
        ["3", "9.0000", "1.12"],
    ]
    assert "time / bound" in lines[head]
    assert "wall " in out and "solve" in out  # the summary's footer follows the table
    md = (tmp_path / "laps.md").read_text().splitlines()
    assert md[0].startswith("| lap | time (s) | time / bound |") and "\\|beta\\|" in md[0]
    assert md[3].startswith("| 2 | 12.0500 | 1.51 | 0.00 | D |")


def test_a_run_without_a_bound_announces_no_bound_solve(capsys, stand_ins, tmp_path, monkeypatch):
    """--no-bound: the stages name no minimum-time solve (one was announced, then 'not
    computed' printed after it); with the bound on, the stage is announced."""
    monkeypatch.setenv("JAXDRIFT_BOUND", "off")  # (what --no-bound sets; restored after)
    assert cli.main(["run", "--laps", "3", "--no-bound", "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "saving" in err and "minimum-time bound of this plant" not in err
    monkeypatch.setattr("jaxdrift.bound.gap.enabled", lambda: (True, ""))  # (solve: a stand-in)
    assert cli.main(["run", "--laps", "3", "--out", str(tmp_path / "b")]) == 0
    assert "minimum-time bound of this plant" in capsys.readouterr().err
