"""The Python front door (jaxdrift.run / sweep / study / open_dataset) and `run --set`.

The closed loop is a stand-in (the hand-made run of test_metrics, as in test_cli_run), so
these check what reaches the driver and what comes back; a mistake must be refused before
the driver is reached, in the command line's words.
"""

import json
import math

import matplotlib
import numpy as np
import pytest
import xarray as xr
from test_metrics import _synthetic_run

import jaxdrift
from jaxdrift import cli, commands
from jaxdrift.sim.timings import Timings

matplotlib.use("Agg")


@pytest.fixture
def driver(monkeypatch):
    """The driver's stand-in; ``calls`` holds the keyword arguments of each call."""
    batch = _synthetic_run(jaxdrift.paper80()).batch
    batch = batch._replace(timings=Timings(advance=0.5, prepare=0.25, steps=420, timed_steps=420))
    calls = []

    def run_batch(plant, cp, track, **kwargs):
        calls.append(dict(plant=plant, cp=cp, track=track, **kwargs))
        return batch

    monkeypatch.setattr("jaxdrift.sim.driver.run_batch", run_batch)
    monkeypatch.setattr("jaxdrift.bound.gap.attach_run", lambda ds, *a, **k: ds)
    monkeypatch.setattr("jaxdrift.report.main_case.FIGURES", {})
    return calls


def test_the_front_door_is_at_the_top_level():
    from jaxdrift import api

    assert jaxdrift.run is api.run and jaxdrift.study is api.study
    assert jaxdrift.open_dataset is api.open_dataset
    from jaxdrift.sweep import spec  # still the package, and callable as api.sweep

    assert callable(jaxdrift.sweep) and jaxdrift.sweep.spec is spec
    assert {"run", "sweep", "study", "open_dataset", "relabel"} <= set(jaxdrift.__all__)


def test_run_returns_the_dataset_with_the_overrides(driver, tmp_path):
    ds = jaxdrift.run(
        0.7,
        laps=3,
        out=tmp_path,
        controller={"N": 40, "v_max": 9.0},
        detector={"beta_th_deg": 10.0, "t_d": 0.5},
        progress=False,
    )
    assert isinstance(ds, xr.Dataset) and ds.sizes["lap"] == 3
    (call,) = driver
    assert call["cp"].N == 40 and float(call["cp"].v_max) == 9.0
    assert float(call["plant"].mu) == pytest.approx(0.7) and call["n_laps"] == 3
    assert call["backend"] == "clarabel" and call["methods"] == "be_lmpc"  # the CLI's defaults
    config = json.loads(ds.attrs["config"])
    assert config["controller"]["N"] == 40
    assert config["detector"]["beta_th_rad"] == pytest.approx(math.radians(10.0))
    assert config["detector"]["t_d"] == pytest.approx(0.5)
    stored = jaxdrift.open_dataset(tmp_path / "run.nc")
    assert np.array_equal(stored.lap_time.values, ds.lap_time.values)
    assert (tmp_path / "laps.md").is_file()


def test_run_set_reaches_the_controller_and_the_detector(driver, tmp_path, capsys):
    rc = cli.main(
        [
            "run",
            "--laps",
            "3",
            "--out",
            str(tmp_path),
            "--set",
            "controller.N=40",
            "--set",
            "detector.beta_th_deg=10",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert driver[0]["cp"].N == 40
    config = json.loads(jaxdrift.open_dataset(tmp_path / "run.nc").attrs["config"])
    assert config["detector"]["beta_th_rad"] == pytest.approx(math.radians(10.0))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--set", "controller.N=500"], "controller.N: 500; allowed: integer in [2, 200]"),
        (["--set", "controller.v_max=-1"], "controller.v_max: ControllerParams.v_max"),
        (["--set", "detector.beta_th_deg=100"], "detector.beta_th_deg: values must lie in [0, 90]"),
        (["--set", "detector.beta_th=10"], "allowed: beta_th_deg, r_th, rho_th, t_d"),
        (["--set", "controller.N=20,40"], "run takes one value"),
        (["--set", "plant.mu=0.5"], "run takes controller.<field> and detector.<field>"),
        (["--set", "controller.N"], "expected NAME=VALUE"),
    ],
)
def test_run_set_refuses_in_one_line(driver, tmp_path, capsys, argv, message):
    rc = cli.main(["run", "--laps", "3", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not driver, "the driver ran"


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(laps=2), ValueError, "laps: 2; allowed: integer in [3, 100]"),
        (dict(laps=4.5), ValueError, "laps: 4.5; allowed: integer in [3, 100]"),
        (dict(backend="osqp"), ValueError, "backend = 'osqp'; allowed: clarabel, daqp"),
        (dict(method="drift"), ValueError, "method = 'drift'; allowed: be_lmpc, grip, fixed"),
        (dict(mu=-1), ValueError, "VehicleParams.mu = -1.0 is out of range"),
        (dict(controller={"N": 1}), ValueError, "controller.N: 1; allowed: integer in [2, 200]"),
        (dict(controller={"N": [20, 40]}), ValueError, "a run takes one value"),
        (dict(detector={"rho_th": 3}), ValueError, "detector.rho_th: values must lie in [0, 2]"),
        (dict(track="nowhere.toml"), ValueError, "neither a known track name"),
        (dict(lap=4), TypeError, "unexpected keyword argument 'lap'; allowed: backend, bound"),
    ],
)
def test_run_refuses_before_the_driver(driver, tmp_path, kwargs, error, message):
    with pytest.raises(error) as err:
        jaxdrift.run(**{"out": tmp_path, **kwargs})
    assert message in str(err.value)
    assert not driver and not list(tmp_path.iterdir())


def test_sweep_builds_the_command_lines_study(monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr("jaxdrift.api.study", lambda data, **kw: seen.append((data, kw)))
    jaxdrift.sweep(
        {"controller.N": [20, 40]},
        laps=4,
        track="stadium",
        out=tmp_path,
        detector={"t_d": 0.5},
        bound=False,
        yes=True,
    )
    jaxdrift.sweep({"plant.mu": "0.6", "model.mu": "0.4:0.8:3"}, stop=["first_drift"])
    (data, kw), (other, _) = seen
    # no axis names a friction: the default grid, added as asked (yes=True)
    assert data["sweep"]["mu"] == commands.parse_values(commands.DEFAULT_SWEEP_MU, "mu")
    assert data["sweep"]["controller.N"] == [20, 40] and data["detector"] == {"t_d": 0.5}
    assert data["laps"] == 4 and data["backend"] == "daqp" and kw["bound"] is False
    assert "mu" not in other["sweep"] and other["sweep"]["plant.mu"] == [0.6]
    assert other["sweep"]["model.mu"] == pytest.approx([0.4, 0.6, 0.8])
    assert other["laps"] == 12 and other["output"] == "results/sweep"
    assert other["stop"] == ["first_drift"]


@pytest.mark.parametrize(
    "axes, kwargs, message",
    [
        ({"mu": [0.4, 0.4]}, {}, "sweep.mu: value 0.4 is listed more than once"),
        ({"controller.N": [1]}, {}, "sweep.controller.N: 1; allowed: integer in [2, 200]"),
        ({"mu": "0.4:1.2:x"}, {}, "mu: expected 'start:stop:count'"),
        ({"mu": [0.5]}, {"laps": 200}, "laps: 200; allowed: integer in [3, 100]"),
        ({"mu": [0.5]}, {"workers": 0}, "workers: 0; allowed: integer >= 1"),
        ({"mu": [0.5]}, {"out": "/proc/nope"}, "out '/proc/nope': cannot write there"),
    ],
)
def test_sweep_refuses_before_any_work(tmp_path, monkeypatch, axes, kwargs, message):
    monkeypatch.setattr("jaxdrift.jobs.run_study", lambda *a, **k: pytest.fail("it ran"))
    with pytest.raises(ValueError) as err:
        jaxdrift.sweep(axes, **{"out": tmp_path / "out", **kwargs})
    assert message in str(err.value)
    assert not (tmp_path / "out").exists()


def test_study_takes_a_spec_dict_and_returns_the_dataset(monkeypatch, tmp_path):
    ran = {}

    def run_study(spec, **kwargs):
        ran["spec"] = spec
        return xr.Dataset(attrs={"failed_instances": "[]"})

    monkeypatch.setattr("jaxdrift.jobs.run_study", run_study)
    monkeypatch.setattr("jaxdrift.report.write_report", lambda spec, ds: [])
    spec = {"name": "tiny", "kind": "sweep", "track": "stadium", "laps": 3,
            "output": str(tmp_path / "tiny"), "sweep": {"mu": [0.5, 0.7]}}  # fmt: skip
    ds = jaxdrift.study(spec, workers=1, progress=False)
    assert isinstance(ds, xr.Dataset) and ran["spec"].workers == 1
    assert ran["spec"].sweep == {"mu": [0.5, 0.7]} and ran["spec"].laps == 3
    with pytest.raises(ValueError, match="laps = 2; allowed: integer in"):
        jaxdrift.study({**spec, "laps": 2})
