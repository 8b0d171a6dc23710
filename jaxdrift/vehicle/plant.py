"""Planar 3-DOF single-track plant (paper Sec. 2, SPEC section 1), one instance.

State ``x = [X, Y, psi, v, r, beta]`` (m, m, rad, m/s, rad/s, rad); input
``u = [a_cmd, delta]`` (m/s^2, rad). Every function is pure and written for one instance:
vmap it over states and parameters together. Passing any other shape raises a
``ValueError`` while tracing (out-of-range indices would otherwise be clamped silently).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from jaxdrift.vehicle.names import INPUT_NAMES, STATE_NAMES
from jaxdrift.vehicle.ops import JAX

if TYPE_CHECKING:  # annotations only: the parameters live above the equations
    from jaxdrift.vehicle.params import VehicleParams

NX, NU = len(STATE_NAMES), len(INPUT_NAMES)


def check_shape(name: str, a, want: tuple[int, ...], where: str, meaning: str = "") -> None:
    """Raise ``ValueError`` unless ``a`` has shape ``want``; a static (trace-time) check.

    Shapes of tracers are known while tracing, so this costs nothing once compiled; under
    ``vmap`` the shape seen is the per-instance one.
    """
    shape = jnp.shape(a)
    if shape != want:
        extra = f" {meaning}" if meaning else ""
        raise ValueError(f"{where}: {name} must have shape {want}{extra}, got {shape}")


def check_state_input(x, u, where: str) -> None:
    """Static check that ``x`` is one state ``(6,)`` and ``u`` one input ``(2,)``."""
    check_shape("x", x, (NX,), where, "[X, Y, psi, v, r, beta]")
    check_shape("u", u, (NU,), where, "[a_cmd, delta]")


def longitudinal_force(a_cmd, v, p: VehicleParams, mu=None, ops=JAX):
    """Total applied longitudinal force (N) after drive/brake/power/friction limits (eq. 5).

    ``mu`` defaults to ``p.mu``; ``ops`` is the array namespace (:mod:`jaxdrift.vehicle.ops`:
    JAX for the loop, CasADi for the bound)."""
    weight = (p.mu if mu is None else mu) * p.m * p.g
    F_req = p.m * a_cmd
    F_power = p.P_max / ops.maximum(v, p.v_eps)
    drive = ops.minimum(ops.minimum(F_req, p.F_d_max), ops.minimum(F_power, weight))
    brake = ops.maximum(ops.maximum(F_req, -p.F_b_max), -weight)
    return ops.where(a_cmd >= 0.0, drive, brake)


def longitudinal_accel(Fx, v, p: VehicleParams, ops=JAX):
    """Realised acceleration a_x (m/s^2) after rolling resistance and drag (eq. 6)."""
    rolling = p.c_rr * p.m * p.g * ops.tanh(v / p.v_rr)
    # v|v| rather than v^2 so drag always opposes motion; identical for v >= 0.
    return (Fx - rolling - p.c_d * v * ops.abs(v)) / p.m


def blend_weight(v, p: VehicleParams, ops=JAX):
    """Weight of the dynamic model: smoothstep from 0 at v_blend_lo to 1 at v_blend_hi."""
    t = ops.clip((v - p.v_blend_lo) / (p.v_blend_hi - p.v_blend_lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def axle_forces(x, u, p: VehicleParams, model=None) -> dict:
    """Forces, loads, slip angles and utilisations of both axles for one state/input.

    Returns a dict of scalars: ``Fx, a_x, Fxf, Fxr, Fyf, Fyr, Fzf, Fzr, alpha_f, alpha_r,
    rho_f, rho_r`` (N, m/s^2, rad). ``rho`` uses the applied (unclipped) axle force, so it
    can exceed 1 when load transfer leaves an axle less capacity than it is asked for.
    ``model`` (a ``VehicleModel``) defaults to ``p.model``; it picks the tyre law.
    """
    check_state_input(x, u, "axle_forces")
    Fx = longitudinal_force(u[0], x[3], p)
    return axle_forces_fx(x, u[1], Fx, p, model=model)


def axle_forces_fx(x, delta, Fx, p, mu=None, model=None, ops=JAX) -> dict:
    """:func:`axle_forces` for a given applied longitudinal force ``Fx`` (N) and steering.

    The body of the single-track model's forces, written once against the array namespace
    ``ops``: the bound evaluates it over CasADi symbolics with ``p`` a namespace of the
    parameters' numbers and ``mu`` its own friction. ``x`` is any indexable of the state
    (only v, r, beta are read).
    """
    tire = (p.model if model is None else model).tire_law
    mu = p.mu if mu is None else mu
    v, r, beta = x[3], x[4], x[5]
    L = p.lf + p.lr
    a_x = longitudinal_accel(Fx, v, p, ops)
    floor = p.load_floor * p.m * p.g
    Fzf = ops.maximum(p.m * (p.g * p.lr - a_x * p.h) / L, floor)
    Fzr = ops.maximum(p.m * (p.g * p.lf + a_x * p.h) / L, floor)
    Fxf = p.lambda_x * Fx
    Fxr = (1.0 - p.lambda_x) * Fx
    # Slip angles need v > 0; below v_blend_lo the dynamic model has zero weight anyway,
    # so evaluating it at v_blend_lo keeps everything finite (and differentiable).
    v_d = ops.maximum(v, p.v_blend_lo)
    vx = v_d * ops.cos(beta)
    vy = v_d * ops.sin(beta)
    alpha_f = ops.arctan2(vy + p.lf * r, vx) - delta
    alpha_r = ops.arctan2(vy - p.lr * r, vx)
    Fyf = tire.lateral(ops, alpha_f, Fzf, Fxf, mu, p.c_alpha_f, p)
    Fyr = tire.lateral(ops, alpha_r, Fzr, Fxr, mu, p.c_alpha_r, p)
    rho_f = ops.sqrt(Fxf**2 + Fyf**2) / (mu * Fzf)
    rho_r = ops.sqrt(Fxr**2 + Fyr**2) / (mu * Fzr)
    return dict(
        Fx=Fx,
        a_x=a_x,
        Fxf=Fxf,
        Fxr=Fxr,
        Fyf=Fyf,
        Fyr=Fyr,
        Fzf=Fzf,
        Fzr=Fzr,
        alpha_f=alpha_f,
        alpha_r=alpha_r,
        rho_f=rho_f,
        rho_r=rho_r,
    )


def dynamics(x, u, p: VehicleParams, model=None):
    """Continuous-time vector field ``xdot = f(x, u)`` (shape (6,)), paper eq. (2).

    Below ``v_blend_hi`` the beta and r rows blend with a kinematic single-track model whose
    states relax to ``beta_kin = atan(lr tan(delta) / L)`` and ``r_kin = v sin(beta_kin)/lr``
    with time constant ``tau_kin``; nothing divides by v there.

    ``model`` (a ``VehicleModel``, default ``p.model``) picks the tyre law and the speed
    equation. The paper writes ``v_dot = a_x`` and ``beta_dot = (F_yf cos(delta) +
    F_yr) / (m v) - r`` (``kinematics = "paper"``, the default). With ``"exact"`` the rows
    are the exact point-mass kinematics of the CG (SPEC section 8). Derivation: the velocity is
    ``v (cos(psi + beta), sin(psi + beta))`` in the inertial frame and the acceleration is
    the body-frame force sum ``(F_X, F_Y) / m`` rotated by ``psi``, with::

        F_X = F_xf cos(delta) - F_yf sin(delta) + F_xr - F_res,
        F_Y = F_xf sin(delta) + F_yf cos(delta) + F_yr,
        F_res = c_rr m g tanh(v / v_rr) + c_d v |v|.

    The speed changes by the acceleration's component along the velocity and the course
    angle ``psi + beta`` by its normal component over ``v``, so::

        v_dot = (F_X cos(beta) + F_Y sin(beta)) / m,
        beta_dot = (F_Y cos(beta) - F_X sin(beta)) / (m v) - r.

    With small sideslip and steering this is the paper's model; at drift sideslip the
    ``F_Y sin(beta)`` term makes sliding cost speed. Load transfer keeps the paper's
    ``a_x`` in both, and the low-speed blend is the same (the exact rows are blended with
    the kinematic ones exactly as the paper's are).
    """
    check_state_input(x, u, "dynamics")
    model = p.model if model is None else model
    F = axle_forces(x, u, p, model)
    return jnp.stack(vector_field(x, u[1], F, p, model))


def vector_field(x, delta, F: dict, p, model, ops=JAX) -> list:
    """The six rows of :func:`dynamics` from the axle forces ``F`` (:func:`axle_forces_fx`),
    written once against ``ops``: a list, which JAX stacks and CasADi concatenates."""
    psi, v, r, beta = x[2], x[3], x[4], x[5]
    v_d = ops.maximum(v, p.v_blend_lo)
    cd = ops.cos(delta)
    r_dot_dyn = (p.lf * F["Fyf"] * cd - p.lr * F["Fyr"]) / p.Iz
    if model.exact:
        sd = ops.sin(delta)
        # F_res = F_x - m a_x, so F_X = F_xf cos + F_xr - F_yf sin - (F_xf + F_xr) + m a_x
        F_X = F["Fxf"] * (cd - 1.0) - F["Fyf"] * sd + p.m * F["a_x"]
        F_Y = F["Fxf"] * sd + F["Fyf"] * cd + F["Fyr"]
        cb, sb = ops.cos(beta), ops.sin(beta)
        v_dot_dyn = (F_X * cb + F_Y * sb) / p.m
        beta_dot_dyn = (F_Y * cb - F_X * sb) / (p.m * v_d) - r
    else:
        v_dot_dyn = F["a_x"]
        beta_dot_dyn = (F["Fyf"] * cd + F["Fyr"]) / (p.m * v_d) - r
    beta_kin = ops.arctan(p.lr * ops.tan(delta) / (p.lf + p.lr))
    r_kin = v * ops.sin(beta_kin) / p.lr
    w = blend_weight(v, p, ops)
    r_dot = w * r_dot_dyn + (1.0 - w) * (r_kin - r) / p.tau_kin
    beta_dot = w * beta_dot_dyn + (1.0 - w) * (beta_kin - beta) / p.tau_kin
    v_dot = v_dot_dyn if not model.exact else w * v_dot_dyn + (1.0 - w) * F["a_x"]
    return [v * ops.cos(psi + beta), v * ops.sin(psi + beta), r, v_dot, r_dot, beta_dot]
