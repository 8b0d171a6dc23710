"""drivetrain: the front/rear drive split ``lambda_x`` against friction: where the handling
boundary lies for rear-drive (0) and front-drive (1)."""

from __future__ import annotations

from pathlib import Path

from jaxdrift.report.grid import write_grid


def write(spec, ds, out: Path) -> list[Path]:
    return write_grid(
        spec, ds, out, "drivetrain", "Drive split (lambda_x) vs friction", "lambda_x", "mu"
    )
