"""Figures. Each function takes data (and optionally an Axes) and returns its artists.

``jaxdrift.plotting.compare(ds_a, ds_b, ...)`` overlays two runs or more (lap times, v(s), beta(s));
its module is :mod:`jaxdrift.plotting.comparison`, so that the name stays the function.
"""

from jaxdrift.plotting.comparison import compare

__all__ = ["compare"]
