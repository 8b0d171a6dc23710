"""Pacejka's magic-formula lateral tyre with friction-ellipse combined slip, one axle.

Sources: H. B. Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., Butterworth-Heinemann
(2012), eq. 4.49 (the sine version of the magic formula) and Sec. 4.3.2 (the meaning of
B, C, D, E); combined slip by the friction ellipse, i.e. the peak is the capacity the
longitudinal force leaves, ``D = mubar Fz = sqrt((mu Fz)^2 - Fx^2)``, as in the Fiala
tyre the paper uses (Hindiyeh and Gerdes 2014, eq. 3) and in Pacejka Sec. 4.3.4's
simplest combined-slip model. With ``x = B tan(alpha)``:

    Fy = -D sin(C arctan(x - E (x - arctan x))).

The slip is ``tan(alpha)`` (the lateral slip ratio, Pacejka eq. 2.12), so at 90 deg the
argument of the sine reaches ``C pi / 2``. The constants are tied to the Fiala's of the
same parameters (Pacejka eq. 4.50, ``BCD`` is the cornering stiffness):

- ``D`` = the Fiala's peak, ``mubar Fz``;
- ``B C D = C_alpha = c_alpha Fz``, the Fiala's cornering stiffness;
- ``C = 2 - (2/pi) arcsin(mf_sliding)``, so the force at full sliding (90 deg) is
  ``mf_sliding D``: ``mf_sliding = 1`` is no fall-off (``C = 1``, the force rises to the
  peak at 90 deg), 0.9 a moderate and 0.75 a strong one (a peak at finite slip, then the
  loss of force past it that real tyres show);
- ``E = mf_E`` (curvature: above ``params.mf_E_floor(mf_sliding)``, between -3 and -1.5,
  and below 1; 0 by default).

Past 90 deg the tyre slides backwards-sideways: the force is the sliding force
``-mf_sliding D sgn(alpha)``, opposing the sliding velocity, as for every tyre here.
"""

from __future__ import annotations

from jaxdrift.vehicle.tires.fiala import residual_capacity

NAME = "magic_formula"
SUMMARY = "Pacejka magic formula (sine form), friction-ellipse combined slip"
CONSTANTS = ("mf_sliding", "mf_E")


def shape_factor(ops, sliding):
    """``C`` for a sliding-to-peak ratio ``sliding`` in (0, 1]: ``sin(C pi/2) = sliding``."""
    return 2.0 - 2.0 / ops.pi * ops.arcsin(sliding)


def lateral(ops, alpha, Fz, Fx, mu, c_alpha, p):
    """Magic-formula lateral force of one axle (N); ``c_alpha`` is stiffness per unit load
    (1/rad), and ``p.mf_sliding``, ``p.mf_E`` shape the curve (module docstring)."""
    D = residual_capacity(ops, Fz, Fx, mu, p.eps_lat)
    C = shape_factor(ops, p.mf_sliding)
    B = c_alpha * Fz / (C * D)
    forward = ops.cos(alpha) > 0.0
    # tan(alpha) only where it is the slip; past 90 deg the argument is its limit.
    x = B * ops.tan(ops.where(forward, alpha, 0.0))
    phi = ops.where(
        forward, ops.arctan(x - p.mf_E * (x - ops.arctan(x))), ops.sign(alpha) * (ops.pi / 2.0)
    )
    return -D * ops.sin(C * phi)
