"""Paper Fig. 3(a): normalised Fiala lateral force and incremental stiffness."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from jaxdrift.params import VehicleParams
from jaxdrift.vehicle.tire import fiala_lateral, incremental_stiffness, sliding_onset


def tire_curves(params: VehicleParams, chi_x=(0.0, 0.5, 0.8), alpha_max_deg=60.0, n=601):
    """Normalised curves on the rear axle's static load.

    Returns ``alpha_deg (n,)``, ``force (k, n)`` = ``|Fy| / (mu Fz)``, ``stiffness (k, n)``
    = ``C_t / C_alpha``, and ``onset_deg (k,)`` for each longitudinal utilisation
    ``chi_x = |Fx| / (mu Fz)``.
    """
    p = params
    Fz = float(p.m * p.g * p.lf / (p.lf + p.lr))
    mu, c = float(p.mu), float(p.c_alpha_r)
    alpha = jnp.radians(jnp.linspace(0.0, alpha_max_deg, n))
    chi = jnp.asarray(chi_x)
    Fx = chi * mu * Fz
    over_alpha = jax.vmap(lambda a, fx: fiala_lateral(a, Fz, fx, mu, c), (0, None))
    over_chi = jax.vmap(over_alpha, (None, 0))
    force = -over_chi(alpha, Fx) / (mu * Fz)
    stiff = jax.vmap(
        jax.vmap(lambda a, fx: incremental_stiffness(a, Fz, fx, mu, c), (0, None)), (None, 0)
    )(alpha, Fx) / (c * Fz)
    onset = jax.vmap(lambda fx: sliding_onset(Fz, fx, mu, c))(Fx)
    return (
        np.degrees(np.asarray(alpha)),
        np.asarray(force),
        np.asarray(stiff),
        np.degrees(np.asarray(onset)),
    )


def plot_tire_curves(params: VehicleParams, chi_x=(0.0, 0.5, 0.8), axes=None):
    """Draw force (top) and stiffness (bottom) panels; returns ``(fig, axes, artists)``."""
    alpha, force, stiff, onset = tire_curves(params, chi_x)
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(4.8, 5.2), sharex=True, constrained_layout=True)
    fig = axes[0].figure
    styles = ("-", "--", "-.", ":")
    artists = []
    for i, chi in enumerate(chi_x):
        ls = styles[i % len(styles)]
        col = plt.cm.viridis(0.1 + 0.7 * i / max(len(chi_x) - 1, 1))
        artists += axes[0].plot(alpha, force[i], ls, color=col, label=rf"$\chi_x={chi:g}$")
        artists += axes[1].plot(alpha, stiff[i], ls, color=col)
        j = np.searchsorted(alpha, onset[i])
        f_on = np.sqrt(max(1.0 - chi**2, 0.0))
        artists += axes[0].plot([onset[i]], [f_on], "o", mfc="none", color=col, ms=7)
        artists += axes[1].plot(
            [onset[i]], [stiff[i, min(j, len(alpha) - 1)]], "o", mfc="none", color=col, ms=7
        )
    axes[0].set_ylabel(r"$|F_y| / (\mu F_z)$  (-)")
    axes[1].set_ylabel(r"$C_t / C_\alpha$  (-)")
    axes[1].set_xlabel(r"slip angle $|\alpha|$ (deg)")
    axes[0].legend(title="open circles: sliding onset", fontsize=8, title_fontsize=8)
    axes[0].set_title(rf"Combined-slip Fiala, $\mu={float(params.mu):g}$, rear static load")
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig, axes, artists
