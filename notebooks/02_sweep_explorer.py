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
# # Sweep explorer: relabel a study live
#
# Load a study result (`jaxdrift study <spec.toml>` writes `<output>/results.nc`) and
# move the drift-detector thresholds: every slider change relabels all stored laps of
# all instances in one jitted call (the controller is not rerun, and nothing recompiles)
# and redraws
# (a) the first drift lap over the first swept value and a second axis (the next swept
# value, or `rho_th` over its slider range when the study sweeps one value),
# (b) each instance's final recoverable lap on the criterion plane: the criteria held
# over its best `T_d` window, so a marker in the hatched region is a drift lap, and
# (c) the lap you pick, on the track, coloured by sideslip, with its sustained-drift
# samples at the current thresholds.
#
# Data: the file named by `JAXDRIFT_STUDY` (e.g. `results/mu_grid/results.nc`; relative
# paths may be relative to the checkout), else a small study generated on first use in
# `results/notebooks/quick_study/`: 3 friction values x 6 laps on a stadium (about 40 s).
# At the nominal thresholds its mu = 0.4 instance drifts from lap 5.

# %%
import ipywidgets as widgets
import matplotlib.pyplot as plt
import pandas as pd
from IPython.display import display

from jaxdrift.analysis.explorer import NOMINAL, RANGES, UNITS, SweepExplorer
from jaxdrift.analysis.study_view import track_of
from jaxdrift.notebook_data import project_root, shown_path, study_path
from jaxdrift.plotting.explorer import ExplorerFigure
from jaxdrift.storage.store import load_dataset

path = study_path(project_root())
ds = load_dataset(path)
explorer = SweepExplorer(ds)
track = track_of(ds)
print(f"study {ds.attrs.get('study', '?')!r} from {shown_path(path, project_root())}")
print(f"swept: {dict(zip(explorer.dims, explorer.shape, strict=True))}, {explorer.laps.size} laps,"
      f" track {track.name}")  # fmt: skip


def first_drift_table(labels):
    """First drift lap and lap events per instance, as a table."""
    return pd.DataFrame(
        {"first drift lap": [int(f) if f > 0 else None for f in labels.first],
         "events": ["".join(e or "." for e in row) for row in labels.events]},
        index=pd.Index(explorer.names, name="instance"),
    ).astype({"first drift lap": "Int64"})  # fmt: skip


display(first_drift_table(explorer.labels(**NOMINAL)))

# %% [markdown]
# ## The explorer
# Sliders: `beta_th` (deg), `r_th` (rad/s), `rho_th` (-), `T_d` (s), each on a grid
# that holds its nominal value (8.0, 0.45, 0.82, 0.30; click a slider and use the arrow
# keys to step); below them, the instance and lap shown in panel (c). The callbacks are
# the plain methods `ExplorerFigure.update(beta_th_deg, r_th, rho_th, t_d)` and
# `ExplorerFigure.select(instance, lap)`.

# %%
view = ExplorerFigure(explorer, track)
plt.close(view.fig)  # shown in the output area below, redrawn on every change

SLIDER = {"layout": widgets.Layout(width="560px"), "style": {"description_width": "110px"},
          "continuous_update": False}  # fmt: skip
FORMAT = {"beta_th_deg": ".1f", "r_th": ".2f", "rho_th": ".2f", "t_d": ".2f"}
sliders = {
    k: widgets.FloatSlider(value=NOMINAL[k], min=lo, max=hi, step=step, description=UNITS[k],
                           readout_format=FORMAT[k], **SLIDER)
    for k, (lo, hi, step) in RANGES.items()
}  # fmt: skip
instance = widgets.Dropdown(options=[(name, i) for i, name in enumerate(explorer.names)],
                            value=0, description="instance", layout=SLIDER["layout"],
                            style=SLIDER["style"])  # fmt: skip
lap = widgets.IntSlider(value=int(explorer.laps[-1]), min=int(explorer.laps[0]),
                        max=int(explorer.laps[-1]), description="lap", **SLIDER)  # fmt: skip
status = widgets.HTML()
output = widgets.Output()


def show():
    lab = view.labels
    firsts = ", ".join(str(int(f)) if f > 0 else "-" for f in lab.first)
    status.value = f"<b>{lab.n_drift_laps}</b> drift laps; first drift lap per instance: {firsts}"
    with output:
        output.clear_output(wait=True)
        display(view.fig)


def on_thresholds(change=None):
    view.update(**{k: s.value for k, s in sliders.items()})
    show()


def on_pick(change=None):
    view.select(instance.value, lap.value)
    show()


for s in sliders.values():
    s.observe(on_thresholds, names="value")
instance.observe(on_pick, names="value")
lap.observe(on_pick, names="value")
display(widgets.VBox([*sliders.values(), instance, lap, status, output]))
show()

# %% [markdown]
# ## The same, as a static figure
# The explorer at the nominal thresholds as a plain image, so a saved or exported copy
# of this notebook shows it without a running kernel.

# %%
view.update(**NOMINAL)
display(view.fig)

# %% [markdown]
# ## The same, driven from code
# Setting a slider's value runs its callback, exactly as dragging it does; this is also
# how the notebook is checked headless. Loose thresholds label more laps as drift laps;
# the cell puts every control back where it was, so the explorer above ends at the
# nominal thresholds.

# %%
LOOSE = {"beta_th_deg": 1.0, "r_th": 0.3, "rho_th": 0.3, "t_d": 0.3}
before = view.labels.n_drift_laps
for k, v in LOOSE.items():
    sliders[k].value = v
after = view.labels.n_drift_laps
picked = explorer.n_instances - 1
instance.value = picked
shown = f"{explorer.names[view.ex.selected]}, lap {view.lap}"
for k, v in NOMINAL.items():
    sliders[k].value = v
instance.value = 0
print(f"drift laps: {before} at the nominal thresholds, {after} at beta_th = 1 deg, r_th = 0.3,"
      f" rho_th = 0.3, T_d = 0.3 s; back at nominal: {view.labels.n_drift_laps}")  # fmt: skip
print(f"panel (c) showed {shown}; now {explorer.names[view.ex.selected]}, lap {view.lap}")

# %% [markdown]
# ## Beyond the sliders
# `explorer.relabel(...)` returns the first drift lap over the swept grid for any
# thresholds, e.g. to tabulate (`-1`: no drift lap); `SweepExplorer(ds, heat_y="t_d")`
# puts another threshold (or a swept value) on the heatmap's y axis.

# %%
rows = {f"rho_th = {rho:g}": explorer.relabel(NOMINAL["beta_th_deg"], NOMINAL["r_th"], rho,
                                              NOMINAL["t_d"]).reshape(-1)
        for rho in (0.5, 0.6, 0.7, 0.82, 0.9)}  # fmt: skip
display(pd.DataFrame(rows, index=pd.Index(explorer.names, name="first drift lap")).T)

# %%
plt.close("all")
