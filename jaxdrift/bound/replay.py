"""Replay of a minimum-time solution through the plant itself (``plant_step``, RK4).

Two replays, both with the optimal inputs held over each mesh interval for the interval's
own duration (``a_cmd = Fx / m``, ``delta``), ``n_substeps`` RK4 steps per interval:

- segment-wise (the validation): every interval starts from the optimal state at its
  left node, as a multiple-shooting check of the transcription against the plant. It
  says whether the NLP's model and integrator are the plant's; a whole-lap open-loop
  replay cannot say that on its own, because an optimal drift is open-loop unstable and
  any round-off grows along the lap. The replayed lap time adds to each interval's time
  the time the plant needs to cover the arc length it fell short of (or ran past) the
  next node.
- open loop (reported only): the inputs in sequence from the start state, no feedback;
  how far along the lap the car stays within the track.
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.bound.model import input_index, spatial_state_names
from jaxdrift.params import VehicleParams
from jaxdrift.vehicle.model import DEFAULT, VehicleModel


@jax.jit
def _cartesian(track, s, e_y, e_psi):
    X, Y = track.frenet_to_xy(s, e_y)
    return X, Y, track.heading(s) + e_psi


def cartesian_states(track, s, Z, model: VehicleModel = DEFAULT) -> np.ndarray:
    """Plant states ``(n, nx)`` of ``model`` (``[X, Y, psi, v, r, beta]`` for the
    single-track model) from curvilinear ``Z (nz, n)`` (``spatial_state_names(model)``):
    the pose from the track, every other state as it is, each by name."""
    z = dict(zip(spatial_state_names(model), Z, strict=True))
    X, Y, psi = (
        np.asarray(a)
        for a in _cartesian(track, jnp.asarray(s), jnp.asarray(z["e_y"]), jnp.asarray(z["e_psi"]))
    )
    state = {**z, "X": X, "Y": Y, "psi": psi}
    return np.stack([state[n] for n in model.state_names], axis=1)


def plant_inputs(U, m: float, model: VehicleModel = DEFAULT) -> np.ndarray:
    """The plant's inputs ``(N, nu)``, in the model's input order, of the bound's ``U (2,
    N)`` = ``[Fx, delta]`` (:meth:`VehicleModel.inputs_of_force`: ``a_cmd = Fx / m`` for
    the single-track model)."""
    fx, delta = U[input_index("Fx")], U[input_index("delta")]
    given = model.inputs_of_force(fx, delta, m)
    missing = [n for n in model.input_names if n not in given]
    if missing:
        raise ValueError(
            f"{model}: inputs_of_force gives {', '.join(given)}; the model's inputs "
            f"{', '.join(missing)} are missing (override inputs_of_force)"
        )
    return np.stack([given[n] for n in model.input_names], axis=1)


def _with_mu(vp: VehicleParams, mu):
    return eqx.tree_at(lambda p: p.mu, vp, mu)


@partial(jax.jit, static_argnames="n_substeps")
def _interval_ends(x0, u, mu, dt, vp, n_substeps):
    """Each interval from its own start state ``x0 (N, nx)``: ``(N, nx)`` end states."""
    step = lambda x, uu, m, T: vp.model.step(x, uu, _with_mu(vp, m), T, n_substeps)  # noqa: E731
    return jax.vmap(step)(x0, u, mu, dt)


@partial(jax.jit, static_argnames="n_substeps")
def _open_loop(x0, u, mu, dt, vp, n_substeps):
    """All intervals in sequence from ``x0 (nx,)``: ``(N, nx)`` states at the interval ends."""

    def one(x, inputs):
        uu, m, T = inputs
        x = vp.model.step(x, uu, _with_mu(vp, m), T, n_substeps)
        return x, x

    return jax.lax.scan(one, x0, (u, mu, dt))[1]


def _signed_gap(track, s_target, s_got):
    L = float(track.length)
    return (np.asarray(s_target) - np.asarray(s_got) + 0.5 * L) % L - 0.5 * L


def _s_rate(track, x, s, e_y, vm):
    chi = vm.heading(x) + vm.sideslip(x) - np.asarray(track.heading(jnp.asarray(s)))
    kappa = np.asarray(track.curvature(jnp.asarray(s)))
    return vm.speed(x) * np.cos(chi) / (1.0 - kappa * e_y)


def replay_solution(track, vp: VehicleParams, s, Z, U, mu, n_substeps: int = 10) -> dict:
    """Replay ``U`` through ``plant_step`` segment-wise and open loop.

    Args:
      s: ``(N+1,)`` node arc lengths [m]; Z: ``(nz, N+1)`` curvilinear states at the nodes
      (``spatial_state_names(vp.model)``); U: ``(2, N)`` interval inputs ``[Fx (N), delta
      (rad)]``; mu: ``(N,)`` friction.

    Returns a dict: ``lap_time`` (segment-wise replay) [s], ``lap_time_error`` (relative
    to the optimum), ``max_state_gap`` (largest |replayed - optimal| next state, position
    in m, angles in rad, speeds in m/s; ``(nx,)`` in the model's state order),
    ``max_abs_e_y`` of the replayed ends [m],
    ``open_loop_on_track_m`` (arc length covered before |e_y| first exceeds the
    half-width by 2 cm, the acceptance rule's margin, or the lap),
    ``open_loop_max_abs_e_y`` [m] over that stretch and ``open_loop_lap_time`` [s] (NaN
    unless the whole lap stays on the track).
    """
    vm = vp.model
    t = Z[spatial_state_names(vm).index("t")]
    dt = np.diff(t)
    x_nodes = cartesian_states(track, s, Z, vm)
    u = plant_inputs(U, float(vp.m), vm)
    mu = jnp.asarray(mu)
    x_end = np.asarray(
        _interval_ends(
            jnp.asarray(x_nodes[:-1]), jnp.asarray(u), mu, jnp.asarray(dt), vp, n_substeps
        )
    )
    s_next = np.asarray(track.wrap(jnp.asarray(s[1:])))
    s_end, e_end = (np.asarray(a) for a in track.project(*vm.position(x_end), s_next))
    gap = _signed_gap(track, s_next, s_end)
    lap_time = float(np.sum(dt + gap / _s_rate(track, x_end, s_end, e_end, vm)))
    diff = x_end - x_nodes[1:]
    i_psi = vm.index("psi")
    diff[:, i_psi] = (diff[:, i_psi] + np.pi) % (2 * np.pi) - np.pi

    x_ol = _open_loop(jnp.asarray(x_nodes[0]), jnp.asarray(u), mu, jnp.asarray(dt), vp, n_substeps)
    x_ol = np.asarray(x_ol)
    finite = np.all(np.isfinite(x_ol), axis=1)
    s_ol, e_ol = (np.asarray(a) for a in track.project(*vm.position(x_ol), s_next))
    off = ~finite | ~(np.asarray(track.side_margin(s_ol, e_ol)) >= -0.02)
    first_off = int(np.argmax(off)) if off.any() else len(off)
    covered = float(s[first_off]) if off.any() else float(s[-1])
    ol_lap_time = np.nan
    if not off.any():
        s_last, e_last = (
            np.asarray(a) for a in track.project(*vm.position(x_ol[-1:]), s_next[-1:])
        )
        gap_last = _signed_gap(track, s_next[-1:], s_last)
        ol_lap_time = float(
            np.sum(dt) + gap_last[0] / _s_rate(track, x_ol[-1:], s_last, e_last, vm)[0]
        )
    return dict(
        lap_time=lap_time,
        lap_time_error=lap_time / float(t[-1]) - 1.0,
        max_state_gap=np.max(np.abs(diff), axis=0),
        max_abs_e_y=float(np.max(np.abs(e_end))),
        open_loop_on_track_m=covered,
        open_loop_lap_time=ol_lap_time,
        open_loop_max_abs_e_y=float(np.max(np.abs(e_ol[:first_off]), initial=0.0)),
    )
