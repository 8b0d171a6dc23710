"""jaxdrift: a JAX parameter-study engine for vehicle drift emergence (BE-LMPC).

The package's names are loaded on first use, so ``jaxdrift --help`` and ``--version``
answer without importing JAX (about a second and a half of the command's start-up).
"""

import importlib
import os
import sys

# The physics runs in float64: Fiala saturation and ZOH exponentials lose too much in f32.
# JAX reads JAX_ENABLE_X64 when it is first imported; if it already is, set it directly.
if "jax" in sys.modules:
    sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"

# public name -> the module that defines it
_EXPORTS = {
    "ControllerParams": "jaxdrift.params",
    "VehicleParams": "jaxdrift.params",
    "broadcast": "jaxdrift.params",
    "Track": "jaxdrift.track",
    "paper80": "jaxdrift.track",
    "axle_forces": "jaxdrift.vehicle",
    "dynamics": "jaxdrift.vehicle",
    "fiala_lateral": "jaxdrift.vehicle",
    "incremental_stiffness": "jaxdrift.vehicle",
    "linearize": "jaxdrift.vehicle",
    "plant_step": "jaxdrift.vehicle",
    "VehicleModel": "jaxdrift.vehicle.model",
    # the front door (jaxdrift.api): the commands as functions returning their Dataset
    "instances": "jaxdrift.api",
    "open_dataset": "jaxdrift.api",
    "relabel": "jaxdrift.analysis.dataset",
    "run": "jaxdrift.api",
    "select": "jaxdrift.api",
    "study": "jaxdrift.api",
}

__all__ = sorted([*_EXPORTS, "sweep"])


def __getattr__(name):
    if name == "sweep":  # the sweep package, callable as jaxdrift.api.sweep
        return importlib.import_module("jaxdrift.sweep")
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value  # later lookups skip this function
        return value
    raise AttributeError(f"module 'jaxdrift' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | {"sweep"})
