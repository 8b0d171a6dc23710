"""The bound's view of the plant: CasADi import, the vehicle's constants, and the spatial
(arc-length) form of the model's CasADi dynamics (:mod:`jaxdrift.vehicle.symbolic`, whose
functions are re-exported here).

``spatial_dynamics`` changes the independent variable from time to arc length along the
track (curvilinear states), which is what the transcription in :mod:`.ocp` integrates.

The curvilinear state is laid out from the model's own (:func:`spatial_state_names`):
``[e_y, e_psi, v, r, beta, <the model's other states, in its order>, t]``; the pose
``X, Y, psi`` becomes ``e_y, e_psi`` and the clock ``t``. Everything in the bound reads it
by name, and the model's state by the model's names.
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

# The single-track states the curvilinear form replaces (the pose) or keeps as they are.
_POSE = ("X", "Y", "psi")
_KEPT = ("v", "r", "beta")
# The bound's inputs: the applied longitudinal force (N) and the steering angle (rad); the
# plant's ``a_cmd`` is ``Fx / m`` (see :mod:`.ocp`).
SPATIAL_INPUT_NAMES = ("Fx", "delta")


def spatial_state_names(model: VehicleModel = DEFAULT) -> tuple[str, ...]:
    """The curvilinear state of ``model``: ``e_y, e_psi, v, r, beta``, every other state of
    the model in its order, and ``t`` last."""
    missing = [n for n in (*_POSE, *_KEPT) if n not in model.state_names]
    if missing:
        raise ValueError(
            f"the bound transcribes a single-track model; {model.name} has no {missing}"
        )
    extra = tuple(n for n in model.state_names if n not in _POSE + _KEPT)
    clash = [n for n in extra if n in ("e_y", "e_psi", "t")]
    if clash:
        raise ValueError(f"{model.name}: the states {clash} clash with the curvilinear names")
    return ("e_y", "e_psi", *_KEPT, *extra, "t")


def extra_state_names(model: VehicleModel = DEFAULT) -> tuple[str, ...]:
    """The model's states beyond the single-track six (none for the paper's model)."""
    return spatial_state_names(model)[len(_KEPT) + 2 : -1]


SPATIAL_STATE_NAMES = spatial_state_names()  # the single-track model's


def input_index(name: str) -> int:
    """Position of one of the bound's inputs (:data:`SPATIAL_INPUT_NAMES`) by name."""
    return SPATIAL_INPUT_NAMES.index(name)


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
    """``dz/ds`` for curvilinear ``z`` (:func:`spatial_state_names` of ``model``; the
    single-track model's ``[e_y, e_psi, v, r, beta, t]``) on a centreline of curvature
    ``kappa`` (1/m). Returns ``(dz_ds (list), s_dot)``.

    ``e_psi`` is the heading relative to the centreline, so ``psi + beta`` relative to the
    track is ``e_psi + beta``; the plant's X, Y rows become the e_y and s rates, and every
    other state's rate is the model's, divided by ``s_dot`` like the rest.
    """
    names = spatial_state_names(model)
    zi = {n: z[i] for i, n in enumerate(names)}
    e_y, e_psi, v, beta = zi["e_y"], zi["e_psi"], zi["v"], zi["beta"]
    # The model's state by name: psi only enters through the velocity angle, X and Y not.
    pose = {"X": 0.0, "Y": 0.0, "psi": e_psi}
    x = [pose[n] if n in pose else zi[n] for n in model.state_names]
    f = model.casadi_dynamics_fx(ca, x, delta, Fx, c, mu)
    fi = dict(zip(model.state_names, f, strict=True))
    chi = e_psi + beta
    s_dot = v * ca.cos(chi) / (1.0 - kappa * e_y)
    rate = {"e_y": v * ca.sin(chi), "e_psi": fi["psi"] - kappa * s_dot, "t": 1.0}
    rates = [rate[n] if n in rate else fi[n] for n in names]
    return [q / s_dot for q in rates], s_dot
