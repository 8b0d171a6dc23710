"""State and callbacks of the sweep explorer (``notebooks/02_sweep_explorer.py``).

:class:`SweepExplorer` holds a study Dataset (``run_study``) flattened to ``n_inst``
instances and relabels its stored laps at any drift thresholds (the controller is not
rerun). Every relabelling is one :func:`relabel_grid` call whose threshold arrays have
fixed lengths, so moving a slider never recompiles. Nothing here plots or imports widgets:
the notebook wires sliders to these methods and ``jaxdrift.plotting.explorer`` draws them.

Also here: where the notebooks find their data (``JAXDRIFT_RUN``, ``JAXDRIFT_STUDY``) and
the small study they generate when there is none.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.sim.detector import DetectorParams, detect_lap, relabel_grid

THRESHOLDS = ("beta_th_deg", "r_th", "rho_th", "t_d")
NOMINAL = {"beta_th_deg": 8.0, "r_th": 0.45, "rho_th": 0.82, "t_d": 0.30}
# (min, max, step) of each slider; a threshold heatmap axis spans the same range.
RANGES = {"beta_th_deg": (0.5, 20.0, 0.5), "r_th": (0.0, 1.5, 0.05),
          "rho_th": (0.05, 1.2, 0.01), "t_d": (0.05, 1.0, 0.05)}  # fmt: skip
UNITS = {"beta_th_deg": "beta_th (deg)", "r_th": "r_th (rad/s)", "rho_th": "rho_th (-)",
         "t_d": "T_d (s)"}  # fmt: skip
# One lap, padded to the study's T: traced thresholds, so a new value reuses the compile.
_detect_lap = jax.jit(detect_lap)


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


def _as_bool(a) -> np.ndarray:
    # A failed chunk's instances come back as NaN, which astype(bool) would call True.
    a = np.asarray(a)
    return a.astype(bool) if a.dtype == bool else np.nan_to_num(a.astype(float)) != 0.0


def _swept_dims(ds) -> list[str]:
    extra = [d for d in ds.dims if d not in ("lap", "step")]
    order = list(json.loads(ds.attrs.get("spec", "{}")).get("sweep", {}))
    return [d for d in order if d in extra] + [d for d in extra if d not in order]


class SweepExplorer:
    """A study result reduced to numpy, relabelled on demand.

    Args:
        ds: a study Dataset (swept dims, ``lap``, ``step``) or a single run (``lap``,
            ``step`` only, shown as one instance).
        heat_y: the heatmap's y axis: a swept dim (x is always the first swept dim that
            varies) or one of :data:`THRESHOLDS`; default the second varying dim, else
            ``"rho_th"``. Other swept dims are held at the selected instance's values.
        n_heat: nodes of a threshold heatmap axis (over :data:`RANGES`).
    """

    def __init__(self, ds, heat_y: str | None = None, n_heat: int = 14):
        dims = _swept_dims(ds)
        if not dims:
            ds, dims = ds.expand_dims(run=[str(ds.attrs.get("method", "run"))]), ["run"]
        self.ds, self.dims = ds.transpose(*dims, "lap", "step", ...), dims
        self.coords = {d: np.asarray(self.ds[d].values) for d in dims}
        self.shape = tuple(len(self.coords[d]) for d in dims)
        varying = [d for d in dims if self.ds.sizes[d] > 1] or dims[:1]
        self.heat_dim_x = varying[0]
        self.heat_y = heat_y or (varying[1] if len(varying) > 1 else "rho_th")
        if self.heat_y not in THRESHOLDS and self.heat_y not in set(dims) - {self.heat_dim_x}:
            allowed = ", ".join([d for d in dims if d != self.heat_dim_x] + list(THRESHOLDS))
            raise ValueError(f"heat_y = {self.heat_y!r}; allowed: {allowed}")
        n = int(np.prod(self.shape))

        def flat(name):  # (n_inst, ...) in C order of the swept grid
            a = np.asarray(self.ds[name].values)
            return a.reshape(n, *a.shape[len(dims) :])

        self.valid = _as_bool(flat("valid"))  # (n_inst, n_laps, T)
        self.traj = tuple(flat(k).astype(float) for k in ("beta", "r", "rho_r"))
        self.X, self.Y = flat("X").astype(float), flat("Y").astype(float)
        self.driven = self.valid.any(axis=-1)  # (n_inst, n_laps)
        self.accepted = _as_bool(flat("accepted")) & self.driven
        self.max_beta = flat("max_abs_beta_deg").astype(float)
        self.max_rho = flat("max_rho_r").astype(float)
        self.laps = np.asarray(self.ds["lap"].values, dtype=np.int64)
        self.dt = float(self.ds.attrs.get("Ts", 0.05))
        named = {d: self.coords[d] for d in varying}  # singleton dims say nothing per instance
        self.names = [_instance_name(named, tuple(idx[dims.index(d)] for d in varying))
                      for idx in np.ndindex(*self.shape)]  # fmt: skip
        if self.heat_y == "t_d":  # persistence counts whole samples: multiples of dt
            self.heat_grid = np.arange(1, int(round(RANGES["t_d"][1] / self.dt)) + 1) * self.dt
        elif self.heat_y in THRESHOLDS:
            self.heat_grid = np.linspace(*RANGES[self.heat_y][:2], n_heat)
        else:
            self.heat_grid = None
        self.selected = 0  # flat instance index; the heatmap slices through it
        # One colour scale for every lap's sideslip, so laps compare at a glance.
        self.beta_peak_deg = float(np.nanmax(np.abs(np.degrees(self.traj[0])), initial=1.0))

    @property
    def n_instances(self) -> int:
        return len(self.names)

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
        out = relabel_grid(*self.traj, self.valid, np.radians(arrays["beta_th_deg"]),
                           arrays["r_th"], arrays["rho_th"], arrays["t_d"], dt=self.dt,
                           lap_numbers=self.laps, lap_mask=self.accepted)  # fmt: skip
        # Heat axis first, the length-1 axes folded away: (n_heat + 1 or 1, n_inst[, n_laps]).
        axis = THRESHOLDS.index(self.heat_y) if on_threshold else 0
        n, n_laps = self.n_instances, self.laps.size
        first = np.moveaxis(np.asarray(out["first_drift_lap"]), axis, 0).reshape(-1, n)
        drift = np.moveaxis(np.asarray(out["is_drift_lap"]), axis, 0).reshape(-1, n, n_laps)[-1]
        events = np.where(~self.driven, "", np.where(~self.accepted, "X",
                          np.where(drift, "D", "G")))  # fmt: skip
        nx = self.shape[self.dims.index(self.heat_dim_x)]
        if on_threshold:
            cols = [self._flat(**{self.heat_dim_x: i}) for i in range(nx)]
            heat, y = first[:-1, cols].T, self.heat_grid
        else:
            ny = self.shape[self.dims.index(self.heat_y)]
            cells = [[self._flat(**{self.heat_dim_x: i, self.heat_y: j}) for j in range(ny)]
                     for i in range(nx)]  # fmt: skip
            heat, y = first[-1][np.asarray(cells)], self.coords[self.heat_y]
        return Labels(th, first[-1], drift, events, self.coords[self.heat_dim_x], y, heat)

    def relabel(self, beta_th_deg, r_th, rho_th, t_d) -> np.ndarray:
        """First accepted drift lap of every instance, shape of the swept grid (-1 none)."""
        return self.labels(beta_th_deg, r_th, rho_th, t_d).first.reshape(self.shape)

    def criterion(self, labels: Labels) -> dict:
        """Criterion plane of each instance's final recoverable (last accepted) lap.

        Returns ``beta_ratio`` = max|beta| / beta_th and ``rho_ratio`` = max rho_r / rho_th
        ``(n_inst,)`` (NaN without an accepted lap), that lap's ``events`` and ``labels``.
        """
        k = np.max(np.where(self.accepted, np.arange(self.laps.size), -1), axis=-1)
        rows, kk, ok = np.arange(self.n_instances), np.clip(k, 0, None), k >= 0
        th = labels.thresholds
        return {
            "beta_ratio": np.where(ok, self.max_beta[rows, kk] / th["beta_th_deg"], np.nan),
            "rho_ratio": np.where(ok, self.max_rho[rows, kk] / th["rho_th"], np.nan),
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
        params = DetectorParams(beta_th_rad=np.radians(thresholds["beta_th_deg"]),
                                r_th=thresholds["r_th"], rho_th=thresholds["rho_th"],
                                t_d=thresholds["t_d"])  # fmt: skip
        ok = self.valid[i, j]
        det = _detect_lap(*(jnp.asarray(a[i, j]) for a in self.traj), jnp.asarray(ok), params,
                          jnp.asarray(self.dt))  # fmt: skip
        event = "" if not ok.any() else "X" if not self.accepted[i, j] else "G"
        if event == "G" and bool(det["is_drift_lap"]):
            event = "D"
        return {
            "X": self.X[i, j][ok],
            "Y": self.Y[i, j][ok],
            "beta_deg": np.degrees(self.traj[0][i, j][ok]),
            "member": np.asarray(det["member"])[ok],
            "sustained": np.asarray(det["sustained"])[ok],
            "event": event,
            "label": self.names[i],
            "lap": int(lap),
        }


# ------------------------------------------------------------------ notebook data
def project_root(start: Path | None = None) -> Path:
    """The checkout holding ``pyproject.toml`` and ``jaxdrift/`` above ``start`` (cwd),
    else ``start`` itself: notebooks run from ``notebooks/`` write under the checkout."""
    start = Path.cwd() if start is None else Path(start)
    for p in (start, *start.parents):
        if (p / "pyproject.toml").is_file() and (p / "jaxdrift").is_dir():
            return p
    return start


def quick_study(out_dir: Path, mu=(0.4, 0.6, 1.0), laps: int = 3) -> Path:
    """Run (or find) a small study: ``mu`` values x ``laps`` laps on a 17.4 m stadium,
    DAQP, one worker per core (about 30 s on 2 cores). Returns the path of its ``results.nc``."""
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.sweep.study import run_study

    out_dir = Path(out_dir).resolve()
    if (out_dir / "results.nc").is_file():
        return out_dir / "results.nc"
    spec = parse_spec({"name": "quick", "kind": "sweep", "track": "stadium", "laps": laps,
                       "backend": "daqp", "output": str(out_dir),
                       "sweep": {"mu": [float(m) for m in mu]}})  # fmt: skip
    run_study(spec)
    return out_dir / "results.nc"


def _env_file(name: str, root: Path) -> Path | None:
    """The file an environment variable names (relative: to the cwd, else to ``root``)."""
    env = os.environ.get(name)
    if not env:
        return None
    path = Path(env)
    if not path.is_absolute() and not path.is_file():
        path = Path(root) / path
    if not path.is_file():
        raise FileNotFoundError(f"{name} = {env!r} is not a file")
    return path


def study_path(root: Path) -> Path:
    """``JAXDRIFT_STUDY`` if set (it must exist), else ``results/notebooks/quick_study``
    under ``root``, generated by :func:`quick_study` when absent."""
    env = _env_file("JAXDRIFT_STUDY", root)
    return env if env else quick_study(Path(root) / "results" / "notebooks" / "quick_study")


def track_of(ds):
    """The track a run or study used: the study spec's track file, else the ``track`` attr."""
    from jaxdrift.track import load_track

    spec_track = json.loads(ds.attrs.get("spec", "{}")).get("track")
    return load_track(spec_track or ds.attrs.get("track", "paper80"))


def instance_dataset(ds, **sel):
    """One instance of a study as a run Dataset (``mu`` attr and config set to its own)."""
    dims = _swept_dims(ds)
    sub = ds
    for d in (d for d in dims if d in sel):
        numeric = np.asarray(ds[d].values).dtype.kind in "fiu"
        sub = sub.sel({d: sel[d]}, method="nearest" if numeric else None)
    sub = sub.isel({d: 0 for d in dims if d in sub.dims})
    sub.attrs = dict(sub.attrs)
    cfg = json.loads(sub.attrs.get("config", "{}"))
    for d in dims:
        value = sub[d].values.item()
        sub.attrs[d] = value
        if d in cfg.get("vehicle", {}) or (d in cfg.get("swept", []) and d != "method"):
            cfg.setdefault("vehicle", {})[d] = value
    sub.attrs["config"] = json.dumps(cfg, sort_keys=True)
    return sub


def run_dataset(root: Path):
    """``(dataset, track, source)`` of the run the main-case notebooks show:
    ``JAXDRIFT_RUN`` if set (it must exist), else ``results/main/run.nc`` (``jaxdrift run``),
    else the ``mu = 0.6`` instance of :func:`study_path`'s study."""
    from jaxdrift.sweep.store import load_dataset

    path = _env_file("JAXDRIFT_RUN", root) or Path(root) / "results" / "main" / "run.nc"
    if path.is_file():
        ds = load_dataset(path)
        return ds, track_of(ds), str(path)
    study = study_path(root)
    ds = load_dataset(study)
    return instance_dataset(ds, mu=0.6), track_of(ds), f"{study} (mu = 0.6)"
