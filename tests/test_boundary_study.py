"""kind = "boundary" end to end: a tiny study (stadium, 3 laps) on worker processes, its
answer, determinism over worker counts, resume, instance-grained resume of a continuously
batched chunk, and specs refused before any work."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from jaxdrift.storage.store import load_dataset
from jaxdrift.sweep.spec import SpecError, parse_spec

# Thresholds low enough that the first learning lap (lap 3) drifts on low friction only.
TINY = {
    "name": "tiny_boundary", "kind": "boundary", "track": "stadium", "laps": 3,
    "backend": "daqp", "bound": False, "chunk_size": 4, "slots": 2,
    "detector": {"beta_th_deg": 1.5, "r_th": 0.3, "rho_th": 0.28},
    "sweep": {"mu": {"range": [0.3, 1.2]}},
    "boundary": {"target": "drift_within", "budget": 8, "batch": 4, "resolution": {"mu": 0.05}},
}  # fmt: skip


def _spec(out, **over):
    return parse_spec({**TINY, "output": str(out), **over})


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from jaxdrift.sweep.study import run_study

    out = tmp_path_factory.mktemp("boundary") / "out"
    logs = []
    spec = _spec(out, workers=2)
    ds = run_study(spec, log=logs.append)
    return spec, ds, out, logs


def test_the_bracket_holds_the_crossing(study):
    spec, ds, out, logs = study
    mu, target = ds["mu"].values, ds["target"].values
    assert ds.sizes["point"] == 8 and sorted(set(ds["round"].values)) == [1, 2]
    # round 1 spans the range with its ends; round 2 lies inside the bracket it found
    np.testing.assert_allclose(mu[:4], np.linspace(0.3, 1.2, 4))
    drift, grip = mu[target == 1], mu[target == 0]
    assert drift.size and grip.size and drift.max() < grip.min()  # one monotone step
    r1 = ds["round"].values == 1
    lo, hi = mu[r1][target[r1] == 1].max(), mu[r1][target[r1] == 0].min()
    assert np.all((mu[~r1] > lo) & (mu[~r1] < hi))
    # the target is the detector's answer; a drifted run stopped on its first drift lap
    first = ds["first_drift_lap"].values
    np.testing.assert_array_equal(target, (first > 0).astype(float))
    stopped = ds["stop_reason"].values == "first_drift"
    np.testing.assert_array_equal(stopped, first > 0)
    np.testing.assert_array_equal(ds["laps_done"].values[stopped], first[stopped])
    assert (ds["laps_done"].values[~stopped] == 3).all()
    assert 0.5 < ds.attrs["slot_occupancy"] <= 1.0
    for name in ("boundary.nc", "boundary.csv", "results.nc"):
        assert (out / name).is_file() or name != "results.nc"
    assert any("slot occupancy" in line for line in logs)


def test_report_draws_and_stores_the_boundary(study):
    from jaxdrift.report import write_report

    spec, ds, out, _ = study
    paths = write_report(spec, ds)
    names = {p.name for p in paths}
    assert {"boundary.png", "boundary.nc", "boundary.csv", "boundary_summary.md"} <= names
    lines = load_dataset(out / "boundary.nc")
    crossing = float(lines["mu"].values[0])
    mu, target = ds["mu"].values, ds["target"].values
    assert mu[target == 1].max() < crossing < mu[target == 0].min()
    assert "crossing" in (out / "boundary_summary.md").read_text()
    csv = (out / "boundary.csv").read_text().splitlines()  # the lines, not the summary
    assert csv[0] == "learner,line,mu" and float(csv[1].split(",")[2]) == crossing


def test_resume_on_one_worker_gives_the_same_study(study, tmp_path):
    """The last round's chunk and the export are lost; one worker finishes the study: the
    same points in the same order and the same bits as two workers from the start."""
    from jaxdrift.sweep.study import run_study

    spec, ds, out, _ = study
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    chunks = sorted((copy / "chunks").glob("chunk_*.nc"))
    assert len(chunks) == 2  # one chunk per round of 4 (chunk_size = 4)
    chunks[-1].unlink()
    (copy / "results.nc").unlink()
    logs = []
    again = run_study(_spec(copy, workers=1), log=logs.append)
    assert any("resumed: 1 of 2 chunks" in line for line in logs)
    np.testing.assert_array_equal(again["mu"].values, ds["mu"].values)
    for name in ("target", "lap_time", "first_drift_lap", "laps_done"):
        np.testing.assert_array_equal(again[name].values, ds[name].values)
    np.testing.assert_array_equal(again["v"].values, ds["v"].values)


def test_a_continuously_batched_chunk_resumes_per_instance(tmp_path):
    """A chunk stores each instance as it finishes; after an interruption the rerun reuses
    the stored instance (same bits) and runs only the others."""
    from jaxdrift.storage.identity import study_identity
    from jaxdrift.sweep import chunk as chunk_module
    from jaxdrift.sweep.study_parts import make_tasks
    from jaxdrift.sweep.worker import parts_folder, run_chunk
    from jaxdrift.track import stadium

    spec = _spec(tmp_path / "out", stop=["first_drift"])
    rows = [("be_lmpc", 0.3), ("be_lmpc", 1.2), ("be_lmpc", 0.6)]
    (tmp_path / "out" / "chunks").mkdir(parents=True)
    ident = study_identity(spec, stadium())
    path = tmp_path / "out" / "chunks" / "chunk_00000.nc"
    task = make_tasks(spec, ["method", "mu"], rows, [[0, 1, 2]], [path], identity=ident)[0]

    class Interrupted(Exception):
        pass

    real = chunk_module.simulate_chunk

    def stop_after_first(*args, on_instance=None, **kw):
        def keep(part):
            on_instance(part)
            raise Interrupted

        return real(*args, on_instance=keep, **kw)

    chunk_module.simulate_chunk = stop_after_first
    try:
        with pytest.raises(Interrupted):
            run_chunk(task)
    finally:
        chunk_module.simulate_chunk = real
    stored = sorted(parts_folder(task.path).glob("instance_*.nc"))
    assert [p.name for p in stored] == ["instance_000000.nc"]  # mu = 0.3 drifts on lap 1
    part = load_dataset(stored[0])
    summary = run_chunk(task)
    assert summary["resumed_instances"] == 1 and not parts_folder(task.path).exists()
    ds = load_dataset(task.path)
    assert ds["instance"].values.tolist() == [0, 1, 2]
    at = {"instance": [0], "lap": slice(0, part.sizes["lap"]), "step": slice(0, part.sizes["step"])}
    np.testing.assert_array_equal(ds["v"].isel(at).values, part["v"].values)
    assert int(ds["laps_done"].values[0]) == 1 and (ds["laps_done"].values[1:] == 3).all()


@pytest.mark.parametrize(
    "over,match",
    [
        ({"sweep": {"mu": {"range": [1.2, 0.4]}}}, r"sweep.mu.range = \[1.2, 0.4\]: needs a < b"),
        ({"boundary": {**TINY["boundary"], "target": "speed"}}, "boundary.target = 'speed'"),
        ({"boundary": {**TINY["boundary"], "budget": 3}}, "boundary.budget = 3 is below one batch"),
        ({"boundary": {**TINY["boundary"], "resolution": {}}}, "boundary.resolution.mu: missing"),
        ({"sweep": {"mu": [0.6, 0.8]}}, r"at least one \[sweep\] axis as \{range"),
        ({"stop": "early"}, "stop = 'early'"),
        ({"settle_tol": 2.0}, "settle_tol"),
        ({"slots": 0}, "slots"),
    ],
)
def test_bad_boundary_specs_are_refused_naming_the_key(tmp_path, over, match):
    with pytest.raises(SpecError, match=match):
        _spec(tmp_path, **over)


def test_the_command_refuses_a_bad_range_in_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "b"\nkind = "boundary"\n[sweep]\nmu = {range = [0.8, 0.8]}\n'
        '[boundary]\ntarget = "drift_within"\nbudget = 16\n'
        "resolution = {mu = 0.01}\n"
    )
    cmd = [sys.executable, "-m", "jaxdrift.cli", "study", str(bad)]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "needs a < b" in done.stderr
    assert not (tmp_path / "results").exists()  # refused before any work


def test_a_resolved_boundary_spec_reads_back_as_itself(tmp_path):
    """spec.json (what make_figures and a report redraw read) holds the ranges in
    [boundary]; it must parse to the same study, with the same identity."""
    import json

    spec = _spec(tmp_path, sweep={"mu": {"range": [0.3, 1.2]}, "method": ["be_lmpc", "grip"]})
    again = parse_spec(json.loads(json.dumps(spec.to_dict())))
    assert again.to_dict() == spec.to_dict() and again.simulation_dict() == spec.simulation_dict()
    assert spec.n_instances == 2 * 8  # a learner per method, each at most its budget


def test_a_bound_ratio_target_reads_the_bound_of_each_instance(study, monkeypatch):
    """The bound is attached to each round's chunk before its targets are read (a chunk file
    holds none); the target is the lap time at ``lap`` over it."""
    import jaxdrift.sweep.study_parts as parts_module
    from jaxdrift.sweep.boundary_study import _with_bounds, targets

    spec, _, out, _ = study
    part = load_dataset(out / "chunks" / "chunk_00000.nc")
    n = part.sizes["instance"]
    from jaxdrift.bound import gap

    monkeypatch.setattr(parts_module, "solve_bounds", lambda *a: (np.full(n, 2.0), [""] * n))
    ratio = _spec(
        out, boundary={**TINY["boundary"], "target": "bound_ratio", "level": 2.5, "lap": 2}
    )
    rows = [("be_lmpc", float(m)) for m in part["mu"].values]
    got = targets(ratio, _with_bounds(ratio, ["method", "mu"], rows, part, print, gap))
    want = part["lap_time"].sel(lap=2).values / 2.0
    assert np.isfinite(want).sum() >= 2  # (mu = 0.3 stopped on lap 1: NaN, not a ratio)
    np.testing.assert_allclose(got, want, equal_nan=True)


def test_overview_of_a_boundary_result_names_its_points_and_draws_the_boundary(study):
    """overview() said "2 instances" for 8 points (the chunk dim), labelled rows point=0..7
    and drew no boundary."""
    import matplotlib.pyplot as plt

    from jaxdrift.report.overview import overview

    spec, ds, _, _ = study
    fig = overview(ds)["study_overview"]
    assert "8 points in 2 rounds, 1 learner" in fig._suptitle.get_text()
    rows = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert "mu = 0.3, round 1" in rows and not any("point=" in r for r in rows)
    legends = [t.get_text() for a in fig.axes if a.get_legend() for t in a.get_legend().texts]
    assert any(t.startswith("drift boundary (p = 0.5): mu = ") for t in legends), legends
    plt.close(fig)


def test_the_terminal_shows_the_crossing_and_the_last_lap_warning(study, monkeypatch, capsys):
    """What `jaxdrift study` prints after a boundary study (the run itself replaced by the
    stored result): each learner's crossing to its bracket's digits, then the warning for the
    points that first drifted on the budget's last lap (here lap 3 of 3)."""
    import argparse
    import types

    from jaxdrift import cli

    spec, ds, _, _ = study
    monkeypatch.setattr("jaxdrift.jobs.run_study", lambda *a, **k: ds)
    args = argparse.Namespace(recompute=False)
    assert cli.study.run_spec(spec, args, "study", types.SimpleNamespace(name="processes")) == 0
    out = capsys.readouterr().out
    assert "method = be_lmpc: 8 points in 2 rounds; drift boundary (p = 0.5) at mu = " in out
    assert "(bracket [" in out
    assert "decided on the budget's last lap (first drift on lap 3 of 3)" in out
