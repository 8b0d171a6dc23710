"""Tracks imported from centreline files (TUM, F1TENTH) and tracks with varying width.

Every file here is written by the test itself (no third-party track data), and every check
is against a closed form: a circle's length and curvature, an ellipse's perimeter (the
complete elliptic integral) and its curvature at the axes, widths given as functions of the
angle. A constant-width track must compute what it always did, so the QP's corridor rows of
a profile whose widths are all equal to the scalar half-width are compared bit for bit.
"""

from __future__ import annotations

import math
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import ellipe

from jaxdrift.track import importer, load_track, stadium, track_from_dict, track_from_segments
from jaxdrift.track.importer import import_track, write_track


def _write_tum(path, x, y, right, left):
    rows = "\n".join(
        f"{a:.9f},{b:.9f},{r:.6f},{w:.6f}"
        for a, b, r, w in zip(
            x, y, np.broadcast_to(right, x.shape), np.broadcast_to(left, x.shape), strict=True
        )
    )
    path.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + rows + "\n")
    return path


def _circle(n, R, phase=0.0):
    t = phase + 2 * np.pi * np.arange(n) / n
    return t, R * np.cos(t), R * np.sin(t)


@pytest.fixture(scope="module")
def circle(tmp_path_factory):
    """A circle of radius 30 m (200 points) imported at 1/10 scale: 3 m, half-width 0.4 m."""
    d = tmp_path_factory.mktemp("circle")
    _, x, y = _circle(200, 30.0)
    path = _write_tum(d / "circle.csv", x, y, 4.0, 4.0)
    return import_track(path, "tum", scale=0.1, ds=0.05)


def test_circle_length_curvature_and_widths(circle):
    R = 3.0
    assert float(circle.length) == pytest.approx(2 * np.pi * R, rel=1e-6)
    assert np.allclose(np.asarray(circle.seg_kappa), 1.0 / R, rtol=1e-4)
    assert float(circle.total_turn) == pytest.approx(2 * np.pi, abs=1e-9)
    s = np.linspace(0.0, float(circle.length), 37)
    assert np.allclose(np.asarray(circle.width_left(s)), 0.4, atol=1e-12)
    assert np.allclose(np.asarray(circle.width_right(s)), 0.4, atol=1e-12)
    # the frame: start at the origin heading +X, the loop closed to round-off
    assert float(circle.heading(0.0)) == 0.0
    xe, ye = (float(v) for v in circle.centerline(np.nextafter(float(circle.length), 0.0)))
    assert math.hypot(xe, ye) < 1e-6


def test_clockwise_file_gives_a_clockwise_track(tmp_path):
    _, x, y = _circle(120, 20.0)
    tr = import_track(
        _write_tum(tmp_path / "cw.csv", x[::-1], y[::-1], 3.0, 3.0), "tum", scale=0.1, ds=0.05
    )
    assert float(tr.total_turn) == pytest.approx(-2 * np.pi, abs=1e-9)
    assert np.allclose(np.asarray(tr.seg_kappa), -0.5, rtol=1e-4)


def test_ellipse_perimeter_and_curvature_at_the_axes(tmp_path):
    a, b = 40.0, 25.0  # m, full scale; imported at 1/10
    t = 2 * np.pi * np.arange(400) / 400
    path = _write_tum(tmp_path / "ellipse.csv", a * np.cos(t), b * np.sin(t), 2.0, 2.0)
    tr = import_track(path, "tum", scale=0.1, ds=0.02)
    a, b = a / 10, b / 10
    perimeter = 4 * a * ellipe(1 - (b / a) ** 2)
    assert float(tr.length) == pytest.approx(perimeter, rel=1e-6)
    # the file starts at the end of the major axis (curvature a / b^2); a quarter later the
    # minor axis (b / a^2). Pieces of 2 cm average the curvature over their length.
    k = np.asarray(tr.seg_kappa)
    assert max(k[0], k[-1]) == pytest.approx(a / b**2, rel=2e-3)
    assert float(tr.curvature(perimeter / 4)) == pytest.approx(b / a**2, rel=2e-3)
    assert k.max() == pytest.approx(a / b**2, rel=2e-3)
    assert k.min() == pytest.approx(b / a**2, rel=2e-3)


def test_varying_width_follows_the_file(tmp_path):
    t, x, y = _circle(240, 30.0)
    left, right = 3.0 + 1.0 * np.cos(t), 4.0 - 1.5 * np.sin(t)
    tr = import_track(_write_tum(tmp_path / "w.csv", x, y, right, left), "tum", scale=0.1, ds=0.05)
    assert tr.has_width_profile
    s = np.linspace(0.0, float(tr.length), 50, endpoint=False)
    angle = s / 3.0  # the circle's angle from the start point
    assert np.allclose(np.asarray(tr.width_left(s)), 0.3 + 0.1 * np.cos(angle), atol=2e-4)
    assert np.allclose(np.asarray(tr.width_right(s)), 0.4 - 0.15 * np.sin(angle), atol=2e-4)
    assert float(tr.half_width) == pytest.approx(0.55, abs=1e-3)  # the widest side
    # the margin is measured to the nearer border of each side
    s0 = 3 * np.pi / 2  # angle 90 deg: left 0.3, right 0.25
    for e_y, want in ((0.1, 0.2), (-0.2, 0.05), (0.5, -0.2)):
        got = float(tr.side_margin(s0, e_y))
        assert got == pytest.approx(min(0.3 - e_y, 0.25 + e_y), abs=2e-4)
        assert got == pytest.approx(want, abs=2e-4)


def test_written_file_reads_back_bit_for_bit(tmp_path, circle):
    back = load_track(write_track(circle, tmp_path / "c.toml", source="a test circle"))
    for leaf in (*circle.defining_leaves(), "seg_x0", "seg_y0", "seg_theta0", "length"):
        assert np.array_equal(np.asarray(getattr(back, leaf)), np.asarray(getattr(circle, leaf)))
    assert back.has_width_profile and back.name == circle.name


def test_f1tenth_centreline_and_raceline(tmp_path):
    _, x, y = _circle(150, 2.5)  # F1TENTH maps are already small: scale 1
    rows = "\n".join(f"{a:.8f}, {b:.8f}, 0.5, 0.6" for a, b in zip(x, y, strict=True))
    centre = tmp_path / "loop_centerline.csv"
    centre.write_text("# x_m, y_m, w_tr_right_m, w_tr_left_m\n" + rows + "\n")
    tr = import_track(centre, "f1tenth", ds=0.05)
    assert float(tr.length) == pytest.approx(2 * np.pi * 2.5, rel=1e-6)
    assert float(tr.width_left(1.0)) == pytest.approx(0.6) and float(tr.width_right(1.0)) == 0.5
    s = 2.5 * np.arange(150) * 2 * np.pi / 150
    race = "\n".join(
        f"{a:.6f}; {b:.8f}; {c:.8f}; 0.0; 0.4; 3.0; 0.0" for a, b, c in zip(s, x, y, strict=True)
    )
    line = tmp_path / "loop_raceline.csv"
    line.write_text("# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n" + race + "\n")
    with pytest.raises(ValueError, match="raceline has no widths; give half_width"):
        import_track(line, "f1tenth")
    tr2 = import_track(line, "f1tenth", ds=0.05, half_width=0.45)
    assert float(tr2.length) == pytest.approx(float(tr.length), rel=1e-9)
    assert float(tr2.width_left(3.0)) == pytest.approx(0.45)


def _lemniscate(n, a):
    t = 2 * np.pi * np.arange(n) / n
    d = 1 + np.sin(t) ** 2
    return a * np.cos(t) / d, a * np.sin(t) * np.cos(t) / d


@pytest.mark.parametrize(
    "case, match",
    [
        ("figure8", "turns 0 full turns"),
        ("figure8_wide", "turns 0 full turns"),
        ("few", "needs at least 8"),
        ("open", "an open line: its ends are"),
        ("tight", "tighter than the car can steer"),
        ("inner_edge", "not below its corner radius"),
        ("near_parts", "the track overlaps itself"),
        ("columns", "3 columns; a tum file has 4"),
        ("text", "line 3 is not a row of numbers"),
        ("format", "format = 'osm'; allowed: tum, f1tenth"),
        ("scale", "scale = -0.1; allowed: a positive number"),
    ],
)
def test_what_cannot_be_driven_is_refused_in_one_line(tmp_path, case, match):
    p = tmp_path / f"{case}.csv"
    fmt, scale = "tum", 0.1
    _, x, y = _circle(100, 30.0)
    if case.startswith("figure8"):
        x, y = _lemniscate(300, 60.0 if case == "figure8" else 200.0)
        _write_tum(p, x, y, 3.0, 3.0)
    elif case == "few":
        _write_tum(p, x[::20], y[::20], 3.0, 3.0)
    elif case == "open":
        _write_tum(p, x[:75], y[:75], 3.0, 3.0)
    elif case == "tight":
        _, x, y = _circle(100, 5.0)  # 0.5 m at 1/10: below the car's ~0.76 m
        _write_tum(p, x, y, 1.0, 1.0)
    elif case == "inner_edge":
        _write_tum(p, x, y, 3.0, 31.0)  # the left (inner) side wider than the radius
    elif case == "near_parts":
        # a C-shaped loop whose two ends face each other 3.4 m apart, each 2 m wide
        arcs = [(340.0, 30.0), (180.0, 3.0), (-340.0, 24.0), (180.0, 3.0)]
        c = track_from_segments(
            [math.radians(abs(a)) * r for a, r in arcs], [math.copysign(1 / r, a) for a, r in arcs]
        )
        s = np.arange(0.0, float(c.length), 0.5)
        x, y = (np.asarray(v) for v in c.centerline(s))
        _write_tum(p, x, y, 2.0, 2.0)
        scale = 1.0
    elif case == "columns":
        p.write_text("1,2,3\n" * 20)
    elif case == "text":
        p.write_text("# x,y,r,l\n1,2,3,4\nx,y,3,4\n")
    elif case == "format":
        _write_tum(p, x, y, 3.0, 3.0)
        fmt = "osm"
    elif case == "scale":
        _write_tum(p, x, y, 3.0, 3.0)
        scale = -0.1
    with pytest.raises(ValueError, match=match) as err:
        import_track(p, fmt, scale=scale, ds=0.1)
    msg = str(err.value)
    assert "\n" not in msg and str(p) in msg


def test_track_file_width_profile_refusals(tmp_path):
    base = {"name": "w", "segments": stadium_segments()}
    with pytest.raises(ValueError, match="give 'half_width' or a \\[width\\] profile, not both"):
        track_from_dict(
            {**base, "half_width": 0.5, "width": {"s": [0.0], "left": [0.5], "right": [0.5]}}
        )
    with pytest.raises(ValueError, match="width: needs the lists 's', 'left' and 'right'"):
        track_from_dict({**base, "width": {"s": [0.0], "left": [0.5]}})
    with pytest.raises(ValueError, match=r"width.right = \[0.5, -0.1\]; allowed: half-widths"):
        track_from_dict(
            {**base, "width": {"s": [0.0, 5.0], "left": [0.5, 0.5], "right": [0.5, -0.1]}}
        )
    with pytest.raises(ValueError, match="width.s must be strictly increasing"):
        track_from_dict(
            {**base, "width": {"s": [5.0, 1.0], "left": [0.5, 0.5], "right": [0.5, 0.5]}}
        )
    # the inner (left) side of the 1.5 m half circles must stay below 1.5 m
    with pytest.raises(ValueError, match="left half-width reaches 1.6 m on segment 1"):
        track_from_dict({**base, "width": {"s": [0.0], "left": [1.6], "right": [0.5]}})
    ok = track_from_dict({**base, "width": {"s": [0.0], "left": [1.4], "right": [2.5]}})
    assert float(ok.half_width) == 2.5


def stadium_segments():
    return [
        {"length": 4.0},
        {"radius": 1.5, "angle_deg": 180.0},
        {"length": 4.0},
        {"radius": 1.5, "angle_deg": 180.0},
    ]


def test_constant_profile_gives_the_constant_corridor_bit_for_bit():
    """A profile of equal widths takes the profile's code path, and its QP rows equal the
    scalar track's bit for bit (``f0 + t * 0`` is ``f0``)."""
    import jaxdrift
    from jaxdrift.control.condensed import build_condensed_qp
    from jaxdrift.control.lmpc import build_qp

    plain = stadium()
    prof = plain.with_width([0.0, 3.0, 9.0], [0.75] * 3, [0.75] * 3)
    assert prof.has_width_profile and not plain.has_width_profile
    cp = jaxdrift.ControllerParams()
    vp = jaxdrift.VehicleParams(mu=0.6)
    args = _qp_args(plain, cp)
    for build in (build_qp, build_condensed_qp):
        a, b = build(*args, vp, cp, plain), build(*args, vp, cp, prof)
        for x, y in zip(a, b, strict=True):
            if x is not None:
                assert np.array_equal(np.asarray(x), np.asarray(y))
    # and a narrowed left side moves exactly the upper corridor rows, by the difference
    narrow = plain.with_width([0.0], [0.5], [0.75])
    b, c = build_qp(*args, vp, cp, prof), build_qp(*args, vp, cp, narrow)
    N = int(cp.N)
    diff = np.asarray(b.u) - np.asarray(c.u)
    assert np.allclose(diff[2 * N : 3 * N], 0.25, atol=1e-12)  # n.c + left rows
    diff[2 * N : 3 * N] = 0.0
    assert np.all(np.nan_to_num(diff, posinf=0.0, neginf=0.0) == 0.0)
    assert np.array_equal(np.asarray(b.l), np.asarray(c.l))


def _qp_args(track, cp):
    """A plan along the centreline at 2 m/s and an empty-ish safe set, for build_qp."""
    from jaxdrift.vehicle.model import DEFAULT as vm

    N, M = int(cp.N), int(cp.n_ss * cp.n_ss_laps)
    s = 0.5 + 2.0 * float(cp.Ts) * np.arange(N + 1)
    X, Y = (np.asarray(v) for v in track.centerline(s))
    Xbar = np.zeros((N + 1, vm.nx))
    Xbar[:, vm.index("X")], Xbar[:, vm.index("Y")] = X, Y
    Xbar[:, vm.index("psi")] = np.asarray(track.heading(s))
    Xbar[:, vm.index("v")] = 2.0
    Ubar = np.zeros((N, vm.nu))
    Xs = np.tile(Xbar[-1], (M, 1))
    Qt = np.arange(M, dtype=float)

    f = jnp.asarray
    return (f(Xbar[0]), f(0.0), f(Xbar), f(Ubar), f(float(s[0])), f(0.3), f(2.0), f(Xs), f(Qt))


def test_the_parser_offers_the_importer_formats():
    from jaxdrift.commands import TRACK_FORMATS

    assert TRACK_FORMATS == importer.FORMATS


def test_cli_track_import_and_figure(tmp_path):
    _, x, y = _circle(120, 30.0)
    src = _write_tum(tmp_path / "ring.csv", x, y, 3.0, 4.0)
    out = tmp_path / "ring.toml"

    def run(*a):
        return subprocess.run(
            [sys.executable, "-m", "jaxdrift", *a], cwd=tmp_path, capture_output=True, text=True
        )

    r = run("track", "import", str(src), "--format", "tum", "--scale", "0.1", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "ring: 18.85 m" in r.stdout and "wrote" in r.stdout
    tr = load_track(out)
    assert float(tr.width_left(1.0)) == pytest.approx(0.4)
    r = run("figure", "track", str(out), "--out", str(tmp_path / "fig"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig" / "track_ring.png").stat().st_size > 10_000
    r = run("track", "import", str(src), "--format", "tum", "--scale", "0", "--out", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "scale = 0.0; allowed: a positive number" in r.stderr


def test_closed_loop_on_a_narrowed_track_keeps_to_each_side():
    """The stadium's inner (left) side narrowed to 0.30 m on the whole lap and its outer side
    tapering 0.75 -> 0.60 m: four laps of BE-LMPC stay within -right <= e_y <= left (the
    acceptance rule's 2 cm of slack). On the full-width stadium the fourth lap cuts 0.37 m to
    the inside, so the narrowed side binds: the learned lap runs up against it. The lap book's
    margin and the dataset's min_track_margin are the profile's, recomputed here from the
    recorded arc length and offset."""
    import jaxdrift
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.sim.results import batch_dataset

    track = stadium().with_width([0.0, 8.0], [0.3, 0.3], [0.75, 0.6])
    plant, cp = jaxdrift.VehicleParams(mu=jnp.asarray([0.8])), jaxdrift.ControllerParams()
    run = run_batch(plant, cp, track, n_laps=4, backend="daqp")
    ds = batch_dataset(run, plant, cp, track, "be_lmpc")
    assert bool(ds["accepted"].values.all())
    s, e = ds["s"].values[0], ds["e_y"].values[0]
    ok = np.isfinite(e)
    left, right = (np.asarray(w(np.nan_to_num(s))) for w in (track.width_left, track.width_right))
    margin = np.minimum(left - e, right + e)
    assert margin[ok].min() >= -0.02
    assert 0.28 < np.nanmax(e[3]) <= 0.32  # up against the narrowed inner side
    want = np.array([np.min(margin[k][ok[k]]) for k in range(4)])
    assert np.allclose(ds["min_track_margin"].values[0], want, atol=1e-12)


@pytest.mark.slow
def test_follower_laps_on_a_long_loop_finish_before_the_step_limit():
    """A 188 m ring: the follower's lap at 1.2 m/s takes 3142 steps, beyond the 3000 that
    were every lap's limit; the limit is now twice the follower lap, so the initial laps
    close and the first learning lap follows (57 s here)."""
    import jaxdrift
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.sim.results import batch_dataset

    ring = track_from_segments([2 * math.pi * 30.0], [1 / 30.0], name="ring")
    vp, cp = jaxdrift.VehicleParams(mu=jnp.array([0.8])), jaxdrift.ControllerParams()
    run = run_batch(vp, cp, ring, n_laps=3, backend="daqp")
    ds = batch_dataset(run, vp, cp, ring, "be_lmpc")
    assert ds.n_steps.values[0, :2].tolist() == [3142, 3142]
    assert bool(ds.accepted.values.all()) and int(ds.failure.values[0]) == 0
