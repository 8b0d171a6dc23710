"""One tidy table per study (``instances.csv``, ``jaxdrift.instances``): a row per instance
with every axis, first drift lap, stop reason, final lap time, the bound, its status and the
ratio; and ``jaxdrift.select``, which takes a dotted axis as a Python keyword
(``plant_tire=`` for ``plant.tire``). The sweep is ``test_bound_status``'s hand-built
mu x plant.tire grid, whose bound failed for one plant (no controller runs)."""

import csv

import numpy as np
import pytest
from test_bound_status import FAILED, tyre_sweep  # noqa: F401

import jaxdrift
from jaxdrift import report
from jaxdrift.report import instances


def test_every_study_writes_one_row_per_instance(tyre_sweep, monkeypatch):  # noqa: F811
    spec, ds = tyre_sweep
    # the kind's own tables are not the point here: only what every kind gets beside them
    monkeypatch.setitem(report.KINDS, spec.kind, lambda *a: [])
    paths = report.write_report(spec, ds)
    assert [p.name for p in paths] == ["instances.csv"]
    rows = list(csv.DictReader(paths[0].open()))
    assert list(rows[0]) == [
        "mu",
        "plant.tire",
        "first_drift_lap",
        "stop_reason",
        "laps_done",
        "final_lap_time_s",
        "final_state",
        "lap_time_bound_s",
        "bound_status",
        "bound_ratio",
    ]
    assert len(rows) == 4
    failed = next(r for r in rows if (r["mu"], r["plant.tire"]) == ("0.8", "magic_formula"))
    assert failed["lap_time_bound_s"] == "" and failed["bound_ratio"] == ""
    assert failed["bound_status"].startswith(FAILED)
    solved = next(r for r in rows if (r["mu"], r["plant.tire"]) == ("0.4", "fiala"))
    assert solved["bound_status"] == "solved" and float(solved["lap_time_bound_s"]) == 12.0
    ratio = float(solved["final_lap_time_s"]) / 12.0
    assert float(solved["bound_ratio"]) == pytest.approx(ratio)


def test_the_dataframe_is_the_same_table(tyre_sweep):  # noqa: F811
    spec, ds = tyre_sweep
    df = jaxdrift.instances(ds)
    header, rows = instances.instance_rows(None, ds)
    assert list(df.columns) == header and len(df) == len(rows) == 4
    assert str(df["first_drift_lap"].dtype) == "Int64"  # a lap, with gaps where none
    one = df.query("`plant.tire` == 'magic_formula' and mu == 0.8")
    assert one["bound_status"].item().startswith(FAILED)


def test_select_takes_dotted_axes_as_keywords(tyre_sweep):  # noqa: F811
    _, ds = tyre_sweep
    one = jaxdrift.select(ds, mu=0.8, plant_tire="magic_formula")
    assert "mu" not in one.dims and "plant.tire" not in one.dims
    assert str(one["plant.tire"].values) == "magic_formula" and float(one["mu"]) == 0.8
    same = jaxdrift.select(ds, **{"mu": 0.8 + 1e-12, "plant.tire": "magic_formula"})
    np.testing.assert_array_equal(same["lap_time"].values, one["lap_time"].values)
    row = jaxdrift.select(ds, plant_tire="fiala")  # one axis: the other stays
    assert row.sizes["mu"] == 2


@pytest.mark.parametrize(
    ("where", "says"),
    [
        (
            dict(plant_tyre="fiala"),
            "select: no axis 'plant_tyre'; allowed: mu, plant.tire (as "
            "keywords: plant_tire for plant.tire)",
        ),
        (dict(mu=0.5), "select: mu = 0.5; allowed: one of 0.4, 0.8"),
        (dict(plant_tire="pacejka"), "allowed: one of fiala, magic_formula"),
        # every axis is named, the one picked before the mistake too
        (dict(mu=0.8, tire="fiala"), "select: no axis 'tire'; allowed: mu, plant.tire"),
    ],
)
def test_select_names_what_it_cannot_find(tyre_sweep, where, says):  # noqa: F811
    _, ds = tyre_sweep
    with pytest.raises(ValueError) as err:
        jaxdrift.select(ds, **where)
    assert says in str(err.value)
