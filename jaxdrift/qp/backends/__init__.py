"""QP solver backends: each solves one QP instance and reports failure as a status."""

from jaxdrift.qp.backends.clarabel import ClarabelBackend
from jaxdrift.qp.backends.daqp import DaqpBackend
from jaxdrift.qp.backends.piqp import PiqpBackend
from jaxdrift.qp.backends.registry import BACKENDS, QPBackend, get_backend

__all__ = [
    "BACKENDS", "ClarabelBackend", "DaqpBackend", "PiqpBackend", "QPBackend", "get_backend",
]  # fmt: skip
