"""Backend registry: a solver name -> a backend object with ``solve(QPData)``."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple, Protocol

from jaxdrift.qp.backends.clarabel import ClarabelBackend
from jaxdrift.qp.backends.daqp import DaqpBackend
from jaxdrift.qp.backends.piqp import PiqpBackend
from jaxdrift.qp.backends.structured import StructuredBackend
from jaxdrift.qp.problem import QPData, QPSolution

FORMS = ("full", "condensed")
RUNS_ON = ("host", "jit")
SOLVES = ("each", "batch")


class QPBackend(Protocol):
    """What the QP layer needs of a backend: ``solve`` one instance, never raising.

    A backend declares what the closed-loop driver must hand it, and the driver
    dispatches on that declaration alone:

    - ``form``: ``"full"`` (``solve(QPData)``, the 269-variable QP of ``build_qp``) or
      ``"condensed"`` (``solve_condensed(CondensedQP)``, states eliminated in JAX by
      ``build_condensed_qp``; such a backend still offers ``solve(QPData)`` for one-off
      use).
    - ``runs_on``: ``"host"`` (numpy in, one native call per instance, between two jitted
      phases) or ``"jit"`` (a pure JAX solver the driver fuses into the step: a condensed
      batch solver that also has ``jit_warm_starts(S, N, M)`` and the traceable
      ``jit_solve(qp, active, fresh, warm, structure) -> (y, status, warm, counts, back)``
      with the host's ``jit_fallback`` for the lanes ``back`` it leaves unsolved; see
      :func:`jaxdrift.qp.backends.structured.solve_lanes_traced`).
    - ``solves`` (host, condensed): ``"each"`` (default: the driver calls
      ``solve_condensed`` per instance) or ``"batch"``: the driver holds
      ``warm_starts(B, structure=...)`` (the QP's
      :class:`~jaxdrift.qp.structure.StageStructure`, as data) for the whole run and
      calls ``solve_condensed_batch(qp, slots,
      warm, fresh)`` once per step with the active instances, their slots and which of
      them start afresh (see :meth:`jaxdrift.qp.backends.daqp.DaqpBackend.solve_condensed_batch`).
      The batch it is sent is lean: ``H`` as its diagonal ``(k, m)``, the input-rate cost
      apart in ``rate (k, N, nu)`` (a backend must add it) and ``Gx = gx = None``;
      it returns the condensed ``y`` as ``z``, which the driver expands on the JAX side.
      A batch solver that also has ``solve_condensed_lanes(qp, lanes, warm, fresh)`` is
      handed the lean batch of every lane as the JAX arrays the prepare phase returned,
      with the active lanes (also their slots), instead of numpy copies: its QPs need not
      come to the host (see
      :meth:`jaxdrift.qp.backends.structured.StructuredBackend.solve_condensed_lanes`).
    """

    name: str
    form: str
    runs_on: str

    def solve(self, data: QPData) -> QPSolution: ...


class Capabilities(NamedTuple):
    """What a backend offers the driver beyond its declaration, each a declared attribute
    (class attributes; a backend that declares none offers none of them):

    - ``takes_structure``: a full-form solve condenses with the
      :class:`~jaxdrift.qp.structure.StageStructure` the driver sets as its ``structure``
      (None until set);
    - ``lanes_on_device``: a batch solver with ``solve_condensed_lanes``, handed the lean
      batch as the JAX arrays prepare returned (see :class:`QPBackend`);
    - ``count_names``: a fused solver's outcome counts, in the order its ``jit_solve``
      returns them (``()``: none).
    """

    takes_structure: bool
    lanes_on_device: bool
    count_names: tuple[str, ...]


def capabilities(backend) -> Capabilities:
    """The :class:`Capabilities` a backend declares, checked against the methods each
    needs (a declaration without them is refused, naming what is missing)."""
    name = getattr(backend, "name", backend)
    caps = Capabilities(
        bool(getattr(backend, "takes_structure", False)),
        bool(getattr(backend, "lanes_on_device", False)),
        tuple(getattr(backend, "count_names", ())),
    )
    if caps.takes_structure and not hasattr(backend, "structure"):
        raise ValueError(f"backend {name!r} declares takes_structure but has no structure")
    if caps.lanes_on_device and not callable(getattr(backend, "solve_condensed_lanes", None)):
        raise ValueError(
            f"backend {name!r} declares lanes_on_device but has no solve_condensed_lanes"
        )
    return caps


def declared(backend) -> tuple[str, str]:
    """``(form, runs_on)`` of a backend object, checked against the allowed values."""
    return declaration(backend)[:2]


def declaration(backend) -> tuple[str, str, str]:
    """``(form, runs_on, solves)`` of a backend object, checked against the allowed values
    and the methods each declaration needs."""
    form = getattr(backend, "form", "full")
    runs_on = getattr(backend, "runs_on", "host")
    solves = getattr(backend, "solves", "each")
    if form not in FORMS or runs_on not in RUNS_ON or solves not in SOLVES:
        raise ValueError(
            f"backend {getattr(backend, 'name', backend)!r} declares form={form!r}, "
            f"runs_on={runs_on!r}, solves={solves!r}; allowed: form in {FORMS}, runs_on in "
            f"{RUNS_ON}, solves in {SOLVES}"
        )
    if form == "condensed" and not callable(getattr(backend, "solve_condensed", None)):
        raise ValueError(
            f"backend {backend!r} declares form='condensed' but has no solve_condensed"
        )
    if runs_on == "jit":
        needs = ("jit_warm_starts", "jit_solve", "jit_fallback")
        if (form, solves) != ("condensed", "batch") or not all(
            callable(getattr(backend, n, None)) for n in needs
        ):
            raise ValueError(
                f"backend {backend!r} declares runs_on='jit', which needs form='condensed', "
                "solves='batch', jit_warm_starts, jit_solve and jit_fallback (the driver "
                "fuses only those)"
            )
    if solves == "batch":
        needs = ("warm_starts", "solve_condensed_batch")
        if form != "condensed" or not all(callable(getattr(backend, n, None)) for n in needs):
            raise ValueError(
                f"backend {backend!r} declares solves='batch', which needs form='condensed', "
                "warm_starts and solve_condensed_batch"
            )
    return form, runs_on, solves


# Factories, not instances: every get_backend call gets fresh settings and caches.
BACKENDS: dict[str, Callable[..., QPBackend]] = {
    "clarabel": ClarabelBackend,  # reference (SPEC §3 "QP solver")
    "piqp": PiqpBackend,  # independent cross-check
    "daqp": DaqpBackend,  # fast: active set on the condensed QP (needs the daqp package)
    "structured": StructuredBackend,  # JAX, exploits the BE-LMPC structure; DAQP fallback
    # the same solver fused into the jitted step (runs_on = "jit"): no host round trip
    # per step; a step that needs DAQP ends the jitted call and is finished on the host
    "structured_jit": partial(StructuredBackend, fused=True),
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
