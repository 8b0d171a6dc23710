"""The overview figures of a run or a study in one call (:func:`overview`), drawn by the
functions the reports use."""

from __future__ import annotations

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims, track_of


def _instance_labels(view) -> list[str]:
    varying = [d for d in view.dims if view.ds.sizes[d] > 1] or view.dims
    labels = []
    for _, vals in view.instances():
        bits = [f"{d}={vals[d]:g}" if isinstance(vals[d], float | np.floating) else
                f"{d}={vals[d]}" for d in varying]  # fmt: skip
        labels.append(", ".join(bits))
    return labels


def overview(ds, track=None, spec=None) -> dict:
    """The overview figures of a run or a study in one call; returns ``{name: Figure}``.

    A run: paper Figs. 5 (lap overview), 6 (states and inputs of two laps) and 3(b)
    (phase plane), as ``jaxdrift run`` writes them. A study: one figure of three panels
    over every instance and lap: events relabelled at the nominal thresholds, lap time and
    peak rear utilisation.

    Args:
        ds: a run or study Dataset. track: the run's track (default: the one ``ds``
            names). spec: a study's spec, for its dim order and ``[detector]`` thresholds.
    """
    from jaxdrift.sim.results import upgrade

    ds = upgrade(ds)
    if not swept_dims(ds):
        from jaxdrift.report.main_case import FIGURES

        track = track if track is not None else track_of(ds)
        figs = {}
        for name, draw in FIGURES.items():
            out = draw(ds, track)
            figs[name] = out[0] if isinstance(out, tuple) else out
        return figs
    return {"study_overview": _study_figure(StudyView(ds, spec))}


def _study_figure(view):
    from jaxdrift.plotting.events import plot_event_raster
    from jaxdrift.plotting.heatmaps import plot_lap_map
    from jaxdrift.plotting.style import FRACTION_MAP, figure

    labels = np.array(_instance_labels(view))
    rows = max(view.n_instances, 3)
    fig, ax = figure(1, 3, figsize=(16.0, 2.0 + 0.28 * min(rows, 40)))
    plot_event_raster(view.flat(view.events), view.laps, labels, ax=ax[0, 0],
                      title="(a) lap events at the nominal thresholds")  # fmt: skip
    # learning laps only: the two slow path-following laps would set the colour scale
    sel = np.isin(view.laps, view.learning_laps)
    plot_lap_map(
        view.laps[sel],
        labels,
        view.flat(view.lap_var("lap_time"))[:, sel],
        ax=ax[0, 1],
        clabel="lap time (s)",
        title="(b) lap time (learning laps)",
    )
    plot_lap_map(view.laps[sel], labels, view.flat(view.lap_var("max_rho_r"))[:, sel],
                 ax=ax[0, 2], cmap=FRACTION_MAP, clabel=r"max $\rho_r$ (-)",
                 title=r"(c) peak rear utilisation (learning laps)")  # fmt: skip
    for a in ax[0, 1:]:
        a.invert_yaxis()  # first instance on top, as in the raster
        a.set_yticklabels([])  # the rows are named once, in panel (a)
    fig.suptitle(view.ds.attrs.get("title", ""), fontsize=10)
    return fig


__all__ = ["overview"]
