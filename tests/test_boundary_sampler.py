"""The boundary sampler (jaxdrift.sweep.boundary) and its post-processing, on synthetic targets
with known boundaries: k-section in 1-D, adaptive.Learner2D / LearnerND beyond; determinism
and replay (also in a fresh process), failed (NaN) evaluations, validation, exports, figure.
No engine runs."""

import json
import os
import subprocess
import sys

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest

from jaxdrift.plotting.boundary import plot_boundary, plot_boundary_1d
from jaxdrift.sweep.boundary import Axis, BoundarySampler
from jaxdrift.sweep.boundary_lines import (
    boundary_csv,
    boundary_dataset,
    boundary_lines,
    grid_map,
    lines_distance,
)

matplotlib.use("Agg")

THRESHOLD = 0.8371
MU = Axis("mu", 0.4, 1.2, 0.005)
AXES_2D = [Axis("mu", 0.4, 1.2, 0.025), Axis("lambda_x", 0.0, 1.0, 0.1)]
SPACING = (0.025, 0.1)  # the dense 33 x 11 grid's spacing = the resolution
LAM = np.linspace(0.0, 1.0, 2001)
BOUNDARIES = {"line": lambda lam: 0.75 + 0.2 * lam, "parabola": lambda lam: 0.6 + 0.3 * lam**2}


def run(sampler, f):
    """Drive a sampler to the end; returns the rounds as lists of points."""
    rounds = []
    while pts := sampler.ask():
        sampler.tell(pts, [f(*p) for p in pts])
        rounds.append(pts)
    assert sampler.done
    return rounds


def label(g):
    """1 (drifts) where mu < g(lambda), else 0."""
    return lambda mu, lam: float(mu < g(lam))


def dense_grid():
    M, L = np.meshgrid(np.linspace(0.4, 1.2, 33), np.linspace(0.0, 1.0, 11), indexing="ij")
    return np.stack([M.ravel(), L.ravel()], axis=1)


# -- 1-D: batched k-section --------------------------------------------------------------------
@pytest.mark.parametrize("rising", [True, False], ids=["rising", "falling"])
def test_ksection_finds_step_to_resolution_within_budget(rising):
    """The user's case: +-0.005 over [0.4, 1.2], at most 48 instances, batch 16."""
    s = BoundarySampler([MU], level=0.5, budget=48, batch=16)
    assert s.method == "ksection"
    f = (lambda m: float(m >= THRESHOLD)) if rising else (lambda m: float(m < THRESHOLD))
    rounds = run(s, f)
    assert len(s.points) <= 48 and [len(r) for r in rounds] == [16, 16]
    assert np.array_equal(np.ravel(rounds[0]), np.linspace(0.4, 1.2, 16))
    lo, hi = s.bracket
    assert lo < THRESHOLD <= hi and hi - lo <= 2 * MU.resolution
    (estimate,) = boundary_lines([MU], s.points, s.values, 0.5)
    assert estimate.shape == (1, 1) and abs(estimate[0, 0] - THRESHOLD) <= MU.resolution
    # Round 2 is equally spaced strictly inside round 1's bracket.
    x2 = np.ravel(rounds[1])
    assert np.allclose(np.diff(x2), (0.8 / 15) / 17) and 0.4 + 0.8 / 15 * 8 < x2.min()
    assert "k-section" in s.describe() and "0.8376" in s.describe() and not s.warnings


def test_ksection_without_crossing_stops_after_round_one():
    s = BoundarySampler([MU], level=0.5, budget=48, batch=16)
    run(s, lambda m: 1.0)
    assert s.rounds == 1 and len(s.points) == 16 and s.bracket is None and s.ask() == []
    assert "do not bracket" in s.describe()
    assert boundary_lines([MU], s.points, s.values, 0.5) == []


def test_ksection_non_monotone_refines_the_lowest_crossing_and_warns():
    s = BoundarySampler([MU], level=0.5, budget=48, batch=16)
    run(s, lambda m: float(0.5 < m < 0.7 or m > THRESHOLD))
    assert s.bracket[0] < 0.5 <= s.bracket[1] and len(s.warnings) == 1
    assert "non-monotone" in s.warnings[0]
    assert len(boundary_lines([MU], s.points, s.values, 0.5)) == 3


def test_ksection_last_round_is_cut_to_the_budget():
    s = BoundarySampler([Axis("mu", 0.4, 1.2, 1e-7)], level=0.5, budget=40, batch=16)
    rounds = run(s, lambda m: float(m >= THRESHOLD))
    assert [len(r) for r in rounds] == [16, 16, 8] and "budget" in s.describe()
    assert s.bracket[0] < THRESHOLD <= s.bracket[1]


def test_ksection_ignores_failed_points():
    s = BoundarySampler([MU], level=0.5, budget=48, batch=16)
    run(s, lambda m: np.nan if 0.80 < m < 0.83 else float(m >= THRESHOLD))
    assert s.bracket[0] < THRESHOLD <= s.bracket[1] and np.isnan(s.values).sum() > 0
    assert s.bracket[1] - s.bracket[0] <= 2 * MU.resolution
    assert any("NaN" in w for w in s.warnings)


# -- 2-D: adaptive.Learner2D -------------------------------------------------------------------
@pytest.mark.parametrize("name", list(BOUNDARIES))
def test_adaptive_2d_traces_the_boundary_within_one_spacing(name):
    """Within one dense spacing of the true curve (both directions) and of the dense 33 x 11
    grid's own boundary, with at most 25 % of its 363 points."""
    g = BOUNDARIES[name]
    s = BoundarySampler(AXES_2D, level=0.5, budget=90, batch=16)
    rounds = run(s, label(g))
    assert s.method == "adaptive" and len(s.points) <= 90
    assert all(len(r) <= 16 for r in rounds) and len(set(s.points)) == len(s.points)
    truth = [np.stack([g(LAM), LAM], axis=1)]
    lines = boundary_lines(AXES_2D, s.points, s.values, 0.5)
    assert len(lines) == 1
    assert lines_distance(lines, truth, SPACING, symmetric=True) <= 1.0
    dense = dense_grid()
    dense_lines = boundary_lines(AXES_2D, dense, [label(g)(*p) for p in dense], 0.5)
    assert lines_distance(lines, dense_lines, SPACING, symmetric=True) <= 1.0
    # Concentration: after round 1 most points lie within 2 spacings of the boundary.
    P = np.asarray(s.points)[len(rounds[0]) :]
    d = np.abs(P[:, 0] - g(P[:, 1])) / SPACING[0]
    assert np.median(d) < 2.0
    assert "Learner2D" in s.describe()


def test_uniform_grid_of_the_same_size_misses_the_tolerance():
    """The metric can fail: a uniform 9 x 10 grid (90 points) is > 1 spacing off the curve."""
    g = BOUNDARIES["parabola"]
    M, L = np.meshgrid(np.linspace(0.4, 1.2, 9), np.linspace(0.0, 1.0, 10), indexing="ij")
    P = np.stack([M.ravel(), L.ravel()], axis=1)
    lines = boundary_lines(AXES_2D, P, [label(g)(*p) for p in P], 0.5)
    assert lines_distance(lines, [np.stack([g(LAM), LAM], axis=1)], SPACING, True) > 1.0


def test_adaptive_round_one_is_a_regular_grid_with_the_corners():
    s = BoundarySampler(AXES_2D, level=0.5, budget=90, batch=16)
    first = np.asarray(s.ask())
    assert len(first) <= 16 and len(first) >= 12
    for corner in [(0.4, 0.0), (0.4, 1.0), (1.2, 0.0), (1.2, 1.0)]:
        assert (first == corner).all(axis=1).any()
    nx, ny = len(np.unique(first[:, 0])), len(np.unique(first[:, 1]))
    assert nx * ny == len(first)


def test_adaptive_stops_at_the_resolution_before_the_budget():
    s = BoundarySampler(AXES_2D, level=0.5, budget=400, batch=16)
    run(s, label(BOUNDARIES["line"]))
    assert len(s.points) < 100 and "below the resolution" in s.describe()


def test_adaptive_without_crossing_stops_after_round_one():
    s = BoundarySampler(AXES_2D, level=0.5, budget=90, batch=16)
    run(s, lambda mu, lam: 0.0)
    assert s.rounds == 1 and "no crossing" in s.describe()
    assert boundary_lines(AXES_2D, s.points, s.values, 0.5) == []


def test_adaptive_tolerates_failed_points():
    g = BOUNDARIES["line"]
    calls = iter(range(10**6))

    def flaky(mu, lam):  # every 5th evaluation fails
        return np.nan if next(calls) % 5 == 4 else label(g)(mu, lam)

    s = BoundarySampler(AXES_2D, level=0.5, budget=90, batch=16)
    run(s, flaky)
    assert np.isnan(s.values).sum() >= 15 and len(set(s.points)) == len(s.points)
    assert any("NaN" in w for w in s.warnings)
    lines = boundary_lines(AXES_2D, s.points, s.values, 0.5)
    assert lines_distance(lines, [np.stack([g(LAM), LAM], axis=1)], SPACING, True) <= 1.0


def test_adaptive_3d_learnernd_concentrates_and_is_deterministic():
    axes = [Axis("a", 0.0, 1.0, 0.1), Axis("b", 0.0, 1.0, 0.1), Axis("c", 0.0, 1.0, 0.2)]

    def f(a, b, c):
        return np.nan if a > 0.9 and b > 0.9 else float(a + 0.5 * b + 0.3 * c < 0.8)

    samplers = [BoundarySampler(axes, level=0.5, budget=80, batch=16) for _ in range(2)]
    for s in samplers:
        rounds = run(s, f)
    assert samplers[0].points == samplers[1].points and len(samplers[0].points) == 80
    P = np.asarray(samplers[0].points)
    d = np.abs(P @ [1.0, 0.5, 0.3] - 0.8) / np.linalg.norm([1.0, 0.5, 0.3])
    n1 = len(rounds[0])
    assert np.median(d[n1:]) < 0.5 * np.median(d[:n1])
    assert "LearnerND" in samplers[0].describe()


# -- determinism and replay --------------------------------------------------------------------
REPLAY_SCRIPT = """
import json, sys
from jaxdrift.sweep.boundary import Axis, BoundarySampler
axes = [Axis("mu", 0.4, 1.2, 0.025), Axis("lambda_x", 0.0, 1.0, 0.1)]
s = BoundarySampler(axes, level=0.5, budget=90, batch=16)
out = []
while pts := s.ask():
    s.tell(pts, [float(m < 0.6 + 0.3 * l * l) for m, l in pts])
    out.append([[m.hex(), l.hex()] for m, l in pts])
print(json.dumps(out))
"""


def test_same_inputs_give_float_identical_rounds_in_a_fresh_process():
    f = label(BOUNDARIES["parabola"])
    here = run(BoundarySampler(AXES_2D, level=0.5, budget=90, batch=16), f)
    done = subprocess.run(
        [sys.executable, "-c", REPLAY_SCRIPT],
        capture_output=True,
        text=True,
        env=os.environ | {"PYTHONHASHSEED": "12345"},
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    there = json.loads(done.stdout)
    assert there == [[[m.hex(), l.hex()] for m, l in r] for r in here]


@pytest.mark.parametrize("axes", [[MU], AXES_2D], ids=["ksection", "adaptive"])
def test_replay_rebuilds_the_sampler_round_by_round(axes):
    """Resume: a fresh sampler fed the stored values asks exactly the stored rounds, and after
    a partial replay it carries on exactly as the original did."""
    f = (lambda m: float(m >= THRESHOLD)) if len(axes) == 1 else label(BOUNDARIES["line"])
    live = BoundarySampler(axes, level=0.5, budget=90, batch=16)
    rounds = run(live, f)
    stored = dict(zip(live.points, live.values, strict=True))
    replay = BoundarySampler(axes, level=0.5, budget=90, batch=16)
    for k, expected in enumerate(rounds):
        pts = replay.ask()
        assert pts == expected and replay.ask() == expected  # asking twice: same round
        replay.tell(pts, [stored[p] for p in pts])
        if k == 1:  # stop half-way, rebuild again from the first two rounds, go on live
            again = BoundarySampler(axes, level=0.5, budget=90, batch=16)
            for r in rounds[:2]:
                again.tell(again.ask(), [stored[p] for p in r])
            assert run(again, f) == rounds[2:]
    assert replay.points == live.points and replay.done and replay.ask() == []
    assert np.array_equal(replay.values, live.values) and replay.describe() == live.describe()


# -- validation --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Axis("mu", 1.2, 0.4, 0.01), "lo"),
        (lambda: Axis("mu", 0.4, 0.4, 0.01), "lo"),
        (lambda: Axis("mu", 0.4, 1.2, 0.0), "resolution"),
        (lambda: Axis("mu", 0.4, 1.2, 0.8), "resolution"),
        (lambda: Axis("mu", 0.4, 1.2, float("nan")), "resolution"),
        (lambda: BoundarySampler([MU], 0.5, budget=8, batch=16), "budget"),
        (lambda: BoundarySampler([MU], 0.5, budget=48, batch=1), "batch"),
        (lambda: BoundarySampler(AXES_2D, 0.5, budget=48, batch=3), "batch"),
        (lambda: BoundarySampler([MU], 0.5, budget=48.0, batch=16), "budget"),
        (lambda: BoundarySampler([MU], 0.5, budget=48, batch=16, method="grid"), "method"),
        (lambda: BoundarySampler(AXES_2D, 0.5, budget=48, batch=16, method="ksection"), "method"),
        (lambda: BoundarySampler([MU], 0.5, budget=48, batch=16, method="adaptive"), "method"),
        (lambda: BoundarySampler([MU], float("nan"), budget=48, batch=16), "level"),
        (lambda: BoundarySampler([MU, MU], 0.5, budget=48, batch=16), "names"),
    ],
)
def test_invalid_settings_are_refused_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_tell_must_answer_the_round_asked():
    s = BoundarySampler([MU], 0.5, budget=48, batch=16)
    with pytest.raises(ValueError, match="ask"):
        s.tell([(0.5,)], [1.0])
    pts = s.ask()
    with pytest.raises(ValueError, match="points"):
        s.tell(pts[::-1], [0.0] * 16)
    with pytest.raises(ValueError, match="values"):
        s.tell(pts, [0.0] * 15)


# -- post-processing ---------------------------------------------------------------------------
def test_grid_map_interpolates_linearly_and_extends_by_nearest():
    M, L = np.meshgrid(np.linspace(0.4, 1.2, 9), np.linspace(0.0, 0.8, 5), indexing="ij")
    P = np.stack([M.ravel(), L.ravel()], axis=1)
    xs, ys, Z = grid_map(AXES_2D, P, P[:, 0] + 2 * P[:, 1])
    assert (len(xs), len(ys)) == (129, 41) and Z.shape == (129, 41)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    inside = Y <= 0.8
    assert np.allclose(Z[inside], (X + 2 * Y)[inside])
    # Beyond the samples' hull (lambda > 0.8): the nearest sample, lambda = 0.8.
    assert np.isfinite(Z).all() and np.all(Z[:, -1] >= Z[:, 32] - 0.1)
    assert np.all(Z[~inside] <= X[~inside] + 1.6 + 0.05 + 1e-12)
    assert grid_map(AXES_2D, P[:2], [np.nan, np.nan], shape=(5, 4))[2].shape == (5, 4)


def test_lines_distance_is_directed_and_scaled():
    long = [np.array([[0.0, 0.0], [1.0, 0.0]])]
    short = [np.array([[0.0, 0.05], [0.5, 0.05]])]
    assert lines_distance(short, long, (1.0, 0.1)) == pytest.approx(0.5)
    assert lines_distance(long, short, (1.0, 0.1)) == pytest.approx(np.hypot(0.5, 0.5))
    assert lines_distance(long, short, (1.0, 0.1), symmetric=True) == pytest.approx(
        np.hypot(0.5, 0.5)
    )
    assert lines_distance(long, [], (1.0, 1.0)) == np.inf and lines_distance([], long, (1, 1)) == 0


def test_exports_carry_every_vertex():
    lines = [np.array([[0.7, 0.0], [0.8, 0.5]]), np.array([[1.0, 0.2], [1.1, 0.3], [1.2, 0.4]])]
    ds = boundary_dataset(AXES_2D, lines, 0.5, "drift_within_12")
    assert ds.sizes == {"vertex": 5} and list(ds.line.values) == [0, 0, 1, 1, 1]
    assert np.array_equal(ds["lambda_x"].values, [0.0, 0.5, 0.2, 0.3, 0.4])
    assert ds.attrs["level"] == 0.5 and ds.attrs["target"] == "drift_within_12"
    text = boundary_csv(AXES_2D, lines).splitlines()
    assert text[0] == "line,mu,lambda_x" and text[2] == "0,0.8,0.5" and len(text) == 6
    rows = np.array([[float(v) for v in r.split(",")] for r in text[1:]])
    assert np.array_equal(rows[:, 1:], np.concatenate(lines))
    one_d = boundary_dataset([MU], [np.array([[0.8376]])], 0.5, "t")
    assert one_d.sizes == {"vertex": 1} and float(one_d["mu"][0]) == 0.8376


# -- figure ------------------------------------------------------------------------------------
def test_plots_return_their_artists():
    f = label(BOUNDARIES["parabola"])
    s = BoundarySampler(AXES_2D, level=0.5, budget=48, batch=16)
    run(s, f)
    values = s.values.copy()
    values[3] = np.nan
    grid = grid_map(AXES_2D, s.points, values)
    lines = boundary_lines(AXES_2D, s.points, values, 0.5)
    labels = [r"$\mu$", r"$\lambda_x$"]
    fig, ax, art = plot_boundary(
        ["mu", "lambda_x"],
        s.points,
        values,
        0.5,
        lines,
        grid=grid,
        labels=labels,
        round_of=s.round_of,
    )
    assert {"mesh", "points", "failed", "lines", "colorbar", "round_colorbar"} <= set(art)
    assert len(art["lines"]) == len(lines) and art["failed"].get_offsets().shape == (1, 2)
    assert ax.get_xlabel() == r"$\mu$"
    plt.close(fig)
    k = BoundarySampler([MU], level=0.5, budget=48, batch=16)
    run(k, lambda m: float(m >= THRESHOLD))
    crossing = boundary_lines([MU], k.points, k.values, 0.5)
    fig, ax, art = plot_boundary(
        ["mu"], k.points, k.values, 0.5, crossing, bracket=k.bracket, round_of=k.round_of
    )
    assert abs(art["crossing"].get_xdata()[0] - THRESHOLD) <= 0.005 and "bracket" in art
    # the later rounds crowd into the bracket: an inset draws them at their own scale
    lo, hi = art["inset"].get_xlim()
    assert k.bracket[0] > lo and k.bracket[1] < hi and hi - lo < 0.1 * MU.span
    plt.close(fig)
    fig, ax, art = plot_boundary_1d(k.points, k.values, 0.5)
    assert "points" in art and "crossing" not in art
    plt.close(fig)
