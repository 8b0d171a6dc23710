"""Issue 11 item 4 (track side): friction maps mu(s) on a track, their data and evaluation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrift.track import (
    describe_friction,
    friction_map_table,
    load_track,
    paper80,
    track_from_dict,
)
from jaxdrift.track.library import STADIUM

# Compiled once per map layout (P, Q); every test below reuses these.
friction_jit = jax.jit(lambda tr, s, mu: tr.friction(s, mu))
friction_vmap = jax.jit(jax.vmap(lambda tr, s, mu: tr.friction(s, mu), in_axes=(None, 0, None)))
friction_vmap_mu = jax.jit(jax.vmap(lambda tr, s, mu: tr.friction(s, mu), in_axes=(None, 0, 0)))

# An awkward base value: exactness must not depend on a "nice" float.
MU = 0.1 + 0.2


@pytest.fixture(scope="module")
def track():
    return paper80()


@pytest.fixture(scope="module")
def s_grid(track):
    L = float(track.length)
    joints = np.asarray(track.seg_s0)
    s = np.concatenate([np.linspace(-L, 2 * L, 301), joints, [0.0, L, L - 1e-12, 58.0, 68.0]])
    return jnp.asarray(s)


def all_ways(tr, s, mu, eager=False):
    """friction() under jit, under vmap over s, and (op by op, slow) at a few points."""
    out = [np.asarray(friction_jit(tr, s, mu)), np.asarray(friction_vmap(tr, s, mu))]
    if eager:
        out.append(np.array([float(tr.friction(si, mu)) for si in np.asarray(s)[::150]]))
    return out


def test_track_without_map_is_unchanged(track, s_grid):
    assert not track.has_friction_map
    assert track.friction(12.0, MU) is MU  # the very object, nothing computed
    assert np.all(friction_vmap(track, s_grid, MU) == MU)
    mapped = track.with_friction([(58.0, 68.0, 0.6)], profile=([0.0, 40.0], [0.9, 0.7]))
    assert mapped.has_friction_map and not mapped.with_friction().has_friction_map
    # The geometry services ignore the map: bit for bit the same answers.
    for method in ("centerline", "heading", "curvature", "tangent"):
        np.testing.assert_array_equal(
            getattr(mapped, method)(s_grid), getattr(track, method)(s_grid)
        )
    X, Y = track.frenet_to_xy(s_grid, 0.3)
    np.testing.assert_array_equal(mapped.project(X, Y), track.project(X, Y))


def test_constant_map_equals_scalar_bit_for_bit(track, s_grid):
    L = float(track.length)
    maps = {
        "whole-lap patch": track.with_friction([(0.0, L, MU)]),
        "whole-lap patch from the rounded length": track.with_friction([(0.0, 80.48, MU)]),
        "wrapping whole lap": track.with_friction([(30.0, 0.0, MU), (0.0, 30.0, MU)]),
        "constant profile": track.with_friction(profile=([0.0, 20.0, 50.0], [MU, MU, MU])),
        "one-knot profile": track.with_friction(profile=([7.0], [MU])),
        "patch over equal profile": track.with_friction(
            [(58.0, 68.0, MU)], profile=([0.0, 33.3], [MU, MU])
        ),
    }
    for i, (label, tr) in enumerate(maps.items()):
        for out in all_ways(tr, s_grid, MU, eager=i in (0, 3)):
            assert np.all(out == MU), label
    # A batch of base values (one per instance) through a constant profile of that value
    # is not constant; through patches that miss every s, each instance keeps its own.
    mus = jnp.asarray(np.linspace(0.3, 1.1, s_grid.shape[0]))
    tr = track.with_friction([(58.0, 58.5, 0.2)])
    s_far = jnp.full(s_grid.shape, 10.0)
    assert np.all(np.asarray(friction_vmap_mu(tr, s_far, mus)) == np.asarray(mus))


def test_patches_override_in_order_and_wrap(track):
    L = float(track.length)
    tr = track.with_friction([(58.0, 68.0, 0.6), (60.0, 62.0, 0.4), (79.0, 1.5, 0.3)])
    s = jnp.asarray(
        [
            57.999,
            58.0,
            59.0,
            60.0,
            61.9,
            62.0,
            67.99,
            68.0,
            78.9,
            79.0,
            L - 1e-9,
            0.0,
            1.49,
            1.5,
            79.5 - L,
            59.0 + 3 * L,
        ]
    )
    want = [MU, 0.6, 0.6, 0.4, 0.4, 0.6, 0.6, MU, MU, 0.3, 0.3, 0.3, 0.3, MU, 0.3, 0.6]
    np.testing.assert_array_equal(friction_vmap(tr, s, MU), want)
    np.testing.assert_array_equal(friction_jit(tr, s, MU), want)
    # Same layout, other values: no recompilation.
    n = friction_vmap._cache_size()
    other = track.with_friction([(10.0, 20.0, 0.5), (12.0, 13.0, 0.9), (70.0, 2.0, 0.8)])
    assert float(friction_vmap(other, s.at[0].set(12.5), MU)[0]) == 0.9
    assert friction_vmap._cache_size() == n


def test_profile_is_linear_and_periodic(track):
    L = float(track.length)
    tr = track.with_friction(profile=([10.0, 30.0, 60.0], [1.0, 0.6, 0.8]))
    s = jnp.asarray([10.0, 20.0, 30.0, 45.0, 60.0, 70.0, L, 5.0, 10.0 + L, -5.0])
    gap = L - 60.0 + 10.0  # from the last knot round to the first
    want = [1.0, 0.8, 0.6, 0.7, 0.8, 0.8 + 0.2 * 10.0 / gap, 0.8 + 0.2 * (L - 60.0) / gap,
            0.8 + 0.2 * (L - 55.0) / gap, 1.0, 0.8 + 0.2 * (L - 65.0) / gap]  # fmt: skip
    np.testing.assert_allclose(friction_vmap(tr, s, MU), want, rtol=0, atol=1e-15)
    # A knot at s = L is the knot at 0 of the next lap.
    a = track.with_friction(profile=([0.0, 40.0, L], [0.9, 0.7, 0.9]))
    b = track.with_friction(profile=([0.0, 40.0], [0.9, 0.7]))
    c = track.with_friction(profile=([20.0, 40.0, L], [0.8, 0.7, 0.9]))
    d = track.with_friction(profile=([0.0, 20.0, 40.0], [0.9, 0.8, 0.7]))
    s = jnp.linspace(0.0, 2 * L, 97)
    np.testing.assert_array_equal(friction_vmap(a, s, MU), friction_vmap(b, s, MU))
    np.testing.assert_array_equal(friction_vmap(c, s, MU), friction_vmap(d, s, MU))
    # Patches override the profile, the profile replaces the base value.
    e = track.with_friction([(45.0, 50.0, 0.2)], profile=([0.0, 40.0], [0.9, 0.7]))
    out = friction_vmap(e, jnp.asarray([20.0, 47.0]), MU)
    np.testing.assert_allclose(out, [0.8, 0.2], atol=1e-15)


def test_non_finite_s_gives_nan(track):
    tr = track.with_friction([(0.0, float(track.length), 0.7)])
    out = friction_vmap(tr, jnp.asarray([jnp.nan, jnp.inf, -jnp.inf, 1.0]), MU)
    assert np.all(np.isnan(out[:3])) and float(out[3]) == 0.7


def test_toml_and_dict_friction(tmp_path, track):
    text = (
        'name = "sticky"\n'
        "[[segments]]\nlength = 4.0\n[[segments]]\nradius = 1.5\nangle_deg = 180.0\n"
        "[[segments]]\nlength = 4.0\n[[segments]]\nradius = 1.5\nangle_deg = 180.0\n"
        "[[friction]]\ns_start = 2.0\ns_end = 3.0\nmu = 0.6\n"
        "[[friction]]\ns_start = 16.0\ns_end = 1.0\nmu = 0.5\n"
        "[friction_profile]\ns = [0.0, 8.0]\nmu = [0.9, 0.7]\n"
    )
    path = tmp_path / "sticky.toml"
    path.write_text(text)
    tr = load_track(path)
    want = track_from_dict(STADIUM).with_friction(
        [(2.0, 3.0, 0.6), (16.0, 1.0, 0.5)], profile=([0.0, 8.0], [0.9, 0.7])
    )
    for leaf in ("fr_s_start", "fr_s_end", "fr_mu", "fr_prof_s", "fr_prof_mu", "seg_length"):
        np.testing.assert_array_equal(getattr(tr, leaf), getattr(want, leaf))
    table = friction_map_table(tr)
    assert table["patches"][1] == {"s_start": 16.0, "s_end": 1.0, "mu": 0.5, "wraps": True}
    assert table["profile"] == [{"s": 0.0, "mu": 0.9}, {"s": 8.0, "mu": 0.7}]
    assert describe_friction(tr) == (
        "friction: profile of 2 knots, mu 0.7-0.9; patch 2-3 m mu 0.6; patch 16-1 m mu 0.5"
    )
    assert describe_friction(track) == "friction: uniform (base mu)"
    assert friction_map_table(track) == {"patches": [], "profile": []}


def _spec(**extra):
    return {**STADIUM, **extra}


@pytest.mark.parametrize(
    "extra,match",
    [
        (
            {"friction": [{"s_start": 1.0, "s_end": 2.0, "mu": 0.5, "mu_": 1}]},
            r"friction\[0\]: unknown keys \['mu_'\]",
        ),
        ({"friction": [{"s_start": 1.0, "s_end": 2.0}]}, r"friction\[0\]: missing keys \['mu'\]"),
        (
            {"friction": [{"s_start": 1.0, "s_end": 2.0, "mu": -0.1}]},
            r"friction\[0\]\.mu = -0\.1 must be positive",
        ),
        (
            {"friction": [{"s_start": 1.0, "s_end": 2.0, "mu": math.inf}]},
            r"friction\[0\]\.mu = inf must be finite",
        ),
        (
            {
                "friction": [
                    {"s_start": 1.0, "s_end": 2.0, "mu": 0.5},
                    {"s_start": 1.0, "s_end": 99.0, "mu": 0.5},
                ]
            },
            r"friction\[1\]\.s_end = 99\.0 m is outside the lap \[0, 17\.42",
        ),
        (
            {"friction": [{"s_start": -1.0, "s_end": 2.0, "mu": 0.5}]},
            r"friction\[0\]\.s_start = -1\.0 m is outside",
        ),
        ({"friction": [{"s_start": 3.0, "s_end": 3.0, "mu": 0.5}]}, r"friction\[0\].*ambiguous"),
        (
            {"friction": [{"s_start": "a", "s_end": 3.0, "mu": 0.5}]},
            r"friction\[0\]\.s_start = 'a' is not a number",
        ),
        ({"friction": {"s_start": 1.0}}, r"friction: expected a list"),
        (
            {"friction_profile": {"s": [0.0, 5.0, 4.0], "mu": [1.0, 0.8, 0.9]}},
            r"friction_profile\.s must be strictly increasing",
        ),
        (
            {"friction_profile": {"s": [0.0, 5.0], "mu": [1.0, 0.8, 0.9]}},
            r"friction_profile\.s and friction_profile\.mu must be 1-D lists of one equal",
        ),
        (
            {"friction_profile": {"s": [0.0, 5.0], "mu": [1.0, 0.0]}},
            r"friction_profile\.mu = \[1\.0, 0\.0\] must be positive",
        ),
        (
            {"friction_profile": {"s": [0.0, 30.0], "mu": [1.0, 0.9]}},
            r"friction_profile\.s\[1\] = 30\.0 m is outside the lap",
        ),
        (
            {"friction_profile": {"s": [0.0], "mu": [1.0], "ds": 1.0}},
            r"friction_profile: unknown keys \['ds'\]",
        ),
        (
            {"friction_profile": {"s": [0.0, 17.42477796076938], "mu": [1.0, 0.9]}},
            r"friction_profile: the knot at s = L .* must repeat",
        ),
    ],
)
def test_bad_friction_maps_name_the_key(extra, match):
    with pytest.raises(ValueError, match=match):
        track_from_dict(_spec(**extra))


def test_api_errors_name_the_argument(track):
    with pytest.raises(ValueError, match=r"patches\[0\]\.mu = 0\.0 must be positive"):
        track.with_friction([(1.0, 2.0, 0.0)])
    with pytest.raises(ValueError, match=r"patches\[0\] = \(1\.0, 2\.0\): expected"):
        track.with_friction([(1.0, 2.0)])
    with pytest.raises(ValueError, match=r"profile\.s must be strictly increasing"):
        track.with_friction(profile=([0.0, 0.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match=r"profile must be a pair"):
        track.with_friction(profile=[0.0, 1.0, 2.0])


def test_a_track_file_may_borrow_a_named_geometry(tmp_path):
    from jaxdrift.track import load_track, paper80

    path = tmp_path / "p.toml"
    path.write_text(
        'name = "p80_patch"\nbase = "paper80"\n[[friction]]\n'
        "s_start = 59.5\ns_end = 66.0\nmu = 0.6\n"
    )
    t, ref = load_track(path), paper80()
    assert t.name == "p80_patch" and t.has_friction_map and not ref.has_friction_map
    for f in ("seg_length", "seg_kappa", "seg_x0", "half_width", "length"):
        np.testing.assert_array_equal(getattr(t, f), getattr(ref, f))
    assert float(t.friction(60.0, 1.0)) == 0.6 and float(t.friction(10.0, 1.0)) == 1.0
    path.write_text('base = "paper80"\nhalf_width = 0.5\n')
    with pytest.raises(ValueError, match="base"):
        load_track(path)
    path.write_text('base = "monza"\n')
    with pytest.raises(ValueError, match="monza"):
        load_track(path)
