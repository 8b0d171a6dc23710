"""Backend registry: a solver name -> a backend object with ``solve(QPData)``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from jaxdrift.qp.backends.clarabel import ClarabelBackend
from jaxdrift.qp.backends.daqp import DaqpBackend
from jaxdrift.qp.backends.piqp import PiqpBackend
from jaxdrift.qp.problem import QPData, QPSolution


class QPBackend(Protocol):
    """What the QP layer needs of a backend: ``solve`` one instance, never raising."""

    name: str

    def solve(self, data: QPData) -> QPSolution: ...


# Factories, not instances: every get_backend call gets fresh settings and caches.
BACKENDS: dict[str, Callable[..., QPBackend]] = {
    "clarabel": ClarabelBackend,  # reference (SPEC §3 "QP solver")
    "piqp": PiqpBackend,  # independent cross-check
    "daqp": DaqpBackend,  # fast: active set on the condensed QP (needs the daqp package)
}


def get_backend(backend: str | QPBackend = "clarabel", **options: Any) -> QPBackend:
    """Return a backend object.

    Args:
        backend: a registered name (see ``BACKENDS``) or an object that already has
            ``solve(QPData) -> QPSolution`` (returned unchanged).
        **options: constructor arguments of the named backend (e.g. tolerances).

    Raises:
        ValueError: unknown name (the message lists the allowed names), or options
            given together with a backend object.
    """
    if not isinstance(backend, str):
        if options:
            raise ValueError("options can only be given with a backend name")
        if not callable(getattr(backend, "solve", None)):
            raise ValueError(f"{backend!r} has no solve(data) method")
        return backend
    try:
        factory = BACKENDS[backend.lower()]
    except KeyError:
        allowed = ", ".join(sorted(BACKENDS))
        raise ValueError(f"unknown QP backend {backend!r}; allowed names: {allowed}") from None
    return factory(**options)
