"""Offline analysis of runs and parameter grids: boundary reachability (paper Sec. 3.3,
SPEC section 5) lives in :mod:`jaxdrift.analysis.reachability`."""
