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


def cell_at(view, dims: tuple[str, ...], kind: str):
    """``at(i, j, ...)``: the index into the view's arrays of the cell at position ``i``
    along ``dims[0]``, ``j`` along ``dims[1]``, ...; the view orders its arrays as the spec
    lists the axes, never as the report reads them. A swept dim outside ``dims`` is
    refused (its cells would be left out of the tables)."""
    extra = [d for d in view.dims if d not in dims and view.ds.sizes[d] > 1]
    if extra:
        raise ValueError(
            f"{kind}: {extra[0]} is swept ({view.ds.sizes[extra[0]]} values); "
            f"allowed swept dims: {', '.join(dims)}"
        )

    def at(*pos):
        named = dict(zip(dims, pos, strict=True))
        return tuple(named.get(d, 0) for d in view.dims)

    return at


def write(spec, ds, out: Path) -> list[Path]:
    if AXIS not in ds.dims or "mu" not in ds.dims:
        raise ValueError(f"speed_equation: sweep mu and {AXIS} = [false, true]")
    view = StudyView(ds, spec)
    at = cell_at(view, ("mu", AXIS), "speed_equation")
    m = cell_metrics(view)
    mus, eqs = view.coords["mu"], view.coords[AXIS]
    lt = view.lap_var("lap_time")
    rows = []
    for i, mu in enumerate(mus):
        for j, exact in enumerate(eqs):
            c = at(i, j)
            f = int(m["first"][c])
            rows.append(
                {
                    "mu": fmt_value(mu),
                    "eq": "exact" if exact else "paper (v_dot = a_x)",
                    "time": float(m["final_time"][c]),
                    "first": f if f > 0 else None,
                    "t_bound": float(m["t_bound"][c]),
                    "ratio": float(m["ratio"][c]),
                    "beta": float(m["beta"][c]),
                    "rho": float(m["rho"][c]),
                    "rejected": int(m["rejected"][c]),
                    "failure": str(m["failure"][c]),
                }
            )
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
            ax[0, 0].plot(
                view.laps,
                lt[at(i, j)],
                ls="-" if exact else "--",
                marker="o",
                ms=3,
                color=colors[i],
                label=f"mu {fmt_value(mu)}, {'exact' if exact else 'paper'}",
            )
            ax[0, 1].plot(
                view.laps,
                view.lap_var("max_abs_beta_deg")[at(i, j)],
                ls="-" if exact else "--",
                color=colors[i],
            )
    ax[0, 0].set(xlabel="lap", ylabel="lap time (s)", title="(a) lap time")
    ax[0, 1].set(xlabel="lap", ylabel="max |beta| (deg)", title="(b) peak sideslip")
    ax[0, 0].legend(fontsize=7, ncol=2)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle(title(spec, view, "Speed equation (dashed: paper, solid: exact)"), fontsize=10)
    return paths + save_fig(fig, out / "fig_speed_equation")
