"""The bound's view of the plant: CasADi import, the vehicle's constants, and the spatial
(arc-length) form of the model's CasADi dynamics (:mod:`jaxdrift.vehicle.symbolic`, whose
functions are re-exported here).

``spatial_dynamics`` changes the independent variable from time to arc length along the
track (curvilinear states), which is what the transcription in :mod:`.ocp` integrates.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from jaxdrift.params import VehicleParams
from jaxdrift.vehicle.model import DEFAULT, VehicleModel
from jaxdrift.vehicle.symbolic import (  # noqa: F401  (the bound's CasADi plant)
    axle_forces_fx,
    dynamics,
    dynamics_fx,
    longitudinal_force,
)
from jaxdrift.vehicle.tires import law_constants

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
    """The fields of one (unbatched) ``VehicleParams`` that its model reads, as floats.

    Another tyre law's own constants are left out, so a cache key of the Fiala model is
    what it was before the magic formula's constants existed.
    """
    unused = law_constants() - set(vp.model.tire_law.CONSTANTS)
    out = {}
    for f in fields(vp):
        if f.metadata.get("static", False) or f.name in unused:
            continue  # the model (tyre law, kinematics) is not a constant
        value = np.asarray(getattr(vp, f.name))
        if value.ndim:
            raise ValueError(
                f"min_time_lap takes one vehicle; VehicleParams.{f.name} has shape "
                f"{value.shape} (solve each case of a sweep on its own)"
            )
        out[f.name] = float(value)
    return out


def spatial_dynamics(ca, z, delta, Fx, kappa, c: dict, mu, model: VehicleModel = DEFAULT):
    """``dz/ds`` for curvilinear ``z = [e_y, e_psi, v, r, beta, t]`` on a centreline of
    curvature ``kappa`` (1/m). Returns ``(dz_ds (list of 6), s_dot)``.

    ``e_psi`` is the heading relative to the centreline, so ``psi + beta`` relative to the
    track is ``e_psi + beta``; the plant's X, Y rows become the e_y and s rates.
    """
    e_y, e_psi, v = z[0], z[1], z[2]
    x = [0.0, 0.0, e_psi, v, z[3], z[4]]  # psi only enters through the velocity angle
    f = dynamics_fx(ca, x, delta, Fx, c, mu, model)
    chi = e_psi + z[4]
    s_dot = v * ca.cos(chi) / (1.0 - kappa * e_y)
    e_y_dot = v * ca.sin(chi)
    e_psi_dot = f[2] - kappa * s_dot
    rates = [e_y_dot, e_psi_dot, f[3], f[4], f[5], 1.0]
    return [q / s_dot for q in rates], s_dot
