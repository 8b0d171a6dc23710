"""Study reports: the paper's tables (3, 4, 5) and figures (7, 8) and the grid studies'
maps, written from a study Dataset (``run_study``) into ``spec.output``.

``write_report(spec, ds)`` dispatches on ``spec.kind``. Tables are written as Markdown
(with a header line naming track, method(s), thresholds, laps and backend) and as CSV;
figures as PNG and PDF through :mod:`jaxdrift.sweep.store`. Lap events are relabelled
from the stored trajectories with the study's nominal detector (``[detector]``, defaults
8 deg, 0.45 rad/s, 0.82, 0.30 s), so a report never depends on the thresholds a run was
stored with; threshold grids are evaluated in one :func:`relabel_grid` call.

Definitions used in every table: the *final recoverable lap* is the last accepted lap;
its lap time, peak ``|beta|``, peak ``rho_r`` and peak speed are the "final" values. The
*final state* is that of the last lap driven: ``Drift`` (event D), ``Rejected`` (X),
else ``Limit grip`` when its peak ``|beta|`` reaches ``beta_th`` and ``Grip`` otherwise.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxdrift.sim.detector import persistence_samples, relabel_grid
from jaxdrift.sweep import store

NOMINAL = {"beta_th_deg": 8.0, "r_th": 0.45, "rho_th": 0.82, "t_d": 0.30}
METHOD_LABEL = {"be_lmpc": "BE-LMPC", "grip": "Grip constraint", "fixed": "Fixed envelope"}
# Paper Table 4: mu -> first drift lap, final recoverable lap, lap time (s), max|beta| (deg),
# max rho_r, final state.
PAPER_TABLE4 = {0.6: (11, 12, 25.50, 16.49, 0.894, "Drift"),
                0.8: (None, 12, 25.25, 12.66, 0.699, "Limit grip"),
                1.0: (None, 12, 25.20, 11.50, 0.572, "Limit grip"),
                1.2: (None, 12, 25.10, 10.82, 0.483, "Limit grip")}  # fmt: skip
# Paper Table 5 (mu = 0.6): method -> lap time (s), max|beta| (deg), max rho_r, drift.
PAPER_TABLE5 = {"be_lmpc": (25.50, 16.49, 0.894, "Yes"), "grip": (26.70, 8.62, 0.697, "No"),
                "fixed": (26.75, 9.14, 0.727, "No")}  # fmt: skip
# Paper Table 3 (mu = 0.6, BE-LMPC): varied threshold -> (values, first drift laps).
PAPER_TABLE3 = {"beta_th_deg": ([6.0, 8.0, 10.0, 12.0], [11, 11, 11, 11]),
                "rho_th": ([0.75, 0.82, 0.90], [9, 11, None]),
                "t_d": ([0.20, 0.30, 0.50], [10, 11, 12])}  # fmt: skip
_THRESH_LABEL = {"beta_th_deg": "beta_th (deg)", "r_th": "r_th (rad/s)", "rho_th": "rho_th",
                 "t_d": "T_d (s)"}  # fmt: skip
_THRESH_TEX = {"beta_th_deg": r"$\beta_{\rm th}$ (deg)", "r_th": r"$r_{\rm th}$ (rad/s)",
               "rho_th": r"$\rho_{\rm th}$ (-)", "t_d": r"$T_{\rm d}$ (s)"}  # fmt: skip


# ------------------------------------------------------------------------ tables
@dataclass
class Table:
    """A report table: ``columns`` are ``(key, heading, format)``; format ``""`` = str."""

    title: str
    header: str
    columns: list
    rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @staticmethod
    def _missing(v) -> bool:
        return v is None or (isinstance(v, float) and not math.isfinite(v))

    def markdown(self) -> str:
        def cell(v, fmt):
            if self._missing(v):
                return "-"
            return format(v, fmt) if fmt else str(v).replace("|", "\\|")

        heads = [h.replace("|", "\\|") for _, h, _ in self.columns]
        align = "|" + "|".join("---:" if f else ":---" for _, _, f in self.columns) + "|"
        lines = [f"# {self.title}", "", self.header, "", "| " + " | ".join(heads) + " |", align]
        for row in self.rows:
            lines.append("| " + " | ".join(cell(row.get(k), f) for k, _, f in self.columns) + " |")
        if self.notes:
            lines += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([h for _, h, _ in self.columns])
        for row in self.rows:
            vals = [row.get(k) for k, _, _ in self.columns]
            w.writerow(["" if self._missing(v) else (round(v, 6) if isinstance(v, float) else v)
                        for v in vals])  # fmt: skip
        return buf.getvalue()

    def write(self, stem: Path) -> list[Path]:
        return [store.save_text(self.markdown(), stem.with_suffix(".md")),
                store.save_text(self.csv(), stem.with_suffix(".csv"))]  # fmt: skip


def _lap_or_none(v):
    return None if v is None or int(v) < 0 else int(v)


def _f(v) -> float:
    return float(v) if v is not None else math.nan


# --------------------------------------------------------------------- relabelling
def compact_samples(beta, r, rho_r, valid, beta_min, r_min, rho_min):
    """Drop samples that are outside the drift set at the loosest thresholds, keeping one
    separator after each member run, and pack the rest to the left of each lap.

    Membership only shrinks as thresholds rise, so a sample outside D at the loosest
    thresholds is outside D everywhere on the grid; runs of members keep their lengths and
    stay separated, so drift labels and durations are unchanged (tested). Returns the four
    arrays with a shorter last axis.
    """
    valid = np.asarray(valid, dtype=bool)
    with np.errstate(invalid="ignore"):
        m = valid & (np.abs(beta) >= beta_min) & (np.abs(r) >= r_min) & (rho_r >= rho_min)
    keep = m.copy()
    keep[..., 1:] |= m[..., :-1]
    n_keep = keep.sum(axis=-1)
    T = max(int(n_keep.max(initial=0)), 1)
    order = np.argsort(~keep, axis=-1, kind="stable")[..., :T]
    new_valid = np.arange(T) < n_keep[..., None]
    out = [np.where(new_valid, np.take_along_axis(np.asarray(a, float), order, -1), 0.0)
           for a in (beta, r, rho_r)]  # fmt: skip
    return (*out, new_valid)


def relabel(beta, r, rho_r, valid, accepted, laps, dt, beta_th_deg, r_th, rho_th, t_d,
            compact=True) -> dict:  # fmt: skip
    """One :func:`relabel_grid` call over the outer product of the threshold lists.

    Args:
        beta, r, rho_r, valid: ``(..., n_laps, T)`` trajectories (rad, rad/s, -) and mask.
        accepted: ``(..., n_laps)``; only accepted laps count as a first drift lap.
        laps: lap numbers ``(n_laps,)``. dt: control period, s.
        beta_th_deg, r_th, rho_th, t_d: 1-D threshold lists (deg, rad/s, -, s).
        compact: drop samples outside D at the loosest thresholds first (exact).

    Returns:
        numpy dict: ``first_drift_lap (n_b, n_r, n_rho, n_td, ...)``, ``is_drift_lap`` and
        ``drift_duration_s`` ``(n_b, n_r, n_rho, n_td, ..., n_laps)``.
    """
    b_rad = np.radians(np.asarray(beta_th_deg, dtype=float))
    r_th, rho_th = np.asarray(r_th, dtype=float), np.asarray(rho_th, dtype=float)
    traj = (np.asarray(beta, float), np.asarray(r, float), np.asarray(rho_r, float),
            np.asarray(valid, bool))  # fmt: skip
    if compact:
        traj = compact_samples(*traj, b_rad.min(), r_th.min(), rho_th.min())
    out = relabel_grid(*traj, b_rad, r_th, rho_th, np.asarray(t_d, dtype=float), dt=dt,
                       lap_numbers=np.asarray(laps, dtype=np.int64),
                       lap_mask=np.asarray(accepted, dtype=bool))  # fmt: skip
    return {k: np.asarray(v) for k, v in out.items()}


# ------------------------------------------------------------------ study views
def _bool(da):
    return da.fillna(False).astype(bool)


def _event_str(x) -> str:
    return x if isinstance(x, str) else ""


def _safe(v) -> str:
    """A value as a file-name part: no dots (``store`` appends suffixes), no spaces."""
    return _fmt_value(v).replace(".", "p").replace(" ", "").replace("-", "m")


def _num(v) -> str:
    """A swept value for labels: ``0.6``, ``1.0``, ``0.4127`` (at least one decimal)."""
    text = f"{float(v):.4g}"
    return text if ("." in text or "e" in text) else text + ".0"


def _fmt_value(v) -> str:
    if isinstance(v, float | np.floating):
        return f"{float(v):g}"
    return str(v)


class StudyView:
    """A study Dataset reduced to numpy: swept dims first, then ``lap``; lap events
    relabelled at the nominal thresholds; final-lap summary per instance."""

    def __init__(self, spec, ds):
        self.spec = spec
        order = list(spec.sweep) if spec is not None else []
        extra = [d for d in ds.dims if d not in ("lap", "step")]
        self.dims = [d for d in order if d in extra] + [d for d in extra if d not in order]
        ds = ds.transpose(*self.dims, "lap", "step", ...)
        for name in ("valid", "accepted", "in_drift_set", "sustained_drift"):
            if name in ds:
                ds[name] = _bool(ds[name])
        self.ds = ds
        self.shape = tuple(ds.sizes[d] for d in self.dims)
        self.coords = {d: ds[d].values for d in self.dims}
        self.laps = np.asarray(ds["lap"].values, dtype=np.int64)
        self.dt = float(ds.attrs.get("Ts", 0.05))
        self.nominal = dict(NOMINAL, **(spec.detector if spec is not None else {}))
        valid = ds["valid"].values
        self.driven = valid.any(axis=-1)
        self.accepted = ds["accepted"].values & self.driven
        self.traj = tuple(ds[k].values for k in ("beta", "r", "rho_r")) + (valid,)
        nom = self.relabel(*([self.nominal[k]] for k in ("beta_th_deg", "r_th", "rho_th", "t_d")))
        drift = nom["is_drift_lap"][0, 0, 0, 0]
        self.first = nom["first_drift_lap"][0, 0, 0, 0]
        self.events = np.where(~self.driven, "", np.where(~self.accepted, "X",
                               np.where(drift, "D", "G")))  # fmt: skip
        self.drift_duration = nom["drift_duration_s"][0, 0, 0, 0]
        eta = ds["eta"].values.astype(float) if "eta" in ds else np.full(self.shape + (1,), 0.0)
        learning = np.isfinite(eta).reshape(-1, eta.shape[-1]).any(axis=0)
        self.learning_laps = self.laps[learning] if learning.any() else self.laps
        self._summary()

    def relabel(self, beta_th_deg, r_th, rho_th, t_d) -> dict:
        return relabel(*self.traj, self.accepted, self.laps, self.dt, beta_th_deg, r_th,
                       rho_th, t_d)  # fmt: skip

    def lap_var(self, name) -> np.ndarray:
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
        state = np.where(last_event == "D", "Drift", np.where(last_event == "X", "Rejected",
                         np.where(last_beta >= self.nominal["beta_th_deg"], "Limit grip",
                                  "Grip")))  # fmt: skip
        state = np.where(last < 0, "Not run", state)
        stopped = np.char.add(state.astype(str), " (stopped)")
        self.final_state = np.where((last >= 0) & (last < n - 1), stopped, state)
        self.final_event = np.take_along_axis(self.events, np.clip(final, 0, None)[..., None],
                                              -1)[..., 0]  # fmt: skip

    def instances(self):
        """``(index tuple, {dim: value})`` for every instance, C order."""
        for idx in np.ndindex(*self.shape):
            yield idx, {d: self.coords[d][i] for d, i in zip(self.dims, idx, strict=True)}

    def lap_samples(self, idx, lap_index, names=("X", "Y", "s", "e_y", "v")) -> dict:
        sel = self.ds.isel({**dict(zip(self.dims, idx, strict=True)), "lap": int(lap_index)})
        ok = np.asarray(sel["valid"].values, dtype=bool)
        return {k: np.asarray(sel[k].values, dtype=float)[ok] for k in names if k in sel}

    def method(self) -> str:
        if "method" in self.coords:
            return ", ".join(str(m) for m in self.coords["method"])
        m = self.ds.coords.get("method")
        if m is not None:
            return str(np.asarray(m.values).item())
        return ",".join(self.spec.sweep.get("method", ["be_lmpc"])) if self.spec else "be_lmpc"


def _swept_dims(spec, ds):
    extra = [d for d in ds.dims if d not in ("lap", "step")]
    return [d for d in spec.sweep if d in extra] + [d for d in extra if d not in spec.sweep]


def _split(spec, ds, primary=None, keep=1):
    """Sub-datasets with only ``keep`` swept dims (``primary`` first) and a file suffix.

    Singleton dims are dropped (their value stays a scalar coordinate); the remaining
    extra dims are iterated. A missing ``primary`` is added with the spec's first value.
    """
    dims = _swept_dims(spec, ds)
    if primary is not None and primary not in dims:
        ds = ds.expand_dims({primary: [spec.sweep.get(primary, ["be_lmpc"])[0]]})
        dims = [primary] + dims
    others = [d for d in dims if d != primary and ds.sizes[d] > 1]
    kept = ([primary] + others[: keep - 1]) if primary else others[:keep]
    singles = [d for d in dims if d not in kept and ds.sizes[d] == 1]
    ds = ds.isel({d: 0 for d in singles})
    multi = [d for d in dims if d not in kept and d not in singles]
    for combo in itertools.product(*(range(ds.sizes[d]) for d in multi)):
        sub = ds.isel(dict(zip(multi, combo, strict=True)))
        suffix = "".join(f"_{d}{_safe(sub[d].values.item())}" for d in multi)
        yield suffix, sub


def _paren(text: str) -> str:
    return f" ({text})" if text else ""


def _fixed_values(sub, dims) -> str:
    """``"lambda_x = 0.5"`` for scalar swept coordinates of a split sub-dataset."""
    skip = set(dims) | {"lap", "step", "method"}  # the method is named on its own
    bits = [f"{k} = {_fmt_value(np.asarray(v.values).item())}" for k, v in sub.coords.items()
            if k not in skip and np.ndim(v.values) == 0]  # fmt: skip
    return ", ".join(bits)


def _thresholds_text(nom, dt, tex=False) -> str:
    n = int(persistence_samples(nom["t_d"], dt))
    if tex:
        return (rf"$\beta_{{\rm th}}$ = {nom['beta_th_deg']:g}$^\circ$, $r_{{\rm th}}$ = "
                rf"{nom['r_th']:g} rad/s, $\rho_{{\rm th}}$ = {nom['rho_th']:g}, "
                rf"$T_{{\rm d}}$ = {nom['t_d']:.2f} s")  # fmt: skip
    return (f"beta_th = {nom['beta_th_deg']:g} deg, r_th = {nom['r_th']:g} rad/s, "
            f"rho_th = {nom['rho_th']:g}, T_d = {nom['t_d']:.2f} s ({n} samples)")  # fmt: skip


def _header(spec, view, extra="") -> str:
    track = view.ds.attrs.get("track", spec.track)
    text = (f"Track `{track}`; method(s) `{view.method()}`; detector thresholds "
            f"{_thresholds_text(view.nominal, view.dt)}; {spec.laps} laps (1-2 path follower); "
            f"QP backend `{spec.backend}`.")  # fmt: skip
    return text + (f" {extra}" if extra else "")


def _title(spec, view, what, extra="") -> str:
    track = view.ds.attrs.get("track", spec.track)
    bits = [f"{what}: {track}", view.method()] + ([extra] if extra else [])
    return " | ".join(bits) + "\n" + _thresholds_text(view.nominal, view.dt, tex=True)


def _save_fig(fig, stem) -> list[Path]:
    from jaxdrift.plotting.studies import close

    paths = store.save_figure(fig, stem)
    close(fig)
    return paths


def _summary_rows(view) -> list[dict]:
    rows = []
    for idx, vals in view.instances():
        row = {d: (str(v) if d == "method" else float(v)) for d, v in vals.items()}
        row.update(first=_lap_or_none(view.first[idx]), final=_lap_or_none(view.final_lap[idx]),
                   time=float(view.final_time[idx]), beta=float(view.final_beta[idx]),
                   rho=float(view.final_rho[idx]), vmax=float(view.final_vmax[idx]),
                   state=str(view.final_state[idx]),
                   n_drift=int(np.sum(view.events[idx] == "D")),
                   n_rejected=int(np.sum(view.events[idx] == "X")))  # fmt: skip
        rows.append(row)
    return rows


_SUMMARY_COLS = [("first", "first drift lap", "d"), ("final", "final recoverable lap", "d"),
                 ("time", "lap time (s)", ".2f"), ("beta", "max |beta| (deg)", ".2f"),
                 ("rho", "max rho_r", ".3f"), ("vmax", "peak speed (m/s)", ".3f"),
                 ("n_drift", "drift laps", "d"), ("n_rejected", "rejected laps", "d"),
                 ("state", "final state", "")]  # fmt: skip
_DEFINITIONS = ("Final values are those of the final recoverable (last accepted) lap; the final "
                "state is that of the last lap driven (Limit grip: max |beta| >= beta_th "
                "without sustained joint criterion).")  # fmt: skip


def _dim_cols(view):
    return [(d, d, "" if d == "method" else ".4g") for d in view.dims]


_DIM_LABEL = {"mu": r"friction coefficient $\mu$ (-)",
              "lambda_x": r"front drive share $\lambda_x$ (-)", "method": "method"}  # fmt: skip


def _dim_label(d) -> str:
    return _DIM_LABEL.get(d, d)


# -------------------------------------------------------------- friction sweep
def _friction_sweep(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.plotting import studies as P

    paths = []
    for suffix, sub in _split(spec, ds, "mu"):
        view = StudyView(spec, sub)
        fixed = _fixed_values(sub, view.dims)
        rows = _summary_rows(view)
        t4 = Table(f"Table 4: friction sweep{_paren(fixed)}",
                   _header(spec, view, fixed), [("mu", "mu", ".2f")] + _SUMMARY_COLS, rows,
                   [_DEFINITIONS])  # fmt: skip
        paths += t4.write(out / f"table4_friction{suffix}")
        paper = _paper_table4(spec, view, rows)
        if paper is not None:
            paths += paper.write(out / f"table4_paper_vs_jaxdrift{suffix}")
        paths += _save_fig(_fig7(P, spec, view), out / f"fig7_friction{suffix}")
    return paths


def _paper_table4(spec, view, rows):
    matched = []
    for row in rows:
        key = next((m for m in PAPER_TABLE4 if math.isclose(row["mu"], m, abs_tol=1e-9)), None)
        if key is None:
            continue
        p = PAPER_TABLE4[key]
        matched.append({"mu": row["mu"], "p_first": p[0], "first": row["first"], "p_final": p[1],
                        "final": row["final"], "p_time": p[2], "time": row["time"],
                        "p_beta": p[3], "beta": row["beta"], "p_rho": p[4], "rho": row["rho"],
                        "p_state": p[5], "state": row["state"]})  # fmt: skip
    if not matched:
        return None
    cols = [("mu", "mu", ".2f")]
    for key, head, fmt in (("first", "first drift lap", "d"), ("final", "final lap", "d"),
                           ("time", "lap time (s)", ".2f"), ("beta", "max |beta| (deg)", ".2f"),
                           ("rho", "max rho_r", ".3f"), ("state", "final state", "")):  # fmt: skip
        cols += [(f"p_{key}", f"{head}, paper", fmt), (key, f"{head}, jaxdrift", fmt)]
    return Table("Table 4: paper vs jaxdrift", _header(spec, view), cols, matched,
                 ["Paper values: Table 4 of the paper (SPEC section 6: its absolute numbers cannot "
                  "all hold at once; compare the pattern). jaxdrift values: this study.",
                  _DEFINITIONS])  # fmt: skip


def _fig7(P, spec, view):
    mu = np.asarray(view.coords["mu"], dtype=float)
    lap_sel = np.isin(view.laps, view.learning_laps)
    fig, axes = P.figure(1, 3, figsize=(16.0, 4.8), width_ratios=[1.25, 1.0, 1.0])
    P.plot_event_raster(view.events[:, lap_sel], view.laps[lap_sel], [_num(m) for m in mu],
                        ax=axes[0, 0], ylabel=r"friction coefficient $\mu$ (-)",
                        title="(a) lap outcomes")  # fmt: skip
    P.plot_criterion_plane(view.final_beta / view.nominal["beta_th_deg"],
                           view.final_rho / view.nominal["rho_th"],
                           [rf"$\mu$ = {_num(m)}" for m in mu], ax=axes[0, 1],
                           events=view.final_event,
                           values=mu, value_label=r"$\mu$ (-)",
                           title="(b) final-lap criterion plane")  # fmt: skip
    P.plot_time_and_speed(mu, view.final_time, view.final_vmax, ax=axes[0, 2],
                          title="(c) final recoverable lap")  # fmt: skip
    fig.suptitle(_title(spec, view, "Friction sweep"), fontsize=10)
    return fig


# -------------------------------------------------------------- method ablation
def _controller_cfg(spec, ds) -> dict:
    from jaxdrift.params import ControllerParams

    try:
        cfg = json.loads(ds.attrs.get("config", "{}")).get("controller", {})
    except (TypeError, ValueError):
        cfg = {}
    default = ControllerParams()
    out = {}
    for k in ("beta0", "beta_max", "r0", "r_max"):
        out[k] = float(spec.controller.get(k, cfg.get(k, float(getattr(default, k)))))
    return out


def _method_ablation(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.plotting import studies as P
    from jaxdrift.track import load_track

    track = load_track(spec.track)
    cfg = _controller_cfg(spec, ds)
    b0, bmax = math.degrees(cfg["beta0"]), math.degrees(cfg["beta_max"])
    envelope = {"be_lmpc": ("Adaptive", f"up to {bmax:.0f} deg"),
                "grip": ("Adaptive (yaw rate only)", f"approx. {b0:.0f} deg (fixed)"),
                "fixed": ("None", f"initial envelope ({b0:.0f} deg)")}  # fmt: skip
    paths = []
    for suffix, sub in _split(spec, ds, "method"):
        view = StudyView(spec, sub)
        fixed = _fixed_values(sub, view.dims)
        rows = _summary_rows(view)
        t_ref = next((r["time"] for r in rows if r["method"] == "be_lmpc"), math.nan)
        for r in rows:
            m = r["method"]
            r["label"] = METHOD_LABEL.get(m, m)
            r["expansion"], r["bound"] = envelope.get(m, ("?", "?"))
            r["drift"] = "Yes" if r["first"] is not None else "No"
            r["gain"] = 100.0 * (r["time"] - t_ref) / r["time"] if m != "be_lmpc" else math.nan
        cols = [
            ("label", "method", ""),
            ("expansion", "envelope expansion", ""),
            ("bound", "sideslip bound", ""),
        ] + [c for c in _SUMMARY_COLS if c[0] != "state"]
        cols += [("drift", "drift", ""), ("gain", "BE-LMPC faster by (%)", ".1f")]
        t5 = Table(f"Table 5: method ablation{_paren(fixed)}", _header(spec, view, fixed), cols,
                   rows, [_DEFINITIONS, "drift = any accepted drift lap."])  # fmt: skip
        paths += t5.write(out / f"table5_methods{suffix}")
        prow = []
        for r in rows:
            p = PAPER_TABLE5.get(r["method"])
            if p is None:
                continue
            p_gain = (100.0 * (p[0] - PAPER_TABLE5["be_lmpc"][0]) / p[0]
                      if r["method"] != "be_lmpc" else math.nan)  # fmt: skip
            prow.append({"label": r["label"], "p_time": p[0], "time": r["time"], "p_beta": p[1],
                         "beta": r["beta"], "p_rho": p[2], "rho": r["rho"], "p_drift": p[3],
                         "drift": r["drift"], "p_gain": p_gain, "gain": r["gain"]})  # fmt: skip
        if prow:
            pcols = [("label", "method", "")]
            for key, head, fmt in (("time", "lap time (s)", ".2f"), ("beta", "max |beta| (deg)",
                                   ".2f"), ("rho", "max rho_r", ".3f"), ("drift", "drift", ""),
                                   ("gain", "BE-LMPC faster by (%)", ".1f")):  # fmt: skip
                pcols += [(f"p_{key}", f"{head}, paper", fmt), (key, f"{head}, jaxdrift", fmt)]
            paths += Table("Table 5: paper vs jaxdrift", _header(spec, view, fixed), pcols, prow,
                           ["Paper values: Table 5 (mu = 0.6)."]).write(
                               out / f"table5_paper_vs_jaxdrift{suffix}")  # fmt: skip
        paths += _save_fig(_fig8(P, spec, view, track, fixed), out / f"fig8_methods{suffix}")
    return paths


def _fig8(P, spec, view, track, fixed):
    methods = [str(m) for m in view.coords["method"]]
    labels = [METHOD_LABEL.get(m, m) for m in methods]
    lap_sel = np.isin(view.laps, view.learning_laps)
    fig, axes = P.figure(2, 2, figsize=(13.0, 9.6))
    first_be = int(view.first[methods.index("be_lmpc")]) if "be_lmpc" in methods else None
    P.plot_lap_convergence(view.laps[lap_sel], view.lap_var("lap_time")[:, lap_sel], labels,
                           ax=axes[0, 0], first_drift=first_be, events=view.events[:, lap_sel],
                           title="(a) lap-time convergence")  # fmt: skip
    P.plot_criterion_plane(
        view.final_beta / view.nominal["beta_th_deg"],
        view.final_rho / view.nominal["rho_th"],
        labels,
        ax=axes[0, 1],
        events=view.final_event,
        title="(b) final-lap criterion plane",
    )
    P.plot_event_raster(view.events[:, lap_sel], view.laps[lap_sel], labels, ax=axes[1, 0],
                        ylabel="method", title="(c) lap outcomes")  # fmt: skip
    paths, plabels = [], []
    for i, lab in enumerate(labels):
        if view.final_idx[i] >= 0:
            paths.append(view.lap_samples((i,), view.final_idx[i]))
            plabels.append(f"{lab}, lap {view.final_lap[i]}")
    if paths:
        P.plot_final_trajectories(track, paths, plabels, ax=axes[1, 1],
                                  title="(d) final recoverable laps")  # fmt: skip
    fig.suptitle(_title(spec, view, "Method ablation", fixed), fontsize=10)
    return fig


# --------------------------------------------------------- detector sensitivity
def _nice_step(raw: float) -> float:
    base = 10.0 ** math.floor(math.log10(raw))
    return next(m * base for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * base >= raw * (1 - 1e-9))


def _axis(values, nominal, n=13, pad=0.25, lo_floor=0.0):
    """Grid of about ``n`` round-numbered nodes spanning ``values`` and ``nominal`` (+- ``pad``
    of their span), every listed value and the nominal placed exactly (snapped onto the
    nearest node)."""
    exact = sorted(set(float(v) for v in values) | {float(nominal)})
    lo, hi = exact[0], exact[-1]
    span = hi - lo if hi > lo else max(abs(hi), 1e-3)
    lo, hi = max(lo - pad * span, lo_floor), hi + pad * span
    step = _nice_step((hi - lo) / (n - 1))
    # Refine the step (1, 0.5, 0.25, ...) until every listed value is a node, within 2n+1
    # nodes; otherwise insert the listed values between the nodes.
    for _ in range(4):
        on_grid = all(abs(v / step - round(v / step)) < 1e-6 for v in exact)
        if on_grid or (hi - lo) / (step / 2) > 2 * n:
            break
        step = _nice_step(step / 2.5)
    k0, k1 = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
    grid = np.arange(k0, k1 + 1) * step
    grid = grid[grid > 0] if lo_floor >= 0 else grid
    return np.unique(np.round(np.concatenate([grid, exact]), 10))


def _td_axis(values, nominal, dt):
    exact = sorted(set(float(v) for v in values) | {float(nominal)})
    k_max = max(int(np.ceil(1.6 * exact[-1] / dt)), 8)
    return np.unique(np.round(np.concatenate([np.arange(1, k_max + 1) * dt, exact]), 10))


def _where(axis, v) -> int:
    return int(np.argmin(np.abs(np.asarray(axis) - float(v))))


def detector_grid(view, lists) -> tuple[dict, dict]:
    """Axes of the detector-sensitivity grid and one relabelling over their outer product.

    ``lists`` maps each threshold to the values Table 3 varies. Returns ``(axes, result)``
    with ``axes[name]`` the 1-D grid of each threshold and ``result`` from :func:`relabel`.
    """
    nom = view.nominal
    axes = {"beta_th_deg": _axis(lists["beta_th_deg"], nom["beta_th_deg"], 13),
            "r_th": _axis(lists["r_th"], nom["r_th"], 11, pad=0.6),
            "rho_th": _axis(lists["rho_th"], nom["rho_th"], 13),
            "t_d": _td_axis(lists["t_d"], nom["t_d"], view.dt)}  # fmt: skip
    res = view.relabel(axes["beta_th_deg"], axes["r_th"], axes["rho_th"], axes["t_d"])
    return axes, res


def _detector_sensitivity(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.plotting import studies as P

    view = StudyView(spec, ds)
    nom = view.nominal
    lists = {k: spec.thresholds.get(k, PAPER_TABLE3[k][0] if k in PAPER_TABLE3 else [nom[k]])
             for k in ("beta_th_deg", "r_th", "rho_th", "t_d")}  # fmt: skip
    axes, res = detector_grid(view, lists)
    first = res["first_drift_lap"]  # (n_b, n_r, n_rho, n_td, *shape)
    names = ("beta_th_deg", "r_th", "rho_th", "t_d")
    i_nom = {k: _where(axes[k], nom[k]) for k in names}
    inst = list(view.instances())
    inst_label = [", ".join(f"{d} = {_fmt_value(v)}" for d, v in vals.items()) for _, vals in inst]

    def sl(**vary):
        """first drift lap with the named thresholds varied, others nominal."""
        ix = tuple(vary.get(k, i_nom[k]) for k in names)
        return first[ix]

    rows, cols = [], [("param", "varied parameter", ""), ("values", "values", "")]
    for j, lab in enumerate(inst_label):
        cols.append((f"i{j}", "first drift lap" + (f" ({lab})" if lab else ""), ""))
    paper_ok = False
    for k in ("beta_th_deg", "rho_th", "t_d", "r_th"):
        if k == "r_th" and k not in spec.thresholds:
            continue
        vals = [float(v) for v in lists[k]]
        row = {"param": _THRESH_LABEL[k], "values": ", ".join(f"{v:g}" for v in vals)}
        for j, (idx, _) in enumerate(inst):
            laps = [sl(**{k: _where(axes[k], v)})[idx] for v in vals]
            row[f"i{j}"] = ", ".join(str(int(x)) if x > 0 else "-" for x in laps)
        if k in PAPER_TABLE3 and np.allclose(vals, PAPER_TABLE3[k][0]) and len(vals) == len(
                PAPER_TABLE3[k][0]):  # fmt: skip
            row["paper"] = ", ".join("-" if x is None else str(x) for x in PAPER_TABLE3[k][1])
            paper_ok = True
        rows.append(row)
    if paper_ok:
        cols.append(("paper", "paper (mu = 0.6, BE-LMPC)", ""))
    held = ", ".join(f"{_THRESH_LABEL[k]} = {nom[k]:g}" for k in names)
    t3 = Table("Table 3: first drift lap under detector-threshold changes",
               _header(spec, view, "Relabelled offline from stored trajectories (controller not "
                       f"rerun); one threshold varied at a time, the others nominal ({held})."),
               cols, rows, ["'-': no accepted drift lap.",
                            f"Grid of the one relabelling call: {len(axes['beta_th_deg'])} x "
                            f"{len(axes['r_th'])} x {len(axes['rho_th'])} x {len(axes['t_d'])} "
                            "(beta_th x r_th x rho_th x T_d)."])  # fmt: skip
    paths = t3.write(out / "table3_detector")
    paths += _detector_maps_csv(spec, view, axes, first, i_nom, inst, out)
    lo = int(first[first > 0].min()) if np.any(first > 0) else int(view.laps[-1])
    lap_range = (min(lo, int(view.laps[-1])), int(view.laps[-1]))
    panels = _detector_panels(axes, i_nom, nom)
    for j, (idx, _) in enumerate(inst[:6]):
        fig, ax = P.figure(1, 3, figsize=(16.5, 5.2))
        for a, (xk, yk, letter) in zip(ax[0], panels, strict=True):
            Z = _slice2(first, names, i_nom, xk, yk)[(..., *idx)]
            P.plot_first_drift_map(
                axes[xk],
                axes[yk],
                Z,
                lap_range,
                ax=a,
                xlabel=_THRESH_TEX[xk],
                ylabel=_THRESH_TEX[yk],
                nominal=(nom[xk], nom[yk]),
                title=f"({letter}) {_held_text(names, xk, yk, nom)}",
            )
        lab = inst_label[j]
        fig.suptitle(_title(spec, view, "Detector sensitivity (first drift lap, relabelled "
                            "offline)", lab), fontsize=10)  # fmt: skip
        suffix = "" if len(inst) == 1 else "".join(f"_{d}{_safe(v)}" for d, v in inst[j][1].items())
        paths += _save_fig(fig, out / f"fig_detector_maps{suffix}")
    if len(inst) > 1:
        fig, ax = P.figure(1, 3, figsize=(16.5, 5.2))
        for a, (xk, yk, letter) in zip(ax[0], panels, strict=True):
            Z = _slice2(first, names, i_nom, xk, yk).reshape(len(axes[xk]), len(axes[yk]), -1)
            P.plot_value_map(axes[xk], axes[yk], np.mean(Z > 0, axis=-1), ax=a,
                             xlabel=_THRESH_TEX[xk], ylabel=_THRESH_TEX[yk],
                             clabel="fraction of instances with a drift lap", vmin=0, vmax=1,
                             nominal=(nom[xk], nom[yk]), fmt="{:.0%}",
                             title=f"({letter}) {_held_text(names, xk, yk, nom)}")  # fmt: skip
        fig.suptitle(_title(spec, view, f"Detector sensitivity over {len(inst)} instances"),
                     fontsize=10)  # fmt: skip
        paths += _save_fig(fig, out / "fig_detector_fraction")
    return paths


def _detector_panels(axes, i_nom, nom):
    return (("beta_th_deg", "rho_th", "a"), ("rho_th", "t_d", "b"), ("r_th", "beta_th_deg", "c"))


def _held_text(names, xk, yk, nom) -> str:
    held = [k for k in names if k not in (xk, yk)]
    short = {"beta_th_deg": r"$\beta_{\rm th}$", "r_th": r"$r_{\rm th}$",
             "rho_th": r"$\rho_{\rm th}$", "t_d": r"$T_{\rm d}$"}  # fmt: skip
    return "held: " + ", ".join(f"{short[k]} = {nom[k]:g}" for k in held)


def _slice2(first, names, i_nom, xk, yk):
    """``first`` with every threshold but ``xk``, ``yk`` at its nominal index, axes
    ``(x, y, *instance)``."""
    ix = tuple(slice(None) if k in (xk, yk) else i_nom[k] for k in names)
    Z = first[ix]
    kept = [k for k in names if k in (xk, yk)]
    return Z if kept == [xk, yk] else np.swapaxes(Z, 0, 1)


def _detector_maps_csv(spec, view, axes, first, i_nom, inst, out) -> list[Path]:
    names = ("beta_th_deg", "r_th", "rho_th", "t_d")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(view.dims) + ["beta_th_deg", "r_th", "rho_th", "t_d", "first_drift_lap"])
    seen = set()
    for xk, yk, _ in _detector_panels(axes, i_nom, view.nominal):
        for i in range(len(axes[xk])):
            for j in range(len(axes[yk])):
                ix = {k: i_nom[k] for k in names} | {xk: i, yk: j}
                key = tuple(ix[k] for k in names)
                if key in seen:
                    continue
                seen.add(key)
                for idx, vals in inst:
                    w.writerow([_fmt_value(v) for v in vals.values()]
                               + [f"{axes[k][ix[k]]:g}" for k in names]
                               + [int(first[key][idx])])  # fmt: skip
    return [store.save_text(buf.getvalue(), out / "detector_maps.csv")]


# ------------------------------------------------------------------- mu grid
def _mu_grid(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.plotting import studies as P

    paths = []
    for suffix, sub in _split(spec, ds, "mu", keep=2):
        view = StudyView(spec, sub)
        fixed = _fixed_values(sub, view.dims)
        rows = _summary_rows(view)
        t = Table(f"Friction grid results{_paren(fixed)}",
                  _header(spec, view, fixed), _dim_cols(view) + _SUMMARY_COLS, rows,
                  [_DEFINITIONS])  # fmt: skip
        paths += t.write(out / f"mu_grid_results{suffix}")
        paths += _save_fig(_mu_grid_metrics(P, spec, view, fixed), out / f"fig_mu_grid{suffix}")
        paths += _mu_grid_thresholds(P, spec, view, fixed, out, suffix)
    return paths


def _mu_grid_metrics(P, spec, view, fixed):
    mu = np.asarray(view.coords["mu"], dtype=float)
    nom = view.nominal
    fig, ax = P.figure(2, 2, figsize=(12.0, 8.0))
    n_laps = int(view.laps[-1])
    xl = r"friction coefficient $\mu$ (-)"
    if len(view.dims) == 1:
        P.plot_first_drift_line(mu, view.first, n_laps, ax=ax[0, 0], xlabel=xl,
                                title="(a) first drift lap")  # fmt: skip
        P.plot_metric_line(
            mu,
            view.final_time,
            ax=ax[0, 1],
            xlabel=xl,
            events=view.final_event,
            ylabel="final recoverable lap time (s)",
            title="(b) final lap time",
        )
        P.plot_metric_line(mu, view.final_rho, ax=ax[1, 0], xlabel=xl, events=view.final_event,
                           ylabel=r"final-lap max $\rho_r$ (-)", threshold=nom["rho_th"],
                           threshold_label=rf"$\rho_{{\rm th}}$ = {nom['rho_th']:g}",
                           title=r"(c) final-lap peak rear utilisation")  # fmt: skip
        P.plot_metric_line(mu, view.final_beta, ax=ax[1, 1], xlabel=xl, events=view.final_event,
                           ylabel=r"final-lap max $|\beta|$ (deg)", threshold=nom["beta_th_deg"],
                           threshold_label=rf"$\beta_{{\rm th}}$ = {nom['beta_th_deg']:g}$^\circ$",
                           title=r"(d) final-lap peak sideslip")  # fmt: skip
    else:
        d2 = view.dims[1]
        y = np.asarray(view.coords[d2], dtype=float)
        lo = int(view.first[view.first > 0].min()) if np.any(view.first > 0) else n_laps
        P.plot_first_drift_map(mu, y, view.first, (lo, n_laps), ax=ax[0, 0], xlabel=xl,
                               ylabel=_dim_label(d2), title="(a) first drift lap")  # fmt: skip
        for a, Z, lab, t in (
            (ax[0, 1], view.final_time, "final lap time (s)", "(b)"),
            (ax[1, 0], view.final_rho, r"final-lap max $\rho_r$ (-)", "(c)"),
            (ax[1, 1], view.final_beta, r"final-lap max $|\beta|$ (deg)", "(d)"),
        ):
            P.plot_value_map(
                mu,
                y,
                Z,
                ax=a,
                xlabel=xl,
                ylabel=_dim_label(d2),
                clabel=lab,
                cmap=P.MAP if t == "(b)" else P.FRACTION_MAP,
                title=f"{t} {lab}",
            )
    fig.suptitle(_title(spec, view, "Friction grid", fixed), fontsize=10)
    return fig


def _mu_grid_thresholds(P, spec, view, fixed, out, suffix) -> list[Path]:
    nom = view.nominal
    th = spec.thresholds
    b = np.asarray(th.get("beta_th_deg", np.linspace(4.0, 16.0, 9)), dtype=float)
    rho = np.asarray(th.get("rho_th", np.linspace(0.70, 0.94, 9)), dtype=float)
    td = np.asarray(th.get("t_d", [0.10, 0.20, 0.30, 0.40, 0.50]), dtype=float)
    r = np.asarray(th.get("r_th", [nom["r_th"]]), dtype=float)
    res = view.relabel(b, r, rho, td)  # one call over all instances
    first = res["first_drift_lap"]  # (n_b, n_r, n_rho, n_td, *shape)
    ir, itd = _where(r, nom["r_th"]), _where(td, nom["t_d"])
    n_inst = int(np.prod(view.shape))
    drifts = (first > 0).reshape(*first.shape[:4], n_inst)
    frac = drifts.mean(axis=-1)  # (n_b, n_r, n_rho, n_td)
    mu = np.broadcast_to(np.asarray(view.coords["mu"], float).reshape(
        (-1,) + (1,) * (len(view.shape) - 1)), view.shape).reshape(-1)  # fmt: skip
    mu_top = np.where(drifts, mu, -np.inf).max(axis=-1)
    mu_top = np.where(np.isfinite(mu_top), mu_top, np.nan)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["beta_th_deg", "r_th", "rho_th", "t_d", "fraction_drifting", "largest_mu_drifting"])
    for ib, irr, ih, it in np.ndindex(*frac.shape):
        top = mu_top[ib, irr, ih, it]
        w.writerow(
            [
                f"{b[ib]:g}",
                f"{r[irr]:g}",
                f"{rho[ih]:g}",
                f"{td[it]:g}",
                round(float(frac[ib, irr, ih, it]), 6),
                "" if np.isnan(top) else f"{top:g}",
            ]
        )
    paths = [store.save_text(buf.getvalue(), out / f"mu_grid_thresholds{suffix}.csv")]
    fig, ax = P.figure(1, 2, figsize=(12.5, 5.0))
    nominal = (nom["beta_th_deg"], nom["rho_th"])
    bt, rt = _THRESH_TEX["beta_th_deg"], _THRESH_TEX["rho_th"]
    held = rf"$r_{{\rm th}}$ = {r[ir]:g} rad/s, $T_{{\rm d}}$ = {td[itd]:g} s"
    P.plot_value_map(
        b,
        rho,
        frac[:, ir, :, itd],
        ax=ax[0, 0],
        xlabel=bt,
        ylabel=rt,
        clabel=f"fraction of the {n_inst} instances with a drift lap",
        vmin=0,
        vmax=1,
        nominal=nominal,
        fmt="{:.0%}",
        title=f"(a) drifting instances; {held}",
    )
    P.plot_value_map(b, rho, mu_top[:, ir, :, itd], ax=ax[0, 1], xlabel=bt, ylabel=rt,
                     clabel=r"largest $\mu$ with a drift lap (-)", cmap=P.MAP, nominal=nominal,
                     fmt="{:.2f}", title=f"(b) drift boundary in $\\mu$; {held}")  # fmt: skip
    fig.suptitle(_title(spec, view, f"Friction grid relabelled over {len(b)} x {len(r)} x "
                        f"{len(rho)} x {len(td)} thresholds", fixed), fontsize=10)  # fmt: skip
    paths += _save_fig(fig, out / f"fig_mu_grid_thresholds{suffix}")
    return paths


# --------------------------------------------------------------- reachability
def _reach_values(spec, key, default):
    from jaxdrift.sweep.spec import _numbers, _values

    raw = spec.reachability.get(key)
    if raw is None:
        return np.asarray(default, dtype=float)
    return np.asarray(_numbers(f"reachability.{key}", _values(f"reachability.{key}", raw)))


def _reachability(spec, ds, out: Path) -> list[Path]:
    import jax.numpy as jnp

    from jaxdrift.analysis.reachability import (
        critical_segment,
        ratio_grid,
        ratio_grid_mu_v,
        run_reachability,
    )
    from jaxdrift.plotting import reachability as PR
    from jaxdrift.plotting import studies as P
    from jaxdrift.track import load_track

    track = load_track(spec.track)
    k = critical_segment(track)
    kappa_c = abs(float(track.seg_kappa[k]))
    v_att = float(_reach_values(spec, "v_att", [2.9])[0])
    mu_grid = _reach_values(spec, "mu", np.linspace(0.4, 1.4, 41))
    kappa_max = float(_reach_values(spec, "kappa_max", [1.0])[0])
    kappa = _reach_values(spec, "kappa", np.linspace(kappa_max / 50, kappa_max, 50))
    v_grid = _reach_values(spec, "v_range", np.linspace(1.0, 4.0, 61))
    paths = []
    for suffix, sub in _split(spec, ds, "mu"):
        view = StudyView(spec, sub)
        fixed = _fixed_values(sub, view.dims)
        rows, first_rds = [], None
        for idx, vals in view.instances():
            inst = view.ds.isel(dict(zip(view.dims, idx, strict=True)))
            rds = run_reachability(inst, track, mu=float(vals["mu"]))
            first_rds = rds if first_rds is None else first_rds
            ci = int(np.flatnonzero(rds["corner"].values == k)[0])
            vcm = rds["v_corner_max"].values[:, ci]
            acc = view.accepted[idx]
            fi = view.final_idx[idx]
            v_fin = float(vcm[fi]) if fi >= 0 else math.nan
            v_acc = float(np.nanmax(np.where(acc, vcm, np.nan))) if acc.any() else math.nan
            v_grip = float(rds["corner_v_grip"].values[ci])
            rows.append({"mu": float(vals["mu"]), "v_grip": v_grip, "v_fin": v_fin,
                         "R_fin": v_fin / v_grip, "v_acc": v_acc, "R_acc": v_acc / v_grip,
                         "v_bound": float(rds["v_bound_entry"].values[ci]),
                         "R_bound": float(rds["R_bound"].values[ci]),
                         "first": _lap_or_none(view.first[idx])})  # fmt: skip
        radius = 1.0 / kappa_c
        note = (f"Critical corner: segment {k} (radius {radius:.3g} m, |kappa| = {kappa_c:.4g} "
                "1/m). v_grip = sqrt(mu g |kappa|^-1). Achieved v_att = peak closed-loop speed "
                "over the samples inside that corner (final recoverable lap, and the maximum "
                "over all accepted laps). Bound v_att = propulsion/brake-limited speed at the "
                "corner's entry, eqs. (5)-(6): full drive along the preceding straight from the "
                "previous corner's grip-capped exit, not capped by this corner's own v_grip "
                "(attainable_speed_bound). R = v_att / v_grip.")  # fmt: skip
        cols = [("mu", "mu", ".2f"), ("v_grip", "v_grip (m/s)", ".3f"),
                ("v_fin", "v_att achieved, final lap (m/s)", ".3f"),
                ("R_fin", "R achieved, final lap", ".3f"),
                ("v_acc", "v_att achieved, max over accepted laps (m/s)", ".3f"),
                ("R_acc", "R achieved, max", ".3f"),
                ("v_bound", "v_att bound, eqs. (5)-(6) (m/s)", ".3f"),
                ("R_bound", "R bound", ".3f"), ("first", "first drift lap", "d")]  # fmt: skip
        paths += Table(f"Reachability at the critical corner{_paren(fixed)}",
                       _header(spec, view, note), cols, rows).write(
                           out / f"table_reachability{suffix}")  # fmt: skip
        fig, ax, _ = PR.plot_ratio_map_run(first_rds, track)
        mu0 = _num(first_rds.attrs["mu"])
        ax.set_title(f"Reachability along the lap: {track.name} | {view.method()} | $\\mu$ = {mu0}"
                     f"{(' | ' + fixed) if fixed else ''}; first drift lap at nominal "
                     f"thresholds: {_lap_or_none(view.first.reshape(-1)[0]) or 'none'}",
                     fontsize=9, pad=16)  # fmt: skip
        paths += _save_fig(fig, out / f"fig_reach_arc_lap{suffix}")
        R = np.asarray(ratio_grid(jnp.asarray(mu_grid), jnp.asarray(kappa), v_att))
        fig, ax, _ = PR.plot_ratio_grid(mu_grid, kappa, R, v_att=v_att)
        P.mark_level(ax, kappa_c, f"critical corner, |$\\kappa$| = {kappa_c:.3g} 1/m")
        title = (rf"$\mathcal{{R}}$ over friction and curvature, $v_{{\rm att}}$ = {v_att:g} m/s;"
                 f" {track.name} critical corner marked")  # fmt: skip
        ax.set_title(title, fontsize=10)
        paths += _save_fig(fig, out / f"fig_reach_mu_kappa{suffix}")
        v_pts = [r[k] for r in rows for k in ("v_fin", "v_bound") if math.isfinite(r[k])]
        v_top = max([float(v_grid.max())] + [1.08 * v for v in v_pts])
        v_axis = (np.linspace(float(v_grid.min()), v_top, len(v_grid))
                  if v_top > v_grid.max() else v_grid)  # fmt: skip
        R = np.asarray(ratio_grid_mu_v(jnp.asarray(mu_grid), jnp.asarray(v_axis), kappa_c))
        fig, ax, _ = PR.plot_unit_contour(mu_grid, v_axis, R, kappa=kappa_c, v_marks=(v_att,))
        ax.set_title(rf"$\mathcal{{R}}$ at the {track.name} critical corner "
                     f"(radius {radius:.3g} m); "
                     r"white line: $\mathcal{R}$ = 1, i.e. $v_{\rm att} = v_{\rm grip}(\mu)$",
                     fontsize=10)  # fmt: skip
        mus = [r["mu"] for r in rows]
        P.overlay_points(ax, mus, [r["v_fin"] for r in rows], "achieved, final lap", "o")
        P.overlay_points(ax, mus, [r["v_bound"] for r in rows], "bound, eqs. (5)-(6)", "^",
                         filled=False)  # fmt: skip
        paths += _save_fig(fig, out / f"fig_reach_mu_vatt{suffix}")
    return paths


# ------------------------------------------------------------------ generic
def _generic_sweep(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.plotting import studies as P

    primary = _swept_dims(spec, ds)[0] if _swept_dims(spec, ds) else None
    paths = []
    for suffix, sub in itertools.islice(_split(spec, ds, primary), 16):
        view = StudyView(spec, sub)
        fixed = _fixed_values(sub, view.dims)
        rows = []
        lt, rho = view.lap_var("lap_time"), view.lap_var("max_rho_r")
        for idx, vals in view.instances():
            for j, lap in enumerate(view.laps):
                rows.append({**{d: _fmt_value(v) for d, v in vals.items()}, "lap": int(lap),
                             "time": float(lt[idx][j]), "rho": float(rho[idx][j]),
                             "event": str(view.events[idx][j])})  # fmt: skip
        cols = [(d, d, "") for d in view.dims] + [("lap", "lap", "d"), ("time", "lap time (s)",
                ".2f"), ("rho", "max rho_r", ".3f"), ("event", "event", "")]  # fmt: skip
        paths += Table("Per-lap results", _header(spec, view, fixed), cols, rows).write(
            out / f"sweep_laps{suffix}"
        )
        summary = Table("Summary", _header(spec, view, fixed), _dim_cols(view) + _SUMMARY_COLS,
                        _summary_rows(view), [_DEFINITIONS])  # fmt: skip
        paths += summary.write(out / f"sweep_summary{suffix}")
        if view.dims:
            d0, yv = view.dims[0], view.coords[view.dims[0]]
            sel = np.isin(view.laps, view.learning_laps)
            fig, ax = P.figure(1, 2, figsize=(13.0, 4.6))
            P.plot_lap_map(
                view.laps[sel],
                yv,
                lt[:, sel],
                ax=ax[0, 0],
                ylabel=_dim_label(d0),
                clabel="lap time (s)",
                title="(a) lap time (learning laps)",
            )
            P.plot_lap_map(view.laps[sel], yv, rho[:, sel], ax=ax[0, 1], ylabel=_dim_label(d0),
                           cmap=P.FRACTION_MAP, clabel=r"max $\rho_r$ (-)",
                           title=r"(b) peak rear utilisation (learning laps)")  # fmt: skip
            fig.suptitle(_title(spec, view, f"Sweep over {view.dims[0]}", fixed), fontsize=10)
            paths += _save_fig(fig, out / f"fig_sweep_laps{suffix}")
    return paths


_KINDS = {"friction_sweep": _friction_sweep, "method_ablation": _method_ablation,
          "detector_sensitivity": _detector_sensitivity, "mu_grid": _mu_grid,
          "reachability": _reachability, "sweep": _generic_sweep}  # fmt: skip


def write_report(spec, ds) -> list[Path]:
    """Write the tables (Markdown + CSV) and figures (PNG + PDF) of ``spec.kind`` into
    ``spec.output``; returns the written paths.

    Args:
        spec: a :class:`~jaxdrift.sweep.spec.StudySpec`.
        ds: its Dataset (swept dims, then ``lap``, ``step``; see ``run_study``). A single
            run (dims ``lap``, ``step`` only) is accepted too.
    """
    if spec.kind not in _KINDS:
        raise ValueError(f"unknown study kind {spec.kind!r}; allowed: {', '.join(_KINDS)}")
    return _KINDS[spec.kind](spec, ds, Path(spec.output))
