"""Local empirical safe set (paper eqs. 15-17, SPEC section 3).

A stored lap is a fixed-size buffer: states ``X (K, nx)``, lap arc length ``sigma (K,)``
(metres from that lap's start line; the overhang continues past ``L``), cost-to-go
``Q (K,)`` (remaining control steps; negative in the overhang) and a fill count. Laps are
stacked on a leading axis ``(n_laps, K, ...)``. Everything is one instance: vmap it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

from jaxdrift.vehicle.model import VehicleModel

TWO_PI = 2.0 * math.pi
I_PSI = VehicleModel.index("psi")  # the paper's model; another model passes its own


def align_heading(psi, psi_ref):
    """Shift ``psi`` by whole turns so it sits nearest ``psi_ref`` (unwrapped headings)."""
    return psi + TWO_PI * jnp.round((psi_ref - psi) / TWO_PI)


def nearest_index(sigma, count, sigma_query):
    """Index of the stored sample whose arc length is nearest ``sigma_query``.

    A sorted search (laps progress monotonically in ``sigma``); samples past ``count`` are
    padding and never chosen.
    """
    K = sigma.shape[0]
    count = jnp.asarray(count).astype(jnp.int32)
    valid = jnp.arange(K, dtype=jnp.int32) < count
    sig = jnp.where(valid, sigma, jnp.inf)
    i = jnp.clip(jnp.searchsorted(sig, sigma_query).astype(jnp.int32), 1, K - 1)
    lower_nearer = jnp.abs(sig[i - 1] - sigma_query) <= jnp.abs(sig[i] - sigma_query)
    return jnp.clip(jnp.where(lower_nearer, i - 1, i), 0, jnp.maximum(count - 1, 0))


def select_lap(X, sigma, Q, count, sigma_query, psi_query, n_ss: int, i_psi: int = I_PSI):
    """Window of ``n_ss`` samples (7 before, 8 after the nearest for n_ss = 16) of one lap;
    ``i_psi`` is the heading's position in the state.

    Returns ``Xs (n_ss, nx)`` with headings aligned to ``psi_query``, ``Qt (n_ss,)`` the
    cost-to-go shifted so its minimum in the window is zero, and ``start`` (int).
    """
    count = jnp.asarray(count).astype(jnp.int32)
    i = nearest_index(sigma, count, sigma_query)
    before = (n_ss - 1) // 2
    start = jnp.clip(i - before, 0, jnp.maximum(count - n_ss, 0))
    Xs = lax.dynamic_slice_in_dim(X, start, n_ss, axis=0)
    Qs = lax.dynamic_slice_in_dim(Q, start, n_ss, axis=0)
    Xs = Xs.at[:, i_psi].set(align_heading(Xs[:, i_psi], psi_query))
    return Xs, Qs - jnp.min(Qs), start


def select_local(ss_X, ss_sigma, ss_Q, ss_count, sigma_query, psi_query, n_ss: int):
    """Local safe set from every stored lap: ``Xs (n_laps * n_ss, 6)``, ``Qt (n_laps * n_ss,)``.

    Args: ss_X (n_laps, K, nx), ss_sigma (n_laps, K), ss_Q (n_laps, K), ss_count (n_laps,).
    """
    Xs, Qt, _ = jax.vmap(select_lap, in_axes=(0, 0, 0, 0, None, None, None))(
        ss_X, ss_sigma, ss_Q, ss_count, sigma_query, psi_query, n_ss
    )
    return Xs.reshape(-1, Xs.shape[-1]), Qt.reshape(-1)
