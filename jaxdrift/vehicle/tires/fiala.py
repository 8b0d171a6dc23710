"""Combined-slip Fiala brush tyre (the paper's eqs. 10-12), one axle, branch-free.

Sources: E. Fiala, "Seitenkraefte am rollenden Luftreifen", VDI-Z 96 (1954); the
combined-slip form with the residual capacity ``mubar Fz = sqrt((mu Fz)^2 - Fx^2)`` (a
friction ellipse) is that of Hindiyeh and Gerdes, "A controller framework for autonomous
drifting", J. Dyn. Sys. Meas. Control 136 (2014), eqs. 3-5, as the paper writes it:

    h  = C_alpha tan(alpha) / (3 mubar Fz),
    Fy = -mubar Fz (3h - 3|h|h + h^3)   for |h| < 1,   -mubar Fz sgn(alpha) otherwise.
"""

from __future__ import annotations

NAME = "fiala"
SUMMARY = "Fiala brush tyre, friction-ellipse combined slip (the paper's)"
# VehicleParams fields this law reads beyond the shared ones (mu, c_alpha_*, eps_lat).
CONSTANTS: tuple[str, ...] = ()
_NEAR_90 = 1.5707963  # rad, 2.7e-8 short of pi/2: tan is 3.7e7 there, h saturated


def residual_capacity(ops, Fz, Fx, mu, eps):
    """Lateral capacity left after the longitudinal force, ``mubar * Fz`` (N).

    Floored at ``eps`` so ``h`` stays finite when the axle is fully used longitudinally.
    """
    return ops.sqrt(ops.maximum((mu * Fz) ** 2 - Fx**2, eps**2))


def normalised_slip(ops, alpha, C_alpha, cap):
    """``h = C_alpha tan(alpha) / (3 mubar Fz)``; ``|h| >= 1`` is sliding."""
    return C_alpha * ops.tan(alpha) / (3.0 * cap)


def lateral(ops, alpha, Fz, Fx, mu, c_alpha, p):
    """Fiala lateral force of one axle (N); ``c_alpha`` is stiffness per unit load (1/rad).

    Clipping ``h`` to [-1, 1] gives the saturated branch exactly (the cubic equals
    ``sgn(h)`` there) and keeps the force C1, since its slope ``3 (1-|h|)^2`` vanishes at
    the clip point. Past 90 deg ``tan(alpha)`` changes sign while the tyre still slides
    the same way, so there the saturation takes the sign of ``alpha`` itself: the force
    keeps opposing the sliding velocity (before, it pushed along it).
    """
    cap = residual_capacity(ops, Fz, Fx, mu, p.eps_lat)
    # Held just short of 90 deg, where tan(alpha) saturates h with the sign of alpha. (A
    # select on the slip, not on the force: the graph below it is unchanged, so below
    # 90 deg the force is bit for bit what it was, fused kernels included.)
    alpha = ops.where(ops.abs(alpha) < _NEAR_90, alpha, ops.sign(alpha) * _NEAR_90)
    hc = ops.clip(normalised_slip(ops, alpha, c_alpha * Fz, cap), -1.0, 1.0)
    return -cap * (3.0 * hc - 3.0 * ops.abs(hc) * hc + hc**3)
