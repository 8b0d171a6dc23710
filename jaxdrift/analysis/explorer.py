"""State and callbacks of the sweep explorer (``notebooks/02_sweep_explorer.py``).

:class:`SweepExplorer` is the :class:`~jaxdrift.analysis.study_view.StudyView` the
reports read, plus the state the notebook's widgets move: the heatmap's axes and the
picked instance. It relabels the stored laps at any drift thresholds (the controller is
not rerun); every relabelling is one :func:`relabel_grid` call whose threshold arrays
have fixed lengths, so moving a slider never recompiles. Nothing here plots or imports
widgets: the notebook wires sliders to these methods and ``jaxdrift.plotting.explorer``
draws them. Where the notebooks find their data is :mod:`jaxdrift.notebook_data`.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.analysis.relabel import THRESHOLDS, nominal_thresholds
from jaxdrift.analysis.study_view import StudyView, lap_events, swept_dims
from jaxdrift.sim.detector import DetectorParams, detect_lap, sustained_criterion

__all__ = ["NOMINAL", "RANGES", "THRESHOLDS", "UNITS", "Labels", "SweepExplorer"]

NOMINAL = nominal_thresholds()
# (min, max, step) of each slider; a threshold heatmap axis spans the same range.
RANGES = {"beta_th_deg": (0.5, 20.0, 0.5), "r_th": (0.0, 1.5, 0.05),
          "rho_th": (0.05, 1.2, 0.01), "t_d": (0.05, 1.0, 0.05)}  # fmt: skip
UNITS = {"beta_th_deg": "beta_th (deg)", "r_th": "r_th (rad/s)", "rho_th": "rho_th (-)",
         "t_d": "T_d (s)"}  # fmt: skip
# One lap, padded to the study's T: traced thresholds, so a new value reuses the compile.
_detect_lap = jax.jit(detect_lap)


def _params(th: dict) -> DetectorParams:
    return DetectorParams(
        beta_th_rad=np.radians(th["beta_th_deg"]),
        r_th=th["r_th"],
        rho_th=th["rho_th"],
        t_d=th["t_d"],
    )


@dataclass(frozen=True)
class Labels:
    """Lap labels of every instance at one threshold setting.

    ``first (n_inst,)`` first accepted drift lap (-1 none); ``is_drift (n_inst, n_laps)``;
    ``events (n_inst, n_laps)`` ``G``/``D``/``X`` (``""`` = lap not driven); ``heat
    (nx, ny)`` first drift lap over the heatmap axes ``heat_x (nx,)``, ``heat_y (ny,)``.
    """

    thresholds: dict
    first: np.ndarray
    is_drift: np.ndarray
    events: np.ndarray
    heat_x: np.ndarray
    heat_y: np.ndarray
    heat: np.ndarray

    @property
    def n_drift_laps(self) -> int:
        return int(np.sum(self.events == "D"))


def _instance_name(coords: dict, idx: tuple) -> str:
    """``"mu = 0.6, method = be_lmpc"`` for grid index ``idx``."""
    values = [(d, c[i]) for (d, c), i in zip(coords.items(), idx, strict=True)]
    return ", ".join(f"{d} = {v:g}" if isinstance(v, float) else f"{d} = {v}" for d, v in values)


class SweepExplorer(StudyView):
    """A study result reduced to numpy, relabelled on demand.

    Args:
        ds: a study Dataset (swept dims, ``lap``, ``step``) or a single run (``lap``,
            ``step`` only, shown as one instance along a ``run`` dim).
        heat_y: the heatmap's y axis: a swept dim (x is always the first swept dim that
            varies) or one of :data:`THRESHOLDS`; default the second varying dim, else
            ``"rho_th"``. Other swept dims are held at the selected instance's values.
        n_heat: nodes of a threshold heatmap axis (over :data:`RANGES`).
    """

    def __init__(self, ds, heat_y: str | None = None, n_heat: int = 14):
        if not swept_dims(ds):
            ds = ds.expand_dims(run=[str(ds.attrs.get("method", "run"))])
        super().__init__(ds)
        dims = self.dims
        varying = [d for d in dims if self.ds.sizes[d] > 1] or dims[:1]
        self.heat_dim_x = varying[0]
        self.heat_y = heat_y or (varying[1] if len(varying) > 1 else "rho_th")
        if self.heat_y not in THRESHOLDS and self.heat_y not in set(dims) - {self.heat_dim_x}:
            allowed = ", ".join([d for d in dims if d != self.heat_dim_x] + list(THRESHOLDS))
            raise ValueError(f"heat_y = {self.heat_y!r}; allowed: {allowed}")
        # Flat (n_inst, ...) copies for the per-instance callbacks.
        self.X, self.Y = (self.flat(self.ds[k].values).astype(float) for k in ("X", "Y"))
        self.flat_traj = tuple(self.flat(a).astype(float) for a in self.traj[:3])
        self.flat_valid = self.flat(self.traj[3])
        named = {d: self.coords[d] for d in varying}  # singleton dims say nothing per instance
        self.names = [
            _instance_name(named, tuple(idx[dims.index(d)] for d in varying))
            for idx in np.ndindex(*self.shape)
        ]
        if self.heat_y == "t_d":  # persistence counts whole samples: multiples of dt
            self.heat_grid = np.arange(1, int(round(RANGES["t_d"][1] / self.dt)) + 1) * self.dt
        elif self.heat_y in THRESHOLDS:
            self.heat_grid = np.linspace(*RANGES[self.heat_y][:2], n_heat)
        else:
            self.heat_grid = None
        self.selected = 0  # flat instance index; the heatmap slices through it
        # One colour scale for every lap's sideslip, so laps compare at a glance.
        self.beta_peak_deg = float(np.nanmax(np.abs(np.degrees(self.flat_traj[0])), initial=1.0))

    def _flat(self, **at) -> int:
        """Flat index of the selected instance with some dims replaced by ``at`` indices."""
        idx = dict(zip(self.dims, np.unravel_index(self.selected, self.shape), strict=True))
        idx |= at
        return int(np.ravel_multi_index(tuple(idx[d] for d in self.dims), self.shape))

    def labels(self, beta_th_deg, r_th, rho_th, t_d) -> Labels:
        """Relabel every stored lap at the given thresholds (deg, rad/s, -, s).

        One jitted call; a threshold heatmap axis is its fixed grid plus the current value
        and the other thresholds have length 1, so the shapes never change.
        """
        th = {"beta_th_deg": float(beta_th_deg), "r_th": float(r_th), "rho_th": float(rho_th),
              "t_d": float(t_d)}  # fmt: skip
        arrays = {k: np.array([v]) for k, v in th.items()}
        on_threshold = self.heat_y in THRESHOLDS
        if on_threshold:
            arrays[self.heat_y] = np.append(self.heat_grid, th[self.heat_y])
        # Uncompacted: compaction's length depends on the thresholds and would recompile.
        out = self.relabel_grid(*(arrays[k] for k in THRESHOLDS), compact=False)
        # Heat axis first, the length-1 axes folded away: (n_heat + 1 or 1, n_inst[, n_laps]).
        axis = THRESHOLDS.index(self.heat_y) if on_threshold else 0
        n, n_laps = self.n_instances, self.laps.size
        first = np.moveaxis(np.asarray(out["first_drift_lap"]), axis, 0).reshape(-1, n)
        drift = np.moveaxis(np.asarray(out["is_drift_lap"]), axis, 0).reshape(-1, n, n_laps)[-1]
        events = lap_events(self.flat(self.driven), self.flat(self.accepted), drift)
        nx = self.shape[self.dims.index(self.heat_dim_x)]
        if on_threshold:
            cols = [self._flat(**{self.heat_dim_x: i}) for i in range(nx)]
            heat, y = first[:-1, cols].T, self.heat_grid
        else:
            ny = self.shape[self.dims.index(self.heat_y)]
            cells = [
                [self._flat(**{self.heat_dim_x: i, self.heat_y: j}) for j in range(ny)]
                for i in range(nx)
            ]
            heat, y = first[-1][np.asarray(cells)], self.coords[self.heat_y]
        return Labels(th, first[-1], drift, events, self.coords[self.heat_dim_x], y, heat)

    def relabel(self, beta_th_deg, r_th, rho_th, t_d) -> np.ndarray:
        """First accepted drift lap of every instance, shape of the swept grid (-1 none)."""
        return self.labels(beta_th_deg, r_th, rho_th, t_d).first.reshape(self.shape)

    def criterion(self, labels: Labels) -> dict:
        """Criterion plane of each instance's final recoverable (last accepted) lap.

        Returns, per instance ``(n_inst,)`` (NaN without an accepted lap):
        ``state`` and ``rho``, the criteria held over the lap's best ``T_d`` window
        (``min(|beta|/beta_th, |r|/r_th)`` and ``rho_r/rho_th``, each its minimum over
        the window; both >= 1 exactly for a drift lap), ``joint`` = ``min(state, rho)``;
        the lap's peaks ``beta_ratio`` = max|beta| / beta_th and ``rho_ratio`` =
        max rho_r / rho_th (reached at different moments, so both >= 1 does not make a
        drift lap); that lap's ``events`` and the instances' ``labels``.
        """
        k = self.flat(self.final_idx)
        rows, kk, ok = np.arange(self.n_instances), np.clip(k, 0, None), k >= 0
        th = labels.thresholds
        lap = [np.nan_to_num(a[rows, kk]) for a in self.flat_traj]
        held = sustained_criterion(*lap, self.flat_valid[rows, kk], _params(th), self.dt)
        held = {k: np.where(ok, np.asarray(held[k]), np.nan) for k in ("state", "rho", "joint")}
        return {
            **held,
            "beta_ratio": self.flat(self.final_beta) / th["beta_th_deg"],
            "rho_ratio": self.flat(self.final_rho) / th["rho_th"],
            "events": np.where(ok, labels.events[rows, kk], "X"),
            "labels": list(self.names),
        }

    def lap_trajectory(self, instance: int, lap: int, thresholds: dict) -> dict:
        """One stored lap with its drift samples at ``thresholds`` (keys of THRESHOLDS).

        Returns 1-D arrays over the lap's valid samples: ``X``, ``Y`` (m), ``beta_deg``,
        ``member`` (in the drift set), ``sustained`` (part of a sustained run), and the
        scalars ``event``, ``label``, ``lap``.
        """
        i, j = int(instance), int(np.flatnonzero(self.laps == int(lap))[0])
        params = _params(thresholds)
        ok = self.flat_valid[i, j]
        det = _detect_lap(
            *(jnp.asarray(a[i, j]) for a in self.flat_traj),
            jnp.asarray(ok),
            params,
            jnp.asarray(self.dt),
        )
        event = "" if not ok.any() else "X" if not self.flat(self.accepted)[i, j] else "G"
        if event == "G" and bool(det["is_drift_lap"]):
            event = "D"
        return {
            "X": self.X[i, j][ok],
            "Y": self.Y[i, j][ok],
            "beta_deg": np.degrees(self.flat_traj[0][i, j][ok]),
            "member": np.asarray(det["member"])[ok],
            "sustained": np.asarray(det["sustained"])[ok],
            "event": event,
            "label": self.names[i],
            "lap": int(lap),
        }
