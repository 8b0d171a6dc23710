"""Vehicle model: Fiala tyres, single-track plant, integration and linearisation."""

from jaxdrift.vehicle.integrate import linearize, linearize_point, plant_step, rk4_step
from jaxdrift.vehicle.plant import axle_forces, dynamics
from jaxdrift.vehicle.tire import fiala_lateral, incremental_stiffness

__all__ = [
    "axle_forces", "dynamics", "fiala_lateral", "incremental_stiffness",
    "linearize", "linearize_point", "plant_step", "rk4_step",
]  # fmt: skip
