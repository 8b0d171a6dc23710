"""The overview figures of a run or a study in one call (:func:`overview`), drawn by the
functions the reports use."""

from __future__ import annotations

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims, track_of


def _instance_labels(view) -> list[str]:
    varying = [d for d in view.dims if view.ds.sizes[d] > 1] or view.dims
    labels = []
    for _, vals in view.instances():
        bits = [
            f"{d}={vals[d]:g}" if isinstance(vals[d], float | np.floating) else f"{d}={vals[d]}"
            for d in varying
        ]
        labels.append(", ".join(bits))
    return labels


def overview(ds, track=None, spec=None) -> dict:
    """The overview figures of a run or a study in one call; returns ``{name: Figure}``.

    A run: paper Figs. 5 (lap overview), 6 (states and inputs of two laps) and 3(b)
    (phase plane), as ``jaxdrift run`` writes them. A study: one figure of three panels
    over every instance and lap: events relabelled at the nominal thresholds, and lap time
    and lap time over the minimum-time bound against lap, one line per instance. A
    boundary study: the same over its evaluated points (rows named by their axis values
    and round), and each learner's boundary as its report draws it.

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
    if "point" in ds.dims and {"learner", "round"} <= set(ds.coords):
        spec = spec if spec is not None else _spec_of(ds)
        return {"study_overview": _boundary_figure(StudyView(ds, spec), spec)}
    return {"study_overview": _study_figure(StudyView(ds, spec))}


def _spec_of(ds):
    """The study spec a result stores (``spec`` attr), parsed as the study read it."""
    import json

    from jaxdrift.sweep.spec import parse_spec

    return parse_spec(json.loads(ds.attrs["spec"]))


def _boundary_labels(view, spec) -> list[str]:
    """One row name per evaluated point: its axis values and round (and learner, when
    there are several): ``mu = 0.5625, round 2``."""
    from jaxdrift.report.boundary import learner_labels
    from jaxdrift.sweep.boundary_study import boundary_axes

    axes = boundary_axes(spec)
    learners = learner_labels(spec)
    ds = view.ds
    out = []
    for i in range(ds.sizes["point"]):
        bits = [f"{a.name} = {float(ds[a.name].values[i]):.4g}" for a in axes]
        bits.append(f"round {int(ds['round'].values[i])}")
        if len(learners) > 1:
            bits.append(learners[int(ds["learner"].values[i])])
        out.append(", ".join(bits))
    return out


def _boundary_figure(view, spec):
    """A boundary result: (a) the lap events of every evaluated point (rows named by their
    axis values and round), (b) lap time and (c) lap time over the bound against lap, lines
    coloured by the first boundary axis, then each learner's boundary as its report draws it."""
    import json

    from jaxdrift.plotting.events import plot_event_raster
    from jaxdrift.plotting.style import figure
    from jaxdrift.report.boundary import draw, learner_labels
    from jaxdrift.report.common import dim_label
    from jaxdrift.report.sweep import bound_panel_wanted, lap_panels
    from jaxdrift.sweep.boundary_study import boundary_axes

    ds = view.ds
    n = ds.sizes["point"]
    rounds = int(np.max(ds["round"].values, initial=0))
    learners = learner_labels(spec)
    band = any(s.get("method") == "band" for s in json.loads(ds.attrs.get("samplers", "[]")))
    k = 2 if bound_panel_wanted(view) else 1  # lap-time panels
    panels = 1 + k + (0 if band else len(learners))
    rows = min(max(n, 3), 40)
    fig, ax = figure(1, panels, figsize=(5.4 * panels, max(4.6, 1.8 + 0.28 * rows)))
    labels = np.array(_boundary_labels(view, spec))
    plot_event_raster(
        view.flat(view.events),
        view.laps,
        labels,
        ax=ax[0, 0],
        title="(a) lap events at the nominal thresholds",
    )
    first = boundary_axes(spec)[0].name
    lap_panels(
        view,
        ax[0, 1 : 1 + k],
        labels,
        values=np.asarray(ds[first].values, float),
        value_label=dim_label(first, ds),
        letters="bc",
    )
    if not band:
        draw(spec, ds, list(ax[0, 1 + k :]))
    what = "instances" if band else "points"
    fig.suptitle(
        f"Boundary study {spec.name}: {n} {what} in {rounds} round"
        f"{'s' * (rounds != 1)}, {len(learners)} learner"
        f"{'s' * (len(learners) != 1)}",
        fontsize=10,
    )
    return fig


def _study_figure(view):
    from jaxdrift.plotting.events import plot_event_raster
    from jaxdrift.plotting.style import figure
    from jaxdrift.report.common import dim_label
    from jaxdrift.report.sweep import bound_panel_wanted, lap_panels

    labels = np.array(_instance_labels(view))
    heading = ""
    if max(len(t) for t in labels) > 40:  # five named values a row crowd out the panels
        from jaxdrift.report.sweep import instance_labels

        short, heading = instance_labels(view)
        labels = np.array(short)
    rows = min(max(view.n_instances, 3), 40)
    # Tall enough for its rows and never a strip: at 2.8 in the raster's legend sat on the
    # lap label and the three panels read as one line of text.
    k = 2 if bound_panel_wanted(view) else 1  # lap-time panels
    fig, ax = figure(1, k + 1, figsize=(16.0 if k == 2 else 11.0, max(4.6, 1.8 + 0.28 * rows)))
    plot_event_raster(
        view.flat(view.events),
        view.laps,
        labels,
        ax=ax[0, 0],
        ylabel=heading,
        title="(a) lap events at the nominal thresholds",
    )
    d0 = view.dims[0]
    first = np.asarray(view.coords[d0])
    values = None
    if np.issubdtype(first.dtype, np.number):  # colours past 8 cases: the first swept value
        values = view.flat(
            np.broadcast_to(first.reshape((-1,) + (1,) * (len(view.dims) - 1)), view.shape)
        )
    lap_panels(
        view, ax[0, 1:], labels, values=values, value_label=dim_label(d0, view.ds), letters="bc"
    )
    fig.suptitle(view.ds.attrs.get("title", ""), fontsize=10)
    return fig


__all__ = ["overview"]
