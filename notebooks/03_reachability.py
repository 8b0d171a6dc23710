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
# # Reachability: `R = v_att / v_grip`, interactively
#
# A corner of curvature `kappa` can be taken in steady grip up to
# `v_grip = sqrt(mu g / |kappa|)`; the boundary-reachability ratio `R = v_att / v_grip`
# says whether the speed the car can attain there (`v_att`) reaches that limit
# (`R >= 1`), the precondition for saturating the rear axle and for drift to emerge
# (paper Sec. 3.3). Sliders for friction, curvature and `v_att` redraw
# (a) `R` over friction x curvature at `v_att`, (b) `R` over friction x `v_att` at the
# curvature, both with their `R = 1` line and the chosen point ringed, and (c) the
# propulsion/brake-limited speed bound along `paper80` at that friction.
# Below them, `R` of a stored run with the achieved speed as `v_att` (same data as
# `01_main_case.py`: `JAXDRIFT_RUN`, else `results/main/run.nc`, else the small study).

# %%
import ipywidgets as widgets
import matplotlib.pyplot as plt
from IPython.display import display

import jaxdrift
from jaxdrift.analysis.reachability import run_reachability
from jaxdrift.notebook_data import project_root, run_dataset
from jaxdrift.plotting.explorer import ReachabilityFigure
from jaxdrift.plotting.reachability import plot_ratio_map_run

# %% [markdown]
# ## Interactive maps
# The callback is the plain method `ReachabilityFigure.update(mu, kappa, v_att)`; it
# returns the chosen point's `R`, `v_grip` and lateral demand `Lambda_y = R^2`. Changing
# `mu` does not recompile the speed-bound scan (friction is a traced leaf).

# %%
view = ReachabilityFigure(jaxdrift.paper80())
plt.close(view.fig)
SLIDER = {"layout": widgets.Layout(width="560px"), "style": {"description_width": "110px"},
          "continuous_update": False}  # fmt: skip
mu = widgets.FloatSlider(value=0.6, min=0.3, max=1.3, step=0.05, description="mu", **SLIDER)
kappa = widgets.FloatSlider(value=round(2 / 3, 3), min=0.05, max=1.0, step=0.01,
                            description="|kappa| (1/m)", readout_format=".3f",
                            **SLIDER)  # fmt: skip
v_att = widgets.FloatSlider(value=2.94, min=0.5, max=6.0, step=0.02, description="v_att (m/s)",
                            **SLIDER)  # fmt: skip
readout = widgets.HTML()
output = widgets.Output()
last: dict = {}  # the point of the latest redraw


def describe(point) -> str:
    verdict = "grip boundary reached" if point["R"] >= 1.0 else "below the grip boundary"
    return (f"R = {point['R']:.3f} ({verdict}); v_grip = {point['v_grip']:.3f} m/s; "
            f"Lambda_y = {point['Lambda_y']:.3f}")  # fmt: skip


def on_change(change=None):
    point = view.update(mu.value, kappa.value, v_att.value)
    last.update(point)
    text = describe(point)
    readout.value = "<b>" + text.replace("; ", "</b>; ", 1)  # the verdict in bold
    with output:
        output.clear_output(wait=True)
        display(view.fig)
    return point


for w in (mu, kappa, v_att):
    w.observe(on_change, names="value")
display(widgets.VBox([mu, kappa, v_att, readout, output]))
point = on_change()
print(describe(point))

# %% [markdown]
# The `paper80` hairpin (radius 1.5 m) at mu = 0.6: `v_grip` = 2.97 m/s, so the peak
# corner speed the main case learns (about 2.94 m/s, the initial `v_att`) puts it at
# `R` ~ 0.99. Raise `mu` and the same speed is far from the boundary:

# %%
for m in (0.6, 0.8, 1.0, 1.2):
    mu.value = m  # runs the callback, as dragging the slider does
    print(f"mu = {m:.1f}: {describe(last)}")
mu.value = 0.6
display(view.fig)  # a static copy at mu = 0.6, for saved or exported copies of the notebook

# %% [markdown]
# ## R along the laps of a stored run
# `R` over arc length x lap with the achieved speed as `v_att`; the critical corner is
# between the dashed lines.

# %%
ds, track, source = run_dataset(project_root())
rds = run_reachability(ds, track)
print(f"run: {source}; max R per corner and lap:")
display(rds["R_max"].to_pandas().round(3))
fig, _, _ = plot_ratio_map_run(rds, track)

# %%
plt.close("all")
