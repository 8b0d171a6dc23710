"""speed_equation: the paper's ``v_dot = a_x`` against the exact planar kinematics
(``exact_kinematics``, plant and model together) over friction: lap times, first drift
lap, max |beta| and max rho_r side by side, and the lap-time curves."""

from __future__ import annotations

from pathlib import Path

from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import header, save_fig, title
from jaxdrift.report.grid import cell_metrics
from jaxdrift.report.tables import Table, fmt_value

AXIS = "exact_kinematics"


def write(spec, ds, out: Path) -> list[Path]:
    if AXIS not in ds.dims or "mu" not in ds.dims:
        raise ValueError(f"speed_equation: sweep mu and {AXIS} = [false, true]")
    view = StudyView(ds.transpose("mu", AXIS, ...), spec)
    m = cell_metrics(view)
    mus, eqs = view.coords["mu"], view.coords[AXIS]
    lt = view.lap_var("lap_time")
    rows = []
    for i, mu in enumerate(mus):
        for j, exact in enumerate(eqs):
            f = int(m["first"][i, j])
            rows.append({"mu": fmt_value(mu), "eq": "exact" if exact else "paper (v_dot = a_x)",
                         "time": float(m["final_time"][i, j]), "first": f if f > 0 else None,
                         "t_bound": float(m["t_bound"][i, j]), "ratio": float(m["ratio"][i, j]),
                         "beta": float(m["beta"][i, j]), "rho": float(m["rho"][i, j]),
                         "rejected": int(m["rejected"][i, j]),
                         "failure": str(m["failure"][i, j])})  # fmt: skip
    cols = [("mu", "mu", ""), ("eq", "speed equation", ""), ("time", "last-lap time (s)", ".2f"),
            ("t_bound", "bound (s)", ".2f"), ("ratio", "time / bound", ".2f"),
            ("first", "first drift lap", "d"), ("beta", "max |beta| (deg)", ".1f"),
            ("rho", "max rho_r", ".3f"), ("rejected", "rejected laps", "d"),
            ("failure", "stopped early", "")]  # fmt: skip
    paths = Table("Speed equation: paper vs exact", header(spec, view), cols, rows).write(
        out / "speed_equation"
    )
    fig, ax = figure(1, 2, figsize=(12.0, 4.4))
    colors = [f"C{i}" for i in range(len(mus))]
    for i, mu in enumerate(mus):
        for j, exact in enumerate(eqs):
            ax[0, 0].plot(view.laps, lt[i, j], ls="-" if exact else "--", marker="o", ms=3,
                          color=colors[i], label=f"mu {fmt_value(mu)}, "
                          f"{'exact' if exact else 'paper'}")  # fmt: skip
            ax[0, 1].plot(view.laps, view.lap_var("max_abs_beta_deg")[i, j],
                          ls="-" if exact else "--", color=colors[i])  # fmt: skip
    ax[0, 0].set(xlabel="lap", ylabel="lap time (s)", title="(a) lap time")
    ax[0, 1].set(xlabel="lap", ylabel="max |beta| (deg)", title="(b) peak sideslip")
    ax[0, 0].legend(fontsize=7, ncol=2)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle(title(spec, view, "Speed equation (dashed: paper, solid: exact)"), fontsize=10)
    return paths + save_fig(fig, out / "fig_speed_equation")
