"""Lateral tyre laws by name: the registry a :class:`~jaxdrift.vehicle.model.VehicleModel`
picks its tyre from.

A law is a module with ``NAME``, a one-line ``SUMMARY`` and
``lateral(ops, alpha, Fz, Fx, mu, c_alpha, p)``: the lateral force (N) of one axle at slip
angle ``alpha`` (rad, in (-pi, pi]) under load ``Fz`` and longitudinal force ``Fx`` (N),
written against an array namespace (:mod:`jaxdrift.vehicle.ops`) so that the closed loop
(JAX) and the minimum-time bound (CasADi) evaluate one definition. ``p`` is the axle's
``VehicleParams`` (for the law's own constants, which it lists in ``CONSTANTS``). Adding
a tyre is one module here and its line in :data:`TIRES`.
"""

from __future__ import annotations

from types import ModuleType

from jaxdrift.vehicle.tires import fiala, magic_formula

TIRES: dict[str, ModuleType] = {
    fiala.NAME: fiala,
    magic_formula.NAME: magic_formula,
}


def law_constants() -> set[str]:
    """Every field some law reads as its own (a model that does not read one ignores it)."""
    return {c for law in TIRES.values() for c in law.CONSTANTS}


def tire_law(name: str) -> ModuleType:
    """The law registered as ``name``; ``ValueError`` lists the registered ones."""
    try:
        return TIRES[name]
    except (KeyError, TypeError):
        raise ValueError(f"tire = {name!r} is unknown; allowed: {', '.join(TIRES)}") from None
