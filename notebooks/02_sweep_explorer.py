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
# # Sweep explorer: relabel a study live
#
# Load a study result (`jaxdrift study <spec.toml>` writes `<output>/results.nc`) and
# move the drift-detector thresholds: every slider change relabels all stored laps of
# all instances in one jitted call (the controller is not rerun, and nothing recompiles)
# and redraws
# (a) the first drift lap over the first swept value and a second axis (the next swept
# value, or `rho_th` over its slider range when the study sweeps one value),
# (b) the criterion plane of each instance's final recoverable lap, and
# (c) the lap you pick, on the track, coloured by sideslip, with its sustained-drift
# samples at the current thresholds.
#
# Data: the file named by `JAXDRIFT_STUDY` (e.g. `results/mu_grid/results.nc`; relative
# paths may be relative to the checkout), else a small study generated on first use in
# `results/notebooks/quick_study/` (3 friction values x 3 laps on a stadium, about 30 s).
# On that one nothing drifts at the nominal thresholds: lower `beta_th` and `rho_th` to
# see laps become drift laps.

# %%
import ipywidgets as widgets
import matplotlib.pyplot as plt
from IPython.display import display

from jaxdrift.analysis.explorer import NOMINAL, RANGES, UNITS, SweepExplorer
from jaxdrift.analysis.study_view import track_of
from jaxdrift.notebook_data import project_root, study_path
from jaxdrift.plotting.explorer import ExplorerFigure
from jaxdrift.sweep.store import load_dataset

path = study_path(project_root())
ds = load_dataset(path)
explorer = SweepExplorer(ds)
track = track_of(ds)
print(f"study {ds.attrs.get('study', '?')!r} from {path}")
print(f"swept: {dict(zip(explorer.dims, explorer.shape, strict=True))}, {explorer.laps.size} laps,"
      f" track {track.name}")  # fmt: skip

# %% [markdown]
# ## The explorer
# Sliders: `beta_th` (deg), `r_th` (rad/s), `rho_th` (-), `T_d` (s); below them, the
# instance and lap shown in panel (c). The callbacks are the plain methods
# `ExplorerFigure.update(beta_th_deg, r_th, rho_th, t_d)` and
# `ExplorerFigure.select(instance, lap)`.

# %%
view = ExplorerFigure(explorer, track)
plt.close(view.fig)  # shown in the output area below, redrawn on every change

sliders = {
    k: widgets.FloatSlider(value=NOMINAL[k], min=lo, max=hi, step=step, description=UNITS[k],
                           continuous_update=False, readout_format=".2f",
                           style={"description_width": "initial"})
    for k, (lo, hi, step) in RANGES.items()
}  # fmt: skip
instance = widgets.Dropdown(options=[(name, i) for i, name in enumerate(explorer.names)],
                            value=0, description="instance")  # fmt: skip
lap = widgets.IntSlider(value=int(explorer.laps[-1]), min=int(explorer.laps[0]),
                        max=int(explorer.laps[-1]), description="lap",
                        continuous_update=False)  # fmt: skip
status = widgets.HTML()
output = widgets.Output()


def show():
    lab = view.labels
    status.value = (f"<b>{lab.n_drift_laps}</b> drift laps; first drift lap per instance: "
                    f"{', '.join(str(int(f)) if f > 0 else '-' for f in lab.first)}")  # fmt: skip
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
controls = widgets.VBox([widgets.HBox(list(sliders.values())[:2]),
                         widgets.HBox(list(sliders.values())[2:]),
                         widgets.HBox([instance, lap]), status])  # fmt: skip
display(widgets.VBox([controls, output]))
show()

# %% [markdown]
# ## The same, driven from code
# Setting a slider's value runs its callback, exactly as dragging it does; this is also
# how the notebook is checked headless. Loose thresholds label more laps as drift laps.

# %%
before = view.labels.n_drift_laps
for k, v in {"beta_th_deg": 1.0, "r_th": 0.3, "rho_th": 0.3, "t_d": 0.3}.items():
    sliders[k].value = v
after = view.labels.n_drift_laps
print(f"drift laps: {before} at the nominal thresholds, {after} at beta_th = 1 deg, r_th = 0.3,"
      f" rho_th = 0.3, T_d = 0.3 s")  # fmt: skip
instance.value = explorer.n_instances - 1
print(f"panel (c) now shows {explorer.names[view.ex.selected]}, lap {view.lap}")

# %% [markdown]
# ## Beyond the sliders
# `explorer.relabel(...)` returns the first drift lap over the swept grid for any
# thresholds, e.g. to tabulate; `SweepExplorer(ds, heat_y="t_d")` puts another threshold
# (or a swept value) on the heatmap's y axis.

# %%
for rho in (0.2, 0.3, 0.5, 0.82):
    first = explorer.relabel(1.0, 0.3, rho, 0.1)
    print(f"beta_th = 1 deg, r_th = 0.3, T_d = 0.1 s, rho_th = {rho:g}: first drift lap "
          f"{first.tolist()}")  # fmt: skip

# %%
plt.close("all")
