"""jaxdrift: a JAX parameter-study engine for vehicle drift emergence (BE-LMPC)."""

import jax

# The physics runs in float64: Fiala saturation and ZOH exponentials lose too much in f32.
jax.config.update("jax_enable_x64", True)

from jaxdrift.params import ControllerParams, VehicleParams, broadcast  # noqa: E402
from jaxdrift.track import Track, paper80  # noqa: E402
from jaxdrift.vehicle import (  # noqa: E402
    axle_forces,
    dynamics,
    fiala_lateral,
    incremental_stiffness,
    linearize,
    plant_step,
)

__version__ = "0.1.0"

__all__ = [
    "ControllerParams", "Track", "VehicleParams", "axle_forces", "broadcast", "dynamics",
    "fiala_lateral", "incremental_stiffness", "linearize", "paper80", "plant_step",
]  # fmt: skip
