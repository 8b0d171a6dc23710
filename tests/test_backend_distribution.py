"""The backend comparison's test (studies/backend_distribution.py) on hand-made cells: the
Fisher test and interval overlap per cell, lap times compared replicate by replicate only
where both backends decided every replicate alike, the verdict, and the figure."""

from types import SimpleNamespace

import numpy as np
import pytest


@pytest.fixture(scope="module")
def bd():
    from stand_in import study_script

    return study_script("backend_distribution")


def cell(y, times, first=None):
    y = np.asarray(y, float)
    first = np.where(y > 0, 12, 0) if first is None else np.asarray(first)
    return dict(
        k=int(np.nansum(y)),
        n=int(np.isfinite(y).sum()),
        y=y,
        first=first,
        times=np.asarray(times, float),
        wall=None,
    )


def args(tmp_path, **kw):
    return SimpleNamespace(
        track="paper80", laps=3, size=1e-5, lap_tol=5e-3, out=str(tmp_path), **kw
    )


def test_fisher_p_is_one_for_equal_counts_and_small_for_opposite_ones(bd):
    assert bd.fisher_p(5, 16, 5, 16) == pytest.approx(1.0)
    assert bd.fisher_p(0, 16, 16, 16) < 1e-6
    assert 0.05 < bd.fisher_p(3, 16, 8, 16) < 0.2


def test_lap_times_are_paired_by_replicate_and_a_shorter_study_is_its_prefix(bd):
    a = cell([1, 1], [[10.0, 20.0], [10.0, np.nan]])
    b = cell([1, 1, 1], [[10.1, 20.0], [9.0, 30.0], [1.0, 1.0]])
    rel = bd.paired_rel(a, b)
    assert rel.shape == (2, 2)
    np.testing.assert_allclose(rel[0], [0.1 / 10.1, 0.0])
    assert rel[1, 0] == pytest.approx(1.0 / 9.0) and np.isnan(rel[1, 1])


def test_a_cell_is_decided_only_when_every_answered_replicate_agrees(bd):
    assert bd.decided(cell([0, 0, np.nan], [[1.0]] * 3))
    assert bd.decided(cell([1, 1], [[1.0]] * 2))
    assert not bd.decided(cell([1, 0], [[1.0]] * 2))
    assert not bd.decided(cell([np.nan], [[1.0]]))


def test_the_verdict_needs_every_cell_to_pass_both_tests(bd, tmp_path, capsys):
    t = np.full((16, 3), 30.0)
    daqp = {0.78: cell([1] * 16, t), 0.8: cell([1] * 5 + [0] * 11, t), 0.83: cell([0] * 16, t)}
    close = {0.78: cell([1] * 16, t * (1 + 1e-3)), 0.8: cell([1] * 7 + [0] * 9, t),
             0.83: cell([0] * 16, t)}  # fmt: skip
    assert bd.report(args(tmp_path), {"daqp": daqp, "structured_jit": close})
    out = capsys.readouterr().out
    assert "the distributions agree" in out and "- (edge)" in out
    # lap times 1e-2 apart where every replicate drifts: the lap-time test fails
    far = {**close, 0.78: cell([1] * 16, t * (1 + 1e-2))}
    assert not bd.report(args(tmp_path), {"daqp": daqp, "structured_jit": far})
    # an edge cell whose probability differs beyond chance: the Fisher test fails
    shifted = {**close, 0.8: cell([1] * 15 + [0], t)}
    assert not bd.report(args(tmp_path), {"daqp": daqp, "structured_jit": shifted})
    assert "they DIFFER" in capsys.readouterr().out


def test_the_figure_is_written(bd, tmp_path):
    t = np.full((4, 3), 30.0)
    data = {"daqp": {0.78: cell([1] * 4, t), 0.8: cell([1, 0, 0, 0], t)},
            "clarabel": {0.78: cell([1] * 4, t * (1 + 1e-4))}}  # fmt: skip
    bd.figure(args(tmp_path), data, tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 10_000


def test_a_shift_no_cell_shows_alone_fails_the_test_over_all_cells(bd, tmp_path, capsys):
    t = np.full((16, 3), 30.0)
    # the same moderate shift at four edge cells: Fisher p > 0.05 at each, not over all
    daqp = {m: cell([1] * 3 + [0] * 13, t) for m in (0.8, 0.805, 0.81, 0.815)}
    other = {m: cell([1] * 8 + [0] * 8, t) for m in (0.8, 0.805, 0.81, 0.815)}
    assert all(bd.fisher_p(3, 16, 8, 16) > 0.05 for _ in daqp)
    assert not bd.report(args(tmp_path), {"daqp": daqp, "structured_jit": other})
    out = capsys.readouterr().out
    assert "over 4 cells: permutation p = 0.00" in out and "they DIFFER" in out


def test_cells_run_friction_by_friction_each_backend_in_turn(bd, tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(bd, "run_cell", lambda a, b, mu, k: ran.append((mu, b)) or 1.0)
    monkeypatch.setattr(bd, "load", lambda a, b: {})
    argv = ["--backends", "daqp,structured_jit", "--mu", "0.805,0.78", "--out", str(tmp_path)]
    assert bd.main(argv) == 1  # nothing stored to report
    assert ran == [
        (0.805, "daqp"),
        (0.805, "structured_jit"),
        (0.78, "daqp"),
        (0.78, "structured_jit"),
    ]
    with pytest.raises(SystemExit):
        bd.main(["--backends", "osqp", "--out", str(tmp_path)])


@pytest.mark.slow
def test_two_backends_on_a_tiny_stored_study(bd, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--backends", "daqp,structured_jit", "--track", "stadium", "--laps", "3",
            "--replicates", "2", "--mu", "0.6", "--out", str(out),
            "--figure", str(tmp_path / "f.png")]  # fmt: skip
    assert bd.main(argv) == 0
    text = capsys.readouterr().out
    assert "| structured_jit | 0.6 | 2 |" in text and "permutation p" in text
    for b in ("daqp", "structured_jit"):
        assert (out / b / "mu_0.6000" / "results.nc").is_file()
    d = bd.load(SimpleNamespace(out=str(out)), "daqp")
    assert d[0.6]["n"] == 2 and d[0.6]["times"].shape == (2, 3)
    assert (tmp_path / "f.png").stat().st_size > 10_000
