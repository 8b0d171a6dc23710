"""Issue 41, item 8 (the smaller ones): what was ignored, accepted or answered with a raw
message is now one line naming the option or file and what is allowed, before any work.

The option checks call the parser or the helper directly; the few ``cli.main`` calls stop
before any simulation (the driver and ``run_study`` are stand-ins that fail the test)."""

import math
import os
import re
import stat
import warnings
from argparse import Namespace

import numpy as np
import pytest

import jaxdrift
from jaxdrift import cli, commands
from jaxdrift.analysis.dataset import open_dataset
from jaxdrift.sweep.executors import TLSFiles
from jaxdrift.sweep.spec import parse_spec


def one_line(capsys, rc, *expected, status=2):
    err = capsys.readouterr().err
    assert rc == status, err
    assert "Traceback" not in err and "Warning" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    return err


@pytest.fixture
def no_work(monkeypatch):
    """A run or study started by a test that expects a refusal fails the test."""

    def started(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr("jaxdrift.sim.driver.run_batch", started)
    monkeypatch.setattr("jaxdrift.jobs.run_and_report", started)
    monkeypatch.setattr("jaxdrift.jobs.run_study", started)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    monkeypatch.delenv("JAXDRIFT_WORKERS", raising=False)
    monkeypatch.setenv("JAXDRIFT_BOUND", os.environ.get("JAXDRIFT_BOUND", "off"))


def _spec(tmp_path, **keys):
    data = dict(
        name="r3",
        kind="sweep",
        track="stadium",
        laps=3,
        scheduler="serial",
        bound=False,
        output=str(tmp_path / "out"),
        sweep={"mu": [0.6]},
    )
    return parse_spec({**data, **keys})


# --- --settle-tol / settle_tol without the 'settled' rule -----------------------------------


def test_settle_tol_without_the_settled_rule_is_refused_naming_the_flag(tmp_path, capsys, no_work):
    spec = _spec(tmp_path, settle_tol=0.01)
    with pytest.raises(commands.UsageError) as err:
        commands.preflight(spec, Namespace(yes=True, settle_tol=0.01), None, "--out")
    msg = str(err.value)
    assert msg.startswith("--settle-tol 0.01 applies to the 'settled' stop rule only")
    assert "--stop settled" in msg and "\n" not in msg
    with pytest.raises(commands.UsageError, match=r"^settle_tol = 0.01 applies to the 'settled'"):
        commands.preflight(spec, Namespace(yes=True), None, "output")  # a spec's (or the API's)
    assert not (tmp_path / "out").exists()


def test_settle_tol_with_the_settled_rule_or_a_resolved_spec_passes(tmp_path, capsys, no_work):
    for stop in (["settled"], ["first_drift", "settled"]):
        commands.preflight(
            _spec(tmp_path, stop=stop, settle_tol=0.01), Namespace(yes=True), None, "output"
        )
    # spec.json keeps the default tolerance beside any stop rule: read back, it is no mistake
    resolved = _spec(tmp_path, stop=["first_drift"], settle_tol=1e-3)
    commands.preflight(resolved, Namespace(yes=True), None, "output")


def test_sweep_settle_tol_without_settled_exits_2_in_one_line(tmp_path, capsys, no_work):
    rc = cli.main(
        [
            "sweep",
            "--mu",
            "0.6",
            "--settle-tol",
            "0.01",
            "--track",
            "stadium",
            "--laps",
            "3",
            "--scheduler",
            "serial",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    one_line(capsys, rc, "jaxdrift sweep: --settle-tol 0.01 applies to the 'settled' stop rule")
    assert not (tmp_path / "o").exists()


# --- mf_E: the magic formula's curvature factor ---------------------------------------------


def _slope_ratio(E, sliding):
    """Largest slope of the magic formula's normalised curve over its slope at zero slip."""
    C = 2.0 - 2.0 / math.pi * math.asin(sliding)
    x = np.unique(np.concatenate([np.linspace(0.0, 5.0, 20001), np.geomspace(5.0, 1e5, 2001)]))
    g = x - E * (x - np.arctan(x))
    slope = C * np.cos(C * np.arctan(g)) * (1.0 - E * x**2 / (1.0 + x**2)) / (1.0 + g * g)
    return float(slope.max() / C)


@pytest.mark.parametrize("sliding", [1.0, 0.9, 0.75])
def test_the_lower_bound_of_mf_E_is_where_the_curve_stops_being_steepest_at_zero(sliding):
    C = 2.0 - 2.0 / math.pi * math.asin(sliding)
    lo = -1.0 - C * C / 2.0
    assert _slope_ratio(lo, sliding) <= 1.0 + 1e-12  # B C D is the cornering stiffness
    assert _slope_ratio(lo - 0.05, sliding) > 1.0  # past it the curve steepens with slip
    jaxdrift.VehicleParams(mf_sliding=sliding, mf_E=lo)
    with pytest.raises(ValueError) as err:
        jaxdrift.VehicleParams(mf_sliding=sliding, mf_E=lo - 0.05)
    msg = str(err.value)
    assert msg.startswith(f"VehicleParams.mf_E = {lo - 0.05!r} is out of range") and "\n" not in msg
    assert f"allowed: [{lo:.4g}, 1)" in msg and f"mf_sliding = {sliding:g}" in msg


def test_mf_E_below_every_bound_and_in_a_sweep_axis_is_refused():
    with pytest.raises(ValueError, match=r"VehicleParams\.mf_E = -3\.0 is out of range"):
        jaxdrift.VehicleParams(mf_E=-3.0)
    with pytest.raises(ValueError, match=r"mf_E = -100\.0 is out of range"):
        jaxdrift.VehicleParams(mf_E=np.array([0.5, -100.0]))
    jaxdrift.VehicleParams(mf_E=np.array([-1.5, 0.0, 0.9]))  # the default tyre's whole range
    with pytest.raises(ValueError, match=r"mf_E = 1\.0 is out of range"):
        jaxdrift.VehicleParams(mf_E=1.0)  # the upper end as before


# --- the Python API: paths, axes and flags of the wrong type --------------------------------


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda out: jaxdrift.open_dataset(123), "path = 123; allowed: a file path"),
        (lambda out: jaxdrift.open_dataset(None), "path = None; allowed: a file path"),
        (lambda out: jaxdrift.study(123), "spec = 123; allowed: a spec file path"),
        (lambda out: jaxdrift.study(["a.toml"]), "spec = ['a.toml']; allowed: a spec file path"),
        (
            lambda out: jaxdrift.study(
                {"name": "x", "kind": "sweep", "sweep": {"mu": [0.6]}}, out=123
            ),
            "out = 123; allowed: a folder path",
        ),
        (lambda out: jaxdrift.run(out=123), "out = 123; allowed: a folder path"),
        (lambda out: jaxdrift.run(out=out, track=123), "track = 123; allowed: a track name"),
        (lambda out: jaxdrift.run(out=out, track=None), "track = None; allowed: a track name"),
        (lambda out: jaxdrift.sweep("mu", out=out), "axes = 'mu'; allowed: a dict of axis name"),
        (lambda out: jaxdrift.sweep(["mu"], out=out), "axes = ['mu']; allowed: a dict"),
        (lambda out: jaxdrift.sweep({"mu": [0.6]}, out=123), "out = 123; allowed: a folder path"),
        (
            lambda out: jaxdrift.sweep({"mu": [0.6]}, out=out, controller="N"),
            "controller = 'N'; allowed: a dict",
        ),
        (lambda out: jaxdrift.run(out=out, bound="no"), "bound = 'no'; allowed: True, False"),
        (
            lambda out: jaxdrift.sweep({"mu": [0.6]}, out=out, bound="no"),
            "bound = 'no'; allowed: True, False",
        ),
        (
            lambda out: jaxdrift.sweep({"mu": [0.6]}, out=out, yes="no"),
            "yes = 'no'; allowed: True, False",
        ),
        (
            lambda out: jaxdrift.study(
                {"name": "x", "kind": "sweep", "sweep": {"mu": [0.6]}}, out=out, recompute=1
            ),
            "recompute = 1; allowed: True, False",
        ),
    ],
)
def test_the_api_refuses_wrong_types_with_a_value_error_naming_them(
    call, message, tmp_path, no_work
):
    with pytest.raises(ValueError) as err:
        call(tmp_path / "out")
    assert str(err.value).startswith(message) and "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()


def test_the_api_still_takes_path_objects(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr("jaxdrift.api.study", lambda data, **kw: seen.append((data, kw)))
    jaxdrift.sweep({"mu": [0.6]}, out=tmp_path / "o", track="stadium", bound=np.bool_(False))
    ((data, kw),) = seen
    assert data["output"] == str(tmp_path / "o") and kw["bound"] is False


# --- open_dataset and figure compare name the file -------------------------------------------


@pytest.fixture
def bad_files(tmp_path):
    import h5py

    (tmp_path / "garbage.nc").write_bytes(b"not a netcdf file")
    (tmp_path / "empty.nc").write_bytes(b"")
    (tmp_path / "folder.nc").mkdir()
    with h5py.File(tmp_path / "plain.h5", "w") as f:  # HDF5, not NetCDF-4: no dimensions
        f["a"] = np.arange(3)
    header = (tmp_path / "plain.h5").read_bytes()
    (tmp_path / "truncated.nc").write_bytes(header[:600])
    return tmp_path


@pytest.mark.parametrize(
    "name, words",
    [
        ("garbage.nc", "is not a NetCDF-4 (HDF5) file"),
        ("empty.nc", "is not a NetCDF-4 (HDF5) file"),
        ("truncated.nc", "cannot be read as NetCDF-4 (truncated file"),
        ("folder.nc", "is a folder, not a run or study file"),
        ("missing.nc", "no such file"),
        ("plain.h5", "is not a jaxdrift run or study file"),
    ],
)
def test_open_dataset_names_the_file_in_its_own_words(bad_files, name, words):
    path = bad_files / name
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # h5netcdf's phony_dims warning came before the message
        with pytest.raises(ValueError) as err:
            open_dataset(path)
    msg = str(err.value)
    assert msg.startswith(str(path)) and words in msg, msg
    assert "synchronously" not in msg and "\n" not in msg


def test_figure_compare_of_a_file_that_is_no_netcdf_exits_2_naming_it(bad_files, capsys):
    bad = str(bad_files / "garbage.nc")
    rc = cli.main(["figure", "compare", bad, bad, "--out", str(bad_files / "fig")])
    one_line(capsys, rc, f"jaxdrift figure: {bad} is not a NetCDF-4 (HDF5) file")


# --- figure animate / tire -------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """A run of three laps of 40 samples on the stadium, made by hand (only what a film
    reads), and its file."""
    import xarray as xr

    from jaxdrift.storage import store
    from jaxdrift.track import load_track

    laps, steps = [1, 2, 3], 40
    phase = np.linspace(0.0, 2.0 * np.pi, steps, endpoint=False)
    ring = np.broadcast_to(phase, (len(laps), steps))
    same = lambda value: np.full(ring.shape, value)  # noqa: E731
    data = {"X": 3.0 * np.cos(ring), "Y": 1.5 * np.sin(ring), "psi": ring + np.pi / 2,
            "v": same(1.2), "beta": same(0.05), "valid": same(True),
            "sustained_drift": same(False)}  # fmt: skip
    ds = xr.Dataset(
        {k: (("lap", "step"), v) for k, v in data.items()},
        coords={"lap": laps, "step": np.arange(steps)},
        attrs={"track": "stadium", "Ts": 0.05},
    )
    ds["lap_time"] = ("lap", np.full(len(laps), steps * 0.05))
    path = tmp_path_factory.mktemp("run") / "run.nc"
    store.save_dataset(ds, path)
    return ds, load_track("stadium"), path


@pytest.mark.parametrize("frames", [2, 3, 7])
def test_animate_draws_at_most_the_frames_asked_first_and_last_included(run_file, frames):
    import matplotlib.pyplot as plt

    from jaxdrift.plotting import animate

    ds, track, _ = run_file
    fig, anim, art = animate.animate_laps(ds, [2, 3], track=track, max_frames=frames, dpi=20)
    plt.close(fig)
    anim._draw_was_started = True  # built to count its frames, never drawn: no warning
    got, n = art["frames"], art["samples"]["X"].size
    assert len(got) == frames and got[0] == 0 and got[-1] == n - 1
    assert np.all(np.diff(got) > 0)


def test_animate_refuses_a_lap_given_twice(run_file, tmp_path, capsys):
    from jaxdrift.plotting import animate

    ds, track, path = run_file
    with pytest.raises(animate.AnimationError, match=r"^lap 3 is listed twice in laps \[3, 3\]"):
        animate.animate_laps(ds, [3, 3], track=track, max_frames=2, dpi=20)
    rc = cli.main(
        [
            "figure",
            "animate",
            str(path),
            "--laps",
            "3",
            "3",
            "--frames",
            "2",
            "--out",
            str(tmp_path / "fig"),
        ]
    )
    one_line(capsys, rc, "jaxdrift figure: --laps 3 3: lap 3 is given twice; give each lap once")
    assert not (tmp_path / "fig").exists() or not list((tmp_path / "fig").iterdir())


def test_figure_tire_refuses_a_file_and_laps(tmp_path, capsys):
    rc = cli.main(["figure", "tire", "results/main/run.nc", "--out", str(tmp_path / "f")])
    one_line(
        capsys,
        rc,
        "jaxdrift figure: tire draws the tyre law at --mu and reads no file; "
        "got results/main/run.nc",
    )
    rc = cli.main(["figure", "tire", "--laps", "3", "--out", str(tmp_path / "f")])
    one_line(capsys, rc, "jaxdrift figure: tire has no laps; --laps is for animate and compare")
    assert not (tmp_path / "f").exists() or not list((tmp_path / "f").iterdir())


# --- bound: --mu once, its values once, limits in their physical range -----------------------


def test_bound_refuses_a_repeated_mu_and_a_value_listed_twice(tmp_path, capsys):
    with pytest.raises(
        commands.UsageError, match=r"argument --mu: given twice \(0\.6, then 0\.8\)"
    ):
        cli.build_parser().parse_args(["bound", "--mu", "0.6", "--mu", "0.8"])
    with pytest.raises(ValueError, match=r"^--mu '0\.6,0\.8,0\.6': 0\.6 is listed twice"):
        commands.bound_frictions("0.6,0.8,0.6")
    assert commands.bound_frictions("0.6, 0.8") == [0.6, 0.8]
    # (--mesh 3 is refused too, later: the repeated --mu is refused as it is parsed)
    rc = cli.main(
        ["bound", "--mu", "0.6", "--mu", "0.8", "--mesh", "3", "--out", str(tmp_path / "b")]
    )
    one_line(
        capsys,
        rc,
        "jaxdrift bound: argument --mu: given twice (0.6, then 0.8); give one "
        "comma list: --mu 0.6,0.8",
    )


@pytest.mark.parametrize(
    "items, words",
    [
        (["delta_max=100"], "--limit delta_max=100: 100 rad; allowed: (0, 1.571) rad"),
        (["delta_max=1.5708"], "allowed: (0, 1.571) rad"),
        (["delta_max=-0.1"], "allowed: (0, 1.571) rad"),
        (["delta_max=nan"], "--limit delta_max=nan: nan rad; allowed: (0, 1.571) rad"),
        (["delta_max=0.3", "delta_max=0.4"], "--limit delta_max is given twice; give it once"),
    ],
)
def test_bound_limits_outside_their_range_are_refused(items, words):
    with pytest.raises(ValueError) as err:
        commands.bound_limits(items)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_bound_limits_in_range_pass():
    limits = commands.bound_limits(["delta_max=0.5", "ddelta_max=3"])
    assert limits == {"delta_max": 0.5, "ddelta_max": 3.0}


# --- a TLS key other users can read ----------------------------------------------------------


@pytest.mark.parametrize("mode, warned", [(0o644, True), (0o640, True), (0o600, False)])
def test_a_tls_key_others_can_read_is_warned_about(tmp_path, capsys, no_work, mode, warned):
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (tmp_path / name).write_text("not PEM\n")
    key = tmp_path / "key.pem"
    key.chmod(mode)
    tls = TLSFiles(str(tmp_path / "ca.pem"), str(tmp_path / "cert.pem"), str(key))
    spec = _spec(tmp_path, scheduler="tls://127.0.0.1:8786")
    with pytest.raises(commands.UsageError, match="is not a PEM certificate"):  # refused after it
        commands.preflight(spec, Namespace(yes=True), tls, "output")
    err = capsys.readouterr().err
    line = (
        f"jaxdrift: warning: the TLS key {key} can be read by other users (mode "
        f"{stat.S_IMODE(key.stat().st_mode):04o}); anyone who reads it can act as this "
        f"client on the cluster: chmod 600 {key}"
    )
    assert (line in err) is warned, err
    # a certificate without --tls-key: public, unless the key is appended to it
    cert = tmp_path / "cert.pem"
    cert.chmod(0o644)
    for text, warned in (
        ("-----BEGIN CERTIFICATE-----\n", False),
        ("-----BEGIN PRIVATE KEY-----\n", True),
    ):
        cert.write_text(text)
        with pytest.raises(commands.UsageError):
            commands.preflight(spec, Namespace(yes=True), tls._replace(key=None), "output")
        assert (f"the TLS key {cert} can be read" in capsys.readouterr().err) is warned


# --- a numpy warning before a message ------------------------------------------------------


@pytest.mark.parametrize("text", ["1e308:-1e308:3", "-1.7e308:1.7e308:5"])
def test_a_range_whose_span_overflows_is_one_line_without_a_numpy_warning(text):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(commands.UsageError) as err:
            commands.parse_values(text, "mu")
    assert str(err.value) == (
        f"--mu {text}: the distance from start to stop overflows a float; "
        "allowed: a range of finite width"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert commands.parse_values("0.4:1.2:3", "mu") == pytest.approx([0.4, 0.8, 1.2])
        assert all(not math.isfinite(v) for v in commands.parse_values("nan:1:2", "mu")[:1])


# ---- a raised boundary budget resumes on the stored rounds ---------------------------------
def _edge_chunk(task):
    """A stand-in for a boundary study's chunk: drift on lap 6 below mu = 0.515."""
    from stand_in import column, write_chunk

    return write_chunk(task, np.where(column(task, "mu") < 0.515, 6, -1))


def test_a_raised_boundary_budget_resumes_on_the_stored_rounds(tmp_path, monkeypatch):
    from jaxdrift.sweep import boundary_study
    from jaxdrift.sweep.executors import make_executor
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.sweep.study import run_study

    calls = []

    def chunk(task):
        calls.append(tuple(r[task.names.index("mu")] for r in task.values))
        return _edge_chunk(task)

    monkeypatch.setattr(boundary_study, "run_chunk", chunk)

    def spec(budget):
        return parse_spec(
            {
                "name": "edge",
                "kind": "boundary",
                "laps": 6,
                "track": "stadium",
                "output": str(tmp_path),
                "bound": False,
                "sweep": {"mu": {"range": [0.4, 0.6]}},
                "boundary": {
                    "target": "drift_within",
                    "budget": budget,
                    "batch": 4,
                    "resolution": {"mu": 0.001},
                },
            }
        )

    assert spec(8).simulation_dict() == spec(16).simulation_dict()
    small = run_study(spec(8), log=lambda *a: None, executor=make_executor("serial"))
    asked = list(calls)
    assert small.sizes["point"] == 8 and len(asked) >= 2
    big = run_study(spec(16), log=lambda *a: None, executor=make_executor("serial"))
    assert big.sizes["point"] == 16
    # the first budget's rounds were found on disk: none of them was driven again
    assert calls[: len(asked)] == asked and not set(calls[len(asked) :]) & set(asked)
    np.testing.assert_array_equal(big["mu"].values[:8], small["mu"].values)


# --- the control period and the steering limit: physical ranges -----------------------------


@pytest.mark.parametrize(
    "field, value, allowed",
    [
        ("Ts", 1e-320, "[0.001, 1]"),
        ("Ts", 2.0, "[0.001, 1]"),
        ("delta_max", 3.0, "(0, 1.5708)"),
        ("delta_max", math.pi / 2, "(0, 1.5708)"),
    ],
)
def test_a_control_period_or_steering_limit_out_of_its_range_is_refused(field, value, allowed):
    want = f"ControllerParams.{field} = {value!r} is out of range; allowed: {allowed}"
    with pytest.raises(ValueError, match=re.escape(want)):
        jaxdrift.ControllerParams(**{field: value})


def test_run_with_a_subnormal_control_period_exits_2_in_one_line(tmp_path, capsys, no_work):
    rc = cli.main(
        [
            "run",
            "--set",
            "controller.Ts=1e-320",
            "--laps",
            "3",
            "--no-bound",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    one_line(
        capsys,
        rc,
        "jaxdrift run: controller.Ts: ControllerParams.Ts = 1e-320 is out of "
        "range; allowed: [0.001, 1]",
    )
    assert not (tmp_path / "o").exists()
