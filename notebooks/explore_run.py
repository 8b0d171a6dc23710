# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Exploring a BE-LMPC run
#
# Load the Dataset written by `jaxdrift run` (default `results/main/run.nc`; set
# `JAXDRIFT_RUN` to another file), look at the lap table and figures, and relabel the
# stored trajectories with other drift thresholds without re-running the controller.
# Open it as a notebook with `jupytext --to notebook notebooks/explore_run.py`.

# %%
import os

import matplotlib

matplotlib.use(os.environ.get("MPLBACKEND", "Agg"))
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxdrift  # noqa: E402
from jaxdrift.plotting import laps as lap_plots  # noqa: E402
from jaxdrift.sim import metrics  # noqa: E402
from jaxdrift.sim.detector import relabel_grid  # noqa: E402
from jaxdrift.sweep.store import load_dataset  # noqa: E402

ds = load_dataset(os.environ.get("JAXDRIFT_RUN", "results/main/run.nc"))
track = jaxdrift.track.load_track(ds.attrs.get("track", "paper80"))
print(metrics.lap_table(ds))

# %% [markdown]
# ## Lap overview (paper Fig. 5) and the phase plane through the critical corner

# %%
fig, _, _ = lap_plots.plot_lap_overview(ds, track)
fig2, _, _ = lap_plots.plot_phase_plane(ds, track)

# %% [markdown]
# ## Relabelling: first drift lap over a threshold grid
# One vectorised call over the outer product of thresholds; the controller is not re-run.

# %%
beta_th = np.radians([6.0, 8.0, 10.0, 12.0])
rho_th = np.array([0.75, 0.82, 0.90])
t_d = np.array([0.20, 0.30, 0.50])
out = relabel_grid(
    ds.beta.values, ds.r.values, ds.rho_r.values, ds.valid.values.astype(bool),
    beta_th, np.array([0.45]), rho_th, t_d, dt=0.05,
    lap_numbers=ds.lap.values, lap_mask=ds.accepted.values.astype(bool),
)  # fmt: skip
first = np.asarray(out["first_drift_lap"])[:, 0]  # (beta, rho, t_d)
for j, rho in enumerate(rho_th):
    print(f"rho_th = {rho:.2f}: first drift lap (rows beta_th 6..12 deg, cols T_d 0.2/0.3/0.5 s)")
    print(first[:, j, :])

# %%
plt.close("all")
