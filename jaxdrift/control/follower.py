"""Initial-experience path follower: pure pursuit on the centreline plus a speed loop.

Used for laps 1-2 (SPEC section 3) and as the fallback after repeated QP failures. One
instance, pure: vmap it.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.track.geometry import Track


def follower_input(
    x,
    s,
    delta_prev,
    v_ref,
    vp: VehicleParams,
    cp: ControllerParams,
    track: Track,
    lookahead=0.6,
    k_v=2.0,
):
    """Input ``u = [a_cmd, delta]`` (in the order of ``vp.model.input_names``) that tracks the
    centreline at speed ``v_ref`` (m/s).

    Args:
      x: state (nx,). s: its arc length on the track (m). delta_prev: last applied steering.
      lookahead: pure-pursuit look-ahead distance (m) beyond the projection.

    The speed loop is proportional with a model feed-forward of rolling resistance and drag,
    so it holds ``v_ref`` without an integrator state (the plant's resistance is known).
    Steering respects the same angle and rate limits as the MPC.
    """
    vm = vp.model
    X, Y, psi = vm.pose(x)
    v = vm.speed(x)
    tx, ty = track.centerline(s + lookahead)
    course = psi + vm.sideslip(x)
    dx, dy = tx - X, ty - Y
    # target bearing relative to the velocity direction, wrapped to (-pi, pi]
    alpha = jnp.arctan2(dy, dx) - course
    alpha = jnp.arctan2(jnp.sin(alpha), jnp.cos(alpha))
    ld = jnp.maximum(jnp.hypot(dx, dy), 1e-3)
    delta = jnp.arctan2(2.0 * (vp.lf + vp.lr) * jnp.sin(alpha), ld)
    rate = cp.ddelta_max * cp.Ts
    delta = jnp.clip(delta, delta_prev - rate, delta_prev + rate)
    delta = jnp.clip(delta, -cp.delta_max, cp.delta_max)
    resist = vp.c_rr * vp.g * jnp.tanh(v / vp.v_rr) + vp.c_d * v * jnp.abs(v) / vp.m
    a_cmd = jnp.clip(resist + k_v * (v_ref - v), -cp.a_b_max, cp.a_d_max)
    named = {"a_cmd": a_cmd, "delta": delta}
    return jnp.stack([named[n] for n in vm.input_names])
