"""The exact speed equation (SPEC section 8) against the full planar motion of the CG.

The inertial-frame motion ``m (v_X, v_Y)_dot = R(psi) (F_X, F_Y)`` is integrated for a
short time with the same axle forces; central differences of ``|v|`` and of the course
angle must match the exact rows of ``dynamics``, and differ from the paper's ``v_dot =
a_x`` wherever the car slides.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.vehicle.plant import axle_forces, dynamics

EXACT = jaxdrift.VehicleParams.of(mu=0.6, kinematics="exact")
PAPER = jaxdrift.VehicleParams(mu=0.6)
STATES = [  # v above the low-speed blend, sideslip from grip to drift
    ([0.0, 0.0, 0.3, 2.5, 1.2, -0.05], [0.5, 0.15]),
    ([0.0, 0.0, -1.0, 3.0, 2.0, -0.45], [1.0, -0.1]),
    ([0.0, 0.0, 2.0, 2.2, -1.5, 0.3], [-2.0, 0.3]),
    ([0.0, 0.0, 0.0, 4.0, 0.3, 0.02], [3.0, 0.0]),
]


def _inertial_rhs(z, u, p):
    """``z = [X, Y, vX, vY, psi, r]``: the CG as a point mass under the body-frame force sum;
    the yaw row is the model's own (it is the same in both equations)."""
    vX, vY, psi, r = z[2], z[3], z[4], z[5]
    v = jnp.hypot(vX, vY)
    x = jnp.stack([z[0], z[1], psi, v, r, jnp.arctan2(vY, vX) - psi])
    F = axle_forces(x, u, p)
    cd, sd = jnp.cos(u[1]), jnp.sin(u[1])
    F_res = p.c_rr * p.m * p.g * jnp.tanh(v / p.v_rr) + p.c_d * v * jnp.abs(v)
    F_X = F["Fxf"] * cd - F["Fyf"] * sd + F["Fxr"] - F_res
    F_Y = F["Fxf"] * sd + F["Fyf"] * cd + F["Fyr"]
    aX = (F_X * jnp.cos(psi) - F_Y * jnp.sin(psi)) / p.m
    aY = (F_X * jnp.sin(psi) + F_Y * jnp.cos(psi)) / p.m
    return jnp.stack([vX, vY, aX, aY, r, dynamics(x, u, p)[4]])


@jax.jit
def _fd_rates(x, u, h=1e-4):
    """Central differences of |v| and of the course angle along the inertial motion."""
    c = x[2] + x[5]
    z0 = jnp.stack([x[0], x[1], x[3] * jnp.cos(c), x[3] * jnp.sin(c), x[2], x[4]])

    def rk4(z, dt):
        k1 = _inertial_rhs(z, u, EXACT)
        k2 = _inertial_rhs(z + 0.5 * dt * k1, u, EXACT)
        k3 = _inertial_rhs(z + 0.5 * dt * k2, u, EXACT)
        k4 = _inertial_rhs(z + dt * k3, u, EXACT)
        return z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    zp, zm = rk4(z0, h), rk4(z0, -h)
    speed = lambda z: jnp.hypot(z[2], z[3])  # noqa: E731
    course = lambda z: jnp.arctan2(z[3], z[2])  # noqa: E731
    return (speed(zp) - speed(zm)) / (2 * h), (course(zp) - course(zm)) / (2 * h)


@pytest.mark.parametrize("x, u", STATES)
def test_exact_rows_match_the_planar_motion(x, u):
    x, u = jnp.array(x), jnp.array(u)
    v_dot_fd, course_dot_fd = (float(a) for a in _fd_rates(x, u))
    f = dynamics(x, u, EXACT)
    assert float(f[3]) == pytest.approx(v_dot_fd, rel=1e-6, abs=1e-8)
    # course = psi + beta, so beta_dot = course_dot - r
    assert float(f[5]) == pytest.approx(course_dot_fd - float(x[4]), rel=1e-6, abs=1e-8)


def test_the_paper_equation_makes_sliding_free():
    """At drift sideslip the lateral force's component along the velocity slows the car;
    the paper's v_dot = a_x ignores it. Positions, yaw rows and grip driving agree."""
    x, u = jnp.array(STATES[1][0]), jnp.array(STATES[1][1])
    exact, paper = np.asarray(dynamics(x, u, EXACT)), np.asarray(dynamics(x, u, PAPER))
    F = axle_forces(x, u, PAPER)
    gap = float(exact[3] - paper[3])
    assert gap < -0.5  # m/s^2 lost to sliding at beta = -26 deg
    np.testing.assert_array_equal(exact[[0, 1, 2, 4]], paper[[0, 1, 2, 4]])
    F_Y = F["Fxf"] * jnp.sin(u[1]) + F["Fyf"] * jnp.cos(u[1]) + F["Fyr"]
    assert gap == pytest.approx(float(F_Y * jnp.sin(x[5]) / PAPER.m), rel=0.25)
    straight = jnp.array([0.0, 0.0, 0.0, 3.0, 0.0, 0.0]), jnp.array([0.5, 0.0])
    np.testing.assert_allclose(dynamics(*straight, EXACT), dynamics(*straight, PAPER), atol=1e-12)


def test_the_option_is_static_and_validated():
    assert EXACT.model.exact and not PAPER.model.exact
    leaves = jax.tree_util.tree_leaves(EXACT)
    assert len(leaves) == len(jax.tree_util.tree_leaves(PAPER))  # static: not a leaf
    assert jax.tree_util.tree_structure(EXACT) != jax.tree_util.tree_structure(PAPER)
    with pytest.raises(ValueError, match="exact_kinematics"):
        jaxdrift.VehicleParams.of(exact_kinematics=1.0)
    with pytest.raises(ValueError, match="kinematics = 'exakt'.*allowed: paper, exact"):
        jaxdrift.VehicleParams.of(kinematics="exakt")
    # below the blend the speed row is the paper's in both (the low-speed model is unchanged)
    slow = jnp.array([0.0, 0.0, 0.0, 0.3, 0.2, 0.1]), jnp.array([0.5, 0.2])
    assert float(dynamics(*slow, EXACT)[3]) == float(dynamics(*slow, PAPER)[3])
    assert math.isfinite(float(dynamics(*slow, EXACT)[5]))
