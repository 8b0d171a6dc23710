"""Plant physics against closed forms, symmetry and independent integrators."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import jaxdrift
from jaxdrift.vehicle.integrate import expm_taylor, rk4_step, zoh_discretize
from jaxdrift.vehicle.plant import axle_forces, dynamics

step = jax.jit(jaxdrift.plant_step, static_argnames=("n_substeps",))


def _steady_circle(p, v, R):
    """Solve beta, delta, a_cmd for a steady circle of radius R at speed v (r = v/R)."""
    r = v / R

    def residual(z):
        x = jnp.array([0.0, 0.0, 0.0, v, r, z[0]])
        return dynamics(x, z[1:], p)[3:]

    J = jax.jit(jax.jacfwd(residual))
    res = jax.jit(residual)
    z = jnp.array([0.0, 0.3, float(p.lf + p.lr) / R])  # beta, a_cmd, delta
    for _ in range(50):
        z = z - jnp.linalg.solve(J(z), res(z))
    assert np.max(np.abs(res(z))) < 1e-10
    return float(z[0]), np.asarray(z[1:])


@pytest.mark.parametrize("v,R", [(1.5, 3.0), (2.0, 1.5)])
def test_holds_steady_circle(vehicle, v, R):
    beta, u = _steady_circle(vehicle, v, R)
    x = jnp.array([0.0, 0.0, 0.0, v, v / R, beta])
    # circle centre: left of the velocity direction (psi + beta) at distance R
    chi = beta
    centre = np.array([-R * np.sin(chi), R * np.cos(chi)])
    for _ in range(40):  # 2 s
        x = step(x, u, vehicle)
    np.testing.assert_allclose(x[3:], [v, v / R, beta], atol=1e-8)
    assert abs(np.hypot(*(np.asarray(x[:2]) - centre)) - R) < 1e-6


def test_coast_down_matches_resistance_ode(vehicle):
    p = vehicle
    m, g = float(p.m), float(p.g)

    def vdot(t, v):
        return -(float(p.c_rr) * m * g * np.tanh(v / float(p.v_rr)) + float(p.c_d) * v**2) / m

    sol = scipy.integrate.solve_ivp(vdot, (0, 3.0), [2.5], rtol=1e-12, atol=1e-12)
    x = jnp.array([0.0, 0.0, 0.0, 2.5, 0.0, 0.0])
    u = jnp.zeros(2)
    for _ in range(60):
        x = step(x, u, p)
    assert abs(float(x[3]) - sol.y[0, -1]) < 1e-9
    assert abs(float(x[1])) < 1e-12 and abs(float(x[2])) < 1e-12 and abs(float(x[5])) < 1e-12


def test_mirror_symmetry(vehicle):
    rng = np.random.default_rng(1)
    flip_x = np.array([1, -1, -1, 1, -1, -1.0])
    flip_u = np.array([1, -1.0])
    for _ in range(10):
        x = np.array([*rng.normal(size=3), rng.uniform(0.3, 3), *rng.normal(scale=0.5, size=2)])
        u = np.array([rng.normal(), rng.uniform(-0.4, 0.4)])
        np.testing.assert_allclose(
            dynamics(flip_x * x, flip_u * u, vehicle),
            flip_x * dynamics(x, u, vehicle),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            step(flip_x * x, flip_u * u, vehicle), flip_x * step(x, u, vehicle), atol=1e-12
        )


def test_jacobian_matches_central_differences(vehicle):
    rng = np.random.default_rng(2)
    jac = jax.jit(jax.jacfwd(dynamics, argnums=(0, 1)))
    for v in (0.7, 1.2, 2.8):  # inside the blend and above it
        x = np.array([0.3, -0.2, 0.5, v, 0.8, 0.12])
        u = np.array([0.4, 0.1])
        A, B = jac(x, u, vehicle)
        eps = 1e-6
        for _z, J, n in ((x, A, 6), (u, B, 2)):
            for j in range(n):
                dz = np.zeros(n)
                dz[j] = eps
                if n == 6:
                    fd = (dynamics(x + dz, u, vehicle) - dynamics(x - dz, u, vehicle)) / (2 * eps)
                else:
                    fd = (dynamics(x, u + dz, vehicle) - dynamics(x, u - dz, vehicle)) / (2 * eps)
                np.testing.assert_allclose(J[:, j], fd, rtol=1e-6, atol=1e-6)
    del rng


def test_expm_taylor_matches_scipy():
    rng = np.random.default_rng(3)
    for scale in (0.01, 1.0, 8.0):
        M = rng.normal(size=(9, 9)) * scale
        np.testing.assert_allclose(
            expm_taylor(jnp.asarray(M)),
            scipy.linalg.expm(M),
            rtol=1e-11,
            atol=1e-11 * np.exp(9 * scale),
        )


def test_zoh_exact_for_linear_system():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6)) * 3
    B = rng.normal(size=(6, 2))
    d = rng.normal(size=6)
    x0, u, Ts = rng.normal(size=6), rng.normal(size=2), 0.05
    Ad, Bd, cd = zoh_discretize(jnp.asarray(A), jnp.asarray(B), jnp.asarray(d), Ts)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * Ts), rtol=1e-12, atol=1e-13)
    sol = scipy.integrate.solve_ivp(
        lambda t, x: A @ x + B @ u + d, (0, Ts), x0, rtol=1e-13, atol=1e-13
    )
    np.testing.assert_allclose(Ad @ x0 + Bd @ u + cd, sol.y[:, -1], rtol=1e-10, atol=1e-11)


def test_rk4_fourth_order(vehicle):
    # Perturbed steady turn: slip angles keep one sign, where the Fiala force is smooth
    # (|h| h is only C1 at zero slip, which would cap the observed order).
    beta, u = _steady_circle(vehicle, 2.0, 3.0)
    x0 = jnp.array([0.0, 0.0, 0.1, 2.0, 2.0 / 3.0 + 0.1, beta - 0.03])
    u = jnp.asarray(u)
    T = 0.4

    def integrate(n):
        f = jax.jit(
            lambda x: jax.lax.fori_loop(0, n, lambda _, xi: rk4_step(xi, u, vehicle, T / n), x)
        )
        return np.asarray(f(x0))

    ref = integrate(4096)
    errs = [np.max(np.abs(integrate(n) - ref)) for n in (16, 32, 64)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7) and np.all(orders < 4.5), orders


def test_vmapped_mu_batch_equals_loop_without_recompiling():
    mus = jnp.linspace(0.4, 1.2, 8)
    params = jaxdrift.VehicleParams(mu=mus)
    x = jnp.array([0.0, 0.0, 0.0, 2.5, 1.5, -0.2])
    u = jnp.array([1.0, 0.3])
    batched = jax.jit(
        jax.vmap(jaxdrift.plant_step, in_axes=(None, None, jaxdrift.params.in_axes_of(params)))
    )
    out = batched(x, u, params)
    for i, mu in enumerate(mus):
        np.testing.assert_allclose(out[i], step(x, u, jaxdrift.VehicleParams(mu=mu)), atol=1e-13)
    batched(x, u, jaxdrift.VehicleParams(mu=mus * 0.9))
    assert batched._cache_size() == 1


def test_linearize_batched_over_instances(vehicle):
    N = 25
    X = jnp.tile(jnp.array([0.0, 0.0, 0.0, 2.0, 1.0, -0.1]), (N, 1))
    U = jnp.tile(jnp.array([0.3, 0.2]), (N, 1))
    params = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0]))
    lin = jax.jit(
        jax.vmap(jaxdrift.linearize, in_axes=(None, None, jaxdrift.params.in_axes_of(params)))
    )
    A, B, c = lin(X, U, params)
    assert A.shape == (2, N, 6, 6) and B.shape == (2, N, 6, 2) and c.shape == (2, N, 6)
    # The affine ZOH model is a first-order-in-time approximation of the nonlinear flow:
    # its one-step error is O(Ts^3) (value and slope of f match at the point).
    lin1 = jax.jit(jaxdrift.linearize)
    for _i, mu in enumerate((0.6, 1.0)):
        p = jaxdrift.VehicleParams(mu=mu)
        errs = []
        for Ts in (0.02, 0.01, 0.005):
            A1, B1, c1 = lin1(X[:1], U[:1], p, Ts)
            pred = A1[0] @ X[0] + B1[0] @ U[0] + c1[0]
            errs.append(np.max(np.abs(pred - step(X[0], U[0], p, Ts))))
        ratios = np.array(errs[:-1]) / np.array(errs[1:])
        assert np.all((ratios > 6.0) & (ratios < 10.0)), ratios
    np.testing.assert_allclose(A[0], jaxdrift.linearize(X, U, jaxdrift.VehicleParams(mu=0.6))[0])


def test_axle_forces_fields_and_load_floor(vehicle):
    F = axle_forces(jnp.array([0, 0, 0, 2.0, 0.5, 0.1]), jnp.array([1.0, 0.1]), vehicle)
    for k in ("Fxf", "Fxr", "Fyf", "Fyr", "Fzf", "Fzr", "rho_f", "rho_r", "alpha_f", "alpha_r"):
        assert k in F
    m, g = float(vehicle.m), float(vehicle.g)
    assert np.isclose(F["Fzf"] + F["Fzr"], m * g)  # load transfer conserves total load
    # a huge (unphysical) CG height drives the front load to the floor
    tall = jaxdrift.VehicleParams(h=5.0)
    F2 = axle_forces(jnp.array([0, 0, 0, 2.0, 0.0, 0.0]), jnp.array([3.9, 0.0]), tall)
    assert np.isclose(F2["Fzf"], 0.05 * m * g)


@pytest.mark.parametrize(
    "field,value",
    [
        ("mu", 0.0),
        ("m", -1.0),
        ("Iz", 0.0),
        ("lambda_x", 1.2),
        ("F_d_max", -1.0),
        ("c_d", float("nan")),
    ],
)
def test_bad_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"VehicleParams\.{field}.*allowed"):
        jaxdrift.VehicleParams(**{field: value})


def test_controller_params_validation():
    with pytest.raises(ValueError, match="ControllerParams.q_s"):
        jaxdrift.ControllerParams(q_s=-1.0)
    with pytest.raises(ValueError, match="ControllerParams.N"):
        jaxdrift.ControllerParams(N=1)
