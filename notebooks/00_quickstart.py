# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     notebook_metadata_filter: kernelspec, jupytext, -jupytext.text_representation.format_version,
#       -jupytext.text_representation.jupytext_version
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Quick start: tyres, one plant rollout, parameters and batching
#
# Start here. This notebook needs no data and runs in about half a minute. It shows the
# combined-slip Fiala tyre (paper Fig. 3(a)), drives the single-track plant open loop
# for 4 s, and shows the two ideas everything else builds on: **parameters are pytrees**
# (every float is a leaf, validated on construction) and **a sweep is a leading axis on
# the swept leaf only** (vmap at the edge). Next: `01_main_case.py`.

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import jaxdrift
from jaxdrift.params import in_axes_of
from jaxdrift.plotting.tire import plot_tire_curves

# %% [markdown]
# ## Tyre curves
# Normalised lateral force `|Fy| / (mu Fz)` and incremental stiffness on the rear axle's
# static load, for three longitudinal utilisations `chi_x`; open circles mark sliding
# onset. Longitudinal force eats lateral capacity: the curve saturates earlier and lower.

# %%
vp = jaxdrift.VehicleParams(mu=0.6)
fig, _, _ = plot_tire_curves(vp, chi_x=(0.0, 0.5, 0.8))

# %% [markdown]
# ## Parameters
# `VehicleParams` and `ControllerParams` are equinox modules with the paper's Table 1
# defaults (SI units). Bad values are rejected with the field and its allowed range.

# %%
print(f"mu = {float(vp.mu)}, m = {float(vp.m)} kg, lf + lr = {float(vp.wheelbase):.2f} m")
try:
    jaxdrift.VehicleParams(mu=-1.0)
except ValueError as err:
    print("rejected:", err)

# %% [markdown]
# ## One plant rollout
# `plant_step(x, u, p)` advances one 0.05 s control period (10 RK4 sub-steps, zero-order
# hold) for **one** instance: state `x = [X, Y, psi, v, r, beta]`, input
# `u = [a_cmd, delta]`. A rollout is a `lax.scan` over it. Here: 2 m/s, a constant
# 0.5 m/s^2 command and 0.15 rad of steering, for 80 steps.


# %%
def rollout(x0, U, p):
    """States ``(K + 1, 6)`` from ``x0 (6,)`` under inputs ``U (K, 2)``, one instance."""

    def step(x, u):
        x_next = jaxdrift.plant_step(x, u, p)
        return x_next, x_next

    _, X = jax.lax.scan(step, x0, U)
    return jnp.concatenate([x0[None], X])


K, TS = 80, 0.05
x0 = jnp.array([0.0, 0.0, 0.0, 2.0, 0.0, 0.0])
U = jnp.tile(jnp.array([0.5, 0.15]), (K, 1))
X = jax.jit(rollout)(x0, U, vp)
t = np.arange(K + 1) * TS
print("final state", np.round(np.asarray(X[-1]), 3))

fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
axes[0].plot(X[:, 0], X[:, 1], color="0.1")
axes[0].set(xlabel="X (m)", ylabel="Y (m)", title="path, mu = 0.6", aspect="equal")
axes[1].plot(t, np.degrees(X[:, 5]), color="0.1", label=r"sideslip $\beta$ (deg)")
axes[1].plot(t, X[:, 3], "--", color="0.5", label="speed v (m/s)")
axes[1].set(xlabel="time (s)")
_ = axes[1].legend()  # assigned: a bare call would print the Legend object

# %% [markdown]
# ## Batching: a friction sweep is a leading axis on `mu` only
# Build the parameters with an array leaf and vmap with the in-axes pytree
# `in_axes_of(ps)` (0 on the swept leaves, None on the rest). One compiled call runs all
# seven frictions; calling it again with other values of the same shape does not
# recompile, because `mu` is a traced leaf.

# %%
traces = []


def rollout_counted(x0, U, p):
    traces.append(1)  # Python side effects run only while JAX traces (i.e. compiles)
    return rollout(x0, U, p)


ps = jaxdrift.VehicleParams(mu=jnp.linspace(0.3, 1.2, 7))
batched = jax.jit(jax.vmap(rollout_counted, in_axes=(None, None, in_axes_of(ps))))
XB = batched(x0, U, ps)  # (7, K + 1, 6)
forces = jax.vmap(jax.vmap(jaxdrift.axle_forces, in_axes=(0, 0, None)),
                  in_axes=(0, None, in_axes_of(ps)))(XB[:, :-1], U, ps)  # fmt: skip
print("batched states:", XB.shape, "; rear utilisation rho_r:", forces["rho_r"].shape)

batched(x0, U, jaxdrift.VehicleParams(mu=jnp.linspace(0.4, 1.0, 7)))  # other values
print("traces of the batched rollout after two calls:", len(traces))

fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(ps.mu)))
for mu, Xi, col in zip(np.asarray(ps.mu), XB, colours, strict=True):
    axes[0].plot(Xi[:, 0], Xi[:, 1], color=col, label=f"mu = {mu:.2f}")
axes[0].set(xlabel="X (m)", ylabel="Y (m)", title="same inputs, seven frictions", aspect="equal")
axes[0].legend(fontsize=7)
axes[1].plot(ps.mu, np.degrees(np.abs(XB[:, :, 5]).max(axis=1)), "o-", color="0.1")
axes[1].set(xlabel="friction coefficient mu (-)", ylabel=r"max $|\beta|$ (deg), circles",
            title="less grip: more sideslip, more rear-axle utilisation")  # fmt: skip
twin = axes[1].twinx()
twin.plot(ps.mu, forces["rho_r"].max(axis=1), "s--", color="0.5", mfc="white")
_ = twin.set_ylabel(r"max $\rho_r$ (-), squares")

# %% [markdown]
# ## Where to go next
# * `01_main_case.py`: a BE-LMPC run, its lap table and the paper's Figs. 5 and 6.
# * `02_sweep_explorer.py`: a study result, relabelled live with threshold sliders.
# * `03_reachability.py`: the reachability ratio `R = v_att / v_grip`, interactively.

# %%
plt.close("all")
