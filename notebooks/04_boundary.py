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
# # Boundary studies: where drift begins, round by round, and a model axis
#
# A boundary study (`kind = "boundary"`) asks *where* the answer changes instead of
# answering every cell of a grid: a round of points over the range, then each later
# round inside the bracket where the answer changed, until the bracket is as narrow as
# asked or the budget is spent. This notebook runs a small one (where, between
# mu = 0.3 and 1.0, BE-LMPC stops drifting within 6 laps on the stadium: 4 points a
# round, at most 12, resolution 0.02, so three rounds: 45 s to 2 min on 2 cores, the
# longer when the engine is not compiled yet), watches its rounds come in, then shows
# its boundary, every point it evaluated, and a sweep over an axis of the controller's
# model (`model.tire`, under a minute more: a new model compiles once).
#
# Data: the studies are written under `JAXDRIFT_NOTEBOOK_DATA` if set, else
# `results/notebooks/` in the checkout (`quick_boundary/`, `model_tire/`). Run again,
# they resume: every stored chunk is found and skipped, so a finished study only loads
# (seconds). The same question at a larger size is `jaxdrift study
# studies/first_boundary.toml` (the tutorial "A first boundary study").

# %%
import threading
import time

import matplotlib.pyplot as plt
import pandas as pd
from IPython.display import clear_output, display

import jaxdrift
from jaxdrift.notebook_data import (
    data_dir,
    project_root,
    quick_boundary_spec,
    shown_path,
    stored_points,
)
from jaxdrift.plotting.boundary import plot_boundary_1d
from jaxdrift.report.boundary import crossings, summary_text
from jaxdrift.report.overview import overview
from jaxdrift.sweep.boundary_study import boundary_axes
from jaxdrift.sweep.spec import parse_spec

root = project_root()
spec = quick_boundary_spec(data_dir(root) / "quick_boundary")
parsed = parse_spec(spec)  # a mistake in the spec is named here, before anything starts
b = parsed.boundary
(lo, hi), level = b["ranges"]["mu"], b["level"]
print(f"study {parsed.name!r} in {shown_path(parsed.output, root)}: {b['target']} over mu in "
      f"[{lo:g}, {hi:g}], {parsed.laps} laps on {parsed.track}; {b['batch']} points a round, "
      f"at most {b['budget']}")  # fmt: skip
study = None

# %% [markdown]
# ## Start it in the background
# `jaxdrift.study(spec)` runs the study (or resumes it) as `jaxdrift study` does and
# returns its Dataset; here it runs in a thread, so that the next cell can draw while
# it works (the chunks themselves run on worker processes). Running this cell again
# while the study runs starts nothing; a second study in the same folder would be
# refused anyway (the folder is locked while one runs).

# %%
if study is None or not study.is_alive():
    result = {}

    def run_study():
        try:
            result["ds"] = jaxdrift.study(spec, progress=False)
        except BaseException as err:  # raised again by the cells below, in their own thread
            result["error"] = err

    t0 = time.monotonic()
    study = threading.Thread(target=run_study, name="boundary-study", daemon=True)
    study.start()

# %% [markdown]
# ## The live view
# A study stores each chunk of a round as it finishes (`chunks/chunk_NNNNN.nc`, written
# whole and renamed into place). Every 2 s this cell reads what is stored
# (`stored_points`: each point's round and the target its learner is told), and redraws
# the points coloured by round, the level, and the bracket and crossing as they stand,
# whenever a chunk has come in; it ends when the study does. The first chunk takes
# longest: the workers start and the closed loop compiles (or loads from the compilation
# cache). Interrupting the kernel stops this view, not the study; run the cell again to
# watch on.

# %%
axes = boundary_axes(parsed)


def draw_live(points, elapsed_s):
    """The stored points of the study, its bracket and crossing so far, as a figure."""
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    plt.close(fig)  # shown by display() below, not again at the end of the cell
    found = []
    if len(points):
        x, v = points["mu"].to_numpy(), points["target"].to_numpy()
        found = crossings(axes, x[:, None], v, level)
        c = found[0] if found else {}
        plot_boundary_1d(x, v, level, crossing=c.get("crossing"),
                         bracket=(c["lo"], c["hi"]) if c else None, ax=ax, label="mu",
                         value_label=f"drifts within {parsed.laps} laps (1) or not (0)",
                         round_of=points["round"].to_numpy(),
                         crossing_label=f"crossing {c['text']}" if c else None)  # fmt: skip
    else:
        ax.text(0.5, 0.5, "waiting for the first chunk (workers start, the engine compiles)",
                ha="center", va="center", transform=ax.transAxes, fontsize=9)  # fmt: skip
    pad = 0.03 * (hi - lo)
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_ylim(-0.15, 1.15)
    ax.set_title(f"{len(points)} of at most {b['budget']} points stored after "
                 f"{elapsed_s:.0f} s", loc="left", fontsize=9)  # fmt: skip
    return fig, found


seen = []  # points stored at each redraw while the study ran
while True:
    running = study.is_alive()  # read before the files: the look after the end sees them all
    points = stored_points(spec)  # each chunk is read once, when it appears
    if not seen or len(points) != seen[-1] or not running:  # redrawn when something came in
        fig, found = draw_live(points, time.monotonic() - t0)
        clear_output(wait=True)
        display(fig)
        bracket = f"[{found[0]['lo']:.4g}, {found[0]['hi']:.4g}]" if found else "none yet"
        print(f"{'running' if running else 'done'}: {len(points)} points in "
              f"{points['round'].nunique()} rounds stored; bracket: {bracket}")  # fmt: skip
    if not running:
        break
    if not seen or len(points) != seen[-1]:
        seen.append(len(points))
    time.sleep(2.0)
if "error" in result:
    raise result["error"]
print(f"live view: points stored at each redraw while the study ran: "
      f"{', '.join(map(str, seen)) or 'none (it had ended)'}")  # fmt: skip

# %% [markdown]
# ## The boundary
# What the study's report says and draws (`summary_text`, and `overview(ds)` for a
# boundary result): (a) each point's lap events, rows named by its value and round,
# (b) lap time against lap, and (c) the boundary: the points coloured by round, the
# final bracket shaded, the crossing written with the digits the bracket supports, and
# ringed the points whose first drift came on the budget's last lap (one lap less reads
# them as no drift: a boundary beside them depends on the lap budget). The same figure
# without the first panels is `boundary.png` in the study's folder.

# %%
study.join()
ds = result["ds"]
print(summary_text(parsed, ds), end="")
fig = overview(ds)["study_overview"]
display(fig)
plt.close(fig)

# %% [markdown]
# ## Every point
# `boundary_points.csv` (and `.md`), written beside `results.nc`: every evaluated point
# with its round, the target it told its learner, its first drift lap, the laps it
# drove and why it stopped (a run that drifted has answered: `stop = "first_drift"` is
# the default for this target), and whether the budget's last lap decided it.
# `jaxdrift.instances(ds)` is the tidy table every study writes (`instances.csv`).

# %%
display(pd.read_csv(parsed.output / "boundary_points.csv"))

# %% [markdown]
# ## A model axis
# The controller's model is a study axis like any other: `model.tire` is the tyre law
# BE-LMPC predicts with, while the plant keeps its own (`plant.tire`, the paper's
# Fiala); `model.kinematics` and `model.mu` are the others, and `tire` or `kinematics`
# alone set plant and model together. A tyre law is structure, not a number: each
# model is its own compiled loop, so a study never batches two of them in one chunk,
# and the first run compiles the magic formula's loop once (later runs load it from
# the compilation cache). Below, 2 instances at mu = 0.4 for 6 laps. Dotted
# names stay the column names of `jaxdrift.instances` and are keywords of
# `jaxdrift.select` with `_` for `.`.

# %%
sweep = jaxdrift.sweep({"mu": [0.4], "model.tire": ["fiala", "magic_formula"]}, laps=6,
                       track="stadium", backend="daqp", bound=False, progress=False,
                       out=data_dir(root) / "model_tire")  # fmt: skip
table = jaxdrift.instances(sweep)
display(table[["mu", "model.tire", "first_drift_lap", "final_lap_time_s", "final_state"]])
mf = jaxdrift.select(sweep, model_tire="magic_formula")  # one instance, read as a run
print(f"magic-formula model: lap times {', '.join(f'{t:.2f}' for t in mf['lap_time'].values)}"
      f" s; first drift lap {int(mf['first_drift_lap'])}")  # fmt: skip
fig = overview(sweep)["study_overview"]
display(fig)
plt.close(fig)

# %%
plt.close("all")
