"""The plant of :mod:`jaxdrift.vehicle.plant` in CasADi symbolics, for the minimum-time bound.

The tyre law is not copied: :meth:`axle_forces_fx` evaluates the model's own law
(:mod:`jaxdrift.vehicle.tires`) over CasADi through :func:`jaxdrift.vehicle.ops.casadi_ops`.
The body equations mirror ``axle_forces``/``dynamics`` term by term (the same min/max and
clip, the same low-speed blend); ``tests/test_bound.py`` holds the two forms to 1e-10 at
random states, slip angles past 90 deg included, for every registered model. Two entry
points differ only in what they take as given:

- :func:`dynamics` takes ``u = [a_cmd, delta]`` like the plant;
- :func:`dynamics_fx` takes the applied longitudinal force ``Fx`` (N) in place of
  ``a_cmd``. The bound's optimiser uses this one, with the drive, brake, power and
  friction limits of eq. 5 as inequality constraints on ``Fx``: for a minimum-time problem
  that is exact (any admissible ``Fx`` is what the plant applies for ``a_cmd = Fx / m``)
  and keeps the ``min``/``max`` of eq. 5, which IPOPT handles badly, out of the NLP.

``ca`` is the ``casadi`` module (imported by the caller: CasADi is an optional extra).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import TYPE_CHECKING

from jaxdrift.vehicle.ops import casadi_ops

if TYPE_CHECKING:  # annotations only: the model dispatches to these equations
    from jaxdrift.vehicle.model import VehicleModel


def longitudinal_force(ca, a_cmd, v, c: dict, mu):
    """Eq. 5: applied longitudinal force (N) for command ``a_cmd``, mirrors the plant."""
    weight = mu * c["m"] * c["g"]
    F_req = c["m"] * a_cmd
    F_power = c["P_max"] / ca.fmax(v, c["v_eps"])
    drive = ca.fmin(ca.fmin(F_req, c["F_d_max"]), ca.fmin(F_power, weight))
    brake = ca.fmax(ca.fmax(F_req, -c["F_b_max"]), -weight)
    return ca.if_else(a_cmd >= 0.0, drive, brake)


def axle_forces_fx(ca, x, delta, Fx, c: dict, mu, model: VehicleModel) -> dict:
    """Axle forces, loads, slips and utilisations for applied force ``Fx`` (N).

    ``x`` is any indexable of the plant state ``[X, Y, psi, v, r, beta]`` (only v, r, beta
    are read). Returns the same keys as the plant's ``axle_forces``. The tyre is the
    model's law itself, evaluated over CasADi symbolics.
    """
    ops, law, consts = casadi_ops(ca), model.tire_law, SimpleNamespace(**c)
    v, r, beta = x[3], x[4], x[5]
    L = c["lf"] + c["lr"]
    rolling = c["c_rr"] * c["m"] * c["g"] * ca.tanh(v / c["v_rr"])
    a_x = (Fx - rolling - c["c_d"] * v * ca.fabs(v)) / c["m"]
    floor = c["load_floor"] * c["m"] * c["g"]
    Fzf = ca.fmax(c["m"] * (c["g"] * c["lr"] - a_x * c["h"]) / L, floor)
    Fzr = ca.fmax(c["m"] * (c["g"] * c["lf"] + a_x * c["h"]) / L, floor)
    Fxf = c["lambda_x"] * Fx
    Fxr = (1.0 - c["lambda_x"]) * Fx
    v_d = ca.fmax(v, c["v_blend_lo"])
    vx = v_d * ca.cos(beta)
    vy = v_d * ca.sin(beta)
    alpha_f = ca.atan2(vy + c["lf"] * r, vx) - delta
    alpha_r = ca.atan2(vy - c["lr"] * r, vx)
    Fyf = law.lateral(ops, alpha_f, Fzf, Fxf, mu, c["c_alpha_f"], consts)
    Fyr = law.lateral(ops, alpha_r, Fzr, Fxr, mu, c["c_alpha_r"], consts)
    rho_f = ca.sqrt(Fxf**2 + Fyf**2) / (mu * Fzf)
    rho_r = ca.sqrt(Fxr**2 + Fyr**2) / (mu * Fzr)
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


def _blend_weight(ca, v, c):
    t = (v - c["v_blend_lo"]) / (c["v_blend_hi"] - c["v_blend_lo"])
    t = ca.fmin(ca.fmax(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def dynamics_fx(ca, x, delta, Fx, c: dict, mu, model: VehicleModel):
    """``xdot`` (list of 6 expressions) of ``model`` for applied force ``Fx`` (N).

    ``model.kinematics == "exact"`` selects SPEC section 8's exact planar kinematics for the
    v and beta rows (load transfer keeps the paper's ``a_x`` either way, and below the blend
    the speed row falls back to ``a_x`` as the plant's does); ``"paper"`` is the paper's
    ``v_dot = a_x``.
    """
    exact_speed = model.exact
    psi, v, r, beta = x[2], x[3], x[4], x[5]
    F = axle_forces_fx(ca, x, delta, Fx, c, mu, model)
    v_d = ca.fmax(v, c["v_blend_lo"])
    cd, sd = ca.cos(delta), ca.sin(delta)
    r_dot_dyn = (c["lf"] * F["Fyf"] * cd - c["lr"] * F["Fyr"]) / c["Iz"]
    if exact_speed:
        F_res = c["c_rr"] * c["m"] * c["g"] * ca.tanh(v / c["v_rr"]) + c["c_d"] * v * ca.fabs(v)
        F_X = F["Fxf"] * cd - F["Fyf"] * sd + F["Fxr"] - F_res
        F_Y = F["Fxf"] * sd + F["Fyf"] * cd + F["Fyr"]
        v_dot = (F_X * ca.cos(beta) + F_Y * ca.sin(beta)) / c["m"]
        beta_dot_dyn = (F_Y * ca.cos(beta) - F_X * ca.sin(beta)) / (c["m"] * v_d) - r
    else:
        v_dot = F["a_x"]
        beta_dot_dyn = (F["Fyf"] * cd + F["Fyr"]) / (c["m"] * v_d) - r
    beta_kin = ca.atan(c["lr"] * ca.tan(delta) / (c["lf"] + c["lr"]))
    r_kin = v * ca.sin(beta_kin) / c["lr"]
    w = _blend_weight(ca, v, c)
    r_dot = w * r_dot_dyn + (1.0 - w) * (r_kin - r) / c["tau_kin"]
    beta_dot = w * beta_dot_dyn + (1.0 - w) * (beta_kin - beta) / c["tau_kin"]
    if exact_speed:
        v_dot = w * v_dot + (1.0 - w) * F["a_x"]
    return [v * ca.cos(psi + beta), v * ca.sin(psi + beta), r, v_dot, r_dot, beta_dot]


def dynamics(ca, x, u, c: dict, mu=None, *, model: VehicleModel):
    """``xdot`` (list of 6) for the plant's own input ``u = [a_cmd, delta]``; the mirror of
    ``jaxdrift.vehicle.plant.dynamics``. ``mu`` defaults to ``c["mu"]``."""
    mu = c["mu"] if mu is None else mu
    Fx = longitudinal_force(ca, u[0], x[3], c, mu)
    return dynamics_fx(ca, x, u[1], Fx, c, mu, model=model)
