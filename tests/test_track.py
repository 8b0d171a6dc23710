"""Tests of the track geometry and library, checked against geometry (not stored numbers)."""

import cmath
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxdrift.track import (  # noqa: E402
    PAPER80_SEGMENTS,
    Track,
    load_track,
    paper80,
    track_from_segments,
)
from jaxdrift.track.library import track_from_dict  # noqa: E402

# SPEC section 2 table: (curvature [1/m], heading at segment end [deg]).
SPEC_TABLE = [
    (0.0, 0), (1 / 3, 90), (0.0, 90), (0.4, 150), (-0.4, 90), (0.0, 90), (0.5, 180),
    (-1 / 3, 135), (1 / 3, 180), (0.0, 180), (2 / 3, 360), (0.0, 360), (-0.5, 270),
    (1 / 3, 330), (-1 / 3, 270), (0.4, 360),
]  # fmt: skip
SPEC_LENGTHS_8DP = [
    18.623729233866051, 4.71238898, 0.608666090903724, 2.61799388, 2.61799388, 1.0,
    3.14159265, 2.35619449, 2.35619449, 22.381088546746764, 4.71238898, 2.0, 3.14159265,
    3.14159265, 3.14159265, 3.92699082,
]  # fmt: skip


@pytest.fixture(scope="module")
def track():
    return paper80()


def stadium(straight=10.0, radius=2.0):
    arc = math.pi * radius
    return track_from_segments(
        [straight, arc, straight, arc], [0.0, 1 / radius, 0.0, 1 / radius], name="stadium"
    )


def circ_diff(a, b, L):
    """Signed difference a - b on a loop of length L, in [-L/2, L/2)."""
    return np.mod(np.asarray(a) - np.asarray(b) + 0.5 * L, L) - 0.5 * L


def reference_poses(lengths, kappas):
    """Segment start poses by complex arithmetic about arc centres (independent of the package)."""
    z, th, poses = 0j, 0.0, []
    for ell, k in zip(lengths, kappas, strict=True):
        poses.append((z, th))
        if k == 0.0:
            z += ell * cmath.exp(1j * th)
        else:
            z += (cmath.exp(1j * (th + k * ell)) - cmath.exp(1j * th)) / (1j * k)
        th += k * ell
    return poses, z, th


# ------------------------------------------------------------------- paper80
def test_paper80_closes_and_matches_spec(track):
    lengths, kappas = zip(*PAPER80_SEGMENTS, strict=True)
    poses, z_end, th_end = reference_poses(lengths, kappas)
    assert abs(z_end) < 1e-9
    assert abs(th_end - 2 * math.pi) < 1e-12
    assert abs(float(track.total_turn) - 2 * math.pi) < 1e-12
    assert abs(float(track.length) - 80.48) < 1e-9
    assert track.num_segments == 16 and track.name == "paper80"
    np.testing.assert_allclose(track.seg_x0, [p[0].real for p in poses], atol=1e-12)
    np.testing.assert_allclose(track.seg_y0, [p[0].imag for p in poses], atol=1e-12)
    np.testing.assert_allclose(track.seg_length, SPEC_LENGTHS_8DP, atol=5.1e-9)
    # The loop is continuous across the finish line.
    x, y = track.centerline(track.length - 1e-7)
    assert math.hypot(float(x), float(y)) < 1.0000001e-7


def test_paper80_heading_and_curvature_match_table(track):
    end_heading = track.seg_theta0 + track.seg_kappa * track.seg_length
    want = np.radians([h for _, h in SPEC_TABLE])
    np.testing.assert_allclose(end_heading, want, atol=1e-12)
    s_end = track.seg_s0 + track.seg_length
    # heading() just before each segment end, and at the joint (mod 2 pi: s = L is s = 0).
    np.testing.assert_allclose(track.heading(s_end - 1e-9), want, atol=1e-9)
    np.testing.assert_allclose(np.cos(track.heading(s_end) - want), 1.0, atol=1e-12)
    s_mid = track.seg_s0 + 0.5 * track.seg_length
    np.testing.assert_allclose(track.curvature(s_mid), [k for k, _ in SPEC_TABLE], atol=1e-15)


def test_hairpin_radius(track):
    assert abs(1.0 / float(track.seg_kappa[10]) - 1.5) < 1e-15
    assert abs(float(track.seg_kappa[10] * track.seg_length[10]) - math.pi) < 1e-14
    # Circumradius of three centreline points on segment 10.
    s0, ell = float(track.seg_s0[10]), float(track.seg_length[10])
    pts = [np.array(track.centerline(s0 + f * ell)) for f in (0.05, 0.5, 0.95)]
    a, b, c = (np.linalg.norm(pts[i] - pts[j]) for i, j in ((0, 1), (1, 2), (2, 0)))
    (ux, uy), (vx, vy) = pts[1] - pts[0], pts[2] - pts[0]
    cross = ux * vy - uy * vx
    assert abs(a * b * c / (2 * abs(cross)) - 1.5) < 1e-12


def test_frame_is_derivative_of_centerline(track):
    h = 1e-6
    # Points at least 10 h from any joint, so the finite differences stay in one segment.
    s = np.random.default_rng(0).uniform(0.0, float(track.length), 400)
    d_joint = np.abs(circ_diff(s[:, None], np.asarray(track.seg_s0)[None], 80.48)).min(1)
    s = jnp.asarray(s[d_joint > 10 * h])
    xp, yp = track.centerline(s + h)
    xm, ym = track.centerline(s - h)
    fd_tangent = jnp.stack([xp - xm, yp - ym], -1) / (2 * h)
    np.testing.assert_allclose(track.tangent(s), fd_tangent, atol=1e-8)
    tx, ty = track.tangent(s)[:, 0], track.tangent(s)[:, 1]
    np.testing.assert_allclose(track.normal(s), jnp.stack([-ty, tx], -1), atol=1e-15)
    fd_kappa = (track.heading(s + h) - track.heading(s - h)) / (2 * h)
    np.testing.assert_allclose(track.curvature(s), fd_kappa, atol=1e-8)
    # s is wrapped: one lap later (or earlier) is the same point.
    np.testing.assert_allclose(track.centerline(s + track.length), track.centerline(s), atol=1e-12)
    np.testing.assert_allclose(track.centerline(s - track.length), track.centerline(s), atol=1e-12)


# ---------------------------------------------------------------- projection
def round_trip_points(track, n=400):
    rng = np.random.default_rng(1)
    L = float(track.length)
    joints = np.asarray(track.seg_s0)
    near = np.concatenate([joints + d for d in (-1e-6, -1e-9, 0.0, 1e-9, 1e-6)])
    line = np.array([0.0, 1e-12, 1e-6, 0.05, L - 1e-6, L - 1e-12, L - 0.05])
    s = np.mod(np.concatenate([rng.uniform(0, L, n), near, line]), L)
    e_y = rng.uniform(-0.7, 0.7, s.size)
    e_y[: 2 * len(joints)] = np.resize([-0.7, 0.7], 2 * len(joints))  # extremes at joints
    return jnp.asarray(s), jnp.asarray(e_y)


def test_round_trip(track):
    s, e_y = round_trip_points(track)
    X, Y = track.frenet_to_xy(s, e_y)
    L = float(track.length)
    s_hat, e_hat = jax.vmap(track.project)(X, Y)
    assert np.all((s_hat >= 0) & (s_hat < L))
    np.testing.assert_allclose(circ_diff(s_hat, s, L), 0.0, atol=1e-9)
    np.testing.assert_allclose(e_hat, e_y, atol=1e-9)
    # Windowed, with s_prev on the other side of the finish line where s is near it.
    s_prev = jnp.where(s < 1.0, L - 0.3, jnp.where(s > L - 1.0, 0.3, s - 0.2))
    s_w, e_w = jax.vmap(track.project)(X, Y, s_prev)
    np.testing.assert_allclose(circ_diff(s_w, s, L), 0.0, atol=1e-9)
    np.testing.assert_allclose(e_w, e_y, atol=1e-9)
    np.testing.assert_allclose(track.margin(X, Y), 0.75 - np.abs(e_y), atol=1e-9)


def test_windowed_equals_global_and_falls_back(track):
    rng = np.random.default_rng(2)
    L = float(track.length)
    s = jnp.asarray(rng.uniform(0, L, 300))
    X, Y = track.frenet_to_xy(s, jnp.asarray(rng.uniform(-0.75, 0.75, 300)))
    s_g, e_g = track.project(X, Y)
    s_w, e_w = track.project(X, Y, s + jnp.asarray(rng.uniform(-1.0, 1.0, 300)))
    np.testing.assert_allclose(circ_diff(s_w, s_g, L), 0.0, atol=1e-10)
    np.testing.assert_allclose(e_w, e_g, atol=1e-10)
    # Badly wrong s_prev (half a lap off, or a few windows off): the global answer wins.
    for offset in (0.5 * L, 7.0, -9.0, 3.5):
        s_b, e_b = track.project(X, Y, s + offset)
        np.testing.assert_allclose(circ_diff(s_b, s_g, L), 0.0, atol=1e-10)
        np.testing.assert_allclose(e_b, e_g, atol=1e-10)


@pytest.mark.parametrize("name", ["paper80", "stadium"])
def test_one_shift_window_search_is_the_full_search(name, monkeypatch):
    """Where no segment can meet the window at two shifts, the search on one shift per
    segment gives bit for bit what the search on all three gives."""
    from jaxdrift.track import geometry

    tr = paper80() if name == "paper80" else stadium()
    rng = np.random.default_rng(11)
    L = float(tr.length)
    s = rng.uniform(0, L, 4000)
    s[: tr.num_segments] = np.asarray(tr.seg_s0)  # the joints, the start line among them
    X, Y = tr.frenet_to_xy(jnp.asarray(s), jnp.asarray(rng.uniform(-1.5, 1.5, s.size)))
    guess = jnp.asarray(np.mod(s + rng.normal(scale=2.0, size=s.size), L))
    out = {}
    for single in (True, False):
        monkeypatch.setattr(geometry, "_SINGLE_SHIFT", single)
        for window in (3.0, 6.0):
            f = jax.jit(jax.vmap(lambda x, y, g, w=window: tr._project_windowed(x, y, g, w)))
            out[single, window] = [np.asarray(a) for a in f(X, Y, guess)]
    for window in (3.0, 6.0):
        for a, b in zip(out[True, window], out[False, window], strict=True):
            np.testing.assert_array_equal(a, b)


def _subdivided_paper80(piece=0.5):
    """paper80 cut into pieces of about ``piece`` m (161 segments): a track large enough for
    the gathered window search, with a known geometry."""
    from jaxdrift.track import PAPER80_SEGMENTS, track_from_segments

    lengths, kappas = [], []
    for seg in PAPER80_SEGMENTS:
        ell, k = seg
        n = max(1, round(ell / piece))
        lengths += [ell / n] * n
        kappas += [k] * n
    return track_from_segments(lengths, kappas, name="paper80_fine")


def test_gathered_window_search_is_the_full_search():
    """On a track of many segments the window search tries only the window_pieces segments
    from the one before the window on: every segment that meets a window is among them, and
    the projections (the global fallback's too) are bit for bit the search over all."""
    import dataclasses

    from jaxdrift.track import geometry

    tr = _subdivided_paper80()
    full = dataclasses.replace(tr, window_pieces=0)
    assert tr.num_segments > geometry.GATHER_MIN and 0 < tr.window_pieces < tr.num_segments
    L, S, K = float(tr.length), tr.num_segments, tr.window_pieces
    rng = np.random.default_rng(5)
    s0, ell = np.asarray(tr.seg_s0), np.asarray(tr.seg_length)
    for c in rng.uniform(0.0, L, 500):
        first = int(tr.segment_index(c - geometry.WINDOW_MAX)) - 1
        picked = {(first + m) % S for m in range(K)}
        ends = [(s0[i] + ell[i] - (c - geometry.WINDOW_MAX)) % L for i in range(S)]
        meets = {
            i
            for i in range(S)
            if ((s0[i] - (c - geometry.WINDOW_MAX)) % L < 2 * geometry.WINDOW_MAX)
            or 0 < ends[i] <= ell[i]
        }
        assert meets <= picked
    s = rng.uniform(0, L, 3000)
    s[:S] = s0  # the joints, the start line among them
    e = rng.uniform(-1.5, 1.5, s.size)
    X, Y = tr.frenet_to_xy(jnp.asarray(s), jnp.asarray(e))
    # guesses near the point, and a tenth of them far off (the global fallback)
    off = np.where(
        np.arange(s.size) % 10 == 0,
        rng.uniform(8.0, 30.0, s.size),
        rng.normal(scale=2.0, size=s.size),
    )
    guess = jnp.asarray(np.mod(s + off, L))
    for window in (3.0, 6.0):
        got, want = (
            [
                np.asarray(a)
                for a in jax.jit(
                    jax.vmap(lambda x, y, g, t=t, w=window: t._project_windowed(x, y, g, w))
                )(X, Y, guess)
            ]
            for t in (tr, full)
        )
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        # the far guesses were answered by the global search: the true foot point
        far = np.arange(s.size) % 10 == 0
        np.testing.assert_allclose(got[1][far], e[far], atol=1e-9)


def test_vmap_jit_and_loop_agree(track):
    rng = np.random.default_rng(3)
    X = jnp.asarray(rng.uniform(-5, 25, 1000))
    Y = jnp.asarray(rng.uniform(-2, 15, 1000))
    s_prev = jnp.asarray(rng.uniform(0, 80.48, 1000))
    s_v, e_v = jax.vmap(track.project)(X, Y)
    s_p, e_p = jax.jit(jax.vmap(lambda tr, x, y, sp: tr.project(x, y, sp), (None, 0, 0, 0)))(
        track, X, Y, s_prev
    )
    assert s_v.shape == e_v.shape == s_p.shape == (1000,)
    assert np.all(np.isfinite(s_v)) and np.all(np.isfinite(e_p))
    s_b, e_b = track.project(X, Y)  # broadcasting path
    np.testing.assert_array_equal(s_b, s_v)
    for i in range(5):
        s_i, e_i = track.project(X[i], Y[i])
        assert s_i.shape == () and float(s_i) == float(s_v[i]) and float(e_i) == float(e_v[i])
        s_i, e_i = track.project(X[i], Y[i], s_prev[i])
        np.testing.assert_allclose([s_i, e_i], [s_p[i], e_p[i]], atol=1e-12)


def test_arc_centre_is_not_nan(track):
    # Centre of the hairpin (segment 10) and of a stadium end.
    s0 = track.seg_s0[10]
    cx, cy = track.frenet_to_xy(s0, 1.5)
    for tr, x, y, r in ((track, cx, cy, 1.5), (stadium(), 10.0, 2.0, 2.0)):
        s, e_y = tr.project(x, y)
        assert np.isfinite(float(s)) and abs(abs(float(e_y)) - r) < 1e-9
        g = jax.grad(lambda p, tr=tr: tr.margin(p[0], p[1]))(jnp.array([x, y], dtype=jnp.float64))
        assert np.all(np.isfinite(g))


# --------------------------------------------------------------- user tracks
def test_stadium_closes_and_projects():
    tr = stadium()
    assert abs(float(tr.length) - (20 + 4 * math.pi)) < 1e-12
    assert abs(float(tr.total_turn) - 2 * math.pi) < 1e-12
    L = float(tr.length)
    # Outside the first end: centre (10, 2), radius 2.5 -> offset -0.5 (to the right).
    phi = np.linspace(-0.5 * np.pi + 1e-3, 0.5 * np.pi - 1e-3, 7)
    s, e_y = tr.project(10 + 2.5 * np.cos(phi), 2 + 2.5 * np.sin(phi))
    np.testing.assert_allclose(s, 10 + 2 * (phi + 0.5 * np.pi), atol=1e-12)
    np.testing.assert_allclose(e_y, -0.5, atol=1e-12)
    # Top straight runs in -X at y = 4; a point below it is to the left of travel.
    s, e_y = tr.project(5.0, 3.8)
    assert abs(float(s) - (15 + 2 * math.pi)) < 1e-12 and abs(float(e_y) - 0.2) < 1e-12
    # Across the start/finish line with s_prev on the other side.
    s, e_y = tr.project(0.01, 0.3, s_prev=L - 0.2)
    assert abs(float(s) - 0.01) < 1e-12 and abs(float(e_y) - 0.3) < 1e-12
    s, e_y = tr.project(*tr.frenet_to_xy(L - 0.01, -0.4), s_prev=0.2)
    assert abs(float(s) - (L - 0.01)) < 1e-12 and abs(float(e_y) + 0.4) < 1e-12
    # Nothing in the window near the point: falls back to the global answer.
    s, e_y = tr.project(5.0, 0.2, s_prev=15 + 2 * math.pi, window=1.0)
    assert abs(float(s) - 5.0) < 1e-12 and abs(float(e_y) - 0.2) < 1e-12


def test_track_from_dict_and_toml(tmp_path):
    spec = {
        "name": "stadium",
        "half_width": 0.5,
        "segments": [
            {"length": 10.0},
            {"radius": 2.0, "angle_deg": 180.0},
            {"length": 10.0, "curvature": 0.0},
            {"radius": 2.0, "angle_deg": 180.0},
        ],
    }
    tr = track_from_dict(spec)
    ref = stadium()
    assert isinstance(tr, Track) and tr.name == "stadium" and float(tr.half_width) == 0.5
    np.testing.assert_allclose(tr.seg_length, ref.seg_length, rtol=1e-15)
    np.testing.assert_allclose(tr.seg_kappa, ref.seg_kappa, rtol=1e-15)
    path = tmp_path / "oval.toml"
    corner = "[[segments]]\nlength = 3.0\n[[segments]]\nradius = 1.0\nangle_deg = 90.0\n"
    path.write_text("half_width = 0.6\n" + 4 * corner)  # a rounded square, 4 x (3 + pi/2) m
    tr = load_track(path)
    assert tr.name == "oval" and abs(float(tr.total_turn) - 2 * math.pi) < 1e-12
    assert abs(float(tr.length) - (12 + 2 * math.pi)) < 1e-12
    s, e_y = tr.project(1.0, -0.5)
    assert abs(float(s) - 1.0) < 1e-12 and abs(float(e_y) + 0.5) < 1e-12
    assert load_track("paper80").name == "paper80"


def test_invalid_tracks_raise():
    with pytest.raises(ValueError, match="closure error"):
        track_from_segments([9.0, 2 * math.pi, 10.0, 2 * math.pi], [0, 0.5, 0, 0.5])
    with pytest.raises(ValueError, match="heading error"):
        track_from_segments([10.0, 3.0, 10.0, 3.0], [0, 0.5, 0, 0.5])
    with pytest.raises(ValueError, match="positive"):
        track_from_segments([10.0, 0.0, 2 * math.pi], [0, 0, 0.5])
    with pytest.raises(ValueError, match="positive"):
        track_from_segments([10.0, -1.0], [0, 0])
    with pytest.raises(ValueError, match="segments"):
        track_from_dict({"name": "empty", "segments": []})
    with pytest.raises(ValueError, match="neither a known track name"):
        load_track("no_such_track")


# ------------------------------------------------- issue 12 items 13 and 17: bad input
RING = [{"radius": 2.0, "angle_deg": 90.0}] * 4


def test_unknown_and_non_numeric_keys_are_rejected():
    with pytest.raises(ValueError, match=r"track: unknown keys \['widht'\]"):
        track_from_dict({"widht": 2.0, "segments": RING})
    with pytest.raises(ValueError, match=r"segments\[1\]: give either"):
        track_from_dict({"segments": [RING[0], {**RING[0], "lenght": 1.0}, *RING[2:]]})
    with pytest.raises(ValueError, match=r"track\.half_width = 'wide' is not a number"):
        track_from_dict({"half_width": "wide", "segments": RING})
    with pytest.raises(ValueError, match=r"segments\[0\]\.length = None is not a number"):
        track_from_dict({"segments": [{"length": None}]})
    # A study config's top-level keys around a nested [track] table are not the track's.
    assert track_from_dict({"laps": 3, "track": {"segments": RING}}).num_segments == 4


def test_half_width_must_stay_inside_the_tightest_corner():
    spec = {"segments": RING, "half_width": 2.0}
    with pytest.raises(
        ValueError,
        match=r"half_width = 2 m must be below the smallest corner "
        r"radius, 2 m \(segment 0\)",
    ):
        track_from_dict(spec)
    with pytest.raises(ValueError, match=r"corner radius, 1\.5 m \(segment 10\)"):
        lengths, kappas = zip(*PAPER80_SEGMENTS, strict=True)
        track_from_segments(lengths, kappas, half_width=1.6)
    assert float(track_from_dict({**spec, "half_width": 1.99}).half_width) == 1.99


def test_closure_tol_is_capped():
    with pytest.raises(ValueError, match=r"closure_tol = 10\.0 must be in \(0, 0\.001\]"):
        track_from_segments([4.0], [0.0], closure_tol=10.0)  # an open straight
    with pytest.raises(ValueError, match="closure_tol"):
        track_from_dict({"segments": RING, "closure_tol": 0.0})
    with pytest.raises(ValueError, match="closure error"):
        track_from_segments([4.0], [0.0], closure_tol=1e-3)
    assert track_from_dict({"segments": RING, "closure_tol": 1e-3}).num_segments == 4


def test_non_finite_points_give_nan(track):
    assert np.isnan(float(track.curvature(jnp.nan)))
    assert np.isnan(float(track.curvature(jnp.inf)))
    np.testing.assert_array_equal(track.curvature(jnp.asarray([5.0, jnp.nan])), [0.0, jnp.nan])
    for X, Y in ((jnp.inf, 0.0), (0.0, -jnp.inf), (jnp.nan, 1.0)):
        s, e_y = track.project(X, Y)
        assert np.isnan(float(s)) and np.isnan(float(e_y))
        s, e_y = track.project(X, Y, s_prev=3.0)
        assert np.isnan(float(s)) and np.isnan(float(e_y))
        assert np.isnan(float(track.margin(X, Y)))


def test_load_track_messages(tmp_path):
    with pytest.raises(ValueError) as err:
        load_track("nonexistent")
    assert str(err.value) == (
        "'nonexistent' is neither a known track name (paper80, stadium) nor a file"
    )
    with pytest.raises(ValueError, match="'missing.toml' is neither a known track name"):
        load_track("missing.toml")
    with pytest.raises(ValueError, match="is a directory, not a track file"):
        load_track(tmp_path)
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\n[[segments]]\nlength = \n')
    with pytest.raises(ValueError) as err:
        load_track(bad)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"track file {str(bad)!r}, line 3, column 10:")
    assert "invalid TOML" in msg
    typo = tmp_path / "typo.toml"
    typo.write_text("widht = 2.0\n" + 4 * "[[segments]]\nradius = 2.0\nangle_deg = 90.0\n")
    with pytest.raises(ValueError, match=rf"track file {str(typo)!r}: track: unknown keys"):
        load_track(typo)
    # A track file need not end in .toml.
    plain = tmp_path / "ring.track"
    plain.write_text(4 * "[[segments]]\nradius = 2.0\nangle_deg = 90.0\n")
    assert load_track(plain).name == "ring"
