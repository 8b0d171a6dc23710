"""Reachability ratio, grip speed and the attainable-speed bound (SPEC section 5)."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

import jaxdrift
from jaxdrift.analysis import reachability as rc

G = 9.81
HAIRPIN = 2.0 / 3.0


@pytest.fixture(scope="module")
def track():
    return jaxdrift.paper80()


@pytest.fixture(scope="module")
def bound(track, vehicle):
    return rc.attainable_speed_bound(track, vehicle, v_entry=0.5)


def test_hand_values():
    lam = rc.lateral_demand(2.9, HAIRPIN, 0.6, G)
    assert float(lam) == pytest.approx(2.9**2 / 1.5 / (0.6 * 9.81), rel=1e-14)
    assert float(lam) == pytest.approx(0.952543, abs=1e-6)
    v_grip = rc.grip_speed(HAIRPIN, 0.6, G)
    assert float(v_grip) == pytest.approx(math.sqrt(0.6 * 9.81 * 1.5), rel=1e-14)
    assert float(v_grip) == pytest.approx(2.97136, abs=1e-5)
    R = rc.reachability_ratio(2.9, HAIRPIN, 0.6, G)
    assert float(R) == pytest.approx(2.9 / math.sqrt(0.6 * 9.81 * 1.5), rel=1e-14)
    assert float(R) ** 2 == pytest.approx(float(lam), rel=1e-13)


def test_unit_ratio_at_grip_speed_and_straights():
    mu = jnp.linspace(0.4, 1.2, 9)[:, None]
    kappa = jnp.array([[-2.0, -0.5, 0.1, HAIRPIN, 1.0]])
    R = rc.reachability_ratio(rc.grip_speed(kappa, mu, G), kappa, mu, G)
    np.testing.assert_allclose(R, 1.0, rtol=1e-14)
    mu = mu[:, 0]
    np.testing.assert_allclose(rc.unit_contour_speed(mu, HAIRPIN), rc.grip_speed(HAIRPIN, mu))
    assert float(rc.reachability_ratio(5.0, 0.0, 0.6)) == 0.0
    assert float(rc.lateral_demand(5.0, 0.0, 0.6)) == 0.0
    assert math.isinf(float(rc.grip_speed(0.0, 0.6)))
    assert jnp.isfinite(jax.grad(rc.grip_speed)(0.0, 0.6))


def test_grids_monotonic_in_mu():
    mu = jnp.linspace(0.4, 1.2, 17)
    kappa = jnp.linspace(0.0, 1.0, 11)
    R = rc.ratio_grid(mu, kappa, 2.9)
    assert R.shape == (17, 11)
    np.testing.assert_array_equal(R[:, 0], 0.0)
    assert bool(jnp.all(jnp.diff(R[:, 1:], axis=0) < 0.0))  # more friction, less reachable
    assert bool(jnp.all(jnp.diff(R, axis=1) > 0.0))  # tighter corner, more reachable
    v = jnp.linspace(2.0, 4.0, 21)
    Rv = rc.ratio_grid_mu_v(mu, v, HAIRPIN)
    assert Rv.shape == (17, 21)
    assert bool(jnp.all(jnp.diff(Rv, axis=0) < 0.0)) and bool(jnp.all(jnp.diff(Rv, axis=1) > 0))
    np.testing.assert_allclose(Rv[3, 7], rc.reachability_ratio(v[7], HAIRPIN, mu[3]), rtol=1e-15)


def _drive_rhs(vp):
    # Independent numpy transcription of eqs. (5)-(6) at full drive, as d(v^2)/ds.
    p = {
        k: float(getattr(vp, k))
        for k in ("mu", "m", "g", "F_d_max", "P_max", "v_eps", "c_rr", "c_d", "v_rr")
    }

    def rhs(s, w):
        v = math.sqrt(max(w[0], 0.0))
        F = min(p["F_d_max"], p["P_max"] / max(v, p["v_eps"]), p["mu"] * p["m"] * p["g"])
        a = F - p["c_rr"] * p["m"] * p["g"] * math.tanh(v / p["v_rr"]) - p["c_d"] * v * v
        return [2.0 * a / p["m"]]

    return rhs


def test_straight_matches_ode(track, vehicle, bound):
    seg_end = float(track.seg_length[0])  # start/finish straight, 18.6 m
    s = np.asarray(bound.s)
    on = s <= seg_end + 1e-12  # the last node is the joint, capped by the corner
    sol = solve_ivp(
        _drive_rhs(vehicle),
        (0.0, seg_end),
        [0.5**2],
        t_eval=s[on],
        rtol=1e-11,
        atol=1e-12,
        method="LSODA",
    )
    v_ref = np.sqrt(sol.y[0])
    np.testing.assert_allclose(np.asarray(bound.v_forward)[on][:-1], v_ref[:-1], rtol=2e-6)
    assert float(bound.v_forward[int(on.sum()) - 1]) == pytest.approx(
        float(bound.seg_v_grip[1]), rel=1e-12
    )
    # The corner after it is entered at the straight's reach (its own grip cap not applied).
    assert float(bound.seg_v_entry[1]) == pytest.approx(v_ref[-1], rel=2e-6)


def test_braking_matches_closed_form(track, vehicle, bound):
    # Into the hairpin: m v dv/ds = -(F_b + c_rr m g) - c_d v^2 (tanh = 1 above 1 m/s),
    # so v^2(d) = (v_c^2 + A/B) exp(2 B d) - A/B at distance d before the corner.
    k = 10
    s0 = float(track.seg_s0[k])
    v_c = float(rc.grip_speed(track.seg_kappa[k], vehicle.mu, vehicle.g))
    m, g = float(vehicle.m), float(vehicle.g)
    A = (min(float(vehicle.F_b_max), float(vehicle.mu) * m * g) + float(vehicle.c_rr) * m * g) / m
    B = float(vehicle.c_d) / m
    s = np.asarray(bound.s)
    zone = (s > s0 - 3.0) & (s <= s0)
    d = s0 - s[zone]
    v_ref = np.sqrt((v_c**2 + A / B) * np.exp(2.0 * B * d) - A / B)
    np.testing.assert_allclose(np.asarray(bound.v_backward)[zone], v_ref, rtol=1e-8)


def test_bound_respects_grip_on_corners(track, vehicle, bound):
    s = np.asarray(bound.s)
    mid = 0.5 * (s[1:] + s[:-1])
    v_grip = np.asarray(rc.grip_speed(track.curvature(mid), vehicle.mu, vehicle.g))
    vb = np.asarray(bound.v_bound)
    assert np.all(vb[1:] <= v_grip * (1 + 1e-12)) and np.all(vb[:-1] <= v_grip * (1 + 1e-12))
    assert np.all(vb <= 10.0) and np.all(vb > 0.0)
    # The hairpin is driven at its grip speed and reachable from the straight before it.
    k = rc.critical_segment(track)
    assert k == 10
    assert float(bound.v_bound[int(np.argmin(np.abs(s - float(track.seg_s0[k]))))]) == (
        pytest.approx(float(bound.seg_v_grip[k]), rel=1e-12)
    )
    assert float(bound.seg_ratio[k]) > 1.0
    np.testing.assert_array_equal(np.asarray(bound.seg_ratio)[np.asarray(track.seg_kappa) == 0], 0)


def test_vmap_over_mu_equals_loop(track, vehicle):
    mu = jnp.array([0.4, 0.6, 0.9, 1.2])
    batched = rc.speed_bound_over_mu(track, vehicle, mu, v_entry=1.0, ds=0.05)
    vp_b = jaxdrift.VehicleParams(mu=mu)
    in_axes = jaxdrift.params.in_axes_of(vp_b)
    direct = jax.vmap(
        lambda p: rc.attainable_speed_bound(track, p, 1.0, ds=0.05), in_axes=(in_axes,)
    )(vp_b)
    for i, m in enumerate(mu):
        one = rc.attainable_speed_bound(track, jaxdrift.VehicleParams(mu=m), 1.0, ds=0.05)
        for name in ("v_bound", "seg_v_entry", "seg_ratio"):
            np.testing.assert_allclose(getattr(batched, name)[i], getattr(one, name), rtol=1e-12)
            np.testing.assert_allclose(getattr(direct, name)[i], getattr(one, name), rtol=1e-12)
    # mu enters through v_grip (and the traction limit, active at mu = 0.4).
    assert bool(jnp.all(jnp.diff(batched.seg_v_grip[:, 10]) > 0.0))
    assert not np.allclose(batched.v_forward[0, :200], batched.v_forward[1, :200])


def _fake_run(track, mu=0.6, n_laps=4, T=420):
    """A run-shaped dataset: laps at 60..95 % of the bound, padded like run_to_dataset."""
    vp = jaxdrift.VehicleParams(mu=mu)
    b = rc.attainable_speed_bound(track, vp, 1.0, ds=0.05)
    s_b, v_b = np.asarray(b.s), np.asarray(b.v_bound)
    v = np.full((n_laps, T), np.nan)
    s = np.full((n_laps, T), np.nan)
    valid = np.zeros((n_laps, T), bool)
    for i, frac in enumerate(np.linspace(0.6, 1.0, n_laps)):
        n = T - 40 * (i % 2)
        s[i, :n] = np.linspace(0.0, float(track.length), n, endpoint=False)
        v[i, :n] = frac * np.interp(s[i, :n], s_b, v_b)
        valid[i, :n] = True
    cfg = {"vehicle": {"mu": mu, "g": G}, "controller": {"v_max": 10.0}}
    return xr.Dataset(
        {
            "v": (("lap", "step"), v),
            "s": (("lap", "step"), s),
            "valid": (("lap", "step"), valid),
            "accepted": (("lap",), np.ones(n_laps, bool)),
            "event": (("lap",), np.array(["G"] * n_laps)),
        },
        coords={"lap": np.arange(1, n_laps + 1), "step": np.arange(T)},
        attrs={"mu": mu, "config": json.dumps(cfg)},
    )


def test_run_reachability(track):
    ds = _fake_run(track)
    rds = rc.run_reachability(ds, track, ds_bound=0.05)
    assert rds["R"].dims == ("lap", "step") and rds["R_max"].dims == ("lap", "corner")
    assert rds["R"].attrs["units"] == "1" and rds["corner_v_grip"].attrs["units"] == "m/s"
    valid = ds["valid"].values
    assert np.all(np.isnan(rds["R"].values[~valid]))
    v, s = ds["v"].values[valid], ds["s"].values[valid]
    kappa = np.asarray(track.curvature(s))
    np.testing.assert_allclose(rds["R"].values[valid], v * np.sqrt(np.abs(kappa) / (0.6 * G)))
    np.testing.assert_allclose(rds["Lambda_y"].values[valid], v**2 * np.abs(kappa) / (0.6 * G))
    np.testing.assert_array_equal(rds["corner"].values, np.flatnonzero(track.seg_kappa != 0.0))
    # Last lap at 100 % of the bound: the hairpin is at R = 1, earlier laps below.
    hp = rds["R_max"].sel(corner=10).values
    assert hp[-1] == pytest.approx(1.0, abs=0.02) and np.all(np.diff(hp) > 0)
    assert rds.attrs["critical_corner"] == 10
    assert float(rds["R_bound"].sel(corner=10)) > 1.0


def test_plots_return_artists(track):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.plotting import reachability as pr

    rds = rc.run_reachability(_fake_run(track), track, ds_bound=0.05)
    fig, ax, art = pr.plot_ratio_map_run(rds, track)
    assert art["mesh"] is not None and len(art["corner_lines"]) == 4
    assert ax.get_xlabel() == "arc length s (m)"
    mu = jnp.linspace(0.4, 1.2, 41)
    kappa = jnp.linspace(0.05, 1.0, 40)
    fig2, ax2, art2 = pr.plot_ratio_grid(mu, kappa, rc.ratio_grid(mu, kappa, 2.9), v_att=2.9)
    assert art2["unit_contour"] is not None and "(1/m)" in ax2.get_ylabel()
    v = jnp.linspace(2.0, 4.0, 41)
    fig3, ax3, art3 = pr.plot_unit_contour(
        mu, v, rc.ratio_grid_mu_v(mu, v, HAIRPIN), v_marks=(2.9, 3.04)
    )
    assert art3["unit_contour"] is not None and "0.667" in ax3.get_title()
    assert len(art3["marks"]) == 4
    for f in (fig, fig2, fig3):
        f.canvas.draw()
        plt.close(f)
