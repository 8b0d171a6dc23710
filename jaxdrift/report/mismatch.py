"""mismatch: the controller believes mu_hat (``model.mu``), the road has mu (``plant.mu``).

Per cell of the plant x model grid (one set per method): last-lap time, first drift lap,
accepted/rejected laps and why, fallback steps, QP failures, min track margin, max |beta|,
max rho_r, and whether the run stopped; heatmaps with the matched diagonal marked.
"""

from __future__ import annotations

from pathlib import Path

from jaxdrift.report.grid import write_grid


def write(spec, ds, out: Path) -> list[Path]:
    return write_grid(
        spec,
        ds,
        out,
        "mismatch",
        "Friction mismatch (road mu vs model mu)",
        "plant.mu",
        "model.mu",
        diagonal=True,
    )
