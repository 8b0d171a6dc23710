"""Per-instance QP layer: data containers, status codes, backends and solve functions.

``build_qp`` (JAX, fixed shapes) produces a :class:`QPData`; :func:`solve_qp` solves
it with a backend (Clarabel through qpsolvers is the reference) and returns a
:class:`QPSolution` whose ``status`` is a :class:`QPStatus`. Failure is a value.
"""

from jaxdrift.qp.backends import (
    BACKENDS,
    ClarabelBackend,
    DaqpBackend,
    PiqpBackend,
    QPBackend,
    get_backend,
)
from jaxdrift.qp.layer import solve_qp, solve_qp_batch
from jaxdrift.qp.problem import QPData, QPSolution, QPStatus

__all__ = [
    "BACKENDS", "ClarabelBackend", "DaqpBackend", "PiqpBackend", "QPBackend", "QPData",
    "QPSolution", "QPStatus", "get_backend", "solve_qp", "solve_qp_batch",
]  # fmt: skip
