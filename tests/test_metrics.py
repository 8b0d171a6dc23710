"""Tests for the per-lap dataset, its NetCDF round trip, the lap table and the lap figures.

The run is a small hand-built ``RunResult`` (three laps, a few hundred samples) with
planted drift-set runs, so every expected value follows from numpy on the same arrays.
"""

import math
from types import SimpleNamespace

import jax
import matplotlib
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.detector import DetectorParams
from jaxdrift.sim.metrics import lap_table, lap_table_rows, run_to_dataset
from jaxdrift.sim.results import hand_run
from jaxdrift.sim.rules import R_MARGIN
from jaxdrift.vehicle.plant import axle_forces

matplotlib.use("Agg")

TS = 0.05
LENGTHS = (200, 240, 180)  # samples per lap
# (lap, first sample in lap, run length): lap 1 is rejected, so its sustained run must not
# make it the first drift lap; lap 2 has exactly n_persist = 6; lap 3's run is too short.
PLANTED = ((1, 50, 8), (2, 100, 6), (3, 60, 5))
BETA_DRIFT, R_DRIFT = 0.45, 1.0  # rad, rad/s: rear slip large enough for rho_r > 0.82


def _synthetic_run(track):
    L, hw = float(track.length), float(track.half_width)
    K = sum(LENGTHS) + 1
    starts = np.cumsum((0,) + LENGTHS[:-1])
    ends = starts + np.array(LENGTHS)
    rng = np.random.default_rng(0)
    s_unw = np.zeros(K)
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        s_unw[a:b] = i * L + np.linspace(0.0, L, b - a, endpoint=False)
    s_unw[-1] = len(LENGTHS) * L
    e_y = 0.3 * np.sin(np.arange(K) / 17.0)
    e_y[starts[0] + 120] = hw + 0.05  # lap 1 leaves the track: rejected
    cx, cy = (np.asarray(c) for c in track.centerline(s_unw))
    nrm = np.asarray(track.normal(s_unw))
    X = np.zeros((K, 6))
    X[:, 0], X[:, 1] = cx + e_y * nrm[:, 0], cy + e_y * nrm[:, 1]
    X[:, 2] = np.asarray(track.heading(s_unw))
    X[:, 3] = 2.0 + 0.3 * np.sin(np.arange(K) / 31.0)
    X[:, 4] = 0.3 * np.sin(np.arange(K) / 11.0)  # |r| < r_th outside the planted runs
    X[:, 5] = 0.08 * np.sin(np.arange(K) / 7.0)  # |beta| < 8 deg outside them
    X[starts[1] + 30, 5] = -0.3  # an isolated large sideslip: a known max, never drift
    for lap, k0, n in PLANTED:
        idx = starts[lap - 1] + k0 + np.arange(n)
        X[idx, 3], X[idx, 4], X[idx, 5] = 2.0, R_DRIFT, BETA_DRIFT
    U = np.zeros((K, 2))
    U[:, 0] = 0.5 * np.sin(np.arange(K) / 13.0)
    U[:, 1] = 0.2 * np.sin(np.arange(K) / 9.0) + rng.normal(0.0, 0.01, K)
    for lap, k0, n in PLANTED:
        U[starts[lap - 1] + k0 + np.arange(n), 1] = 0.0
    status = np.full(K, -1, dtype=np.int64)
    status[starts[1] : ends[2]] = 0
    status[starts[1] + np.array([3, 4, 5, 70, 71])] = (1, 3, 3, 2, 4)
    status[starts[2] + np.array([10, 11])] = 2
    mode = np.where(status >= 0, 1, 0).astype(np.int64)
    raw = dict(
        X=X,
        U=U,
        s_unwrapped=s_unw,
        e_y=e_y,
        qp_status=status,
        mode=mode,
        lap_start=starts,
        lap_end=ends,
        lap_time=np.array([10.1, 12.05, 9.0]),
        accepted=np.array([False, True, True]),
        reject=np.array([R_MARGIN, 0, 0]),
        eta=np.array([np.nan, 0.0, 0.2]),
    )
    # the raw arrays for the expected values, and the run as the driver would hand it over
    return SimpleNamespace(
        **raw,
        reject_reason=["track margin -0.050 m", "", ""],
        batch=hand_run(**raw, timings={"solve": 1.5, "steps": 420}),
    )


@pytest.fixture(scope="module")
def setup():
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    run = _synthetic_run(track)
    ds = run_to_dataset(run.batch, vp, cp, track, config={"study": "unit"})
    return vp, cp, track, run, ds


@pytest.fixture(scope="module")
def reference_forces(setup):
    vp, _, _, run, _ = setup
    F = jax.jit(jax.vmap(axle_forces, in_axes=(0, 0, None)))(run.X, run.U, vp)
    return {k: np.asarray(v) for k, v in F.items()}


def _lap_slices(run):
    return [slice(a, b) for a, b in zip(run.lap_start, run.lap_end, strict=True)]


def test_shapes_padding_and_coordinates(setup):
    _, _, track, run, ds = setup
    T = max(LENGTHS)
    assert ds.sizes == {"lap": 3, "step": T}
    np.testing.assert_array_equal(ds["lap"].values, [1, 2, 3])
    for i, n in enumerate(LENGTHS):
        assert ds["valid"].values[i].sum() == n and ds["valid"].values[i, :n].all()
        assert np.all(np.isnan(ds["beta"].values[i, n:]))
        assert np.all(ds["qp_status"].values[i, n:] == -1)
        assert np.all(ds["mode"].values[i, n:] == -1)
        assert not ds["in_drift_set"].values[i, n:].any()
        assert not ds["sustained_drift"].values[i, n:].any()
    sl = _lap_slices(run)
    L = float(track.length)
    for i, s in enumerate(sl):
        n = LENGTHS[i]
        np.testing.assert_array_equal(ds["X"].values[i, :n], run.X[s, 0])
        np.testing.assert_array_equal(ds["delta"].values[i, :n], run.U[s, 1])
        np.testing.assert_allclose(ds["s"].values[i, :n], run.s_unwrapped[s] - i * L)
        np.testing.assert_allclose(ds["time"].values[i, :n], np.arange(n) * TS)
    for name in ("X", "beta", "Fyr", "rho_r", "lap_time", "event", "first_drift_lap"):
        assert "units" in ds[name].attrs and "long_name" in ds[name].attrs
    assert ds["beta"].attrs["units"] == "rad" and ds["Fyr"].attrs["units"] == "N"


def test_forces_match_plant(setup, reference_forces):
    _, _, _, run, ds = setup
    F = reference_forces
    for i, s in enumerate(_lap_slices(run)):
        n = LENGTHS[i]
        for name in (
            "a_x",
            "Fxf",
            "Fxr",
            "Fyf",
            "Fyr",
            "Fzf",
            "Fzr",
            "rho_f",
            "rho_r",
            "alpha_f",
            "alpha_r",
        ):
            np.testing.assert_allclose(ds[name].values[i, :n], F[name][s], rtol=1e-12, atol=1e-12)


def test_per_lap_metrics_match_numpy(setup, reference_forces):
    _, _, track, run, ds = setup
    hw = float(track.half_width)
    det = DetectorParams()
    rho_r, rho_f = reference_forces["rho_r"], reference_forces["rho_f"]
    for i, s in enumerate(_lap_slices(run)):
        beta, r, v = run.X[s, 5], run.X[s, 4], run.X[s, 3]
        member = (np.abs(beta) >= float(det.beta_th_rad)) & (np.abs(r) >= 0.45) & (rho_r[s] >= 0.82)
        lap, k0, n_run = PLANTED[i]
        expected_member = np.zeros(LENGTHS[i], bool)
        expected_member[k0 : k0 + n_run] = True
        np.testing.assert_array_equal(member, expected_member)  # the plant did as planned
        np.testing.assert_array_equal(ds["in_drift_set"].values[i, : LENGTHS[i]], member)
        sustained = member if n_run >= 6 else np.zeros_like(member)
        np.testing.assert_array_equal(ds["sustained_drift"].values[i, : LENGTHS[i]], sustained)
        got = ds.isel(lap=i)
        expect = {
            "max_abs_beta_deg": np.max(np.abs(np.degrees(beta))),
            "rms_beta_deg": np.sqrt(np.mean(np.degrees(beta) ** 2)),
            "max_abs_r": np.max(np.abs(r)),
            "max_rho_r": np.max(rho_r[s]),
            "max_rho_f": np.max(rho_f[s]),
            "v_max": np.max(v),
            "v_min": np.min(v),
            "v_std": np.std(v),
            "min_track_margin": np.min(hw - np.abs(run.e_y[s])),
            "fail_fraction": np.sum(run.qp_status[s] > 0) / LENGTHS[i],
            "drift_duration": sustained.sum() * TS,
            "drift_fraction": sustained.sum() / LENGTHS[i],
            "lap_time": run.lap_time[i],
        }
        for name, value in expect.items():
            np.testing.assert_allclose(float(got[name]), value, rtol=1e-12, err_msg=name)
        np.testing.assert_equal(float(got["eta"]), run.eta[i])
        assert bool(got["accepted"]) == run.accepted[i]
        assert str(got["reject_reason"].values) == run.reject_reason[i]
    # Known values, independent of the formulas above.
    np.testing.assert_allclose(ds["max_abs_beta_deg"].values, np.degrees([BETA_DRIFT] * 3))
    np.testing.assert_allclose(ds["fail_fraction"].values, [0.0, 5 / 240, 2 / 180])
    np.testing.assert_allclose(ds["drift_duration"].values, [0.40, 0.30, 0.0])
    assert float(ds["min_track_margin"][0]) == pytest.approx(-0.05)


def test_events_and_first_drift_lap(setup):
    *_, ds = setup
    assert [str(e) for e in ds["event"].values] == ["X", "D", "G"]
    assert int(ds["first_drift_lap"]) == 2  # lap 1 drifts too, but was rejected


def test_first_drift_lap_none():
    vp, cp, track = jaxdrift.VehicleParams(), jaxdrift.ControllerParams(), jaxdrift.paper80()
    strict = DetectorParams(beta_th_rad=math.radians(40.0))
    ds = run_to_dataset(_synthetic_run(track).batch, vp, cp, track, strict)
    assert int(ds["first_drift_lap"]) == -1
    assert [str(e) for e in ds["event"].values] == ["X", "G", "G"]
    assert not ds["in_drift_set"].values.any()
    assert ds.attrs["beta_th_rad"] == pytest.approx(math.radians(40.0))


def test_attrs(setup):
    import json

    vp, cp, track, _, ds = setup
    assert ds.attrs["track"] == track.name and ds.attrs["method"] == "be_lmpc"
    assert ds.attrs["mu"] == pytest.approx(0.6) and ds.attrs["failed"] == ""
    cfg = json.loads(ds.attrs["config"])
    assert cfg["vehicle"]["mu"] == pytest.approx(0.6)
    assert cfg["controller"]["N"] == cp.N and cfg["controller"]["Ts"] == pytest.approx(TS)
    assert cfg["detector"]["rho_th"] == pytest.approx(0.82)
    assert cfg["run"] == {"study": "unit"}
    versions = json.loads(ds.attrs["versions"])
    assert set(versions) == {
        "jaxdrift",
        "jax",
        "jaxlib",
        "numpy",
        "xarray",
        "clarabel",
        "qpsolvers",
        "daqp",
        "machine",
        "isa",
    }
    # Where the bits were computed: the instruction set XLA compiled for on this CPU.
    from jaxdrift.storage.scope import effective_isa, host_isa, isa_cap

    assert versions["isa"] == effective_isa(host_isa(), isa_cap()) != ""


def test_netcdf_round_trip(setup, tmp_path):
    pytest.importorskip("h5py", reason="h5netcdf needs h5py to write NetCDF-4")
    import xarray as xr

    from jaxdrift.storage.store import load_dataset, save_dataset

    *_, ds = setup
    path = save_dataset(ds, tmp_path / "sub" / "run.nc")
    assert path.exists() and [p.name for p in path.parent.iterdir()] == ["run.nc"]
    back = load_dataset(path)
    xr.testing.assert_identical(back, ds)
    assert back["valid"].dtype == bool and back["qp_status"].dtype == np.int64
    assert [str(e) for e in back["event"].values] == ["X", "D", "G"]
    save_dataset(ds.isel(lap=[0]), path)  # overwrite in place
    assert load_dataset(path).sizes["lap"] == 1


def test_lap_table(setup):
    *_, ds = setup
    rows = lap_table_rows(ds)
    assert [r["lap"] for r in rows] == [1, 2, 3]
    assert rows[1]["event"] == "D" and rows[0]["accepted"] is False
    text = lap_table(ds)
    lines = text.strip().splitlines()
    assert len(lines) == 2 + 3
    assert "time (s)" in lines[0] and "max rho_r" in lines[0] and "eta" in lines[0]
    assert "no (track margin -0.050 m)" in lines[2]
    assert lines[3].startswith("| 2 | 12.0500 | 0.00 | D |") and lines[3].endswith("| yes |")
    assert "\\|beta\\|" in lines[0]  # Markdown escapes the pipes of |beta|
    assert "bound" not in lines[0]  # no bound in the Dataset: no column for it


def test_lap_table_plain_for_the_terminal(setup):
    *_, ds = setup
    lines = lap_table(ds, "plain").rstrip("\n").splitlines()
    assert len(lines) == 2 + 3 and "\\" not in "".join(lines) and "|beta|" in lines[0]
    assert set(lines[1]) == {"-", " "}
    # every column starts where its heading does: aligned, right-justified numbers
    head = lines[0]
    t_end = head.index("time (s)") + len("time (s)")
    assert [ln[:t_end].split()[-1] for ln in lines[2:]] == ["10.1000", "12.0500", "9.0000"]
    assert lines[2].endswith("no (track margin -0.050 m)") and lines[3].endswith("yes")
    assert len({len(ln) for ln in lines[3:]}) == 1  # the accepted rows line up to the end
    with pytest.raises(ValueError, match="allowed: markdown, plain"):
        lap_table(ds, "html")


def test_lap_table_four_decimals_tell_close_laps_apart(setup):
    *_, ds = setup
    close = ds.copy()
    close["lap_time"] = ("lap", [66.99393, 66.99412, 48.98])
    plain = lap_table(close, "plain").splitlines()
    assert "66.9939" in plain[2] and "66.9941" in plain[3]


def test_lap_table_time_over_bound(setup):
    *_, ds = setup
    with_bound = ds.assign(lap_time_bound=((), 8.0))
    md = lap_table(with_bound).splitlines()
    assert md[0].split(" | ")[2] == "time / bound"
    ratios = [ln.split(" | ")[2] for ln in md[2:]]
    assert ratios == [f"{t / 8.0:.2f}" for t in (10.1, 12.05, 9.0)] == ["1.26", "1.51", "1.12"]
    plain = lap_table(with_bound, "plain").splitlines()
    assert "time / bound" in plain[0]
    assert [ln.split()[2] for ln in plain[2:]] == ["1.26", "1.51", "1.12"]
    rows = lap_table_rows(with_bound)
    assert rows[1]["time_ratio"] == pytest.approx(12.05 / 8.0)
    # a bound per lap is not the scalar the column divides by
    assert "bound" not in lap_table(ds.assign(lap_time_bound=("lap", [8.0] * 3)))
