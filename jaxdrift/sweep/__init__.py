"""Sweeps: grids, batched runs and the result store.

``jaxdrift.sweep`` is also the Python API's sweep: ``jaxdrift.sweep({"mu": [0.4, 0.8]})``
calls :func:`jaxdrift.api.sweep`. The name is this package's (``jaxdrift.sweep.spec``, ...),
and a package attribute cannot be both, so the package itself is made callable.
"""

import sys
import types


class _CallablePackage(types.ModuleType):
    def __call__(self, *args, **kwargs):
        from jaxdrift.api import sweep

        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage
