"""Vehicle models: tyre laws, the single-track plant, integration and linearisation.

The names below load on first use, so that ``jaxdrift.params`` can import
:mod:`jaxdrift.vehicle.model` without a cycle.
"""

from importlib import import_module

_WHERE = {
    "axle_forces": "plant", "dynamics": "plant", "fiala_lateral": "tire",
    "incremental_stiffness": "tire", "linearize": "integrate", "linearize_point": "integrate",
    "plant_step": "integrate", "rk4_step": "integrate", "VehicleModel": "model",
}  # fmt: skip

__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(import_module(f"jaxdrift.vehicle.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'jaxdrift.vehicle' has no attribute {name!r}")
