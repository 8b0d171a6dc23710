"""Issue 12 item 16: shapes of the vehicle API and the parameter pytrees are checked up front.

Shape checks run while tracing, so every wrong call below fails before anything compiles.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.params import in_axes_of
from jaxdrift.vehicle.integrate import linearize_point, rk4_step
from jaxdrift.vehicle.plant import axle_forces, dynamics

X0 = jnp.array([0.0, 0.0, 0.0, 2.0, 0.5, 0.1])
U0 = jnp.array([0.3, 0.1])


def _one_point_calls(p):
    return {
        "dynamics": lambda x, u: dynamics(x, u, p),
        "axle_forces": lambda x, u: axle_forces(x, u, p),
        "rk4_step": lambda x, u: rk4_step(x, u, p, 0.005),
        "plant_step": lambda x, u: jaxdrift.plant_step(x, u, p),
        "linearize_point": lambda x, u: linearize_point(x, u, p),
    }


@pytest.mark.parametrize(
    "fn", ["dynamics", "axle_forces", "rk4_step", "plant_step", "linearize_point"]
)
@pytest.mark.parametrize(
    "x_shape,u_shape,arg",
    [
        ((6,), (1,), "u"),
        ((6,), (3,), "u"),
        ((6,), (), "u"),
        ((5,), (2,), "x"),
        ((7,), (2,), "x"),
        ((1, 6), (2,), "x"),
        ((6,), (1, 2), "u"),
    ],
)
def test_wrong_state_or_input_shape_names_the_argument(vehicle, fn, x_shape, u_shape, arg):
    call = _one_point_calls(vehicle)[fn]
    x, u = jnp.ones(x_shape), jnp.ones(u_shape)
    want = r"\(6,\)" if arg == "x" else r"\(2,\)"
    with pytest.raises(ValueError, match=rf"{fn}: {arg} must have shape {want}.*got"):
        call(x, u)
    with pytest.raises(ValueError, match=rf"{fn}: {arg} must have shape {want}"):
        jax.jit(call)(x, u)


def test_vmap_sees_per_instance_shapes(vehicle):
    step = jax.vmap(lambda x, u: jaxdrift.plant_step(x, u, vehicle, 0.05, 2))
    out = step(jnp.tile(X0, (3, 1)), jnp.tile(U0, (3, 1)))
    assert out.shape == (3, 6) and np.all(np.isfinite(out))
    with pytest.raises(ValueError, match=r"plant_step: u must have shape \(2,\).*got \(3,\)"):
        step(jnp.tile(X0, (3, 1)), jnp.ones((3, 3)))


def test_linearize_checks_trajectory_shapes(vehicle):
    X, U = jnp.tile(X0, (4, 1)), jnp.tile(U0, (4, 1))
    with pytest.raises(ValueError, match=r"linearize: U must have shape \(4, 2\).*got \(4, 3\)"):
        jaxdrift.linearize(X, jnp.ones((4, 3)), vehicle)
    with pytest.raises(ValueError, match=r"linearize: U must have shape \(4, 2\).*got \(3, 2\)"):
        jaxdrift.linearize(X, U[:3], vehicle)
    with pytest.raises(ValueError, match=r"linearize: X must have shape \(N, 6\).*got \(4, 5\)"):
        jaxdrift.linearize(X[:, :5], U, vehicle)
    with pytest.raises(ValueError, match=r"linearize: X must have shape \(N, 6\).*got \(6,\)"):
        jaxdrift.linearize(X0, U0, vehicle)


# ------------------------------------------------------------------ parameter pytrees
@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"mu": "abc"}, r"VehicleParams\.mu = 'abc' is not a number"),
        ({"mu": None}, r"VehicleParams\.mu = None is not a number"),
        ({"m": True}, r"VehicleParams\.m = True is not a number"),
        ({"mu": 0.6 + 0.1j}, r"VehicleParams\.mu = .* is not a number"),
        ({"mu": [0.5, "x"]}, r"VehicleParams\.mu = .* is not a number"),
        ({"mu": np.full((2, 3), 0.6)}, r"VehicleParams\.mu has shape \(2, 3\)"),
        ({"mu": [[0.6]]}, r"VehicleParams\.mu has shape \(1, 1\)"),
        ({"mu": jnp.zeros(0)}, r"VehicleParams\.mu is empty"),
        ({"mu": [0.5, 0.6], "m": [3.0, 3.1, 3.2]}, r"VehicleParams\.m has 3 values but mu has 2"),
    ],
)
def test_vehicle_params_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jaxdrift.VehicleParams(**kwargs)


def test_controller_params_name_the_field():
    with pytest.raises(ValueError, match=r"ControllerParams\.q_s = 'big' is not a number"):
        jaxdrift.ControllerParams(q_s="big")
    with pytest.raises(ValueError, match=r"ControllerParams\.Ts has shape \(2, 1\)"):
        jaxdrift.ControllerParams(Ts=np.full((2, 1), 0.05))
    with pytest.raises(ValueError, match=r"ControllerParams\.r0 has 2 values but Ts has 3"):
        jaxdrift.ControllerParams(Ts=[0.05, 0.05, 0.05], r0=[2.0, 2.1])
    with pytest.raises(ValueError, match=r"ControllerParams\.N = True"):
        jaxdrift.ControllerParams(N=True)


def test_valid_sweeps_and_tracing_still_work():
    p = jaxdrift.VehicleParams(mu=[0.5, 0.6, 0.7], m=np.array([3.0, 3.1, 3.2]), Iz=0.05)
    assert p.mu.dtype == jnp.float64 and p.m.shape == (3,) and p.Iz.shape == ()
    assert float(jaxdrift.VehicleParams(mu=np.float32(0.5), m=3).m) == 3.0
    # Construction from tracers (inside jit / vmap) skips validation, as does unflattening.
    mu = jax.vmap(lambda m: jaxdrift.VehicleParams(mu=m).mu)(jnp.array([0.4, 0.5]))
    np.testing.assert_array_equal(mu, [0.4, 0.5])
    beta0 = jax.jit(lambda b: jaxdrift.ControllerParams(beta0=b).beta0)(0.1)
    assert float(beta0) == 0.1
    vmapped = jax.vmap(lambda q: q.mu * 2.0, in_axes=(in_axes_of(p),))(p)
    np.testing.assert_allclose(vmapped, [1.0, 1.2, 1.4])
    assert float(eqx.tree_at(lambda q: q.h, jaxdrift.VehicleParams(), 0.1).h) == 0.1
