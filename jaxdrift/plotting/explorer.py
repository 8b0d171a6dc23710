"""Figures the notebooks redraw live: the sweep explorer's three panels, a lap on the track
coloured by sideslip, and the interactive reachability maps.

The figure classes own their axes and redraw a panel by removing its colour bar, clearing
it and calling the study/reachability plot functions again, so a panel looks exactly like
its report counterpart and repeated redraws neither stack artists nor shrink the layout.
Their ``update``/``select`` methods are the notebooks' widget callbacks (plain functions,
also called by the tests); ``art`` holds the artists of the latest drawing.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

from jaxdrift.analysis import reachability as reach
from jaxdrift.analysis.explorer import NOMINAL, THRESHOLDS, UNITS, Labels, SweepExplorer
from jaxdrift.params import VehicleParams
from jaxdrift.plotting import reachability as reach_plots
from jaxdrift.plotting.events import plot_criterion_plane
from jaxdrift.plotting.heatmaps import plot_first_drift_map
from jaxdrift.plotting.style import DRIFT_MARK, GRIP
from jaxdrift.plotting.track import draw_track

SIDESLIP_MAP = "viridis"


def plot_sideslip_path(
    track,
    X,
    Y,
    beta_deg,
    ax=None,
    drift=None,
    vmax=None,
    title=None,
    drift_label="sustained drift",
    colorbar=True,
    legend=True,
):
    """A path on the track coloured by ``|beta|``; ``drift`` samples underlaid in red.

    Args:
        track: the track (centreline and borders are drawn).
        X, Y: positions, m, shape (n,). beta_deg: sideslip, deg, shape (n,).
        drift: optional bool (n,), e.g. the sustained-drift samples, drawn as a red band
            named ``drift_label`` in the legend.
        vmax: top of the colour scale, deg; default the path's own peak.
        colorbar, legend: add them (off for panels that share one).

    Returns:
        ``(fig, ax, art)``; ``art["path"]`` is the LineCollection (its array: |beta| per
        segment), ``art["drift"]`` the drift band, ``art["colorbar"]``.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.0, 4.6), layout="constrained")
    fig = ax.figure
    X, Y, b = (np.asarray(a, dtype=float) for a in (X, Y, beta_deg))
    art = {"track": draw_track(track, ax)}
    pts = np.column_stack([X, Y])
    segs = np.stack([pts[:-1], pts[1:]], axis=1) if len(pts) > 1 else np.zeros((0, 2, 2))
    # A segment takes the larger |beta| of its ends, so a short excursion stays visible.
    colour = np.maximum(np.abs(b[:-1]), np.abs(b[1:])) if len(b) > 1 else np.zeros(0)
    top = vmax if vmax is not None else max(float(np.max(np.abs(b), initial=0.0)), 1.0)
    lc = LineCollection(segs, cmap=SIDESLIP_MAP, norm=plt.Normalize(0.0, top), lw=2.4)
    lc.set_array(colour)
    art["path"] = ax.add_collection(lc)
    mask = np.zeros(len(X), bool) if drift is None else np.asarray(drift, dtype=bool)
    # A translucent band under the path: the sideslip colours stay readable inside it.
    art["drift"] = ax.plot(
        np.where(mask, X, np.nan),
        np.where(mask, Y, np.nan),
        "-",
        color=DRIFT_MARK,
        alpha=0.35,
        lw=9,
        solid_capstyle="round",
        zorder=1.5,
        label=drift_label,
    )
    art["start"] = ax.plot(X[:1], Y[:1], "k|", ms=12, mew=2, label="start/finish")
    art["colorbar"] = (
        fig.colorbar(lc, ax=ax, pad=0.02, label=r"sideslip $|\beta|$ (deg)") if colorbar else None
    )
    if legend:
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.autoscale_view()
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def legible(fig, min_pt=10.0):
    """Raise every text of ``fig`` smaller than ``min_pt`` to it.

    The shared plot functions size text for printed report figures (7-9 pt); a notebook
    shows these figures on screen at a fixed width, where that reads as 7 px.
    """
    for text in fig.findobj(lambda a: hasattr(a, "get_fontsize") and hasattr(a, "set_fontsize")):
        if text.get_fontsize() < min_pt:
            text.set_fontsize(min_pt)


def _redraw(ax, old: dict | None):
    """Clear a panel and drop the colour bar its previous drawing added."""
    if old and old.get("colorbar") is not None:
        old["colorbar"].remove()
    ax.cla()


def _positions(values):
    """Numeric coordinates as they are; strings (e.g. methods) at 0, 1, ... with labels."""
    v = np.asarray(values)
    return (v.astype(float), None) if v.dtype.kind in "fiu" else (np.arange(v.size), list(v))


class ExplorerFigure:
    """The sweep explorer: (a) first drift lap heatmap, (b) final-lap criterion plane,
    (c) a picked instance and lap on the track coloured by sideslip.

    Args:
        explorer: the study state.
        track: the study's track.
        thresholds: initial thresholds (keys of THRESHOLDS); default nominal.
    """

    def __init__(self, explorer: SweepExplorer, track, thresholds: dict | None = None):
        self.ex, self.track = explorer, track
        # Sized for a notebook cell (about 1000 px wide at 100 dpi), so it is shown at its
        # own size and its text is not scaled down.
        self.fig = plt.figure(figsize=(10.5, 9.0), layout="constrained")
        grid = self.fig.add_gridspec(2, 2, height_ratios=[1.0, 0.95])
        self.ax_heat = self.fig.add_subplot(grid[0, 0])
        self.ax_plane = self.fig.add_subplot(grid[0, 1])
        self.ax_lap = self.fig.add_subplot(grid[1, :])
        self.art: dict = {"heat": None, "plane": None, "lap": None}
        self.lap = int(explorer.laps[-1])
        self.labels: Labels | None = None
        self.update(**(thresholds or NOMINAL))

    def update(self, beta_th_deg, r_th, rho_th, t_d) -> Labels:
        """Slider callback: relabel at these thresholds and redraw every panel."""
        self.labels = self.ex.labels(beta_th_deg, r_th, rho_th, t_d)
        self._draw_heat()
        self._draw_plane()
        self._draw_lap()
        legible(self.fig)
        return self.labels

    def select(self, instance: int, lap: int) -> dict:
        """Picker callback: show ``lap`` of ``instance`` (flat index); the heatmap follows
        the instance when the study has more swept dims than it shows."""
        self.ex.selected, self.lap = int(instance), int(lap)
        self._draw_heat()
        tr = self._draw_lap()
        legible(self.fig)
        return tr

    def _draw_heat(self):
        ex, lab, ax = self.ex, self.labels, self.ax_heat
        _redraw(ax, self.art["heat"])
        x, xt = _positions(lab.heat_x)
        y, yt = _positions(lab.heat_y)
        laps = (int(ex.laps[0]), int(ex.laps[-1]))
        on_threshold = ex.heat_y in THRESHOLDS
        ylabel = UNITS[ex.heat_y] if on_threshold else ex.heat_y
        # the lap scale stays when a slider leaves no cell drifting: the panels keep their place
        _, _, art = plot_first_drift_map(
            x,
            y,
            lab.heat,
            laps,
            ax=ax,
            xlabel=ex.heat_dim_x,
            ylabel=ylabel,
            annotate=lab.heat.size <= 200,
            colorbar="always",
        )
        sel = np.unravel_index(ex.selected, ex.shape)
        xs = x[sel[ex.dims.index(ex.heat_dim_x)]]
        if on_threshold:
            ys = lab.thresholds[ex.heat_y]
            art["current"] = ax.axhline(ys, color=DRIFT_MARK, ls="--", lw=1.2)
        else:
            ys = y[sel[ex.dims.index(ex.heat_y)]]
        art["selected"] = ax.plot([xs], [ys], "o", ms=14, mfc="none", mec=DRIFT_MARK, mew=2.0)
        if xt is not None:
            ax.set_xticks(x, xt)
        if yt is not None:
            ax.set_yticks(y, yt)
        held = ", ".join(
            f"{UNITS[k].split(' (')[0]} = {lab.thresholds[k]:g}"
            for k in THRESHOLDS
            if k != ex.heat_y
        )
        ax.set_title(
            f"(a) first drift lap; {held}\nring: picked instance"
            + ("; dashed: current value" if on_threshold else ""),
            loc="left",
            fontsize=9,
        )
        self.art["heat"] = art

    def _draw_plane(self):
        ex, ax = self.ex, self.ax_plane
        _redraw(ax, self.art["plane"])
        c = ex.criterion(self.labels)
        x, xt = _positions(ex.coords[ex.heat_dim_x])
        values = None
        if xt is None:  # colour by the first varying swept value, one per instance
            grid = np.unravel_index(np.arange(ex.n_instances), ex.shape)
            values = x[grid[ex.dims.index(ex.heat_dim_x)]]
        n_drift = self.labels.n_drift_laps
        _, _, art = plot_criterion_plane(
            c["state"],
            c["rho"],
            c["labels"],
            ax=ax,
            events=c["events"],
            values=values,
            value_label=ex.heat_dim_x,
            joint=c["joint"],
            t_d=self.labels.thresholds["t_d"],
            title=f"(b) final recoverable lap, joint criterion; {n_drift} drift laps in the study",
        )
        self.art["plane"] = art

    def _draw_lap(self) -> dict:
        ex, ax = self.ex, self.ax_lap
        _redraw(ax, self.art["lap"])
        tr = ex.lap_trajectory(ex.selected, self.lap, self.labels.thresholds)
        title = f"(c) {tr['label']}, lap {tr['lap']} ({tr['event'] or 'not driven'})"
        _, _, art = plot_sideslip_path(
            self.track,
            tr["X"],
            tr["Y"],
            tr["beta_deg"],
            ax=ax,
            drift=tr["sustained"],
            vmax=ex.beta_peak_deg,
            title=title,
            drift_label="sustained drift (these thresholds)",
        )
        self.art["lap"] = art
        return tr


class ReachabilityFigure:
    """Interactive reachability: (a) ``R`` over friction x curvature at ``v_att``,
    (b) ``R`` over friction x attainable speed at ``kappa``, (c) the propulsion/brake-
    limited speed bound along ``track`` at ``mu``; the chosen point is marked on (a), (b).

    Args:
        track: the track of panel (c). vp: vehicle (its ``mu`` is replaced by the slider's).
        mu, kappa, v_att: axis grids, 1-D (-, 1/m, m/s).
    """

    def __init__(self, track, vp: VehicleParams | None = None, mu=None, kappa=None, v_att=None):
        self.track, self.vp = track, vp if vp is not None else VehicleParams()
        self.mu = np.linspace(0.3, 1.3, 41) if mu is None else np.asarray(mu, float)
        self.kappa = np.linspace(0.05, 1.0, 39) if kappa is None else np.asarray(kappa, float)
        self.v_att = np.linspace(0.5, 6.0, 45) if v_att is None else np.asarray(v_att, float)
        self.fig = plt.figure(figsize=(10.5, 8.4), layout="constrained")
        grid = self.fig.add_gridspec(2, 2)
        self.ax_k = self.fig.add_subplot(grid[0, 0])
        self.ax_v = self.fig.add_subplot(grid[0, 1])
        self.ax_s = self.fig.add_subplot(grid[1, :])
        self.art: dict = {"k": None, "v": None, "s": None}

    def update(self, mu, kappa, v_att) -> dict:
        """Slider callback; returns the point's ``R``, ``v_grip`` [m/s] and ``Lambda_y``."""
        mu, kappa, v_att = float(mu), abs(float(kappa)), float(v_att)
        _redraw(self.ax_k, self.art["k"])
        R = np.asarray(reach.ratio_grid(self.mu, self.kappa, v_att))
        _, _, self.art["k"] = reach_plots.plot_ratio_grid(
            self.mu, self.kappa, R, ax=self.ax_k, v_att=v_att
        )
        self.art["k"]["point"] = self.ax_k.plot(
            [mu], [kappa], "o", ms=10, mfc="none", mec=DRIFT_MARK, mew=2.0
        )
        _redraw(self.ax_v, self.art["v"])
        R2 = np.asarray(reach.ratio_grid_mu_v(self.mu, self.v_att, kappa))
        _, _, self.art["v"] = reach_plots.plot_unit_contour(
            self.mu, self.v_att, R2, ax=self.ax_v, kappa=kappa
        )
        self.art["v"]["point"] = self.ax_v.plot(
            [mu], [v_att], "o", ms=10, mfc="none", mec=DRIFT_MARK, mew=2.0
        )
        self.ax_v.set_title(
            rf"$\mathcal{{R}}$ over friction and speed, $|\kappa|$ = "
            rf"{kappa:.3g} 1/m (radius {1.0 / kappa:.3g} m)",
            fontsize=10,
        )
        self._draw_bound(mu, v_att)
        legible(self.fig)
        return {
            "R": float(reach.reachability_ratio(v_att, kappa, mu)),
            "v_grip": float(reach.grip_speed(kappa, mu)),
            "Lambda_y": float(reach.lateral_demand(v_att, kappa, mu)),
        }

    def _draw_bound(self, mu, v_att):
        import equinox as eqx

        ax = self.ax_s
        _redraw(ax, self.art["s"])
        vp = eqx.tree_at(lambda p: p.mu, self.vp, np.float64(mu))
        b = reach.attainable_speed_bound(self.track, vp, v_entry=1.2)
        s = np.asarray(b.s)
        art = {"bound": ax.plot(s, np.asarray(b.v_bound), "-", color="0.05", lw=1.4,
                                label="attainable bound (drive + brake)")}  # fmt: skip
        v_grip = np.asarray(reach.grip_speed(self.track.curvature(s), mu))
        art["grip"] = ax.plot(
            s,
            np.where(np.isfinite(v_grip), v_grip, np.nan),
            "--",
            color=GRIP,
            lw=1.2,
            label=r"$v_{\rm grip}$ on corners",
        )
        art["v_att"] = [ax.axhline(v_att, color=DRIFT_MARK, ls=":", lw=1.2,
                                   label=r"chosen $v_{\rm att}$")]  # fmt: skip
        ax.set_xlim(0.0, float(s[-1]))
        ax.set_ylim(0.0, 1.15 * max(float(np.nanmax(np.asarray(b.v_bound))), v_att))
        ax.set_xlabel("arc length s (m)")
        ax.set_ylabel("speed (m/s)")
        ax.grid(alpha=0.25)
        ax.legend(fontsize=7, loc="lower right")
        ax.set_title(f"Speed bound along {self.track.name}, $\\mu$ = {mu:g}", fontsize=10)
        self.art["s"] = art
