"""The study kinds beyond the paper (mismatch, friction_patch, envelope_grid, drivetrain,
speed_equation): every shipped spec validates, and each kind runs end to end on a tiny
version (stadium, 3 laps, 2 x 2) and writes its tables and figures."""

from pathlib import Path

import pytest

from jaxdrift.report import write_report
from jaxdrift.sweep.spec import load_spec, parse_spec
from jaxdrift.sweep.study import run_study

STUDIES = Path(__file__).resolve().parents[1] / "studies"
NEW = (
    "mismatch",
    "friction_patch",
    "envelope_grid",
    "drivetrain",
    "speed_equation",
    "tyre_model",
    "exact_physics",
    "learner_gates",
)


@pytest.mark.parametrize("name", NEW)
def test_shipped_spec_validates(name):
    spec = load_spec(STUDIES / f"{name}.toml")
    assert spec.kind == name and spec.n_instances >= 8


def _run(tmp_path, kind, sweep, **extra):
    data = {"name": kind, "kind": kind, "track": "stadium", "laps": 3, "scheduler": "serial",
            "chunk_size": 4, "output": str(tmp_path / kind), "sweep": sweep}  # fmt: skip
    data.update(extra)
    spec = parse_spec(data, base_dir=tmp_path)
    ds = run_study(spec, log=lambda *_: None)
    paths = write_report(spec, ds)
    return spec, ds, {p.name for p in paths}


def test_mismatch_tiny(tmp_path):
    _, ds, files = _run(tmp_path, "mismatch", {"plant.mu": [0.6, 0.8], "model.mu": [0.6, 0.8]})
    assert {"mismatch_cells.md", "mismatch_cells.csv", "fig_mismatch.png"} <= files
    text = (tmp_path / "mismatch" / "mismatch_cells.md").read_text()
    assert "matched model" in text and text.count("\n| 0.") == 4  # one row per cell


@pytest.mark.slow  # 20-60 s; the grid report's code path runs in test_mismatch_tiny
def test_envelope_grid_tiny(tmp_path):
    _, _, files = _run(
        tmp_path,
        "envelope_grid",
        {"mu": [0.6], "controller.beta_max": [0.5, 0.66], "controller.r_max": [5.0, 6.0]},
        thresholds={"beta_th_deg": [6.0, 8.0], "rho_th": [0.6, 0.82]},
    )
    # one set per friction value, the detector maps of the default cell beside them
    assert {
        "envelope_cells_mu0p6.md",
        "fig_envelope_mu0p6.png",
        "fig_envelope_detector.png",
        "envelope_detector.md",
    } <= files


@pytest.mark.slow  # 20-60 s; the grid report's code path runs in test_mismatch_tiny
def test_drivetrain_tiny(tmp_path):
    _, ds, files = _run(tmp_path, "drivetrain", {"lambda_x": [0.0, 1.0], "mu": [0.6, 0.8]})
    assert {"drivetrain_cells.md", "fig_drivetrain.png"} <= files
    assert ds.lap_time.dims[:2] == ("lambda_x", "mu")
    # The same grid read as a factorial (a report key: no new simulation).
    spec = parse_spec(
        {
            "name": "g",
            "kind": "learner_gates",
            "track": "stadium",
            "laps": 3,
            "output": str(tmp_path / "gates"),
            "sweep": {"lambda_x": [0.0, 1.0], "mu": [0.6, 0.8]},
        },
        base_dir=tmp_path,
    )
    files = {p.name for p in write_report(spec, ds)}
    assert {"learner_gates_cells.md", "learner_gates_factors.csv", "fig_learner_gates.png"} <= files
    cells = (tmp_path / "gates" / "learner_gates_cells.csv").read_text().splitlines()
    assert len(cells) == 5  # a header and one row per cell
    factors = [
        r.split(",")
        for r in (tmp_path / "gates" / "learner_gates_factors.csv").read_text().splitlines()[1:]
    ]
    assert [(f[0], f[1]) for f in factors] == [
        ("lambda_x", "0"),
        ("lambda_x", "1"),
        ("mu", "0.6"),
        ("mu", "0.8"),
    ]
    # friction changes every lap time: the change column of its first level is positive
    mu_change = ds.lap_time.sel(mu=0.6) - ds.lap_time.sel(mu=0.8)
    assert float(factors[2][-1]) == pytest.approx(float(abs(mu_change).max()), rel=0.01)


@pytest.mark.slow  # 20-60 s; the grid report's code path runs in test_mismatch_tiny
def test_speed_equation_tiny(tmp_path):
    sweep = {"mu": [0.6, 0.8], "exact_kinematics": [False, True]}
    _, ds, files = _run(tmp_path, "speed_equation", sweep)
    assert {"speed_equation.md", "fig_speed_equation.png"} <= files
    paper, exact = (ds.sel(exact_kinematics=e, mu=0.6) for e in (False, True))
    # the follower laps differ too: the exact equation changes the plant itself
    assert float(paper.lap_time[0]) != float(exact.lap_time[0])
    assert "exact" in (tmp_path / "speed_equation" / "speed_equation.md").read_text()
    _exact_physics_report(tmp_path, ds)


def _exact_physics_report(tmp_path, ds):
    """The exact_physics report of the same grid (a report key: no new simulation), with
    hand-built optima stored beside it: paper ones that slide for 1 s, exact ones 0.2 s."""
    from test_optimum import lap

    from jaxdrift.storage.store import save_dataset

    out = tmp_path / "speed_equation"
    spec = parse_spec(
        {
            "name": "ep",
            "kind": "exact_physics",
            "track": "stadium",
            "laps": 3,
            "output": str(out),
            "sweep": {"mu": [0.6, 0.8], "exact_kinematics": [False, True]},
        },
        base_dir=tmp_path,
    )
    for mu in (0.6, 0.8):
        for exact, slide in ((0, 1.0), (1, 0.2)):
            save_dataset(
                lap(slide, mu=mu, exact=exact), out / "bounds" / f"bound_mu{mu}_{exact}.nc"
            )
    files = {p.name for p in write_report(spec, ds)}
    assert {
        "exact_physics_optimum.md",
        "exact_physics_runs.md",
        "fig_optimum_mu0p6.png",
        "fig_optimum_mu0p8.png",
        "fig_exact_physics_runs.png",
        "fig_exact_steering.png",
    } <= files
    rows = [
        r
        for r in (out / "exact_physics_optimum.md").read_text().splitlines()
        if r.startswith("| paper") or r.startswith("| exact")
    ]
    assert len(rows) == 4
    assert all(" | yes | " in r for r in rows if r.startswith("| paper"))
    assert all(" | no | " in r for r in rows if r.startswith("| exact"))
    assert (out / "exact_physics_runs.md").read_text().count("\n| 25 | ") == 4  # default N
    with pytest.raises(ValueError, match="exact_physics: sweep exact_kinematics"):
        write_report(spec, ds.isel(exact_kinematics=0, drop=True))


@pytest.mark.slow  # 20-60 s; the grid report's code path runs in test_mismatch_tiny
def test_tyre_model_tiny(tmp_path):
    # A magic-formula world under a Fiala model, at two fall-offs: the fall-off changes
    # the magic-formula world only; the Fiala-Fiala cells are one row of the table.
    sweep = {"plant.tire": ["fiala", "magic_formula"], "model.tire": ["fiala"],
             "mf_sliding": [1.0, 0.75], "kinematics": ["paper"], "mu": [0.6]}  # fmt: skip
    _, ds, files = _run(tmp_path, "tyre_model", sweep)
    assert {"tyre_model.md", "fig_tyre_model.png", "fig_tyre_curves.png"} <= files
    fiala = ds.sel({"plant.tire": "fiala"}).lap_time.squeeze()
    assert fiala.sizes["mf_sliding"] == 2
    assert float(fiala.isel(mf_sliding=0)[2]) == float(fiala.isel(mf_sliding=1)[2])
    mf = ds.sel({"plant.tire": "magic_formula"}).lap_time.squeeze()
    assert float(mf.isel(mf_sliding=0)[2]) != float(mf.isel(mf_sliding=1)[2])
    assert float(mf.isel(mf_sliding=0)[2]) != float(fiala.isel(mf_sliding=0)[2])
    rows = [
        r
        for r in (tmp_path / "tyre_model" / "tyre_model.md").read_text().splitlines()
        if r.startswith("| fiala") or r.startswith("| MF")
    ]
    assert len(rows) == 3 and sum(" | no | " in r for r in rows) == 2
    # The same grid as a plain sweep: word-valued axes (tyre laws, speed equations) are
    # columns of words in its summary (a float() of them used to end the report).
    spec = parse_spec(
        {
            "name": "s",
            "kind": "sweep",
            "track": "stadium",
            "laps": 3,
            "output": str(tmp_path / "as_sweep"),
            "sweep": sweep,
        },
        base_dir=tmp_path,
    )
    write_report(spec, ds)
    summary = (tmp_path / "as_sweep" / "sweep_summary_mf_sliding1.md").read_text()
    assert "| magic_formula |" in summary


def test_friction_patch_tiny(tmp_path):
    (tmp_path / "patch.toml").write_text(
        'name = "stadium_patch"\nbase = "stadium"\n[[friction]]\ns_start = 5.0\n'
        "s_end = 9.0\nmu = 0.4\n"
    )
    _, ds, files = _run(
        tmp_path,
        "friction_patch",
        {"track": ["patch.toml"], "model_friction": ["scalar", "map"]},
        vehicle={"mu": 0.8},
    )
    assert {"friction_patch.md", "fig_friction_patch.png"} <= files
    on = ds.isel(track=0).sel(model_friction="scalar")
    mu = on.mu_road.values[on.valid.values]
    assert set(mu.tolist()) == {0.4, 0.8}  # the patch is felt, the rest is the base
    scalar, mapped = (ds.isel(track=0).sel(model_friction=m) for m in ("scalar", "map"))
    assert float(scalar.lap_time[2]) != float(mapped.lap_time[2])  # knowing the map matters
    assert "stadium_patch" in (tmp_path / "friction_patch" / "friction_patch.md").read_text()
