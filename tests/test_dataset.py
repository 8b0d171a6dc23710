"""The Dataset schema as xarray users meet it: sample coordinates, one dim order for runs,
sweeps and studies, CF attributes, runs that concatenate along mu, the upgrade of files
written by the earlier schema, and the Dataset-level relabel and overview functions.

Runs are the hand-made three-lap run of ``test_metrics`` (drift planted on laps 1 and 2,
lap 1 rejected), so the labels follow from the construction.
"""

import math

import matplotlib
import numpy as np
import pytest
import xarray as xr
from test_metrics import _synthetic_run

import jaxdrift
from jaxdrift.analysis.dataset import open_dataset, relabel
from jaxdrift.analysis.study_view import StudyView, instance_dataset
from jaxdrift.report.overview import overview
from jaxdrift.sim.metrics import run_to_dataset
from jaxdrift.sim.results import EVENT_CODES, batch_dataset, upgrade
from jaxdrift.sweep.run import by_swept_dims, combine_chunks

matplotlib.use("Agg")

TRACK = jaxdrift.paper80()
CP = jaxdrift.ControllerParams()


@pytest.fixture(scope="module")
def batch():
    return _synthetic_run(TRACK).batch


@pytest.fixture(scope="module")
def run_a(batch):
    return run_to_dataset(batch, jaxdrift.VehicleParams(mu=0.6), CP, TRACK)


@pytest.fixture(scope="module")
def run_b(batch):
    return run_to_dataset(batch, jaxdrift.VehicleParams(mu=0.8), CP, TRACK)


def _study(batch, grid: dict):
    """What run_study combines: one chunk per instance (its swept values as instance
    coordinates), combined and turned into the swept dims."""
    names = list(grid)
    rows = [
        dict(zip(names, vals, strict=True))
        for vals in __import__("itertools").product(*grid.values())
    ]
    parts = []
    for i, row in enumerate(rows):
        vp = jaxdrift.VehicleParams(mu=row.get("mu", 0.6))
        ds = batch_dataset(batch, vp, CP, TRACK, row.get("method", "be_lmpc"))
        if "method" not in names:  # as simulate_chunk: an unswept method is in the config
            ds = ds.drop_vars("method")
        parts.append(ds.assign_coords(instance=[i]))
    ds = combine_chunks(parts, len(rows))
    ds = ds.assign_coords({n: ("instance", [r[n] for r in rows]) for n in names})
    ds.attrs["swept"] = ",".join(names)
    return by_swept_dims(ds, names)


def test_samples_plot_against_arc_length(run_a):
    assert {"s", "time"} <= set(run_a.coords) and "s" not in run_a.data_vars
    da = run_a.beta.sel(lap=2)
    assert da.s.dims == ("step",) and da.s.attrs["units"] == "m"
    line = da.plot(x="s")[0]
    ok = np.isfinite(da.values)
    np.testing.assert_array_equal(line.get_xdata()[ok], da.s.values[ok])
    matplotlib.pyplot.close("all")


def test_a_run_has_mu_and_method_as_scalar_coordinates(run_a, run_b):
    assert run_a.mu.ndim == 0 and float(run_a.mu) == pytest.approx(0.6)
    assert str(run_a.method.values) == "be_lmpc" and run_a.method.ndim == 0
    assert run_a.mu.attrs["units"] == "1" and "friction" in run_a.mu.attrs["long_name"]
    both = xr.concat([run_a, run_b], dim="mu")
    assert both.beta.dims == ("mu", "lap", "step")
    np.testing.assert_allclose(both.mu.values, [0.6, 0.8])
    np.testing.assert_array_equal(both.lap_time.sel(mu=0.8).values, run_b.lap_time.values)


def test_categorical_variables_carry_cf_flags(run_a):
    for name in ("event_code", "mode", "qp_status", "failure"):
        attrs = run_a[name].attrs
        values, meanings = attrs["flag_values"], attrs["flag_meanings"].split()
        assert len(values) == len(meanings) and values.dtype == run_a[name].dtype, name
        assert set(np.unique(run_a[name].values)) <= set(values.tolist()), name
    assert run_a.qp_status.attrs["flag_meanings"].split()[:2] == ["no_qp", "solved"]
    masks = run_a.reject_bits.attrs["flag_masks"]
    assert masks.tolist() == [1, 2, 4, 8, 16]
    assert run_a.reject_bits.attrs["flag_meanings"].split()[1] == "track_margin"
    # the codes name the same events as the letters
    letters = [str(e) for e in run_a.event.values]
    assert letters == ["X", "D", "G"]
    assert run_a.event_code.values.tolist() == [EVENT_CODES[e] for e in letters] == [2, 1, 0]
    meaning = run_a.event_code.attrs["flag_meanings"].split()
    flags = run_a.event_code.attrs["flag_values"].tolist()
    assert [meaning[flags.index(c)] for c in run_a.event_code.values] == [
        "rejected",
        "drift",
        "grip",
    ]


def test_global_cf_attributes(run_a, tmp_path):
    from jaxdrift.storage.store import save_dataset

    for key in ("Conventions", "title", "source", "history"):
        assert run_a.attrs[key], key
    assert run_a.attrs["Conventions"].startswith("CF-")
    assert "paper80" in run_a.attrs["title"] and "0.6" in run_a.attrs["title"]
    assert "jaxdrift" in run_a.attrs["source"]
    # the flag arrays survive a file
    back = open_dataset(save_dataset(run_a, tmp_path / "run.nc"))
    xr.testing.assert_identical(back, run_a)


@pytest.mark.parametrize(
    "grid, dims",
    [
        ({"mu": [0.6, 0.8], "method": ["be_lmpc"]}, ("mu", "lap", "step")),
        ({"method": ["be_lmpc", "grip"], "mu": [0.6, 0.8]}, ("method", "mu", "lap", "step")),
        ({"mu": [0.6, 0.8]}, ("mu", "lap", "step")),
    ],
)
def test_study_dims_are_swept_first_without_a_singleton_method(batch, grid, dims):
    ds = _study(batch, grid)
    for name in ("beta", "s", "time", "valid", "qp_status"):
        assert ds[name].dims == dims, name
    assert ds.lap_time.dims == dims[:-1] and ds.first_drift_lap.dims == dims[:-2]
    assert "s" in ds.coords and "time" in ds.coords
    if "method" not in dims:
        assert "method" not in ds.dims
    if grid.get("method") == ["be_lmpc"]:
        assert str(ds.method.values) == "be_lmpc"  # kept, as a scalar coordinate
    for d in dims[:-2]:
        assert ds[d].attrs["long_name"], d
    assert ds.mu.attrs["units"] == "1"
    assert ds.attrs["Conventions"].startswith("CF-") and "mu" in ds.attrs["title"]
    assert len(ds.attrs["history"].splitlines()) == 2  # simulated, then combined
    assert ds.beta.sel(mu=0.8, lap=2).plot(x="s")
    matplotlib.pyplot.close("all")


def test_a_method_only_sweep_keeps_its_dim(batch):
    ds = _study(batch, {"method": ["grip"]})
    assert ds.beta.dims == ("method", "lap", "step")


def test_axis_units_and_names():
    from jaxdrift.sim.results import axis_meta

    assert axis_meta("model.mu") == ("1", "controller's model: tyre-road friction coefficient")
    assert axis_meta("controller.beta_max")[0] == "rad"
    assert axis_meta("detector.t_d")[0] == "s"
    assert axis_meta("lambda_x")[0] == "1" and axis_meta("method")[0] is None
    assert axis_meta("plant.nonsense") is None


def _as_earlier_schema(ds):
    """``ds`` as the schema before this one wrote it: s and time as variables, no
    event_code, no flags, a run's mu only in the attrs, a singleton method dim."""
    old = ds.reset_coords(["s", "time"]).drop_vars("event_code")
    if "mu" in old.coords and old.mu.ndim == 0:
        old = old.drop_vars("mu")
    for v in old.variables.values():
        for key in ("flag_values", "flag_meanings", "flag_masks"):
            v.attrs.pop(key, None)
    old.attrs = {
        k: v for k, v in old.attrs.items() if k not in ("Conventions", "title", "source", "history")
    }
    return old


def test_files_of_the_earlier_schema_are_upgraded(run_a, batch, tmp_path):
    from jaxdrift.storage.store import save_dataset

    old = _as_earlier_schema(run_a)
    assert "s" in old.data_vars and "mu" not in old.coords
    path = save_dataset(old, tmp_path / "old_run.nc")
    new = open_dataset(path)
    assert {"s", "time", "mu"} <= set(new.coords) and float(new.mu) == pytest.approx(0.6)
    np.testing.assert_array_equal(new.event_code.values, run_a.event_code.values)
    assert new.qp_status.attrs["flag_meanings"] == run_a.qp_status.attrs["flag_meanings"]
    assert new.attrs["Conventions"] and new.attrs["title"] and new.attrs["source"]
    xr.testing.assert_identical(upgrade(new), new)  # the current schema is left as it is

    study = _study(batch, {"mu": [0.6, 0.8], "method": ["be_lmpc"]})
    old_study = _as_earlier_schema(study).expand_dims(method=["be_lmpc"], axis=1)
    assert old_study.beta.dims == ("mu", "method", "lap", "step")
    up = upgrade(old_study)
    assert up.beta.dims == ("mu", "lap", "step") and "s" in up.coords
    np.testing.assert_array_equal(up.event_code.values, study.event_code.values)
    view = StudyView(old_study)  # readers take either
    assert view.dims == ["mu"] and view.method() == "be_lmpc"


def test_chunks_of_both_schemas_combine(batch):
    vp = jaxdrift.VehicleParams()
    new = batch_dataset(batch, vp, CP, TRACK, "be_lmpc").assign_coords(instance=[0])
    old = _as_earlier_schema(batch_dataset(batch, vp, CP, TRACK, "be_lmpc")).assign_coords(
        instance=[1]
    )
    ds = combine_chunks([new, old], 2)
    assert "s" in ds.coords and ds.s.dims == ("instance", "lap", "step")
    assert ds.event_code.values.tolist() == [[2, 1, 0]] * 2


def test_instance_of_a_study_is_a_run(batch):
    study = _study(batch, {"mu": [0.6, 0.8], "method": ["be_lmpc"]})
    one = instance_dataset(study, mu=0.8)
    assert one.beta.dims == ("lap", "step") and float(one.mu) == pytest.approx(0.8)
    assert one.attrs["mu"] == pytest.approx(0.8) and one.attrs["method"] == "be_lmpc"


def test_relabel_a_run(run_a):
    nominal = relabel(run_a)
    assert int(nominal.first_drift_lap) == int(run_a.first_drift_lap) == 2
    assert [str(e) for e in nominal.event.values] == ["X", "D", "G"]
    np.testing.assert_allclose(nominal.drift_duration.values, run_a.drift_duration.values)
    assert float(nominal.beta_th) == pytest.approx(8.0) and nominal.beta_th.attrs["units"] == "deg"
    # The planted runs last 8, 6 and 5 samples (0.40, 0.30, 0.25 s): lap 2's run is too
    # short once T_d exceeds 0.30 s, lap 3's is long enough from 0.25 s.
    grid = relabel(run_a, t_d=[0.2, 0.3, 0.35])
    assert grid.first_drift_lap.dims == ("t_d",)
    assert grid.first_drift_lap.values.tolist() == [2, 2, -1]
    assert grid.event.sel(t_d=0.2).values.tolist() == ["X", "D", "D"]
    assert grid.event.sel(t_d=0.35).values.tolist() == ["X", "G", "G"]
    # the planted |beta| is 0.45 rad = 25.8 deg: above that threshold nothing drifts
    assert int(relabel(run_a, beta_th=math.degrees(0.45) + 1).first_drift_lap) == -1


def test_relabel_a_study_over_a_threshold_grid(batch):
    study = _study(batch, {"method": ["be_lmpc", "grip"], "mu": [0.6, 0.8]})
    out = relabel(study, beta_th=[8.0, 30.0], rho_th=0.82)
    assert out.first_drift_lap.dims == ("beta_th", "method", "mu")
    assert out.event.dims == ("beta_th", "method", "mu", "lap")
    # at the nominal thresholds: the labels the study stored (mu 0.8 loads the rear axle
    # less, below rho_th, so only mu 0.6 drifts)
    nominal = out.first_drift_lap.sel(beta_th=8.0)
    np.testing.assert_array_equal(nominal.values, study.first_drift_lap.values)
    assert nominal.sel(mu=0.6).values.tolist() == [2, 2]
    assert (out.first_drift_lap.sel(beta_th=30.0).values == -1).all()
    assert float(out.rho_th) == pytest.approx(0.82) and out.mu.attrs["units"] == "1"
    with pytest.raises(ValueError, match="t_d"):
        relabel(study, t_d=[[0.3]])


def test_overview_of_a_study(batch):
    import matplotlib.pyplot as plt

    study = _study(batch, {"method": ["be_lmpc", "grip"], "mu": [0.6, 0.8]})
    figs = overview(study)
    assert list(figs) == ["study_overview"]
    fig = figs["study_overview"]
    axes = fig.get_axes()
    assert axes[0].get_title(loc="left").startswith("(a)")
    assert [t.get_text() for t in axes[0].get_yticklabels()] == [
        "method=be_lmpc, mu=0.6",
        "method=be_lmpc, mu=0.8",
        "method=grip, mu=0.6",
        "method=grip, mu=0.8",
    ]
    fig.canvas.draw()
    plt.close(fig)


def test_overview_of_a_run(run_a, monkeypatch):
    # The run's three figures are those `jaxdrift run` writes (report.main_case.FIGURES);
    # stand-ins here, so this checks the dispatch, not the figures' own code.
    import matplotlib.pyplot as plt

    from jaxdrift.report import main_case

    seen = []

    def stand_in(name):
        def draw(ds, track):
            seen.append((name, ds.beta.dims, track.name))
            return plt.figure(), None, {}

        return draw

    monkeypatch.setattr(main_case, "FIGURES", {k: stand_in(k) for k in main_case.FIGURES})
    figs = overview(run_a)
    assert list(figs) == list(main_case.FIGURES)
    assert seen == [(k, ("lap", "step"), "paper80") for k in main_case.FIGURES]
    plt.close("all")
