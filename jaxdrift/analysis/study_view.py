"""A study Dataset reduced to numpy for reports and the notebook explorer.

:class:`StudyView` orders the swept dims (the study spec's order, then any others), turns
the padded bool variables back into bools, relabels every stored lap at the nominal
thresholds (a swept detector threshold at each cell's own value) and summarises each
instance's final laps. The reports (:mod:`jaxdrift.report`) read it directly; the sweep
explorer (:class:`~jaxdrift.analysis.explorer.SweepExplorer`) extends it with slider state.

Definitions: the *final recoverable lap* is the last accepted lap; its lap time, peak
``|beta|``, peak ``rho_r`` and peak speed are the "final" values. The *final state* is
that of the last lap driven: ``Drift`` (event D), ``Rejected`` (X), else ``Limit grip``
when its peak ``|beta|`` reaches ``beta_th`` and ``Grip`` otherwise.
"""

from __future__ import annotations

import json

import numpy as np

from jaxdrift.analysis.relabel import THRESHOLDS, nominal_thresholds, relabel


def swept_dims(ds, order=None) -> list[str]:
    """The dims of ``ds`` other than ``lap`` and ``step`` (and a recorded plan's): those
    named in ``order`` first (default: the grid order in ``ds.attrs["swept"]``), then the
    rest."""
    from jaxdrift.sim.results import PLAN_DIMS

    extra = [d for d in ds.dims if d not in ("lap", "step", *PLAN_DIMS)]
    if order is None:
        # Not the spec attr's sweep: it is stored with sorted keys, not in grid order.
        swept = str(ds.attrs.get("swept", ""))
        order = (
            swept.split(",")
            if swept
            else list(json.loads(ds.attrs.get("spec", "{}")).get("sweep", {}))
        )
    order = list(order)
    return [d for d in order if d in extra] + [d for d in extra if d not in order]


def _bool(da):
    # A failed chunk's instances come back as NaN, which astype(bool) would call True.
    return da.fillna(False).astype(bool)


class StudyView:
    """A study result as numpy arrays over the swept grid, relabelled at the nominal
    thresholds, with a final-lap summary per instance.

    Args:
        ds: a study Dataset (swept dims, then ``lap``, ``step``; see ``run_study``) or a
            single run (``lap``, ``step`` only: ``dims == []``, one instance).
        spec: the study's :class:`~jaxdrift.sweep.spec.StudySpec`, or None. It orders the
            swept dims and its ``[detector]`` table overrides the nominal thresholds.

    Arrays have the swept grid's shape ``self.shape`` first, then ``lap`` (``n_laps``)
    and, for trajectories, ``step``. ``first`` is the first accepted drift lap (-1 none),
    ``events`` ``G``/``D``/``X`` per lap (``""`` = not driven), ``final_*`` the values of
    the final recoverable lap (NaN without one).
    """

    def __init__(self, ds, spec=None):
        from jaxdrift.sim.results import upgrade

        ds = upgrade(ds)  # a file of an earlier schema reads as a current one
        self.spec = spec
        self.dims = swept_dims(ds, list(spec.sweep) if spec is not None else None)
        ds = ds.transpose(*self.dims, "lap", "step", ...)
        for name in ("valid", "accepted", "in_drift_set", "sustained_drift"):
            if name in ds:
                ds[name] = _bool(ds[name])
        self.ds = ds
        self.shape = tuple(ds.sizes[d] for d in self.dims)
        self.coords = {d: np.asarray(ds[d].values) for d in self.dims}
        self.laps = np.asarray(ds["lap"].values, dtype=np.int64)
        self.dt = float(ds.attrs.get("Ts", 0.05))
        self.nominal = nominal_thresholds(spec.detector if spec is not None else None)
        valid = ds["valid"].values
        self.driven = valid.any(axis=-1)
        self.accepted = ds["accepted"].values & self.driven
        self.traj = tuple(ds[k].values for k in ("beta", "r", "rho_r")) + (valid,)
        self.cell_thresholds = self._cell_thresholds()
        drift, self.first, self.drift_duration = self._label_cells()
        self.events = lap_events(self.driven, self.accepted, drift)
        eta = ds["eta"].values.astype(float) if "eta" in ds else np.full(self.shape + (1,), 0.0)
        learning = np.isfinite(eta).reshape(-1, eta.shape[-1]).any(axis=0)
        self.learning_laps = self.laps[learning] if learning.any() else self.laps
        self._summary()

    def _cell_thresholds(self) -> dict:
        """Each cell's thresholds (keys of THRESHOLDS, arrays of the grid's shape): the
        nominal ones, except along a swept ``detector.<threshold>`` dim, whose value in
        each cell is the one its laps were labelled at when they ran (and a scalar
        ``detector.<threshold>`` coordinate, one value of such an axis, everywhere)."""
        out = {k: np.full(self.shape, float(self.nominal[k])) for k in THRESHOLDS}
        for name, coord in self.ds.coords.items():  # one value of the axis (a split's part)
            key = str(name).removeprefix("detector.")
            if str(name).startswith("detector.") and key in out and coord.ndim == 0:
                out[key][...] = float(coord.values)
        for j, d in enumerate(self.dims):
            key = d.removeprefix("detector.")
            if d.startswith("detector.") and key in out:
                along = [1] * len(self.dims)
                along[j] = -1
                out[key] = np.broadcast_to(
                    self.coords[d].astype(float).reshape(along), self.shape
                ).copy()
        return out

    def _label_cells(self):
        """``(is_drift_lap, first_drift_lap, drift_duration_s)`` of every cell at its own
        thresholds (one relabelling per distinct setting: a detector axis of n values
        costs n)."""
        th = np.stack([self.cell_thresholds[k].reshape(-1) for k in THRESHOLDS], -1)
        settings, which = np.unique(th, axis=0, return_inverse=True)
        which = which.reshape(self.shape)
        drift = first = duration = None
        for i, values in enumerate(settings):
            got = self.relabel_grid(*([v] for v in values))
            d, f, t = (
                got[k][0, 0, 0, 0] for k in ("is_drift_lap", "first_drift_lap", "drift_duration_s")
            )
            if drift is None:
                drift, first, duration = np.array(d), np.array(f), np.array(t)
            here = which == i
            drift[here], first[here], duration[here] = d[here], f[here], t[here]
        return drift, first, duration

    @property
    def n_instances(self) -> int:
        return int(np.prod(self.shape))

    @property
    def replicated(self) -> bool:
        """A replicated study: ``replicate`` is one of the dims (the last)."""
        return "replicate" in self.dims

    @property
    def cell_dims(self) -> list[str]:
        """The dims of the cells: every swept dim but ``replicate``."""
        return [d for d in self.dims if d != "replicate"]

    @property
    def replicates(self) -> dict:
        """The answer over each cell's replicates (arrays over :attr:`cell_dims`; see
        :func:`jaxdrift.analysis.replicates.summarise`): ``drift_probability``, its Wilson
        bounds ``drift_probability_lower``/``_upper``, ``drift_undecided``, the first drift
        lap's median/min/max, ``lap_time_mean``/``_std``. Empty without replicates."""
        if not self.replicated:
            return {}
        if getattr(self, "_replicates", None) is None:
            from jaxdrift.analysis.replicates import view_summary

            self._replicates = view_summary(self)
        return self._replicates

    def cells(self):
        """``(index tuple, {dim: value})`` for every cell (over :attr:`cell_dims`), C order."""
        dims = self.cell_dims
        for idx in np.ndindex(*(self.ds.sizes[d] for d in dims)):
            yield idx, {d: self.coords[d][i] for d, i in zip(dims, idx, strict=True)}

    def flat(self, a) -> np.ndarray:
        """``a`` with the swept grid folded into one leading instance axis (C order)."""
        a = np.asarray(a)
        return a.reshape(self.n_instances, *a.shape[len(self.dims) :])

    def relabel_grid(self, beta_th_deg, r_th, rho_th, t_d, compact=True) -> dict:
        """Every stored lap relabelled over the outer product of the threshold lists
        (deg, rad/s, -, s); see :func:`jaxdrift.analysis.relabel.relabel`."""
        return relabel(
            *self.traj,
            self.accepted,
            self.laps,
            self.dt,
            beta_th_deg,
            r_th,
            rho_th,
            t_d,
            compact=compact,
        )

    def relabel(self, beta_th_deg, r_th, rho_th, t_d) -> np.ndarray:
        """First accepted drift lap of every instance at one threshold setting (deg,
        rad/s, -, s), shape of the swept grid (-1 none)."""
        out = self.relabel_grid([beta_th_deg], [r_th], [rho_th], [t_d])
        return out["first_drift_lap"][0, 0, 0, 0]

    def lap_var(self, name) -> np.ndarray:
        """A per-lap variable as float ``(*shape, n_laps)``; NaN when the study lacks it."""
        if name not in self.ds:
            return np.full(self.shape + (self.laps.size,), np.nan)
        return self.ds[name].values.astype(float)

    def _summary(self):
        n = self.laps.size
        idx = np.arange(n)
        final = np.max(np.where(self.accepted, idx, -1), axis=-1)
        last = np.max(np.where(self.driven, idx, -1), axis=-1)

        def at(a, i):
            v = np.take_along_axis(a, np.clip(i, 0, None)[..., None], -1)[..., 0]
            return np.where(i >= 0, v, np.nan)

        self.final_idx, self.last_idx = final, last
        self.final_lap = np.where(final >= 0, self.laps[np.clip(final, 0, None)], -1)
        self.final_time = at(self.lap_var("lap_time"), final)
        self.final_beta = at(self.lap_var("max_abs_beta_deg"), final)
        self.final_rho = at(self.lap_var("max_rho_r"), final)
        self.final_vmax = at(self.lap_var("v_max"), final)
        last_event = np.take_along_axis(self.events, np.clip(last, 0, None)[..., None], -1)[..., 0]
        last_beta = at(self.lap_var("max_abs_beta_deg"), last)
        state = np.where(
            last_event == "D",
            "Drift",
            np.where(
                last_event == "X",
                "Rejected",
                np.where(last_beta >= self.cell_thresholds["beta_th_deg"], "Limit grip", "Grip"),
            ),
        )
        state = np.where(last < 0, "Not run", state)
        stopped = np.char.add(state.astype(str), " (stopped)")
        self.final_state = np.where((last >= 0) & (last < n - 1), stopped, state)
        self.final_event = np.take_along_axis(self.events, np.clip(final, 0, None)[..., None], -1)[
            ..., 0
        ]

    def instances(self):
        """``(index tuple, {dim: value})`` for every instance, C order."""
        for idx in np.ndindex(*self.shape):
            yield idx, {d: self.coords[d][i] for d, i in zip(self.dims, idx, strict=True)}

    def lap_samples(self, idx, lap_index, names=("X", "Y", "s", "e_y", "v")) -> dict:
        """The valid samples of one stored lap (``lap_index`` into ``laps``) of instance
        ``idx`` as 1-D float arrays."""
        sel = self.ds.isel({**dict(zip(self.dims, idx, strict=True)), "lap": int(lap_index)})
        ok = np.asarray(sel["valid"].values, dtype=bool)
        return {k: np.asarray(sel[k].values, dtype=float)[ok] for k in names if k in sel}

    def method(self) -> str:
        """The method(s) of the study, comma-separated."""
        if "method" in self.coords:
            return ", ".join(str(m) for m in self.coords["method"])
        m = self.ds.coords.get("method")
        if m is not None:
            return str(np.asarray(m.values).item())
        return ",".join(self.spec.sweep.get("method", ["be_lmpc"])) if self.spec else "be_lmpc"


def lap_events(driven, accepted, drift) -> np.ndarray:
    """Event codes per lap: ``""`` not driven, ``X`` rejected, ``D`` drift, else ``G``."""
    return np.where(~driven, "", np.where(~accepted, "X", np.where(drift, "D", "G")))


def track_of(ds):
    """The track a run or study used: one value of a swept ``track`` (a scalar coordinate,
    e.g. after ``ds.sel(track=...)``), else the study spec's track file, else the run's
    ``track_file`` (checked against its stored digest), else the ``track`` attr. A Dataset
    still over a ``track`` dim has no one track (ValueError)."""
    from jaxdrift.track import load_track

    if "track" in ds.coords:
        if ds["track"].ndim:
            raise ValueError(
                "the Dataset holds several tracks: select one first "
                f"(ds.sel(track=...), one of {list(ds['track'].values)})"
            )
        return load_track(str(ds["track"].values))
    spec_track = json.loads(ds.attrs.get("spec", "{}")).get("track")
    if not spec_track and ds.attrs.get("track_file"):  # a run on a track file
        from jaxdrift.storage.identity import track_digest

        track = load_track(ds.attrs["track_file"])
        stored = ds.attrs.get("track_digest")
        if stored and track_digest(track) != stored:
            raise ValueError(
                f"track file {ds.attrs['track_file']} changed since the run; "
                "pass the run's track (track=...)"
            )
        return track
    return load_track(spec_track or ds.attrs.get("track", "paper80"))


def instance_dataset(ds, **sel):
    """One instance of a study as a run Dataset: its swept values (``mu``, ``method``, ...)
    as scalar coordinates and attrs, and its config set to its own."""
    from jaxdrift.sim.results import upgrade

    ds = upgrade(ds)
    dims = swept_dims(ds)
    sub = ds
    for d in (d for d in dims if d in sel):
        numeric = np.asarray(ds[d].values).dtype.kind in "fiu"
        sub = sub.sel({d: sel[d]}, method="nearest" if numeric else None)
    sub = sub.isel({d: 0 for d in dims if d in sub.dims})
    sub.attrs = dict(sub.attrs)
    cfg = json.loads(sub.attrs.get("config", "{}"))
    scalar = [c for c in ("mu", "method") if c in sub.coords and c not in dims]
    for d in dims + scalar:
        value = sub[d].values.item()
        sub.attrs[d] = value
        if d in cfg.get("vehicle", {}) or (d in cfg.get("swept", []) and d != "method"):
            cfg.setdefault("vehicle", {})[d] = value
    sub.attrs["config"] = json.dumps(cfg, sort_keys=True)
    return sub
