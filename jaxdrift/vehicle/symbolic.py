"""The plant of :mod:`jaxdrift.vehicle.plant` in CasADi symbolics, for the minimum-time bound.

Nothing is copied: the single-track body (:func:`jaxdrift.vehicle.plant.axle_forces_fx`,
:func:`~jaxdrift.vehicle.plant.vector_field`) and the model's tyre law are written once
against an array namespace, and this module evaluates them over CasADi through
:func:`jaxdrift.vehicle.ops.casadi_ops`, with the parameters as a namespace of numbers;
``tests/test_bound.py`` holds the two evaluations to 1e-10 at random states, slip angles
past 90 deg included, for every registered model. Two entry points differ only in what
they take as given:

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

from jaxdrift.vehicle import plant
from jaxdrift.vehicle.ops import casadi_ops

if TYPE_CHECKING:  # annotations only: the model dispatches to these equations
    from jaxdrift.vehicle.model import VehicleModel


def _numbers(c: dict) -> SimpleNamespace:
    return SimpleNamespace(**c)


def longitudinal_force(ca, a_cmd, v, c: dict, mu):
    """Eq. 5: applied longitudinal force (N) for command ``a_cmd`` (the plant's own)."""
    return plant.longitudinal_force(a_cmd, v, _numbers(c), mu, casadi_ops(ca))


def axle_forces_fx(ca, x, delta, Fx, c: dict, mu, model: VehicleModel) -> dict:
    """Axle forces, loads, slips and utilisations for applied force ``Fx`` (N): the plant's
    :func:`~jaxdrift.vehicle.plant.axle_forces_fx` over CasADi symbolics. ``x`` is any
    indexable of the plant state (only v, r, beta are read)."""
    return plant.axle_forces_fx(x, delta, Fx, _numbers(c), mu, model, casadi_ops(ca))


def dynamics_fx(ca, x, delta, Fx, c: dict, mu, model: VehicleModel):
    """``xdot`` (list of 6 expressions) of ``model`` for applied force ``Fx`` (N).

    ``model.kinematics == "exact"`` selects SPEC section 8's exact planar kinematics for the
    v and beta rows; ``"paper"`` is the paper's ``v_dot = a_x``: the plant's own
    :func:`~jaxdrift.vehicle.plant.vector_field`.
    """
    ops, p = casadi_ops(ca), _numbers(c)
    F = plant.axle_forces_fx(x, delta, Fx, p, mu, model, ops)
    return plant.vector_field(x, delta, F, p, model, ops)


def dynamics(ca, x, u, c: dict, mu=None, *, model: VehicleModel):
    """``xdot`` (list of 6) for the plant's own input ``u = [a_cmd, delta]``, as
    ``jaxdrift.vehicle.plant.dynamics``. ``mu`` defaults to ``c["mu"]``."""
    mu = c["mu"] if mu is None else mu
    Fx = longitudinal_force(ca, u[0], x[3], c, mu)
    return dynamics_fx(ca, x, u[1], Fx, c, mu, model=model)
