"""The numbers the docs quote are read from what was measured: findings pages from the
studies' stored outputs (docs/measured.py), the benchmarks page from the tables the
benchmark scripts printed (studies/benchmarks/record.py, rendered by reference_blocks)."""

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "docs"), str(ROOT / "studies" / "benchmarks")]

import measured  # noqa: E402
import record  # noqa: E402
import reference_blocks  # noqa: E402

CELLS = (
    "circuit,track,mu,first_drift_lap,v_max,ratio\n"
    "alpha,/x/tracks/a.toml,0.4,5,3.034,1.5\n"
    "alpha,/x/tracks/a.toml,0.8999999999999999,,3.066,inf\n"
    "beta,paper80,0.4,9,2.95,1.2\n"
)


@pytest.fixture
def outputs(tmp_path):
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "cells.csv").write_text(CELLS)
    (tmp_path / "study" / "run_record.json").write_text(
        json.dumps({"wall_time_s": 886.7, "partial": None, "resumed": True})
    )
    return tmp_path


def test_a_quoted_number_must_be_what_the_stored_output_says(outputs):
    def check(text):
        return measured.check(text, outputs)

    assert check("study/cells.csv[circuit=alpha, mu=0.4].first_drift_lap = 5") == "5"
    assert check("study/cells.csv[circuit=alpha, mu=0.9].first_drift_lap = -") == "-"
    assert check("count study/cells.csv[track=a] = 2") == "2"  # a track by its stem ...
    assert check("count study/cells.csv[track=tracks/a.toml] = 2") == "2"  # ... either side
    assert check("count study/cells.csv.first_drift_lap = 2") == "2"  # its non-empty cells
    assert check("count study/run_record.json[partial=, resumed=true] = 1") == "1"
    assert check("max study/cells.csv.v_max = 3.07") == "3.07"  # 3.066 at two decimals
    assert check("min study/cells.csv[circuit=alpha].v_max = 3.0") == "3.0"
    assert check("count study/cells.csv[first_drift_lap!=] = 2") == "2"
    assert check("count study/cells.csv[first_drift_lap=] = 1") == "1"
    assert check("study/run_record.json.wall_time_s = 887") == "887"
    for wrong, why in (
        ("study/cells.csv[circuit=alpha, mu=0.4].first_drift_lap = 6", "says '5'"),
        ("max study/cells.csv.v_max = 3.06", "says 3.066"),  # a stale last digit
        ("study/cells.csv[circuit=alpha, mu=0.9].first_drift_lap = 5", "says ''"),
        ("max study/cells.csv.ratio = 1.5", "holds 'inf'"),  # a blown-up ratio is seen
        ("count study/cells.csv.speed = 3", "no column 'speed'"),
        ("count study/cells.csv[circuit=beta, typo=1] = 0", "no column 'typo'"),
        ("max study/cells.csv[circuit=gamma].v_max = 3", "pick no row"),
        ("study/cells.csv[circuit=alpha].first_drift_lap = 5", "pick 2 rows"),
        ("study/cells.csv[lane=alpha].v_max = 3", "no column 'lane'"),
        ("median study/cells.csv.v_max = 3", "aggregate 'median'"),
        ("study/missing.csv.v_max = 3", "no stored output"),
        ("study/cells.csv.v_max 3", "write [AGGREGATE ]"),
    ):
        with pytest.raises(measured.MeasuredError, match=re.escape(why)):
            check(wrong)


def test_every_measured_number_on_the_pages_agrees_with_its_stored_output():
    """The strict build fails on any of them too; this names every failure at once."""
    failures, seen = [], 0
    for page in sorted((ROOT / "docs").rglob("*.md")):
        for text in re.findall(r"\{measured\}`([^`]*)`", page.read_text()):
            seen += 1
            try:
                measured.check(text)
            except measured.MeasuredError as err:
                failures.append(f"{page.relative_to(ROOT)}: {err}")
    assert seen >= 40, seen  # the findings pages quote their stored outputs
    assert not failures, "\n".join(failures)


def test_record_reads_the_tables_a_benchmark_prints():
    text = (
        "50 QPs, n = 269\n\n| backend | median ms | note |\n|---|---:|---|\n"
        "| clarabel | 3.9 | a \\| b |\n| daqp | 0.28 |\nnot a row\n\n"
        "second\n| B | ms |\n| :--- | ---: |\n| 64 | 0.117 |\n"
    )
    got = record.tables(text)
    assert [t["caption"] for t in got] == ["50 QPs, n = 269", "second"]
    assert got[0]["header"] == ["backend", "median ms", "note"]
    assert got[0]["rows"] == [["clarabel", "3.9", "a | b"], ["daqp", "0.28", ""]]
    assert got[1]["rows"] == [["64", "0.117"]]
    assert record.tables("| a | b |\nno rule line\n") == []


def _write_record(path, date, load, rows, args=(), header=("B", "ms")):
    rec = {
        "script": "bench_x.py",
        "args": list(args),
        "date": date,
        "wall_s": 1.0,
        "commit": "abc1234",
        "dirty": False,
        "machine": {"cpu": "Intel(R) Xeon(R) CPU @ 2.10GHz", "cores": 2},
        "load_start": load,
        "load_mean": load,
        "load_max": load + 0.5,
        "load_end": load,
        "tables": [{"caption": "per step", "header": list(header), "rows": rows}],
    }
    with path.open("a") as f:
        f.write(json.dumps(rec) + "\n")


def test_the_benchmark_table_is_every_recorded_run_with_its_date_machine_and_load(tmp_path):
    f = tmp_path / "bench_x.jsonl"
    _write_record(f, "2026-12-20T10:00:00Z", 0.4, [["64", "0.20"]])
    _write_record(f, "2026-12-25T10:00:00Z", 2.6, [["64", "0.12"]], args=["--quick"])
    text = reference_blocks.benchmark_table("bench_x.py", "page", tmp_path)
    lines = [line for line in text.splitlines() if line.startswith("| 2026")]
    assert len(lines) == 2 and lines[0].startswith("| 2026-12-25")  # newest first
    assert "Intel Xeon @" not in text and "Intel Xeon, 2 cores" in text
    assert "2.6 (max 3.1)" in lines[0] and "`bench_x --quick`" in lines[0]
    only = reference_blocks.benchmark_table('bench_x table=1 args="--quick"', "page", tmp_path)
    assert "0.12" in only and "0.20" not in only
    with pytest.raises(ValueError, match="printed a table 2"):
        reference_blocks.benchmark_table("bench_x table=2", "page", tmp_path)
    with pytest.raises(ValueError, match="no recorded run of bench_y"):
        reference_blocks.benchmark_table("bench_y", "page", tmp_path)
    with pytest.raises(ValueError, match="allowed: table=N"):
        reference_blocks.benchmark_table("bench_x rows=3", "page", tmp_path)
    # a script whose table changed shape gets a second table, not a mixed one
    _write_record(f, "2026-12-26T10:00:00Z", 0.1, [["64", "0.1", "3x"]], header=("B", "ms", "x"))
    assert reference_blocks.benchmark_table("bench_x", "page", tmp_path).count("| date |") == 2


def test_a_stored_table_is_the_stored_rows(outputs):
    text = measured.stored_table(
        "study/cells.csv[circuit=alpha] columns=mu,first_drift_lap,v_max", outputs
    )
    assert text.splitlines() == [
        "| mu | first_drift_lap | v_max |",
        "|---|---|---|",
        "| 0.4 | 5 | 3.034 |",
        "| 0.900 | - | 3.066 |",
    ]
    page = "a\n  <!--  jaxdrift:table study/cells.csv[circuit=beta] columns=v_max --> \nb\n"
    assert measured.fill_tables(page, "p", outputs) == "a\n| v_max |\n|---|\n| 2.95 |\nb\n"
    with pytest.raises(measured.MeasuredError, match="no column 'speed'"):
        measured.stored_table("study/cells.csv columns=speed", outputs)
    with pytest.raises(measured.MeasuredError, match="pick no row"):
        measured.stored_table("study/cells.csv[circuit=gamma]", outputs)


def test_a_marker_nothing_fills_is_an_error_not_a_gap():
    measured.check_leftovers("text `<!-- jaxdrift:table x -->` in prose is fine\n", "p")
    with pytest.raises(measured.MeasuredError, match="p:2: unknown or malformed marker"):
        measured.check_leftovers("a\n<!-- jaxdrift:benchmrak bench_qp -->\n", "p")


def test_record_ends_a_table_where_the_next_header_starts():
    got = record.tables("| a | b |\n|---|---|\n| 1 | 2 |\n| c | d |\n|--|--|\n| 3 | 4 |\n")
    assert [t["header"] for t in got] == [["a", "b"], ["c", "d"]]
    assert got[1]["caption"] == "" and got[1]["rows"] == [["3", "4"]]


def test_every_benchmark_marker_on_the_pages_has_a_recorded_run():
    markers = 0
    for page in sorted((ROOT / "docs").rglob("*.md")):
        for m in reference_blocks.BENCH_MARKER.finditer(page.read_text()):
            markers += 1
            assert "| date |" in reference_blocks.benchmark_table(m.group(1), page.name)
    assert markers >= 1
