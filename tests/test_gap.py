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
    return xr.Dataset(
        {"lap_time": (("instance", "lap"), times)},
        coords={"instance": np.arange(times.shape[0]), "lap": np.arange(1, times.shape[1] + 1)},
    )


def test_ratio_is_lap_time_over_the_instance_bound_and_unfinished_laps_stay_missing():
    ds = gap.attach(
        _laps([[30.0, 20.0, np.nan], [40.0, 15.0, 12.0]]),
        [10.0, 12.0],
        ["", ""],
        dims=("instance",),
    )
    np.testing.assert_allclose(ds.bound_ratio.values[0, :2], [3.0, 2.0])
    np.testing.assert_allclose(ds.bound_ratio.values[1], [40 / 12, 15 / 12, 1.0])
    assert np.isnan(ds.bound_ratio.values[0, 2])
    assert ds.lap_time_bound.attrs["units"] == "s"


def test_a_lap_faster_than_the_bound_fails_loudly():
    with pytest.raises(gap.BoundViolation, match=r"instance.: 1.*11\.000 s < 12\.500 s"):
        gap.attach(_laps([[30.0, 20.0], [40.0, 11.0]]), [10.0, 12.5], ["", ""], dims=("instance",))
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

    def fake(track, vp, cp, n_mesh, init=None):
        calls.append(float(vp.mu))
        return xr.Dataset(attrs={"success": 1, "lap_time_s": 10.0 / float(vp.mu)})

    monkeypatch.setattr("jaxdrift.bound.min_time_lap", fake)
    trk = load_track("paper80")
    cases = [(trk, VehicleParams(mu=0.6), ControllerParams()),
             (trk, VehicleParams(mu=0.6), ControllerParams(beta_max=0.5, q_N=100.0)),
             (trk, VehicleParams(mu=1.0), ControllerParams())]  # fmt: skip
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", "off")
    times, _ = gap.lap_time_bounds(cases)
    assert calls == [0.6, 1.0]
    np.testing.assert_allclose(times, [10 / 0.6, 10 / 0.6, 10.0])
    # "auto": more new plants than allowed are not solved, and the note says how to ask
    times, notes = gap.lap_time_bounds(cases, max_new=1)
    assert calls == [0.6, 1.0] and np.isnan(times).all() and "bound = true" in notes[0]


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


@pytest.fixture(scope="module")
def bound_cache(tmp_path_factory):
    """One bound cache for this module: each stadium case is solved once."""
    return tmp_path_factory.mktemp("bound_cache")


def test_a_study_carries_the_bound_of_each_plant_and_its_tables_show_the_gap(
    tmp_path, monkeypatch, bound_cache
):
    """Real IPOPT bounds on a small track: lower friction is a slower bound, every driven
    lap is above it, and the summary table prints the ratio."""
    pytest.importorskip("casadi")
    from jaxdrift.jobs import run_study
    from jaxdrift.report import write_report
    from jaxdrift.sweep.spec import load_spec

    monkeypatch.setenv(gap.BOUND_ENV, "on")
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(bound_cache))
    (tmp_path / "stadium.toml").write_text(STADIUM)
    (tmp_path / "tiny.toml").write_text(
        textwrap.dedent("""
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
    """)
    )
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


def test_long_run_and_learning_rate_reports_on_a_tiny_study(tmp_path, monkeypatch, bound_cache):
    """Both kinds end to end (stadium, 3 laps, bounds on); the time-lost split adds up to the
    lap time, and the learning-rate effects table has one row per factor level."""
    pytest.importorskip("casadi")
    from jaxdrift.jobs import run_study
    from jaxdrift.report import write_report
    from jaxdrift.report.long_run import time_by_kind
    from jaxdrift.sweep.spec import parse_spec

    monkeypatch.setenv(gap.BOUND_ENV, "on")
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(bound_cache))
    (tmp_path / "stadium.toml").write_text(STADIUM)
    base = {"track": "stadium.toml", "laps": 3, "scheduler": "serial", "backend": "daqp"}
    spec = parse_spec(
        {
            **base,
            "name": "lr",
            "kind": "long_run",
            "output": str(tmp_path / "lr"),
            "sweep": {"mu": [0.6, 1.0]},
        },
        base_dir=tmp_path,
    )
    ds = run_study(spec, log=lambda *a: None)
    files = {p.name for p in write_report(spec, ds)}
    assert {
        "long_run.md",
        "fig_long_run.png",
        "fig_long_run_profile.png",
        "long_run_time_lost.md",
    } <= files
    lost = (tmp_path / "lr" / "long_run_time_lost.csv").read_text().splitlines()
    assert len(lost) == 3  # header + one row per mu
    track = load_track(str(tmp_path / "stadium.toml"))
    from jaxdrift.bound import min_time_lap

    b = min_time_lap(track, VehicleParams(mu=0.6), gap.bound_limits(ControllerParams()))
    split = time_by_kind(track, b["s"].values, b["t"].values)
    assert split["straight"] > 0 and split["corner"] > 0
    np.testing.assert_allclose(
        split["straight"] + split["corner"], b.attrs["lap_time_s"], rtol=1e-9
    )

    spec = parse_spec(
        {
            **base,
            "name": "rate",
            "kind": "learning_rate",
            "output": str(tmp_path / "rate"),
            "sweep": {"controller.q_N": [400.0, 800.0], "mu": [0.6, 1.0]},
        },
        base_dir=tmp_path,
    )
    ds = run_study(spec, log=lambda *a: None)
    files = {p.name for p in write_report(spec, ds)}
    assert {"learning_rate_cells.md", "learning_rate_effects.md", "fig_learning_rate.png"} <= files
    effects = (tmp_path / "rate" / "learning_rate_effects.csv").read_text().splitlines()
    assert len(effects) == 1 + 2 * 2  # per mu, per q_N value
    assert "one compile" in (tmp_path / "rate" / "learning_rate_cells.md").read_text()


def test_settled_lap_and_laps_to_target():
    from jaxdrift.report.learning_rate import laps_to
    from jaxdrift.report.long_run import settled_lap

    laps = np.arange(1, 9)
    t = np.array([60.0, 60.0, 40.0, 30.0, 25.0, 24.99, 24.985, 24.98])
    assert settled_lap(t, laps) == 8  # 24.98 vs 25.0 three laps earlier: 0.08 %
    assert settled_lap(t[:7], laps[:7]) is None
    assert laps_to(t / 20.0, laps) == 4 and laps_to(t / 10.0, laps) is None  # 30 / 20 = 1.5


def test_no_bound_flag_turns_bounds_off_for_the_command(monkeypatch):
    """`--no-bound` reaches jaxdrift.bound.gap (and, through the environment, the workers)."""
    from jaxdrift import cli

    monkeypatch.setenv(gap.BOUND_ENV, "on")
    seen = []
    monkeypatch.setattr(cli.run, "cmd_run", lambda args: seen.append(gap.enabled()) or 0)
    assert cli.main(["run"]) == 0 and seen[-1][0] is not False or "CasADi" in seen[-1][1]
    assert cli.main(["run", "--no-bound"]) == 0
    assert seen[-1] == (False, "not computed (JAXDRIFT_BOUND=off)")


def test_the_study_runner_needs_a_provider_for_a_bound_it_must_attach(tmp_path):
    # The runner imports no bound code: bound = true without a provider is refused
    # before any work; the jobs layer is what hands it jaxdrift.bound.gap.
    from jaxdrift.sweep.spec import SpecError, parse_spec
    from jaxdrift.sweep.study import run_study

    spec = parse_spec(
        {
            "name": "x",
            "kind": "sweep",
            "track": "stadium",
            "laps": 3,
            "output": str(tmp_path / "out"),
            "bound": True,
            "sweep": {"mu": [0.6]},
        }
    )
    with pytest.raises(SpecError, match="bound = true: this run has no bound provider"):
        run_study(spec, log=lambda *a: None)
    assert not (tmp_path / "out").exists()


def test_multistart_bounds_take_the_neighbouring_frictions_of_the_same_plant(monkeypatch):
    """``starts``: every distinct case solved from the set, its neighbour starts the nearest
    friction values below and above among the cases that differ from it in mu alone."""
    pytest.importorskip("casadi")
    from jaxdrift.vehicle.model import VehicleModel

    monkeypatch.setenv(gap.BOUND_ENV, "on")
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", "off")

    def single(track, vp, cp, n_mesh, init=None):
        return xr.Dataset(
            attrs={
                "success": 1,
                "lap_time_s": 10.0 / float(vp.mu),
                "mu_base": float(vp.mu),
                "model": vp.model.name,
            }
        )

    seen = {}

    def multi(track, vp, cp, n_mesh, starts, neighbours):
        seen[(float(vp.mu), vp.model.name)] = sorted(float(n.attrs["mu_base"]) for n in neighbours)
        assert starts == ("centreline", "kinematics", "neighbour", "sliding")
        return xr.Dataset(attrs={"success": 1, "lap_time_s": 9.0 / float(vp.mu)})

    monkeypatch.setattr("jaxdrift.bound.min_time_lap", single)
    monkeypatch.setattr("jaxdrift.bound.multistart.multistart_lap", multi)
    trk = load_track("stadium")
    exact = VehicleModel("fiala", "exact")
    cases = [(trk, VehicleParams(mu=mu), ControllerParams()) for mu in (1.0, 0.6, 0.8)]
    cases.append((trk, VehicleParams.of(mu=0.8, kinematics="exact"), ControllerParams()))
    times, notes = gap.lap_time_bounds(cases, starts="all")
    paper = VehicleParams().model.name
    assert seen == {
        (0.6, paper): [0.8],
        (0.8, paper): [0.6, 1.0],
        (1.0, paper): [0.8],
        (0.8, exact.name): [],
    }
    np.testing.assert_allclose(times, [9.0, 15.0, 11.25, 11.25])
    assert notes == [""] * 4
