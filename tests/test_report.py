"""Study reports from hand-built study Datasets (no controller runs).

Each synthetic run is a ``run_to_dataset``-shaped Dataset whose laps drive the centreline
of ``paper80``; drift is planted as runs of samples inside the drift set, so every table
number follows from the construction.
"""

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from jaxdrift import report  # noqa: E402
from jaxdrift.analysis.relabel import relabel  # noqa: E402
from jaxdrift.analysis.study_view import StudyView  # noqa: E402
from jaxdrift.sim.detector import DetectorParams, detect_laps, first_drift_lap  # noqa: E402
from jaxdrift.storage import store  # noqa: E402
from jaxdrift.sweep.run import by_swept_dims  # noqa: E402
from jaxdrift.sweep.spec import load_spec, parse_spec  # noqa: E402
from jaxdrift.track import paper80  # noqa: E402

DT = 0.05
N_LAPS = 6
STUDIES = Path(__file__).resolve().parents[1] / "studies"
TRACK = paper80()


@pytest.fixture
def full_figures():
    """Request it to write figures as PNG and PDF (other tests write low-resolution PNG only)."""


@pytest.fixture(autouse=True)
def _quick_figures(monkeypatch, request):
    # Figures are still drawn in full; only the output is cheapened to keep tests quick.
    save = store.save_figure
    formats = ("png", "pdf") if "full_figures" in request.fixturenames else ("png",)
    monkeypatch.setattr(
        store, "save_figure", lambda fig, stem: save(fig, stem, formats=formats, dpi=40)
    )


def make_run(
    drift=None,
    rejected=(),
    T=60,
    lap_time0=40.0,
    rho_peak=0.6,
    beta_peak_deg=6.0,
    v_peak=2.5,
    offset=0.0,
):
    """One run of N_LAPS laps, ``T - lap`` valid samples per lap (so laps differ in length).

    ``drift`` maps lap number -> length (samples) of a drift-set run planted at sample 10
    (|beta| 0.3 rad, |r| 0.9 rad/s, rho_r 0.9); other samples sit below every threshold
    except a ``beta_peak_deg`` / ``rho_peak`` single-sample peak at sample 30.
    """
    drift = drift or {}
    laps = np.arange(1, N_LAPS + 1)
    n_steps = T - laps
    K = T
    L = float(TRACK.length)
    shape = (N_LAPS, K)
    valid = np.arange(K)[None, :] < n_steps[:, None]
    s = np.where(valid, np.linspace(0.0, L * 0.999, K)[None, :] * (K / n_steps[:, None]), np.nan)
    s = np.where(valid, np.minimum(s, L * 0.999), np.nan)
    e_y = np.where(valid, offset * np.sin(np.nan_to_num(s) / 3.0), np.nan)
    cx, cy = (np.asarray(a) for a in TRACK.centerline(jnp.asarray(np.nan_to_num(s))))
    nrm = np.asarray(TRACK.normal(jnp.asarray(np.nan_to_num(s))))
    X = np.where(valid, cx + e_y * nrm[..., 0], np.nan)
    Y = np.where(valid, cy + e_y * nrm[..., 1], np.nan)
    beta = np.full(shape, 0.01)
    r = np.full(shape, 0.1)
    rho = np.full(shape, 0.3)
    v = np.full(shape, 2.0)
    beta[:, 30] = math.radians(beta_peak_deg)
    rho[:, 30] = rho_peak
    v[:, 30] = v_peak
    for lap, n in drift.items():
        sl = (lap - 1, slice(10, 10 + n))
        beta[sl], r[sl], rho[sl] = 0.3, 0.9, 0.9
    for a in (beta, r, rho, v):
        a[~valid] = np.nan
    accepted = np.array([lap not in rejected for lap in laps])
    lap_time = lap_time0 - laps.astype(float)
    eta = np.where(laps >= 3, np.minimum((laps - 3) * 0.2, 1.0), np.nan)
    beta_deg = np.degrees(np.abs(beta))
    dims, lp = ("lap", "step"), ("lap",)
    ds = xr.Dataset(
        {
            "X": (dims, X),
            "Y": (dims, Y),
            "s": (dims, s),
            "e_y": (dims, e_y),
            "v": (dims, v),
            "beta": (dims, beta),
            "r": (dims, r),
            "rho_r": (dims, rho),
            "valid": (dims, valid),
            "accepted": (lp, accepted),
            "lap_time": (lp, lap_time),
            "eta": (lp, eta),
            "event": (lp, np.where(accepted, "G", "X")),
            "max_abs_beta_deg": (lp, np.nanmax(beta_deg, axis=1)),
            "max_rho_r": (lp, np.nanmax(rho, axis=1)),
            "v_max": (lp, np.nanmax(v, axis=1)),
            "first_drift_lap": ((), np.int64(-1)),
        },
        coords={"lap": laps, "step": np.arange(K)},
        attrs={
            "track": "paper80",
            "Ts": DT,
            "beta_th_rad": math.radians(8.0),
            "r_th": 0.45,
            "rho_th": 0.82,
            "t_d": 0.3,
        },
    )
    return ds


def stack(runs, dim, values):
    """Concatenate runs of different lengths the way ``run_study`` does (outer join, so
    bool variables come back padded as float/object)."""
    parts = [r.isel(step=slice(0, r.sizes["step"] - 3 * i)) for i, r in enumerate(runs)]
    out = xr.concat(parts, dim=dim, join="outer", combine_attrs="override")
    return out.assign_coords({dim: values})


def spec_for(kind, tmp_path, sweep, **extra):
    data = {"name": kind, "kind": kind, "laps": N_LAPS, "output": str(tmp_path / kind),
            "sweep": sweep, **extra}  # fmt: skip
    return parse_spec(data)


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def friction_ds():
    runs = [make_run(drift={4: 6, 5: 8, 6: 8}, rho_peak=0.7, beta_peak_deg=12.0, lap_time0=30.0,
                     v_peak=2.9),
            make_run(drift={5: 3}, rho_peak=0.6, beta_peak_deg=10.0, lap_time0=31.0, v_peak=2.8),
            make_run(rejected=(6,), rho_peak=0.5, beta_peak_deg=9.0, lap_time0=32.0, v_peak=2.7),
            make_run(rho_peak=0.4, beta_peak_deg=5.0, lap_time0=33.0, v_peak=2.6)]  # fmt: skip
    return stack(runs, "mu", [0.6, 0.8, 1.0, 1.2])


def test_padding_makes_bools_non_bool(friction_ds):
    # The fixture must exercise the robustness path: padded bool vars are no longer bool.
    assert friction_ds["valid"].dtype != bool


def test_study_view_numbers(friction_ds, tmp_path):
    spec = spec_for("friction_sweep", tmp_path, {"mu": [0.6, 0.8, 1.0, 1.2]})
    view = StudyView(friction_ds, spec)
    np.testing.assert_array_equal(view.first, [4, -1, -1, -1])  # 3-sample run: no drift
    np.testing.assert_array_equal(view.final_lap, [6, 6, 5, 6])
    assert view.events[0].tolist() == ["G", "G", "G", "D", "D", "D"]
    assert view.events[2, -1] == "X"
    np.testing.assert_allclose(view.final_time, [24.0, 25.0, 27.0, 27.0])
    assert view.final_state.tolist() == ["Drift", "Limit grip", "Rejected", "Grip"]
    np.testing.assert_allclose(view.drift_duration[0, 3:], [0.3, 0.4, 0.4])


def test_friction_report_tables(friction_ds, tmp_path, full_figures):
    spec = spec_for("friction_sweep", tmp_path, {"mu": [0.6, 0.8, 1.0, 1.2]})
    paths = report.write_report(spec, friction_ds)
    out = Path(spec.output)
    names = {p.name for p in paths}
    assert {
        "table4_friction.md",
        "table4_friction.csv",
        "fig7_friction.png",
        "fig7_friction.pdf",
        "table4_paper_vs_jaxdrift.md",
    } <= names
    rows = read_csv(out / "table4_friction.csv")
    assert [r["first drift lap"] for r in rows] == ["4", "", "", ""]
    assert [r["final recoverable lap"] for r in rows] == ["6", "6", "5", "6"]
    assert [r["final state"] for r in rows] == ["Drift", "Limit grip", "Rejected", "Grip"]
    assert float(rows[0]["max rho_r"]) == pytest.approx(0.9)
    md = (out / "table4_friction.md").read_text()
    assert "paper80" in md and "be_lmpc" in md and "beta_th = 8 deg" in md
    assert "| 0.80 | - | 6 |" in md
    paper = read_csv(out / "table4_paper_vs_jaxdrift.csv")
    assert paper[0]["lap time (s), paper"] == "25.5"
    assert paper[0]["max rho_r, paper"] == "0.894"
    assert paper[1]["final state, paper"] == "Limit grip"
    assert paper[0]["first drift lap, jaxdrift"] == "4"


def test_friction_report_from_study_layout(tmp_path):
    # The layout run_study produces: instances concatenated, then unstacked into mu x method;
    # one run stopped after 4 laps (fewer laps, so lap-wise padding too).
    runs = [make_run(drift={5: 8}), make_run().isel(lap=slice(0, 4))]
    parts = [r.expand_dims(instance=[i]) for i, r in enumerate(runs)]
    ds = xr.concat(parts, dim="instance", join="outer", combine_attrs="override")
    ds = ds.assign_coords(mu=("instance", [0.6, 0.8]), method=("instance", ["be_lmpc"] * 2))
    ds = by_swept_dims(ds, ["mu", "method"])
    spec = spec_for("friction_sweep", tmp_path, {"mu": [0.6, 0.8], "method": ["be_lmpc"]})
    report.write_report(spec, ds)
    rows = read_csv(Path(spec.output) / "table4_friction.csv")
    assert [r["first drift lap"] for r in rows] == ["5", ""]
    assert [r["final recoverable lap"] for r in rows] == ["6", "4"]
    assert rows[1]["final state"] == "Grip (stopped)"
    assert "method = " not in (Path(spec.output) / "table4_friction.md").read_text()


def test_paper_table_only_for_paper_mu(tmp_path):
    ds = stack([make_run(), make_run()], "mu", [0.5, 0.7])
    spec = spec_for("friction_sweep", tmp_path, {"mu": [0.5, 0.7]})
    names = {p.name for p in report.write_report(spec, ds)}
    assert "table4_paper_vs_jaxdrift.md" not in names


def test_single_relabel_call_equals_loop(friction_ds, tmp_path):
    spec = spec_for("friction_sweep", tmp_path, {"mu": [0.6, 0.8, 1.0, 1.2]})
    view = StudyView(friction_ds, spec)
    b, r, rho, td = [6.0, 8.0, 20.0], [0.45, 1.0], [0.75, 0.85, 0.95], [0.1, 0.15, 0.3, 0.4]
    grid = view.relabel_grid(b, r, rho, td)
    full = relabel(*view.traj, view.accepted, view.laps, DT, b, r, rho, td, compact=False)
    for key in grid:
        np.testing.assert_array_equal(grid[key], full[key])  # compaction is exact
    beta, rr, rh, valid = (jnp.asarray(a) for a in view.traj)
    detect = jax.jit(detect_laps)
    for ib, ir, ih, it in [(0, 0, 0, 0), (1, 0, 1, 2), (2, 0, 0, 0), (1, 1, 1, 1), (0, 0, 2, 3)]:
        p = DetectorParams(beta_th_rad=math.radians(b[ib]), r_th=r[ir], rho_th=rho[ih], t_d=td[it])
        for m in range(4):
            d = detect(beta[m], rr[m], rh[m], valid[m], p, DT)
            first = first_drift_lap(
                d["is_drift_lap"], jnp.asarray(view.laps), jnp.asarray(view.accepted[m])
            )
            assert int(first) == grid["first_drift_lap"][ib, ir, ih, it, m]
            np.testing.assert_array_equal(
                d["is_drift_lap"], grid["is_drift_lap"][ib, ir, ih, it, m]
            )
            np.testing.assert_allclose(
                d["drift_duration_s"], grid["drift_duration_s"][ib, ir, ih, it, m]
            )


def test_method_ablation_report(tmp_path):
    runs = [make_run(drift={5: 7, 6: 9}, lap_time0=30.0, rho_peak=0.7, beta_peak_deg=15.0,
                     offset=0.2),
            make_run(lap_time0=31.0, beta_peak_deg=8.6, offset=-0.1),
            make_run(lap_time0=31.5, beta_peak_deg=9.1, offset=0.0)]  # fmt: skip
    ds = stack(runs, "method", ["be_lmpc", "grip", "fixed"]).expand_dims(mu=[0.6])
    spec = spec_for(
        "method_ablation", tmp_path, {"mu": [0.6], "method": ["be_lmpc", "grip", "fixed"]}
    )
    names = {p.name for p in report.write_report(spec, ds)}
    assert {"table5_methods.csv", "table5_paper_vs_jaxdrift.md", "fig8_methods.png"} <= names
    rows = read_csv(Path(spec.output) / "table5_methods.csv")
    assert [r["method"] for r in rows] == ["BE-LMPC", "Grip constraint", "Fixed envelope"]
    assert [r["drift"] for r in rows] == ["Yes", "No", "No"]
    assert [r["first drift lap"] for r in rows] == ["5", "", ""]
    assert rows[0]["sideslip bound"] == "up to 38 deg"
    assert rows[2]["envelope expansion"] == "None"
    assert float(rows[1]["BE-LMPC faster by (%)"]) == pytest.approx(100 * 1.0 / 25.0, abs=1e-4)
    paper = read_csv(Path(spec.output) / "table5_paper_vs_jaxdrift.csv")
    assert [p["lap time (s), paper"] for p in paper] == ["25.5", "26.7", "26.75"]
    assert float(paper[1]["BE-LMPC faster by (%), paper"]) == pytest.approx(4.494, abs=1e-3)


def test_detector_sensitivity_single_run(tmp_path, full_figures):
    # Lap 3: run of 4 samples (drift at T_d 0.2), lap 4: 6 (T_d 0.3), lap 5: 10 (T_d 0.5).
    ds = make_run(drift={3: 4, 4: 6, 5: 10})
    ds["rho_r"] = ds["rho_r"].where(~((ds.lap == 4) & (ds.step >= 10) & (ds.step < 16)), 0.86)
    spec = spec_for(
        "detector_sensitivity",
        tmp_path,
        {"mu": [0.6]},
        thresholds={
            "beta_th_deg": [6, 8, 10, 12],
            "rho_th": [0.75, 0.82, 0.9],
            "t_d": [0.2, 0.3, 0.5],
        },
    )
    names = {p.name for p in report.write_report(spec, ds)}
    assert {
        "table3_detector.md",
        "table3_detector.csv",
        "detector_maps.csv",
        "fig_detector_maps.png",
        "fig_detector_maps.pdf",
    } <= names
    rows = {r["varied parameter"]: r for r in read_csv(Path(spec.output) / "table3_detector.csv")}
    assert rows["beta_th (deg)"]["first drift lap"] == "4, 4, 4, 4"
    assert rows["rho_th"]["first drift lap"] == "4, 4, 5"  # lap 4's run peaks at 0.86
    assert rows["T_d (s)"]["first drift lap"] == "3, 4, 5"
    assert rows["T_d (s)"]["paper (mu = 0.6, BE-LMPC)"] == "10, 11, 12"


def test_detector_sensitivity_sweep_writes_fraction_map(friction_ds, tmp_path):
    spec = spec_for("detector_sensitivity", tmp_path, {"mu": [0.6, 0.8]})
    names = {p.name for p in report.write_report(spec, friction_ds.isel(mu=[0, 1]))}
    assert "fig_detector_fraction.png" in names and "fig_detector_maps_mu0p6.png" in names


def test_mu_grid_report(tmp_path):
    mus = np.linspace(0.4, 1.2, 5)
    runs = [make_run(drift={4: 8} if m < 0.7 else {}, rho_peak=0.9 - 0.3 * m) for m in mus]
    ds = stack(runs, "mu", mus)
    th = {"beta_th_deg": list(np.linspace(4, 16, 9)), "rho_th": list(np.linspace(0.7, 0.94, 9)),
          "t_d": [0.1, 0.2, 0.3, 0.4, 0.5]}  # fmt: skip
    spec = spec_for("mu_grid", tmp_path, {"mu": [float(m) for m in mus]}, thresholds=th)
    names = {p.name for p in report.write_report(spec, ds)}
    assert {
        "mu_grid_results.csv",
        "mu_grid_thresholds.csv",
        "fig_mu_grid.png",
        "fig_mu_grid_thresholds.png",
    } <= names
    rows = read_csv(Path(spec.output) / "mu_grid_results.csv")
    assert [r["first drift lap"] for r in rows] == ["4", "4", "", "", ""]
    grid = read_csv(Path(spec.output) / "mu_grid_thresholds.csv")
    assert len(grid) == 9 * 9 * 5
    nominal = [
        g for g in grid if g["beta_th_deg"] == "8.5" and g["rho_th"] == "0.82" and g["t_d"] == "0.3"
    ]
    assert nominal and float(nominal[0]["fraction_drifting"]) == pytest.approx(0.4)
    assert nominal[0]["largest_mu_drifting"] == "0.6"


def test_mu_grid_two_axes(tmp_path):
    runs = [make_run(drift={4: 8} if m < 0.7 else {}) for m in (0.5, 0.9)]
    a = stack(runs, "mu", [0.5, 0.9])
    ds = xr.concat([a, a], dim="lambda_x").assign_coords(lambda_x=[0.3, 0.5])
    spec = spec_for("mu_grid", tmp_path, {"mu": [0.5, 0.9], "lambda_x": [0.3, 0.5]})
    names = {p.name for p in report.write_report(spec, ds.transpose("mu", "lambda_x", ...))}
    assert "fig_mu_grid.png" in names


def test_reachability_report(friction_ds, tmp_path):
    spec = spec_for(
        "reachability",
        tmp_path,
        {"mu": [0.6, 0.8, 1.0, 1.2]},
        reachability={"v_att": 2.9, "mu": {"linspace": [0.4, 1.4, 11]}, "kappa_max": 1.0},
    )
    names = {p.name for p in report.write_report(spec, friction_ds)}
    assert {
        "table_reachability.md",
        "table_reachability.csv",
        "fig_reach_arc_lap.png",
        "fig_reach_mu_kappa.png",
        "fig_reach_mu_vatt.png",
    } <= names
    rows = read_csv(Path(spec.output) / "table_reachability.csv")
    g = 9.81
    for row, mu in zip(rows, [0.6, 0.8, 1.0, 1.2], strict=True):
        assert float(row["v_grip (m/s)"]) == pytest.approx(math.sqrt(mu * g * 1.5), abs=1e-3)
        v = float(row["v_att achieved, final lap (m/s)"])
        assert v == pytest.approx(2.0)  # speed peaks at sample 30 are outside the hairpin
        assert float(row["R achieved, final lap"]) == pytest.approx(
            v / math.sqrt(mu * g * 1.5), abs=1e-3
        )
        assert float(row["v_att bound, eqs. (5)-(6) (m/s)"]) > 0
    assert "propulsion/brake-limited" in (Path(spec.output) / "table_reachability.md").read_text()


def test_generic_sweep_report(friction_ds, tmp_path):
    spec = spec_for("sweep", tmp_path, {"mu": [0.6, 0.8, 1.0, 1.2]})
    names = {p.name for p in report.write_report(spec, friction_ds)}
    assert {"sweep_laps.csv", "sweep_summary.md", "fig_sweep_laps.png"} <= names
    assert len(read_csv(Path(spec.output) / "sweep_laps.csv")) == 4 * N_LAPS


TUTORIAL_SPECS = {"first_boundary"}  # docs/tutorials/boundary-study.md


@pytest.mark.parametrize("path", sorted(STUDIES.glob("*.toml")), ids=lambda p: p.name)
def test_study_specs_load(path, tmp_path):
    """The recorded studies run on paper80; a tutorial's own spec may take a small track."""
    from stand_in import load_shipped_spec

    spec = load_shipped_spec(path, tmp_path)
    assert spec.backend == "daqp"
    assert spec.track == "paper80" or path.stem in TUTORIAL_SPECS, spec.track


def test_expected_study_specs_exist():
    names = {p.stem for p in STUDIES.glob("*.toml")}
    assert {
        "friction_sweep",
        "method_ablation",
        "detector_sensitivity",
        "mu_grid",
        "reachability",
    } <= names
    mu_grid = load_spec(STUDIES / "mu_grid.toml")
    assert len(mu_grid.sweep["mu"]) >= 33
    th = mu_grid.thresholds
    assert len(th["beta_th_deg"]) >= 9 and len(th["rho_th"]) >= 9 and len(th["t_d"]) >= 5
