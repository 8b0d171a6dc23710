"""long_run: learning to convergence against the minimum-time bound of the same plant.

Per friction value: lap time and lap time / bound per lap, eta, events, the first drift lap
within the first 12 laps (the paper's budget; the first 12 laps of a longer run are the
12-lap run, bit for bit, as nothing in the loop looks ahead at the budget) and within the
whole run, the lap from which the time changed by less than 0.1 % over 3 laps, and the
learned speed profile of the last lap over the minimum-time one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import header, save_fig, split, title
from jaxdrift.report.tables import Table, instance_bounds, lap_or_none

PAPER_BUDGET = 12
SETTLED_CHANGE = 1e-3  # relative lap-time change over SETTLED_LAPS that counts as settled
SETTLED_LAPS = 3


def settled_lap(times: np.ndarray, laps: np.ndarray) -> int | None:
    """First lap whose time differs from the time ``SETTLED_LAPS`` laps earlier by less than
    ``SETTLED_CHANGE`` (relative), or None."""
    t = np.asarray(times, float)
    for k in range(SETTLED_LAPS, t.size):
        if np.isfinite(t[k]) and np.isfinite(t[k - SETTLED_LAPS]):
            if abs(t[k] - t[k - SETTLED_LAPS]) < SETTLED_CHANGE * t[k]:
                return int(laps[k])
    return None


def _at(values, laps, lap):
    hit = np.flatnonzero(laps == lap)
    return float(values[hit[0]]) if hit.size else float("nan")


def _profiles(spec, view, mus, track):
    """``{mu: (s, v, t)}`` of the minimum-time laps the study stored beside its results
    (``bounds/``, one file per plant); {} where it stored none. A report reads bounds, it
    never solves one."""
    from jaxdrift.storage.store import load_dataset

    if "lap_time_bound" not in view.ds:
        return {}
    out = {}
    for path in sorted((Path(spec.output) / "bounds").glob("bound_mu*.nc")):
        b = load_dataset(path)
        mu = float(b.attrs.get("mu_base", np.nan))
        if int(b.attrs.get("success", 0)) and any(np.isclose(mu, float(m)) for m in mus):
            out[mu] = (np.asarray(b["s"].values), np.asarray(b["v"].values),
                       np.asarray(b["t"].values))  # fmt: skip
    return out


def write(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.track import load_track

    if "mu" not in ds.dims:
        raise ValueError("long_run: sweep mu (one value or several)")
    track = load_track(spec.track)
    paths = []
    for suffix, sub in split(spec, ds, "mu"):
        view = StudyView(sub, spec)
        paths += _write_one(spec, view, track, out, suffix)
    return paths


def _write_one(spec, view, track, out, suffix) -> list[Path]:
    mus = view.coords["mu"]
    laps = view.laps
    lt, vmax = view.lap_var("lap_time"), view.lap_var("v_max")
    eta = view.lap_var("eta")
    bound = instance_bounds(view)
    budget = min(PAPER_BUDGET, int(laps[-1]))
    marks = sorted({budget, min(30, int(laps[-1])), int(laps[-1])})
    rows, lap_rows = [], []
    for i, mu in enumerate(mus):
        first = lap_or_none(view.first[i])
        row = {"mu": float(mu), "t_bound": float(bound[i]),
               "first_12": first if first is not None and first <= budget else None,
               "first_all": first, "settled": settled_lap(lt[i], laps),
               "vmax": _at(vmax[i], laps, laps[-1]),
               "n_drift": int(np.sum(view.events[i] == "D")),
               "n_rejected": int(np.sum(view.events[i] == "X"))}  # fmt: skip
        for lap in marks:
            t = _at(lt[i], laps, lap)
            row[f"t{lap}"], row[f"r{lap}"] = t, t / float(bound[i])
        rows.append(row)
        for k, lap in enumerate(laps):
            lap_rows.append(
                {
                    "mu": float(mu),
                    "lap": int(lap),
                    "time": float(lt[i, k]),
                    "ratio": float(lt[i, k] / bound[i]),
                    "eta": float(eta[i, k]),
                    "event": str(view.events[i, k]) or "-",
                    "vmax": float(vmax[i, k]),
                }
            )
    cols = [("mu", "mu", ".2f"), ("t_bound", "bound (s)", ".3f")]
    for lap in marks:
        cols += [(f"t{lap}", f"lap {lap} (s)", ".2f"), (f"r{lap}", f"lap {lap} / bound", ".3f")]
    cols += [
        ("first_12", f"first drift lap, {budget}-lap budget", "d"),
        ("first_all", f"first drift lap, {int(laps[-1])}-lap budget", "d"),
        ("settled", "settled from lap (< 0.1 % over 3 laps)", "d"),
        ("vmax", f"peak speed, lap {int(laps[-1])} (m/s)", ".2f"),
        ("n_drift", "drift laps", "d"),
        ("n_rejected", "rejected laps", "d"),
    ]
    notes = [f"The {budget}-lap column reads the first {budget} laps of this run: they equal a "
             f"{budget}-lap run exactly (no rule looks at the budget).",
             "Bound: the minimum-time lap of the same plant (`jaxdrift bound`); '-' where it "
             "was not computed."]  # fmt: skip
    paths = Table(
        f"Learning to convergence{suffix.replace('_', ' ')}", header(spec, view), cols, rows, notes
    ).write(out / f"long_run{suffix}")
    lap_cols = [("mu", "mu", ".2f"), ("lap", "lap", "d"), ("time", "lap time (s)", ".3f"),
                ("ratio", "time / bound", ".3f"), ("eta", "eta", ".2f"), ("event", "event", ""),
                ("vmax", "peak speed (m/s)", ".3f")]  # fmt: skip
    paths += Table("Lap by lap", header(spec, view), lap_cols, lap_rows).write(
        out / f"long_run_laps{suffix}"
    )
    paths += _convergence_figure(spec, view, rows, bound, out / f"fig_long_run{suffix}")
    profiles = _profiles(spec, view, mus, track)
    if profiles:
        paths += _profile_figure(spec, view, profiles, out / f"fig_long_run_profile{suffix}")
        paths += _time_lost_table(spec, view, profiles, track, out / f"long_run_time_lost{suffix}")
    return paths


def _last_lap(view, i):
    """``(s, t)`` of instance ``i``'s last driven lap, ``t`` from the lap's start, in order of
    ``s`` (the sample past the line, which wraps to s ~ 0, left out)."""
    k = int(view.last_idx[i])
    valid = view.ds["valid"].values[i, k].astype(bool)
    s = view.ds["s"].values[i, k][valid]
    t = view.ds["time"].values[i, k][valid]
    keep = np.concatenate([[True], np.diff(s) > 0])
    keep &= np.maximum.accumulate(s) <= s  # drop anything after a wrap
    return s[keep], t[keep] - t[0], k


def time_by_kind(track, s, t) -> dict:
    """Time spent on straights and in corners for a lap sampled as ``t(s)``."""
    edges = np.concatenate([[0.0], np.cumsum(np.asarray(track.seg_length, float))])
    t_at = np.interp(edges, s, t)
    per_seg = np.diff(t_at)
    straight = np.asarray(track.seg_kappa, float) == 0.0
    return {"straight": float(per_seg[straight].sum()), "corner": float(per_seg[~straight].sum())}


def _time_lost_table(spec, view, profiles, track, stem) -> list[Path]:
    rows = []
    for i, mu in enumerate(view.coords["mu"]):
        if float(mu) not in profiles or view.last_idx[i] < 0:
            continue
        s, t, k = _last_lap(view, i)
        s_b, _, t_b = profiles[float(mu)]
        got, best = time_by_kind(track, s, t), time_by_kind(track, s_b, t_b)
        lost = {key: got[key] - best[key] for key in got}
        total = lost["straight"] + lost["corner"]
        rows.append(
            {
                "mu": float(mu),
                "lap": int(view.laps[k]),
                "ts": got["straight"],
                "tsb": best["straight"],
                "ls": lost["straight"],
                "tc": got["corner"],
                "tcb": best["corner"],
                "lc": lost["corner"],
                "share": lost["straight"] / total if total else np.nan,
            }
        )
    cols = [("mu", "mu", ".2f"), ("lap", "lap", "d"),
            ("ts", "straights, learned (s)", ".2f"), ("tsb", "straights, bound (s)", ".2f"),
            ("ls", "lost on straights (s)", ".2f"), ("tc", "corners, learned (s)", ".2f"),
            ("tcb", "corners, bound (s)", ".2f"), ("lc", "lost in corners (s)", ".2f"),
            ("share", "share of the gap on straights", ".2f")]  # fmt: skip
    straight_m = float(np.sum(np.asarray(track.seg_length)[np.asarray(track.seg_kappa) == 0]))
    note = (
        f"Straights: the track's zero-curvature segments ({straight_m:.1f} of "
        f"{float(track.length):.1f} m); time from the lap's samples interpolated at the "
        "segment joints."
    )
    return Table(
        "Where the time is lost (last lap vs minimum-time lap)",
        header(spec, view),
        cols,
        rows,
        [note],
    ).write(stem)


def _convergence_figure(spec, view, rows, bound, stem) -> list[Path]:
    mus, laps = view.coords["mu"], view.laps
    lt = view.lap_var("lap_time")
    fig, ax = figure(1, 3, figsize=(15.0, 4.6), width_ratios=[1.4, 1.4, 1.0])
    learn = laps >= 3  # laps 1-2 are the path follower's (67 s) and would flatten the rest
    for i, mu in enumerate(mus):
        c = f"C{i}"
        ax[0, 0].plot(laps[learn], lt[i][learn], marker="o", ms=2, color=c, label=f"mu {mu:g}")
        if np.isfinite(bound[i]):
            ax[0, 0].axhline(bound[i], color=c, ls="--", lw=1.0)
            ax[0, 1].plot(laps[learn], (lt[i] / bound[i])[learn], color=c, label=f"mu {mu:g}")
        first = rows[i]["first_all"]
        if first is not None:
            k = int(np.flatnonzero(laps == first)[0])
            ax[0, 0].plot(first, lt[i][k], "*", ms=12, color=c, mec="k", zorder=5)
    ax[0, 0].plot([], [], "*", ms=10, color="w", mec="k", label="first drift lap")
    ax[0, 0].plot([], [], "--", color="0.3", label="minimum-time bound")
    ax[0, 0].set(xlabel="lap", ylabel="lap time (s)", title="(a) lap time and its bound")
    ax[0, 0].set_ylim(0.0, None)
    ax[0, 0].legend(fontsize=8, ncol=2)
    ax[0, 1].axhline(1.0, color="0.3", ls="--", lw=1.0)
    ax[0, 1].set(xlabel="lap", ylabel="lap time / bound", title="(b) optimality gap")
    ax[0, 1].set_ylim(0.9, None)
    ax[0, 1].legend(fontsize=8)
    n = int(laps[-1])
    budget = min(PAPER_BUDGET, n)
    for key, lab, mk in (
        ("first_12", f"{budget}-lap budget", "s"),
        ("first_all", f"{n}-lap budget", "o"),
    ):
        y = [r[key] if r[key] is not None else np.nan for r in rows]
        ax[0, 2].plot(
            mus,
            y,
            marker=mk,
            ls="-" if key == "first_all" else "none",
            ms=9 if key == "first_12" else 6,
            mfc="none" if key == "first_12" else None,
            color="k" if key == "first_12" else "C3",
            label=lab,
        )
    none12 = [mu for mu, r in zip(mus, rows, strict=True) if r["first_12"] is None]
    if none12:
        ax[0, 2].plot(
            none12,
            [budget + 0.5] * len(none12),
            "^",
            color="0.5",
            ms=7,
            label=f"none within {budget} laps",
        )
    ax[0, 2].axhline(budget + 0.5, color="0.5", ls=":", lw=1.0)
    ax[0, 2].set(
        xlabel=r"friction coefficient $\mu$ (-)",
        ylabel="first drift lap",
        title="(c) first drift lap vs budget",
    )
    ax[0, 2].legend(fontsize=8)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle(title(spec, view, "Learning to convergence"), fontsize=10)
    return save_fig(fig, stem)


def _profile_figure(spec, view, profiles, stem) -> list[Path]:
    """Speed along the lap, learned last lap over the minimum-time lap, per friction."""
    mus = [m for m in view.coords["mu"] if float(m) in profiles]
    fig, ax = figure(len(mus), 1, figsize=(13.0, 2.3 * len(mus) + 0.8), sharex=True, sharey=True)
    last = int(view.last_idx.reshape(-1)[0]) if view.last_idx.size else -1
    for r, mu in enumerate(mus):
        i = int(np.flatnonzero(view.coords["mu"] == mu)[0])
        a = ax[r, 0]
        s_b, v_b, _ = profiles[float(mu)]
        k = int(view.last_idx[i]) if last >= 0 else -1
        valid = view.ds["valid"].values[i, k].astype(bool)
        s = view.ds["s"].values[i, k][valid]
        v = view.ds["v"].values[i, k][valid]
        a.plot(s_b, v_b, color="0.2", ls="--", lw=1.2, label="minimum-time lap")
        a.plot(s, v, color=f"C{i}", lw=1.4, label=f"learned, lap {int(view.laps[k])}")
        slow = np.interp(s, s_b, v_b) > v
        a.fill_between(s, v, np.interp(s, s_b, v_b), where=slow, color=f"C{i}", alpha=0.15, lw=0)
        a.set_ylabel("v (m/s)")
        a.set_title(f"mu {mu:g}: shaded where the learned lap is slower", loc="left", fontsize=9)
        a.legend(fontsize=8, loc="lower right")
        a.grid(alpha=0.3)
    ax[-1, 0].set_xlabel("arc length s (m)")
    fig.suptitle(
        title(spec, view, "Speed profile: last learned lap vs minimum-time lap"), fontsize=10
    )
    return save_fig(fig, stem)
