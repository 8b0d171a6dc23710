"""Boundary reachability: lateral demand, grip speed and ``R = v_att / v_grip`` (paper
Sec. 3.3, SPEC section 5).

(Over 300 lines: one concept, whose analytic maps and run-based maps share the same
speed-bound helpers.)

The three ratio functions are written for one instance and broadcast elementwise; the grid
helpers vmap them. ``attainable_speed_bound`` is the propulsion/brake-limited speed profile
of eqs. (5)-(6) along a track, and ``run_reachability`` evaluates the ratios on a stored
run (``run_to_dataset``) with the achieved closed-loop speed as ``v_att``.
"""

from __future__ import annotations

import json
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxdrift.params import G_MPS2, VehicleParams
from jaxdrift.track.geometry import Track
from jaxdrift.vehicle.plant import longitudinal_accel, longitudinal_force

_FULL_CMD = 1e6  # m/s^2: a command no force limit lets through, i.e. full drive / full brake


# ------------------------------------------------------------------ one instance
def lateral_demand(v, kappa, mu, g=G_MPS2):
    """Normalised steady lateral demand ``Lambda_y = v^2 |kappa| / (mu g)`` (eq. demand).

    Args: speed ``v`` [m/s], curvature ``kappa`` [1/m], friction ``mu`` [1], gravity ``g``
    [m/s^2]; any broadcastable shapes. Returns ``Lambda_y`` [1] (0 on straights).
    """
    return v * v * jnp.abs(kappa) / (mu * g)


def grip_speed(kappa, mu, g=G_MPS2):
    """Ideal steady grip speed ``v_grip = sqrt(mu g / |kappa|)`` [m/s] (eq. grip_speed).

    ``inf`` on a straight (``kappa = 0``); the guarded division keeps gradients finite.
    """
    k = jnp.abs(kappa)
    straight = k == 0.0
    return jnp.where(straight, jnp.inf, jnp.sqrt(mu * g / jnp.where(straight, 1.0, k)))


def reachability_ratio(v_att, kappa, mu, g=G_MPS2):
    """Boundary reachability ratio ``R = v_att / v_grip`` [1]; 0 on straights.

    Written as ``v_att sqrt(|kappa| / (mu g))`` so a straight needs no special case; with
    ``v_att = v`` it equals ``sqrt(Lambda_y)``.
    """
    return v_att * jnp.sqrt(jnp.abs(kappa) / (mu * g))


def critical_segment(track: Track) -> int:
    """Index of the segment of largest |curvature| (the hairpin on ``paper80``)."""
    return int(np.argmax(np.abs(np.asarray(track.seg_kappa))))


# ------------------------------------------------------------------ grid helpers
def ratio_grid(mu, kappa, v_att, g=G_MPS2):
    """``R`` over a friction x curvature grid: ``mu (M,)``, ``kappa (K,)`` -> ``(M, K)``."""
    row = jax.vmap(reachability_ratio, in_axes=(None, 0, None, None))
    return jax.vmap(row, in_axes=(None, None, 0, None))(v_att, kappa, mu, g)


def ratio_grid_mu_v(mu, v_att, kappa, g=G_MPS2):
    """``R`` over a friction x attainable-speed grid: ``mu (M,)``, ``v_att (V,)`` -> ``(M, V)``."""
    row = jax.vmap(reachability_ratio, in_axes=(0, None, None, None))
    return jax.vmap(row, in_axes=(None, None, 0, None))(v_att, kappa, mu, g)


def unit_contour_speed(mu, kappa, g=G_MPS2):
    """Attainable speed [m/s] at which ``R = 1`` for each ``mu`` (that is, ``v_grip(mu)``)."""
    return jax.vmap(grip_speed, in_axes=(None, 0, None))(kappa, jnp.atleast_1d(mu), g)


# ------------------------------------------------------- attainable-speed bound
class SpeedGrid(NamedTuple):
    """Arc-length grid with a node on every segment joint (``n`` intervals, ``S`` segments).

    ``s (n+1,)`` node arc lengths [m]; ``h (n,)`` interval lengths [m]; ``kappa (n,)``
    interval curvature [1/m]; ``seg_node (S,)`` node index of each segment's start.
    """

    s: jax.Array
    h: jax.Array
    kappa: jax.Array
    seg_node: jax.Array


class SpeedBoundResult(NamedTuple):
    """Output of :func:`attainable_speed_bound` (all speeds in m/s).

    ``s (n+1,)`` [m]; ``v_bound (n+1,)`` = min(forward, backward), never above ``v_grip``
    on a corner; ``seg_v_entry (S,)`` speed reachable at each segment's entry from the
    previous corner's (grip-capped) exit along the preceding straight, *not* capped by the
    segment's own grip speed; ``seg_v_grip (S,)`` (inf on straights); ``seg_ratio (S,)`` =
    ``seg_v_entry / seg_v_grip`` (0 on straights); ``v_forward``, ``v_backward``, ``v_cap``
    ``(n+1,)`` the drive pass, the braking pass and the cap ``min(v_max, v_grip)``.
    """

    s: jax.Array
    v_bound: jax.Array
    seg_v_entry: jax.Array
    seg_v_grip: jax.Array
    seg_ratio: jax.Array
    v_forward: jax.Array
    v_backward: jax.Array
    v_cap: jax.Array


def speed_grid(track: Track, ds: float = 0.01) -> SpeedGrid:
    """Grid of at most ``ds`` [m] steps whose nodes include every segment joint.

    Needs a concrete track (its segment table fixes the grid's size); ``vmap`` over
    vehicle parameters with the track closed over is fine.
    """
    lengths = np.asarray(track.seg_length, dtype=np.float64)
    kappas = np.asarray(track.seg_kappa, dtype=np.float64)
    counts = np.maximum(np.ceil(lengths / ds - 1e-9), 1).astype(np.int64)
    h = np.repeat(lengths / counts, counts)
    s = np.concatenate([[0.0], np.cumsum(h)])
    seg_node = np.concatenate([[0], np.cumsum(counts)[:-1]])
    f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731
    return SpeedGrid(f64(s), f64(h), f64(np.repeat(kappas, counts)), jnp.asarray(seg_node))


def _rk4_v2(w, h, accel):
    """One RK4 step in distance of ``d(v^2)/ds = 2 a(v)``; ``w = v^2`` stays >= 0."""
    f = lambda w_: 2.0 * accel(jnp.sqrt(jnp.maximum(w_, 0.0)))  # noqa: E731
    k1 = f(w)
    k2 = f(w + 0.5 * h * k1)
    k3 = f(w + 0.5 * h * k2)
    k4 = f(w + h * k3)
    return jnp.maximum(w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), 0.0)


def drive_accel(v, vp: VehicleParams):
    """Acceleration [m/s^2] at full drive: eq. (5) drive/power/traction limit minus eq. (6)
    rolling resistance and drag."""
    return longitudinal_accel(longitudinal_force(_FULL_CMD, v, vp), v, vp)


def brake_decel(v, vp: VehicleParams):
    """Deceleration [m/s^2] (positive) at full brake: brake/traction limit plus resistance."""
    return -longitudinal_accel(longitudinal_force(-_FULL_CMD, v, vp), v, vp)


@jax.jit
def speed_bound_on_grid(grid: SpeedGrid, vp: VehicleParams, v_entry, v_max) -> SpeedBoundResult:
    """:func:`attainable_speed_bound` on a prepared grid; jitted, one instance (vmap it).

    ``v_entry`` (speed at ``s = 0``) and ``v_max`` are traced, so changing them, or ``mu``,
    never recompiles.
    """
    g_int = grip_speed(grid.kappa, vp.mu, vp.g)  # (n,) per interval
    # A node is capped by the grip speed of both intervals it touches (periodic at s = 0).
    v_cap = jnp.minimum(v_max, jnp.minimum(jnp.roll(g_int, 1), g_int))
    v_cap = jnp.concatenate([v_cap, v_cap[:1]])  # (n+1,), node n is node 0 one lap on
    drive = lambda v: drive_accel(v, vp)  # noqa: E731
    brake = lambda v: brake_decel(v, vp)  # noqa: E731

    def forward(v, xs):
        h, cap_next, grip_left = xs
        free = jnp.sqrt(_rk4_v2(v * v, h, drive))
        # Speed arriving at the next node: capped by the interval just driven, not yet by
        # the one that starts there (that is the corner-entry speed).
        arrival = jnp.minimum(jnp.minimum(free, v_max), grip_left)
        return jnp.minimum(arrival, cap_next), (jnp.minimum(arrival, cap_next), arrival)

    v0 = jnp.minimum(v_entry, v_cap[0])
    _, (v_fwd, arrival) = jax.lax.scan(forward, v0, (grid.h, v_cap[1:], g_int))
    v_forward = jnp.concatenate([v0[None], v_fwd])
    arrival = jnp.concatenate([jnp.minimum(v_entry, v_max)[None], arrival])

    # Braking pass over two laps backwards, so a corner just after the finish line is seen.
    def backward(v, xs):
        h, cap = xs
        v_new = jnp.minimum(cap, jnp.sqrt(_rk4_v2(v * v, h, brake)))
        return v_new, v_new

    h2 = jnp.concatenate([grid.h, grid.h])
    cap2 = jnp.concatenate([v_cap[:-1], v_cap])  # nodes 0 .. 2n
    _, v_bwd = jax.lax.scan(backward, cap2[-1], (h2, cap2[:-1]), reverse=True)
    v_backward = jnp.concatenate([v_bwd, cap2[-1:]])[: grid.s.shape[0]]

    seg_kappa = grid.kappa[grid.seg_node]
    seg_v_entry = arrival[grid.seg_node]
    return SpeedBoundResult(
        s=grid.s,
        v_bound=jnp.minimum(v_forward, v_backward),
        seg_v_entry=seg_v_entry,
        seg_v_grip=grip_speed(seg_kappa, vp.mu, vp.g),
        seg_ratio=reachability_ratio(seg_v_entry, seg_kappa, vp.mu, vp.g),
        v_forward=v_forward,
        v_backward=v_backward,
        v_cap=v_cap,
    )


def attainable_speed_bound(
    track: Track, vp: VehicleParams, v_entry, v_max=10.0, ds: float = 0.01
) -> SpeedBoundResult:
    """Propulsion/brake-limited speed profile along ``track`` (eqs. (5)-(6), SPEC section 5).

    The forward pass starts at ``v_entry`` [m/s] at ``s = 0`` and drives flat out with the
    drive/power/traction-limited force of eq. (5) minus the resistance of eq. (6),
    integrated in distance (RK4 in ``v^2``, steps of at most ``ds`` m). The backward pass
    brakes at ``min(F_b_max, mu m g)`` plus resistance. Every point is capped at ``v_max``
    and, on a corner, at the ideal steady grip speed ``v_grip = sqrt(mu g / |kappa|)``.

    ``seg_v_entry`` is "the bound given the preceding straight": for each corner, the speed
    reachable at its entry starting from the previous corner's exit speed (itself capped by
    that corner's ``v_grip``) and accelerating along the straight between them, not capped
    by the corner's own ``v_grip`` and ignoring the braking the corner would need. Its
    ratio ``seg_ratio = seg_v_entry / v_grip`` may exceed 1: the boundary is reachable.
    ``v_bound`` is the feasible profile ``min(forward, backward)``.

    Depends on ``mu`` through the traction limit ``mu m g`` and ``v_grip``; vmap over
    ``vp`` works with the track closed over (see :func:`speed_bound_over_mu`).
    """
    grid = speed_grid(track, ds)
    f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731
    return speed_bound_on_grid(grid, vp, f64(v_entry), f64(v_max))


def speed_bound_over_mu(track: Track, vp: VehicleParams, mu, v_entry, v_max=10.0, ds=0.01):
    """:func:`attainable_speed_bound` for each friction in ``mu (M,)``; leaves ``(M, ...)``."""
    grid = speed_grid(track, ds)
    f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731

    def one(m):
        return speed_bound_on_grid(grid, _with_mu(vp, m), f64(v_entry), f64(v_max))

    return jax.vmap(one)(f64(mu))


def _with_mu(vp: VehicleParams, mu) -> VehicleParams:
    return eqx.tree_at(lambda p: p.mu, vp, mu)


# ------------------------------------------------------------------ stored runs
def _run_config(ds: xr.Dataset) -> dict:
    try:
        return json.loads(ds.attrs.get("config", "{}"))
    except (TypeError, ValueError):
        return {}


@jax.jit
def _sample_ratios(track: Track, v, s, valid, mu, g):
    kappa = track.curvature(jnp.where(valid, s, 0.0))
    seg = track.segment_index(jnp.where(valid, s, 0.0))
    nan = jnp.full_like(v, jnp.nan)
    lam = jnp.where(valid, lateral_demand(v, kappa, mu, g), nan)
    ratio = jnp.where(valid, reachability_ratio(v, kappa, mu, g), nan)
    return kappa, seg, lam, ratio


def run_reachability(
    ds: xr.Dataset, track: Track, mu=None, g=None, ds_bound: float = 0.01
) -> xr.Dataset:
    """``Lambda_y`` and ``R`` of a stored run, with ``v_att`` = achieved closed-loop speed.

    Args:
        ds: a ``run_to_dataset`` dataset: ``v``, ``s`` (lap-frame arc length) and ``valid``
            over ``(lap, step)``; ``mu`` is the scalar ``mu`` coordinate of a study
            instance, else ``config["vehicle"]`` (JSON attr), else the ``mu`` attr; ``g``
            from ``config["vehicle"]``; either may be given here.
        track: the track the run used.
        ds_bound: grid step [m] of the per-corner attainable-speed bound.

    Returns:
        Dataset with ``kappa``, ``Lambda_y``, ``R`` (and ``v``, ``s``, ``valid``) over
        ``(lap, step)`` (NaN on padding); per ``(lap, corner)`` the maxima ``R_max``,
        ``Lambda_y_max``, ``v_corner_max`` over the lap's samples in that corner (NaN if
        none); per ``corner`` the bound ``v_bound_entry`` / ``R_bound`` of
        :func:`attainable_speed_bound` (``v_entry`` = lap 1's first speed, ``v_max`` from
        the controller config). ``corner`` is the segment index of each arc; attrs ``mu``,
        ``g``, ``track``, ``critical_corner``.
    """
    cfg = _run_config(ds)
    veh = dict(cfg.get("vehicle", {}))
    if mu is None and "mu" in ds.coords and ds["mu"].ndim == 0:  # one instance of a study
        mu = float(ds["mu"])
    mu = float(veh.get("mu", ds.attrs.get("mu", 0.6)) if mu is None else mu)
    g = float(veh.get("g", G_MPS2) if g is None else g)
    valid = np.asarray(ds["valid"].values, dtype=bool)
    v = np.where(valid, np.asarray(ds["v"].values, dtype=np.float64), 0.0)
    s = np.where(valid, np.asarray(ds["s"].values, dtype=np.float64), 0.0)
    kappa, seg, lam, ratio = (
        np.asarray(a)
        for a in _sample_ratios(track, jnp.asarray(v), jnp.asarray(s), jnp.asarray(valid), mu, g)
    )

    seg_kappa = np.asarray(track.seg_kappa)
    corners = np.flatnonzero(seg_kappa != 0.0)
    in_corner = valid[..., None] & (seg[..., None] == corners[None, None, :])

    def corner_max(a):
        out = np.max(np.where(in_corner, a[..., None], -np.inf), axis=1)
        return np.where(np.isfinite(out), out, np.nan)

    known = set(VehicleParams.__dataclass_fields__)
    vp = VehicleParams(**{k: val for k, val in veh.items() if k in known} | {"mu": mu, "g": g})
    v_max = float(cfg.get("controller", {}).get("v_max", 10.0))
    first = np.flatnonzero(valid.ravel())
    v_entry = float(v.ravel()[first[0]]) if first.size else 0.0
    bound = attainable_speed_bound(track, vp, v_entry, v_max, ds_bound)

    ls, lc = ("lap", "step"), ("lap", "corner")
    nan_pad = lambda a: np.where(valid, a, np.nan)  # noqa: E731
    out = xr.Dataset(
        {
            "v": (ls, nan_pad(v), {"units": "m/s", "long_name": "achieved speed (v_att)"}),
            "s": (ls, nan_pad(s), {"units": "m", "long_name": "arc length in the lap's frame"}),
            "valid": (ls, valid, {"units": "1", "long_name": "real sample"}),
            "kappa": (ls, nan_pad(kappa), {"units": "1/m", "long_name": "track curvature"}),
            "Lambda_y": (ls, lam, {"units": "1", "long_name": "normalised lateral demand"}),
            "R": (ls, ratio, {"units": "1", "long_name": "reachability ratio v/v_grip"}),
            "R_max": (lc, corner_max(ratio), {"units": "1", "long_name": "max R in corner"}),
            "Lambda_y_max": (lc, corner_max(lam), {"units": "1", "long_name": "max Lambda_y"}),
            "v_corner_max": (lc, corner_max(v), {"units": "m/s", "long_name": "max speed"}),
            "v_bound_entry": (
                ("corner",),
                np.asarray(bound.seg_v_entry)[corners],
                {"units": "m/s", "long_name": "attainable entry speed given preceding straight"},
            ),
            "R_bound": (
                ("corner",),
                np.asarray(bound.seg_ratio)[corners],
                {"units": "1", "long_name": "R of the attainable entry speed"},
            ),
        },
        coords={
            "lap": ds["lap"].values,
            "step": ds["step"].values if "step" in ds.coords else np.arange(v.shape[1]),
            "corner": corners,
            "corner_kappa": ("corner", seg_kappa[corners], {"units": "1/m"}),
            "corner_radius": ("corner", 1.0 / np.abs(seg_kappa[corners]), {"units": "m"}),
            "corner_s0": ("corner", np.asarray(track.seg_s0)[corners], {"units": "m"}),
            "corner_length": ("corner", np.asarray(track.seg_length)[corners], {"units": "m"}),
            "corner_v_grip": (
                "corner",
                np.sqrt(mu * g * np.abs(1.0 / seg_kappa[corners])),
                {"units": "m/s"},
            ),
        },
        attrs=dict(
            mu=mu,
            g=g,
            track=track.name,
            critical_corner=critical_segment(track),
            v_entry=v_entry,
            v_max=v_max,
        ),
    )
    out["corner"].attrs.update(units="1", long_name="segment index of the corner")
    for name in ("accepted", "event"):
        if name in ds and ds[name].dims == ("lap",):
            out[name] = ds[name]
    return out
