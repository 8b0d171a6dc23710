"""Parameter pytrees: vehicle (paper Table 1), controller (Table 1 and SPEC section 3).

Every float field is a pytree leaf and may carry a leading batch axis, so a sweep over
friction or any other constant is just ``VehicleParams(mu=jnp.linspace(0.4, 1.2, 33))``.
Only values that fix array shapes (horizon length, safe-set sizes, substeps) are static.

Each set lives with its layer, :class:`~jaxdrift.vehicle.params.VehicleParams` with the
vehicle and :class:`~jaxdrift.control.params.ControllerParams` with the controller, on the
checked fields and batch helpers of :mod:`jaxdrift.validation`; this module gathers them
under the names the rest of the package and its users import.
"""

from jaxdrift.control.params import INT_RANGES, ControllerParams
from jaxdrift.validation import batch_size, broadcast, describe_range, in_axes_of
from jaxdrift.vehicle.params import G_MPS2, VehicleParams, mf_E_floor

__all__ = [
    "G_MPS2", "INT_RANGES", "ControllerParams", "VehicleParams", "batch_size", "broadcast",
    "describe_range", "in_axes_of", "mf_E_floor",
]  # fmt: skip
