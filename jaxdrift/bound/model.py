"""The plant of :mod:`jaxdrift.vehicle.plant` written once more in CasADi symbolics.

Every expression mirrors ``axle_forces``/``dynamics`` term by term (the same min/max and
clip, the same low-speed blend), so the minimum-time problem optimises the very model the
closed loop drives; ``tests/test_bound.py`` holds the two to 1e-10 at random states. Two
entry points differ from the plant only in what they take as given:

- :func:`dynamics` takes ``u = [a_cmd, delta]`` like the plant;
- :func:`dynamics_fx` takes the applied longitudinal force ``Fx`` (N) in place of
  ``a_cmd``. The optimiser uses this one, with the drive, brake, power and friction limits
  of eq. 5 as inequality constraints on ``Fx``: for a minimum-time problem that is exact
  (any admissible ``Fx`` is what the plant applies for ``a_cmd = Fx / m``) and keeps the
  ``min``/``max`` of eq. 5, which IPOPT handles badly, out of the NLP.

``spatial_dynamics`` changes the independent variable from time to arc length along the
track (curvilinear states), which is what the transcription in :mod:`.ocp` integrates.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from jaxdrift.params import VehicleParams

INSTALL_HINT = 'pip install -e ".[bound]"'

SPATIAL_STATE_NAMES = ("e_y", "e_psi", "v", "r", "beta", "t")


def import_casadi():
    """The ``casadi`` module, or an ``ImportError`` that says how to install it."""
    try:
        import casadi
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            f"the minimum-time bound needs CasADi (with IPOPT): {INSTALL_HINT} "
            "or pip install casadi"
        ) from err
    return casadi


def vehicle_constants(vp: VehicleParams) -> dict[str, float]:
    """The fields of one (unbatched) ``VehicleParams`` as plain floats."""
    out = {}
    for f in fields(vp):
        if f.metadata.get("static", False):
            continue  # switches such as exact_kinematics select the model, not a constant
        value = np.asarray(getattr(vp, f.name))
        if value.ndim:
            raise ValueError(
                f"min_time_lap takes one vehicle; VehicleParams.{f.name} has shape "
                f"{value.shape} (solve each case of a sweep on its own)"
            )
        out[f.name] = float(value)
    return out


def longitudinal_force(ca, a_cmd, v, c: dict, mu):
    """Eq. 5: applied longitudinal force (N) for command ``a_cmd``, mirrors the plant."""
    weight = mu * c["m"] * c["g"]
    F_req = c["m"] * a_cmd
    F_power = c["P_max"] / ca.fmax(v, c["v_eps"])
    drive = ca.fmin(ca.fmin(F_req, c["F_d_max"]), ca.fmin(F_power, weight))
    brake = ca.fmax(ca.fmax(F_req, -c["F_b_max"]), -weight)
    return ca.if_else(a_cmd >= 0.0, drive, brake)


def _fiala(ca, alpha, Fz, Fx_axle, mu, c_alpha, eps):
    cap = ca.sqrt(ca.fmax((mu * Fz) ** 2 - Fx_axle**2, eps**2))
    h = c_alpha * Fz * ca.tan(alpha) / (3.0 * cap)
    hc = ca.fmin(ca.fmax(h, -1.0), 1.0)
    return -cap * (3.0 * hc - 3.0 * ca.fabs(hc) * hc + hc**3)


def axle_forces_fx(ca, x, delta, Fx, c: dict, mu) -> dict:
    """Axle forces, loads, slips and utilisations for applied force ``Fx`` (N).

    ``x`` is any indexable of the plant state ``[X, Y, psi, v, r, beta]`` (only v, r, beta
    are read). Returns the same keys as the plant's ``axle_forces``.
    """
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
    Fyf = _fiala(ca, alpha_f, Fzf, Fxf, mu, c["c_alpha_f"], c["eps_lat"])
    Fyr = _fiala(ca, alpha_r, Fzr, Fxr, mu, c["c_alpha_r"], c["eps_lat"])
    rho_f = ca.sqrt(Fxf**2 + Fyf**2) / (mu * Fzf)
    rho_r = ca.sqrt(Fxr**2 + Fyr**2) / (mu * Fzr)
    return dict(
        Fx=Fx, a_x=a_x, Fxf=Fxf, Fxr=Fxr, Fyf=Fyf, Fyr=Fyr, Fzf=Fzf, Fzr=Fzr,
        alpha_f=alpha_f, alpha_r=alpha_r, rho_f=rho_f, rho_r=rho_r,
    )  # fmt: skip


def _blend_weight(ca, v, c):
    t = (v - c["v_blend_lo"]) / (c["v_blend_hi"] - c["v_blend_lo"])
    t = ca.fmin(ca.fmax(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def dynamics_fx(ca, x, delta, Fx, c: dict, mu, exact_speed: bool = False):
    """``xdot`` (list of 6 expressions) of the plant for applied force ``Fx`` (N).

    ``exact_speed`` selects SPEC section 8's exact planar kinematics for the v and beta rows
    (the plant's ``VehicleParams.exact_kinematics``; load transfer keeps the paper's ``a_x``
    either way, and below the blend the speed row falls back to ``a_x`` as the plant's
    does); the default is the paper's ``v_dot = a_x``.
    """
    psi, v, r, beta = x[2], x[3], x[4], x[5]
    F = axle_forces_fx(ca, x, delta, Fx, c, mu)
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


def dynamics(ca, x, u, c: dict, mu=None, exact_speed: bool = False):
    """``xdot`` (list of 6) for the plant's own input ``u = [a_cmd, delta]``; the mirror of
    ``jaxdrift.vehicle.plant.dynamics``. ``mu`` defaults to ``c["mu"]``."""
    mu = c["mu"] if mu is None else mu
    Fx = longitudinal_force(ca, u[0], x[3], c, mu)
    return dynamics_fx(ca, x, u[1], Fx, c, mu, exact_speed)


def spatial_dynamics(ca, z, delta, Fx, kappa, c: dict, mu, exact_speed: bool = False):
    """``dz/ds`` for curvilinear ``z = [e_y, e_psi, v, r, beta, t]`` on a centreline of
    curvature ``kappa`` (1/m). Returns ``(dz_ds (list of 6), s_dot)``.

    ``e_psi`` is the heading relative to the centreline, so ``psi + beta`` relative to the
    track is ``e_psi + beta``; the plant's X, Y rows become the e_y and s rates.
    """
    e_y, e_psi, v = z[0], z[1], z[2]
    x = [0.0, 0.0, e_psi, v, z[3], z[4]]  # psi only enters through the velocity angle
    f = dynamics_fx(ca, x, delta, Fx, c, mu, exact_speed)
    chi = e_psi + z[4]
    s_dot = v * ca.cos(chi) / (1.0 - kappa * e_y)
    e_y_dot = v * ca.sin(chi)
    e_psi_dot = f[2] - kappa * s_dot
    rates = [e_y_dot, e_psi_dot, f[3], f[4], f[5], 1.0]
    return [q / s_dot for q in rates], s_dot
