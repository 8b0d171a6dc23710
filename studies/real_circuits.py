"""Drift emergence on real circuits: three TUM racetrack-database circuits at 1/10 scale.

The circuits are not shipped (the database is LGPL-3.0 data); get them and import them::

    git clone https://github.com/TUMFTM/racetrack-database
    python studies/real_circuits.py import racetrack-database
    jaxdrift study studies/real_circuits.toml
    python studies/real_circuits.py report

``import`` runs :func:`jaxdrift.track.importer.import_track` on ``tracks/<Name>.csv`` of the
clone for each of :data:`CIRCUITS` (scale 0.1, 0.5 m pieces, 2 cm RMS smoothing to take
out the survey noise) and writes ``studies/tracks/real/<name>.toml`` with the database's
commit in its header; ``jaxdrift figure track`` draws any of them. ``report`` reads the
study's ``results.nc``, writes ``studies/figures/real_circuits.png`` (each circuit's last
lap at mu = 0.6 coloured by rear-axle utilisation with its sustained drift marked; what
each corner asks of the rear tyres against its radius; the first drift lap against
friction) and prints two markdown tables: per circuit and friction the first lap of
sustained drift and the corner it starts in, and the lap times, peak speed, largest
sideslip and the tightest corner's rear demand. Corners are the runs of the lap where the
centreline's radius is below 15 m, by their tightest radius: hairpins below 2.5 m, medium
corners 2.5-6 m, fast bends beyond.

``import`` also writes two circuits held out of the study (:data:`HELD_OUT`), on which the
study's demand rule was checked: ``demand RESULTS`` prints each circuit's most demanding
corner in a stored sweep, its rear demand D at the sweep's highest friction and the
frictions the rule names (docs/findings/real-circuits.md has the commands).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TRACKS = ROOT / "studies" / "tracks" / "real"
# database file stem -> track name (the names the study's track axis uses)
CIRCUITS = {"Oschersleben": "oschersleben", "BrandsHatch": "brands_hatch",
            "Spielberg": "spielberg"}  # fmt: skip
# two more, held out of the study: the demand rule it found was checked on them
HELD_OUT = {"Budapest": "budapest", "Zandvoort": "zandvoort"}
SCALE, DS, SMOOTHING = 0.1, 0.5, 0.02
# the rule's threshold of demand over friction: the midpoint of the study's nearest miss
# (0.851: no drift within 12 laps) and nearest hit (0.878: drift on lap 12)
EDGE_RATIO = 0.865
# kinds of corner by their tightest centreline radius [m] at 1/10 scale
KINDS = (("hairpin", 0.0, 2.5), ("medium", 2.5, 6.0), ("fast bend", 6.0, np.inf))


def import_circuits(db: Path) -> None:
    from jaxdrift.track.importer import import_track, write_track

    try:
        commit = subprocess.run(
            ["git", "-C", str(db), "rev-parse", "HEAD"], check=True, capture_output=True, text=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown commit"
    TRACKS.mkdir(parents=True, exist_ok=True)
    for stem, name in {**CIRCUITS, **HELD_OUT}.items():
        src = db / "tracks" / f"{stem}.csv"
        if not src.is_file():
            sys.exit(
                f"{src}: not found; the argument is a clone of "
                "https://github.com/TUMFTM/racetrack-database"
            )
        track = import_track(src, "tum", scale=SCALE, ds=DS, smoothing=SMOOTHING, name=name)
        source = (
            f"TUM racetrack-database tracks/{stem}.csv ({commit}), scale {SCALE}, "
            f"ds {DS} m, smoothing {SMOOTHING} m"
        )
        write_track(track, TRACKS / f"{name}.toml", source=source)
        r_min = 1.0 / float(np.max(np.abs(np.asarray(track.seg_kappa))))
        print(
            f"{name}: {float(track.length):.1f} m, {track.num_segments} pieces, "
            f"tightest radius {r_min:.2f} m -> {TRACKS / (name + '.toml')}"
        )


def corners(track, r_corner: float = 15.0, n: int = 8000, gap: float = 2.0):
    """The circuit's corners: maximal runs of the lap where the centreline's radius is below
    ``r_corner`` [m], runs less than ``gap`` m apart joined (the spline's wiggles through a
    long corner), as ``(s_start, s_end, r_min)`` in metres (a run across the start line
    wraps, ``s_end < s_start``)."""
    L = float(track.length)
    s = np.linspace(0.0, L, n, endpoint=False)
    k = np.abs(np.asarray(track.curvature(s)))
    inside = k > 1.0 / r_corner
    if inside.all() or not inside.any():
        return [(0.0, L, 1.0 / max(k.max(), 1e-12))] if inside.all() else []
    shift = int(np.argmin(inside))  # start the scan outside a corner
    order = np.roll(np.arange(n), -shift)
    out, run = [], []
    for i in np.append(order, order[0]):
        if inside[i]:
            run.append(i)
        elif run:
            idx = np.array(run)
            out.append((float(s[idx[0]]), float(s[idx[-1]]), 1.0 / float(k[idx].max())))
            run = []
    joined = out[:1]
    for a, b, r in out[1:]:
        if (a - joined[-1][1]) % L < gap:
            joined[-1] = (joined[-1][0], b, min(joined[-1][2], r))
        else:
            joined.append((a, b, r))
    if len(joined) > 1 and (joined[0][0] - joined[-1][1]) % L < gap:  # across the start line
        last = joined.pop()
        joined[0] = (last[0], joined[0][1], min(last[2], joined[0][2]))
    return joined


def kind_of(r_min: float) -> str:
    return next(name for name, lo, hi in KINDS if lo <= r_min < hi)


def corner_of(s, cs, L: float) -> np.ndarray:
    """Index into ``cs`` of the corner each arc length ``s`` lies in, -1 outside every one."""
    out = np.full(s.size, -1)
    for j, (a, b, _) in enumerate(cs):
        out[(s - a) % L <= (b - a) % L] = j
    return out


def first_lap(flag: np.ndarray) -> int | None:
    """The first lap (1-based) where ``flag (lap, step)`` is set anywhere, or None."""
    laps = np.flatnonzero(flag.any(axis=-1))
    return int(laps[0]) + 1 if laps.size else None


def summarise(ds, path: str) -> dict:
    """Per circuit: its corners, and per friction level the first drift lap, the corner it
    starts in, lap times, and each corner's peak rear-axle demand on the last lap (rho_r *
    mu: the rear axle's force over its load, the friction the corner asks for)."""
    from jaxdrift.track import load_track

    track = load_track(path)
    L = float(track.length)
    cs = corners(track)
    out = {"name": track.name, "length": L, "corners": cs, "track": track, "mu": {}}
    for mu in ds["mu"].values:
        one = ds.sel(track=path, mu=mu)
        s = np.asarray(one["s"].values, float) % L if "s" in one else None
        valid = np.asarray(one["valid"].values, bool)
        sustained = np.asarray(one["sustained_drift"].values, bool) & valid
        rho = np.where(valid, np.asarray(one["rho_r"].values, float), np.nan)
        fd = int(one["first_drift_lap"].values)
        row = {"first": fd if fd > 0 else None, "lap_time": np.asarray(one["lap_time"].values),
               "in_set": first_lap(np.asarray(one["in_drift_set"].values, bool) & valid),
               "beta": float(np.degrees(np.nanmax(np.abs(one["beta"].values))))}  # fmt: skip
        if row["first"] is not None:
            k = row["first"] - 1
            where = corner_of(s[k][sustained[k]], cs, L)
            row["drift_corner"] = (
                cs[int(np.bincount(where + 1).argmax()) - 1] if (where >= 0).any() else None
            )
        last = int(one["laps_done"].values) - 1
        ok = np.isfinite(s[last]) & np.isfinite(rho[last])
        at = corner_of(s[last][ok], cs, L)
        demand = rho[last][ok] * float(mu)
        row["demand"] = [
            float(demand[at == j].max()) if (at == j).any() else np.nan for j in range(len(cs))
        ]
        row["v_max"] = float(np.nanmax(np.where(valid[last], one["v"].values[last], np.nan)))
        out["mu"][float(mu)] = row
    return out


COLOURS = {"oschersleben": "tab:blue", "brands_hatch": "tab:orange", "spielberg": "tab:green",
           "paper80": "k"}  # fmt: skip


def report(results: Path, figure: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import xarray as xr

    from jaxdrift.plotting.track import track_outline

    if not results.is_file():
        sys.exit(
            f"{results}: not found; run the study first: jaxdrift study studies/real_circuits.toml"
        )
    ds = xr.open_dataset(results)
    if "method" in ds.dims:
        ds = ds.isel(method=0)
    if "s" not in ds:  # the arc length, from the unwrapped progress the record keeps
        raise SystemExit(f"{results}: no arc length s in the results")
    paths = [str(t) for t in ds["track"].values]
    mus = [float(m) for m in ds["mu"].values]
    circuits = [summarise(ds, p) for p in paths]
    show_mu = 0.5 if 0.5 in mus else mus[0]  # where drift shows on three of the four
    top = max(mus)  # the highest friction: nothing saturates, the demand is the corner's
    fig = plt.figure(figsize=(4.2 * len(paths), 8.4), layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=[1.1, 1.0])
    tops, bottoms = grid[0].subgridspec(1, len(paths)), grid[1].subgridspec(1, 3)
    for j, (c, path) in enumerate(zip(circuits, paths, strict=True)):
        ax = fig.add_subplot(tops[0, j])
        _, left, right = track_outline(c["track"])
        ax.plot(*left, color="0.6", lw=0.5)
        ax.plot(*right, color="0.6", lw=0.5)
        one = ds.sel(track=path, mu=show_mu)
        last = int(one["laps_done"].values) - 1
        X, Y = (np.asarray(one[k].values[last], float) for k in ("X", "Y"))
        rho = np.asarray(one["rho_r"].values[last], float)
        sc = ax.scatter(X, Y, c=rho, s=2.5, cmap="magma_r", vmin=0.0, vmax=1.0, lw=0)
        drift = np.asarray(one["sustained_drift"].values[last], bool)
        ax.scatter(X[drift], Y[drift], s=10, color="tab:cyan", lw=0, label="sustained drift")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xticks([])
        ax.set_yticks([])
        r_min = min(r for _, _, r in c["corners"])
        firsts = ", ".join(f"{m:g}: {c['mu'][m]['first'] or '-'}" for m in mus)
        ax.set_title(
            f"(a) {c['name']} ({c['length']:.0f} m, tightest r {r_min:.1f} m)\n"
            f"first drift lap by mu: {firsts}",
            fontsize=8,
        )
        if j == 0:
            ax.legend(loc="lower left", fontsize=7, markerscale=2)
    label = f"(a) rear-axle utilisation rho_r, last lap, mu = {show_mu:g}"
    fig.colorbar(sc, ax=fig.axes, shrink=0.6, location="right", label=label)
    ax = fig.add_subplot(bottoms[0, 0])
    for c in circuits:
        r = np.array([cr for _, _, cr in c["corners"]])
        ax.scatter(
            r, c["mu"][top]["demand"], color=COLOURS.get(c["name"], "0.4"), s=18, label=c["name"]
        )
    ax.set_xscale("log")
    ax.set_xlabel("corner's tightest centreline radius [m]")
    ax.set_ylabel(f"peak rear demand rho_r * mu, last lap, mu = {top:g}")
    ax.set_title("(b) what each corner asks of the rear tyres", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    n_laps = int(ds["lap"].size)
    # (c) against friction; (d) against the circuit's demand over the friction it has
    for k, ax in enumerate((fig.add_subplot(bottoms[0, 1]), fig.add_subplot(bottoms[0, 2]))):
        for i, c in enumerate(circuits):
            f = [c["mu"][m]["first"] for m in mus]
            D = np.nanmax(c["mu"][top]["demand"])
            x = np.array(mus) if k == 0 else D / np.array(mus)
            col = COLOURS.get(c["name"], "0.4")
            ax.plot(x, [v if v else np.nan for v in f], "o-", color=col, label=c["name"])
            none = [xi for xi, v in zip(x, f, strict=True) if v is None]
            ax.scatter(none, [n_laps + 0.6 + 0.25 * i] * len(none), marker="x", color=col)
        ax.axhline(n_laps + 0.3, color="0.7", lw=0.6)
        ax.set_ylabel("first drift lap (x: none within the laps run)")
        ax.grid(alpha=0.3)
    ax.set_xlabel(f"circuit's peak rear demand at mu = {top:g} / mu")
    ax.set_title("(d) the same against demand over friction", fontsize=9)
    ax = fig.axes[-2]
    ax.set_xlabel("friction mu")
    ax.set_title(f"(c) first sustained drift lap, {n_laps} laps", fontsize=9)
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=110)
    print(f"wrote {figure}\n")
    print(
        "| circuit | length [m] | corners (hairpin / medium / fast) | tightest r [m] | "
        + " | ".join(f"mu {m:g}" for m in mus)
        + " |"
    )
    print("|---|---:|---|---:|" + "---|" * len(mus))
    for c in circuits:
        kinds = [kind_of(r) for _, _, r in c["corners"]]
        split = " / ".join(str(kinds.count(k)) for k, _, _ in KINDS)
        cells = []
        for m in mus:
            row = c["mu"][m]
            if row["first"] is None:
                cells.append("-")
                continue
            dc = row.get("drift_corner")
            where = f" ({kind_of(dc[2])}, r {dc[2]:.1f} m, s {dc[0]:.0f} m)" if dc else ""
            cells.append(f"lap {row['first']}{where}")
        r_min = min(r for _, _, r in c["corners"])
        print(
            f"| {c['name']} | {c['length']:.1f} | {split} | {r_min:.2f} | "
            + " | ".join(cells)
            + " |"
        )
    print(f"\nThe corner that asks most of the rear tyres on the last lap at mu = {top:g}:\n")
    print("| circuit | corner at s [m] | kind | tightest r [m] | peak rear demand |")
    print("|---|---:|---|---:|---:|")
    for c in circuits:
        demand = c["mu"][top]["demand"]
        j = int(np.nanargmax(demand))
        a, _, r = c["corners"][j]
        print(f"| {c['name']} | {a:.0f} | {kind_of(r)} | {r:.2f} | {demand[j]:.3f} |")
    write_cells(results.parent / "real_circuits_cells.csv", circuits, mus, top)
    print(
        "\n| circuit | mu | lap 3 / last lap [s] | peak speed, last lap [m/s] | max abs(beta) "
        "[deg] | peak rear demand, last lap | first lap in the drift set |"
    )
    print("|---|---:|---|---:|---:|---:|---:|")
    for c in circuits:
        for m in mus:
            row = c["mu"][m]
            t = row["lap_time"]
            print(
                f"| {c['name']} | {m:g} | {t[2]:.2f} / {t[-1]:.2f} | {row['v_max']:.2f} | "
                f"{row['beta']:.1f} | {np.nanmax(row['demand']):.3f} | "
                f"{row['in_set'] or '-'} |"
            )


def write_cells(path: Path, circuits: list[dict], mus: list[float], top: float) -> None:
    """The report's figures per circuit and friction as a table (the findings page quotes
    it through the stored outputs): first drift lap and its corner, lap 3 and last lap,
    last-lap peak speed, largest sideslip, last-lap peak rear demand, and the circuit's
    demand D at the top friction with the corner that sets it."""
    import csv

    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["circuit", "length_m", "mu", "first_drift_lap", "drift_corner",
                    "drift_corner_r_m", "drift_corner_s_m", "lap3_s", "last_lap_s",
                    "last_over_lap3", "v_max_last_mps", "max_abs_beta_deg", "demand_last",
                    "D_top", "demand_ratio", "D_corner", "D_corner_r_m", "D_corner_s_m",
                    "first_in_drift_set"])  # fmt: skip
        for c in circuits:
            d_top = np.asarray(c["mu"][top]["demand"], float)
            j = int(np.nanargmax(d_top))
            a_top, _, r_top = c["corners"][j]
            for m in mus:
                row = c["mu"][m]
                t = np.asarray(row["lap_time"], float)
                dc = row.get("drift_corner")
                w.writerow([c["name"], f"{c['length']:.1f}", f"{m:g}", row["first"] or "",
                            kind_of(dc[2]) if dc else "", f"{dc[2]:.2f}" if dc else "",
                            f"{dc[0]:.1f}" if dc else "", f"{t[2]:.4f}", f"{t[-1]:.4f}",
                            f"{t[-1] / t[2]:.4f}", f"{row['v_max']:.4f}", f"{row['beta']:.3f}",
                            f"{np.nanmax(row['demand']):.4f}", f"{d_top[j]:.4f}",
                            f"{d_top[j] / m:.4f}", kind_of(r_top), f"{r_top:.2f}",
                            f"{a_top:.1f}", row["in_set"] or ""])  # fmt: skip
    print(f"wrote {path}")


def demand(results: Path) -> None:
    """Each circuit's most demanding corner in a stored sweep (track and mu axes), its peak
    rear demand D at the sweep's highest friction, and what the study's rule predicts: the
    12-lap edge at mu = D / EDGE_RATIO, drift at D / 0.92, none at D / 0.82."""
    import xarray as xr

    if not results.is_file():
        sys.exit(f"{results}: not found")
    ds = xr.open_dataset(results)
    if "method" in ds.dims:
        ds = ds.isel(method=0)
    top = float(ds["mu"].values.max())
    print(
        f"| circuit | corner at s [m] | kind | r [m] | D at mu = {top:g} | predicted edge | "
        "drift at (D / 0.92) | none at (D / 0.82) |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for path in ds["track"].values:
        c = summarise(ds.sel(mu=[top]), str(path))
        d = np.asarray(c["mu"][top]["demand"])
        j = int(np.nanargmax(d))
        a, _, r = c["corners"][j]
        print(
            f"| {c['name']} | {a:.0f} | {kind_of(r)} | {r:.2f} | {d[j]:.3f} | "
            f"{d[j] / EDGE_RATIO:.3f} | {d[j] / 0.92:.3f} | {d[j] / 0.82:.3f} |"
        )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="action", required=True)
    imp = sub.add_parser("import", help="import the circuits from a racetrack-database clone")
    imp.add_argument("db", type=Path, help="a clone of TUMFTM/racetrack-database")
    rep = sub.add_parser("report", help="the figure and table of the stored study")
    rep.add_argument(
        "--results", type=Path, default=ROOT / "results" / "real_circuits" / "results.nc"
    )
    rep.add_argument(
        "--figure", type=Path, default=ROOT / "studies" / "figures" / "real_circuits.png"
    )
    dem = sub.add_parser("demand", help="each circuit's demand and the edge the rule predicts")
    dem.add_argument("results", type=Path, help="results.nc of a sweep over track and mu")
    args = ap.parse_args(argv)
    if args.action == "import":
        import_circuits(args.db)
    elif args.action == "demand":
        demand(args.results)
    else:
        report(args.results, args.figure)


if __name__ == "__main__":
    main()
