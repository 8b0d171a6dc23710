"""Fiala tyre: continuity, slopes, symmetry and plateau from its own definition."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrift.vehicle.tire import (
    fiala_lateral,
    incremental_stiffness,
    residual_capacity,
    sliding_onset,
)

FZ, MU, C = 15.7, 0.6, 2.3
dF = jax.jit(jax.grad(fiala_lateral), static_argnames=())


@pytest.mark.parametrize("Fx", [0.0, 4.0, -6.0])
def test_c1_at_sliding_onset(Fx):
    a_star = float(sliding_onset(FZ, Fx, MU, C))
    for sign in (1.0, -1.0):
        a = sign * a_star
        lo, hi = a - 1e-7, a + 1e-7
        f_lo, f_hi = fiala_lateral(lo, FZ, Fx, MU, C), fiala_lateral(hi, FZ, Fx, MU, C)
        assert abs(f_lo - f_hi) < 1e-5
        # derivative from both sides tends to zero (the saturated branch is flat)
        assert abs(dF(lo, FZ, Fx, MU, C)) < 1e-4
        assert abs(dF(hi, FZ, Fx, MU, C)) < 1e-4
        # and is nonzero just inside the adhesion branch, so the test can tell
        assert abs(dF(a * 0.9, FZ, Fx, MU, C)) > 1e-2


def test_slope_at_zero_slip_is_minus_C_alpha():
    for Fx in (0.0, 3.0):
        assert np.isclose(dF(0.0, FZ, Fx, MU, C), -C * FZ, rtol=1e-12)


def test_odd_in_alpha():
    a = jnp.linspace(-1.2, 1.2, 101)
    f = jax.vmap(fiala_lateral, (0, None, None, None, None))
    np.testing.assert_allclose(f(a, FZ, 2.0, MU, C), -f(-a, FZ, 2.0, MU, C), atol=1e-12)


@pytest.mark.parametrize("Fx", [0.0, 5.0])
def test_plateau_is_residual_capacity(Fx):
    cap = residual_capacity(FZ, Fx, MU)
    assert np.isclose(cap, np.sqrt((MU * FZ) ** 2 - Fx**2))
    for a in (1.0, 1.3, -1.0):
        assert np.isclose(fiala_lateral(a, FZ, Fx, MU, C), -np.sign(a) * cap, rtol=1e-12)


def test_capacity_floor_keeps_force_finite():
    f = fiala_lateral(0.2, FZ, 2 * MU * FZ, MU, C)
    assert np.isfinite(f) and abs(f) <= 1e-3 + 1e-12
    assert np.isfinite(dF(0.2, FZ, 2 * MU * FZ, MU, C))


def test_eq12_equals_autodiff():
    rng = np.random.default_rng(0)
    for _ in range(20):
        Fx = rng.uniform(-8, 8)
        a = rng.uniform(-1, 1) * float(sliding_onset(FZ, Fx, MU, C)) * 1.3
        ct = incremental_stiffness(a, FZ, Fx, MU, C)
        assert np.isclose(ct, -dF(a, FZ, Fx, MU, C), rtol=1e-10, atol=1e-10)
