"""exact_physics: is the minimum-time lap a drift under each speed equation, and does
BE-LMPC learn it over a long run?

Two halves. The optimum: each plant's minimum-time lap stored beside the results
(``bounds/``, one file per plant; a report never solves one) read through the offline
drift detector (:mod:`jaxdrift.analysis.optimum`), with its sideslip, rear utilisation,
speed and steering rate along the track. The closed loop: per horizon, speed equation and
friction, lap time against that bound, first drift lap, peak sideslip per lap and the
envelope level beside it (whether the sideslip envelope is what holds the learner).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxdrift.analysis.optimum import optimum_drift
from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.style import LINE_STYLES, figure
from jaxdrift.report.common import cell_steering, header, save_fig, title
from jaxdrift.report.long_run import settled_lap
from jaxdrift.report.speed_equation import cell_at
from jaxdrift.report.tables import Table, fmt_value, instance_bounds, lap_or_none

KIN = "exact_kinematics"
HORIZON = "controller.N"


def _kin_name(exact) -> str:
    return "exact" if bool(exact) else "paper"


def stored_optima(out: Path) -> dict:
    """``{(speed equation, mu): bound Dataset}`` from ``out / "bounds"``; the successful
    solves only, the multi-start one where both are stored."""
    from jaxdrift.storage.store import load_dataset

    found: dict = {}
    for path in sorted((Path(out) / "bounds").glob("bound_mu*.nc")):
        b = load_dataset(path)
        if not int(b.attrs.get("success", 0)):
            continue
        key = (_kin_name(int(b.attrs.get("exact_kinematics", 0))), float(b.attrs["mu_base"]))
        if key not in found or "starts" in b.attrs:
            found[key] = b
    return found


def write(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.track import load_track

    missing = [d for d in ("mu", KIN) if d not in ds.dims]
    if missing:
        raise ValueError(
            f"exact_physics: sweep {' and '.join(missing)} "
            f"(mu, {KIN} = [false, true], optionally {HORIZON})"
        )
    view = StudyView(ds, spec)  # its arrays in the spec's axis order: cells by name (cell_at)
    at = cell_at(view, (HORIZON, KIN, "mu"), "exact_physics")  # an unswept horizon: N of spec
    track = load_track(spec.track)
    paths = _optimum_report(spec, view, track, out)
    paths += _closed_loop_report(spec, view, out, at)
    return paths


def _optimum_report(spec, view, track, out) -> list[Path]:
    optima = stored_optima(out)
    if not optima:
        return []
    rows = []
    for (kin, mu), b in sorted(optima.items()):
        o = optimum_drift(b, track)
        rows.append(
            {
                "kin": kin,
                "mu": fmt_value(mu),
                **o,
                "best_start": b.attrs.get("best_start", b.attrs.get("start", "")),
                "spread": float(b.attrs.get("spread_s", np.nan)),
                "drift": "yes" if o["drift_lap"] else "no",
            }
        )
    cols = [("kin", "speed equation", ""), ("mu", "mu", ""), ("lap_time_s", "bound (s)", ".3f"),
            ("max_abs_beta_deg", "max |beta| (deg)", ".1f"), ("s_max_beta", "at s (m)", ".1f"),
            ("segment_max_beta", "segment", "d"), ("radius_max_beta", "radius (m)", ".2f"),
            ("drift", "detector: drift lap", ""), ("drift_time_s", "drift time (s)", ".2f"),
            ("drift_length_m", "drift length (m)", ".1f"),
            ("time_beta_over_th_s", "time |beta| > th (s)", ".2f"),
            ("rho_r_max", "max rho_r", ".3f"), ("rho_r_mean_corners", "mean rho_r, corners", ".3f"),
            ("rho_f_mean_corners", "mean rho_f, corners", ".3f"),
            ("v_min", "v min (m/s)", ".2f"), ("v_max", "v max (m/s)", ".2f"),
            ("best_start", "best start", ""),
            ("spread", "spread of local optima (s)", ".4f")]  # fmt: skip
    notes = ["The optimum sampled every 0.05 s and read by the offline detector with the "
             "study's nominal thresholds (jaxdrift.analysis.optimum).",
             "Spread: largest minus smallest converged lap time over the IPOPT starts "
             "(bound = \"multistart\"); '-' for a single-start bound."]  # fmt: skip
    paths = Table(
        "The minimum-time lap through the drift detector", header(spec, view), cols, rows, notes
    ).write(out / "exact_physics_optimum")
    from jaxdrift.plotting.optimum import optimum_profiles

    mus = sorted({mu for _, mu in optima})
    for mu in (mus[0], mus[-1]) if len(mus) > 1 else mus:
        laps = {
            f"{kin}, mu {mu:g}": optima[(kin, mu)]
            for kin in ("paper", "exact")
            if (kin, mu) in optima
        }
        fig = optimum_profiles(laps, track)
        fig.suptitle(
            f"Minimum-time lap on {track.name}, mu {mu:g}: paper vs exact kinematics", fontsize=10
        )
        paths += save_fig(fig, out / f"fig_optimum_mu{fmt_value(mu).replace('.', 'p')}")
    return paths


def _closed_loop_report(spec, view, out, at) -> list[Path]:
    kins, mus = view.coords[KIN], view.coords["mu"]
    swept_N = HORIZON in view.coords
    Ns = view.coords[HORIZON] if swept_N else [int(spec.controller.get("N", 25))]

    laps = view.laps
    lt = view.lap_var("lap_time")
    beta = view.lap_var("max_abs_beta_deg")
    rho = view.lap_var("max_rho_r")
    eta = view.lap_var("eta")
    bound = instance_bounds(view)
    steer = cell_steering(spec, view)
    last = int(laps[-1])
    marks = sorted({min(12, last), min(30, last), last})
    rows = []
    for a, N in enumerate(Ns):
        for b, kin in enumerate(kins):
            for c, mu in enumerate(mus):
                i = at(a, b, c)
                row = {"N": int(N), "kin": _kin_name(kin), "mu": fmt_value(mu),
                       "t_bound": float(bound[i]), "first": lap_or_none(view.first[i]),
                       "n_drift": int(np.sum(view.events[i] == "D")),
                       "n_rejected": int(np.sum(view.events[i] == "X")),
                       "settled": settled_lap(lt[i], laps),
                       "beta_peak": float(np.nanmax(beta[i])), "rho_peak": float(np.nanmax(rho[i])),
                       "eta_last": float(eta[i][-1]),
                       "at_rate": float(steer["at_rate_fraction"][i][-1]),
                       "reversals": float(steer["reversal_fraction"][i][-1])}  # fmt: skip
                for lap in marks:
                    k = int(np.flatnonzero(laps == lap)[0])
                    row[f"t{lap}"] = float(lt[i][k])
                    row[f"r{lap}"] = float(lt[i][k] / bound[i])
                rows.append(row)
    cols = [
        ("N", "horizon N", "d"),
        ("kin", "speed equation", ""),
        ("mu", "mu", ""),
        ("t_bound", "bound (s)", ".3f"),
    ]
    for lap in marks:
        cols += [(f"t{lap}", f"lap {lap} (s)", ".2f"), (f"r{lap}", f"lap {lap} / bound", ".3f")]
    cols += [
        ("first", "first drift lap", "d"),
        ("n_drift", "drift laps", "d"),
        ("n_rejected", "rejected laps", "d"),
        ("settled", "settled from lap (< 0.1 % over 3 laps)", "d"),
        ("beta_peak", "peak |beta|, any lap (deg)", ".1f"),
        ("rho_peak", "peak rho_r, any lap", ".3f"),
        ("eta_last", f"eta, lap {last}", ".2f"),
        ("at_rate", f"steps at the steering-rate limit, lap {last}", ".2f"),
        ("reversals", f"steering reversals per step, lap {last}", ".2f"),
    ]
    paths = Table(
        "Long runs under both speed equations",
        header(spec, view),
        cols,
        rows,
        [
            "Bound: the minimum-time lap of the same plant (`jaxdrift bound`).",
            "Steering measures (jaxdrift.analysis.steering): the fraction of steps whose "
            "steering change reaches 98 % of ddelta_max Ts, and of steps whose change "
            "reverses the one before; a lap near 1 on both is a step-to-step "
            "oscillation.",
        ],
    ).write(out / "exact_physics_runs")
    fig, ax = figure(3, 2, figsize=(12.0, 10.6))
    colors = [f"C{k}" for k in range(len(mus))]
    for a, N in enumerate(Ns):
        ls = LINE_STYLES[a % len(LINE_STYLES)][0]
        for b, kin in enumerate(kins):
            for c, mu in enumerate(mus):
                lab = f"mu {fmt_value(mu)}, N {int(N)}" if b == 0 else None
                i = at(a, b, c)
                ax[0, b].plot(laps, lt[i] / bound[i], ls=ls, color=colors[c], lw=1.2, label=lab)
                ax[1, b].plot(laps, beta[i], ls=ls, color=colors[c], lw=1.2)
                drift = view.events[i] == "D"
                ax[1, b].plot(laps[drift], beta[i][drift], "s", color=colors[c], ms=4)
                ax[2, b].plot(laps, steer["at_rate_fraction"][i], ls=ls, color=colors[c], lw=1.2)
            ax[0, b].set(
                title=f"({'ab'[b]}) {_kin_name(kin)} kinematics: lap time / bound",
                xlabel="lap",
                ylabel="lap time / minimum-time lap",
            )
            ax[1, b].set(
                title=f"({'cd'[b]}) {_kin_name(kin)}: peak |beta| per lap (squares: drift laps)",
                xlabel="lap",
                ylabel="max |beta| (deg)",
            )
            ax[1, b].axhline(view.nominal["beta_th_deg"], color="0.5", lw=0.8, ls="--")
            ax[2, b].set(
                title=f"({'ef'[b]}) {_kin_name(kin)}: steps at the steering-rate limit",
                xlabel="lap",
                ylabel="fraction of steps",
                ylim=(-0.02, 1.02),
            )
    ax[0, 0].legend(fontsize=7, ncols=2)
    for x in ax.ravel():
        x.grid(alpha=0.3)
    fig.suptitle(title(spec, view, "Long runs: paper vs exact kinematics"), fontsize=10)
    paths += save_fig(fig, out / "fig_exact_physics_runs")
    paths += _steering_figure(spec, view, Ns, kins, at, out)
    return paths


def _steering_figure(spec, view, Ns, kins, at, out) -> list[Path]:
    """The applied steering and speed along the last lap at the lowest friction, one line per
    horizon and speed equation: a stalled learner's step-to-step oscillation is visible."""
    fig, ax = figure(2, 1, figsize=(12.0, 6.4))
    last = len(view.laps) - 1
    for a, N in enumerate(Ns):
        for b, kin in enumerate(kins):
            x = view.lap_samples(at(a, b, 0), last, names=("s", "delta", "v"))
            if not x.get("s", np.array([])).size:
                continue
            ls = LINE_STYLES[(2 * a + b) % len(LINE_STYLES)]
            lab = f"N {int(N)}, {_kin_name(kin)}"
            ax[0, 0].plot(x["s"], x["delta"], ls=ls[0], color=ls[2], lw=0.9, label=lab)
            ax[1, 0].plot(x["s"], x["v"], ls=ls[0], color=ls[2], lw=1.1)
    mu = fmt_value(view.coords["mu"][0])
    ax[0, 0].set(
        ylabel="steering delta (rad)",
        title=f"(a) applied steering, lap {int(view.laps[-1])}, mu {mu}",
    )
    ax[1, 0].set(xlabel="arc length s (m)", ylabel="v (m/s)", title="(b) speed")
    ax[0, 0].legend(fontsize=8, ncols=2)
    for x in ax.ravel():
        x.grid(alpha=0.3)
    fig.suptitle(title(spec, view, "Steering on the last lap"), fontsize=10)
    return save_fig(fig, out / "fig_exact_steering")
