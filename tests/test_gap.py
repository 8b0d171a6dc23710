"""The optimality gap: lap time / minimum-time bound in every results file and table."""

import textwrap

import numpy as np
import pytest
import xarray as xr

from jaxdrift.bound import gap
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.track import load_track


def _laps(times):
    times = np.asarray(times, float)
    return xr.Dataset({"lap_time": (("instance", "lap"), times)},
                      coords={"instance": np.arange(times.shape[0]),
                              "lap": np.arange(1, times.shape[1] + 1)})  # fmt: skip


def test_ratio_is_lap_time_over_the_instance_bound_and_unfinished_laps_stay_missing():
    ds = gap.attach(_laps([[30.0, 20.0, np.nan], [40.0, 15.0, 12.0]]), [10.0, 12.0],
                    ["", ""], dims=("instance",))  # fmt: skip
    np.testing.assert_allclose(ds.bound_ratio.values[0, :2], [3.0, 2.0])
    np.testing.assert_allclose(ds.bound_ratio.values[1], [40 / 12, 15 / 12, 1.0])
    assert np.isnan(ds.bound_ratio.values[0, 2])
    assert ds.lap_time_bound.attrs["units"] == "s"


def test_a_lap_faster_than_the_bound_fails_loudly():
    with pytest.raises(gap.BoundViolation, match=r"instance.: 1.*11\.000 s < 12\.500 s"):
        gap.attach(_laps([[30.0, 20.0], [40.0, 11.0]]), [10.0, 12.5], ["", ""],
                   dims=("instance",))  # fmt: skip
    # within the tolerance (sample resolution, mesh error) it is accepted
    gap.attach(_laps([[30.0, 12.45]]), [12.5], [""], dims=("instance",))


def test_bounds_off_are_missing_with_the_reason(monkeypatch):
    monkeypatch.setenv(gap.BOUND_ENV, "off")
    times, notes = gap.lap_time_bounds([(None, VehicleParams(), ControllerParams())])
    assert np.isnan(times).all() and "JAXDRIFT_BOUND=off" in notes[0]
    ds = gap.attach(_laps([[30.0]]), times, notes, dims=("instance",))
    assert "JAXDRIFT_BOUND=off" in ds.lap_time_bound.attrs["note"]


def test_equal_cases_are_solved_once(monkeypatch):
    """A threshold, envelope or model axis does not change the plant's bound: one solve."""
    pytest.importorskip("casadi")
    monkeypatch.setenv(gap.BOUND_ENV, "on")
    calls = []

    def fake(track, vp, cp, n_mesh):
        calls.append(float(vp.mu))
        return xr.Dataset(attrs={"success": 1, "lap_time_s": 10.0 / float(vp.mu)})

    monkeypatch.setattr("jaxdrift.bound.min_time_lap", fake)
    trk = load_track("paper80")
    cases = [(trk, VehicleParams(mu=0.6), ControllerParams()),
             (trk, VehicleParams(mu=0.6), ControllerParams(beta_max=0.5, q_N=100.0)),
             (trk, VehicleParams(mu=1.0), ControllerParams())]  # fmt: skip
    times, _ = gap.lap_time_bounds(cases)
    assert calls == [0.6, 1.0]
    np.testing.assert_allclose(times, [10 / 0.6, 10 / 0.6, 10.0])


STADIUM = """
name = "stadium"
half_width = 0.6
[[segments]]
length = 4.0
[[segments]]
radius = 1.5
angle_deg = 180.0
[[segments]]
length = 4.0
[[segments]]
radius = 1.5
angle_deg = 180.0
"""


def test_a_study_carries_the_bound_of_each_plant_and_its_tables_show_the_gap(
    tmp_path, monkeypatch
):
    """Real IPOPT bounds on a small track: lower friction is a slower bound, every driven
    lap is above it, and the summary table prints the ratio."""
    pytest.importorskip("casadi")
    from jaxdrift.report import write_report
    from jaxdrift.sweep.spec import load_spec
    from jaxdrift.sweep.study import run_study

    monkeypatch.setenv(gap.BOUND_ENV, "on")
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(tmp_path / "cache"))
    (tmp_path / "stadium.toml").write_text(STADIUM)
    (tmp_path / "tiny.toml").write_text(textwrap.dedent("""
        name = "tiny"
        kind = "detector_sensitivity"
        track = "stadium.toml"
        laps = 3
        backend = "daqp"
        scheduler = "serial"
        output = "out"
        [sweep]
        mu = [0.6, 1.0]
        "detector.rho_th" = [0.7, 0.82]
    """))  # fmt: skip
    spec = load_spec(tmp_path / "tiny.toml")
    spec.output = tmp_path / "out"
    ds = run_study(spec, log=lambda *a: None)
    bound = ds.lap_time_bound
    assert set(bound.dims) == {"mu", "detector.rho_th"}
    b = bound.sel({"detector.rho_th": 0.82}).values
    assert np.isfinite(b).all() and b[0] > b[1] > 0  # mu 0.6 slower than mu 1.0
    np.testing.assert_array_equal(bound.sel({"detector.rho_th": 0.7}).values, b)
    ratio = ds.bound_ratio.values
    assert np.nanmin(ratio) > 1.0 and np.isfinite(ratio).any()
    np.testing.assert_allclose(ratio, (ds.lap_time / bound).values)
    written = write_report(spec, ds)
    summary = next(p for p in written if p.name.startswith("summary") and p.suffix == ".md")
    text = summary.read_text()
    assert "time / bound" in text and f"{b[0]:.2f}" in text
