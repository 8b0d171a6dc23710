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
# # The main case: one BE-LMPC run, lap by lap
#
# Load a run Dataset (the schema is in the README, "Results on disk"), print its lap
# table, draw the paper's Fig. 5 and Fig. 6 panels and the sideslip along the track, and
# relabel the stored laps with other drift thresholds without rerunning the controller.
#
# Data: the file named by `JAXDRIFT_RUN`, else `results/main/run.nc` (written by
# `jaxdrift run`, about 70 s), else the mu = 0.6 instance of the small study that
# `02_sweep_explorer.py` uses (generated on first use, about 40 s: 6 laps on a stadium).
# Set `RUN_MAIN_CASE = True` below to run the full 12-lap main case here instead.

# %%
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import display

import jaxdrift
from jaxdrift.notebook_data import project_root, run_dataset
from jaxdrift.plotting import laps as lap_plots
from jaxdrift.plotting.explorer import plot_sideslip_path
from jaxdrift.sim import metrics

ROOT = project_root()
RUN_MAIN_CASE = False  # True: run mu = 0.6, 12 laps on paper80 (about 70 s; writes results/main)

if RUN_MAIN_CASE:  # what `jaxdrift run` does, with its defaults and files
    ds = jaxdrift.run(mu=0.6, out=ROOT / "results" / "main")
    track, source = jaxdrift.paper80(), "this notebook (results/main/run.nc)"
else:
    ds, track, source = run_dataset(ROOT)
print(f"run: {source}\ntrack {track.name} ({float(track.length):.2f} m), {ds.sizes['lap']} laps")

# %% [markdown]
# ## Lap table
# Lap time, envelope level eta, event (G grip, D sustained drift, X rejected) and the
# peaks the drift criterion looks at.

# %%
laps_table = pd.DataFrame(metrics.lap_table_rows(ds)).set_index("lap")
display(laps_table.round({"lap_time": 3, "eta": 2, "max_abs_beta_deg": 2, "max_rho_r": 3}))

# %% [markdown]
# ## Fig. 5: lap times, the two laps around the first drift lap, approach to the criterion
# Panel (c) shows the per-lap peaks and, in red, the joint criterion the detector tests
# (all three criteria held together over `T_d`): a lap whose peaks pass their thresholds
# at different moments is still a grip lap.

# %%
fig5, _, _ = lap_plots.plot_lap_overview(ds, track)

# %% [markdown]
# ## Fig. 6: states and inputs of those two laps along the lap
# Against arc length, so the corners (grey) line up; `x="time"` plots against the time in
# the lap instead. The realised acceleration `a_x` is the command less rolling resistance
# and drag, which is why holding speed takes a positive `a_cmd` (about 0.3 m/s^2 in the
# main case).

# %%
fig6, _, _ = lap_plots.plot_state_control(ds, track=track)

# %% [markdown]
# ## Phase plane through the critical corner (Fig. 3(b))
# Up to seven laps around the run's first drift lap (solid: drift laps).

# %%
fig3b, _, _ = lap_plots.plot_phase_plane(ds, track)

# %% [markdown]
# ## Trajectory on the track coloured by sideslip
# The last grip lap before the first drift lap and the first drift lap (else the last two
# laps), on one colour scale; the red band marks the samples of sustained drift.

# %%
pair = lap_plots.default_lap_pair(ds)
laps = {k: ds.sel(lap=k) for k in dict.fromkeys(pair)}
ok = {k: lap.valid.values.astype(bool) for k, lap in laps.items()}
peak = max(float(np.nanmax(np.abs(np.degrees(lap.beta.values)))) for lap in laps.values())
fig, axes = plt.subplots(1, len(laps), figsize=(6.5 * len(laps), 4.6), layout="constrained",
                         squeeze=False)  # fmt: skip
for ax, (k, lap) in zip(axes[0], laps.items(), strict=True):
    m = ok[k]
    plot_sideslip_path(track, lap.X.values[m], lap.Y.values[m], np.degrees(lap.beta.values[m]),
                       ax=ax, drift=lap.sustained_drift.values[m].astype(bool), vmax=peak,
                       title=f"lap {k} ({lap.event.values})")  # fmt: skip

# %% [markdown]
# ## Relabelling: first drift lap over a threshold grid
# `jaxdrift.relabel(ds, ...)` labels every stored lap at other drift thresholds (deg,
# rad/s, -, s; the ones not given stay nominal) in one vectorised call; the controller is
# not rerun. A list adds a dimension of that name, so one call spans the grid. It takes a
# study's Dataset the same way (`02_sweep_explorer.py` does this live with sliders).

# %%
lab = jaxdrift.relabel(ds, beta_th=[6.0, 8.0, 10.0, 12.0], rho_th=[0.75, 0.82, 0.90],
                       t_d=[0.20, 0.30, 0.50])  # fmt: skip
print(f"relabelled: {dict(lab.first_drift_lap.sizes)}; -1: no drift lap")
first = lab.first_drift_lap.to_series().unstack("t_d")  # rows (beta_th, rho_th)
display(first.rename_axis(index=["beta_th (deg)", "rho_th"], columns="T_d (s)"))

# %%
plt.close("all")
