"""Checked parameter fields, the ground floor of the parameter pytrees.

A parameter set (:class:`~jaxdrift.vehicle.params.VehicleParams`,
:class:`~jaxdrift.control.params.ControllerParams`) is a :class:`Validated` equinox module:
every float field is a pytree leaf that may carry a leading batch axis, converted to
float64 and checked once, at construction from concrete values, naming the offending field
and its allowed range; leaves of more than one dimension and 1-D leaves of different (or
zero) lengths are refused. Pytree unflattening (inside ``jit``/``vmap``) bypasses it, and
tracer leaves are not checked. The batch helpers give every leaf a common leading axis.

Imports nothing of jaxdrift.
"""

from __future__ import annotations

from dataclasses import fields

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

# (lower, upper, lower_inclusive, upper_inclusive); None = unbounded.
Range = tuple[float | None, float | None, bool, bool]
POSITIVE: Range = (0.0, None, False, False)
NONNEGATIVE: Range = (0.0, None, True, False)
UNIT: Range = (0.0, 1.0, True, True)


def describe_range(rng: Range) -> str:
    lo, hi, lo_inc, hi_inc = rng
    left = "(-inf" if lo is None else ("[" if lo_inc else "(") + f"{lo:g}"
    right = "inf)" if hi is None else f"{hi:g}" + ("]" if hi_inc else ")")
    return f"{left}, {right}"


def is_tracer(value) -> bool:
    return isinstance(value, jax.core.Tracer)


def check_field(cls_name: str, name: str, value, rng: Range, inf_ok: bool = False) -> None:
    """``inf_ok``: +inf is allowed (a bound that is absent by default)."""
    if is_tracer(value):
        return
    arr = np.asarray(value, dtype=np.float64)
    lo, hi, lo_inc, hi_inc = rng
    bad = np.isnan(arr) | (arr == -np.inf) if inf_ok else ~np.isfinite(arr)
    if lo is not None:
        bad |= (arr < lo) if lo_inc else (arr <= lo)
    if hi is not None:
        bad |= (arr > hi) if hi_inc else (arr >= hi)
    if np.any(bad):
        offending = float(arr[bad].ravel()[0]) if arr.ndim else float(arr)
        rng_text = describe_range(rng)
        allowed = rng_text[:-4] + "inf]" if inf_ok else rng_text + " and finite"
        raise ValueError(f"{cls_name}.{name} = {offending!r} is out of range; allowed: {allowed}")


def check_shapes(cls_name: str, values: dict) -> None:
    """Every concrete leaf is a scalar or 1-D, and the 1-D ones share one non-zero length.

    That length is the sweep axis (``in_axes_of`` batches exactly those leaves), so a
    mismatch would otherwise surface much later as a vmap error naming no field.
    """
    first: tuple[str, int] | None = None
    for name, value in values.items():
        if is_tracer(value):
            continue
        shape = np.shape(value)
        if len(shape) > 1:
            raise ValueError(
                f"{cls_name}.{name} has shape {shape}; allowed: a scalar or a 1-D sweep axis"
            )
        if len(shape) == 1:
            if shape[0] == 0:
                raise ValueError(f"{cls_name}.{name} is empty; a sweep axis needs >= 1 value")
            if first is None:
                first = (name, shape[0])
            elif shape[0] != first[1]:
                raise ValueError(
                    f"{cls_name}.{name} has {shape[0]} values but {first[0]} has {first[1]}; "
                    "swept fields must share one length"
                )


class Validated(eqx.Module):
    """Base: converts float fields to float64 arrays and checks their ranges and shapes."""

    def __check_init__(self):
        cls_name = type(self).__name__
        ranges = type(self)._ranges()
        floats = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if not f.metadata.get("static", False)
        }
        for name, value in floats.items():
            # The converter leaves what is not a real number as it came, to be named here.
            if isinstance(value, NotANumber):
                raise ValueError(f"{cls_name}.{name} = {value.raw!r} is not a number")
        check_shapes(cls_name, floats)
        for name, value in floats.items():
            check_field(cls_name, name, value, ranges[name], name in type(self)._inf_ok())

    @classmethod
    def _ranges(cls) -> dict[str, Range]:
        raise NotImplementedError

    @classmethod
    def _inf_ok(cls) -> frozenset[str]:
        """Fields that may be +inf (an absent bound)."""
        return frozenset()


class NotANumber:
    """Placeholder the converter stores for a value that is not real numeric data."""

    def __init__(self, raw):
        self.raw = raw


def to_float64(value):
    if is_tracer(value):
        return jnp.asarray(value, dtype=jnp.float64)
    try:
        kind = value.dtype.kind if isinstance(value, jax.Array) else np.asarray(value).dtype.kind
    except (TypeError, ValueError):  # ragged nested sequences
        kind = "O"
    # Booleans, complex numbers and strings would convert (or half-convert) silently.
    if kind not in "iuf":
        return NotANumber(value)
    return jnp.asarray(value, dtype=jnp.float64)


def float_field(default: float):
    return eqx.field(default=default, converter=to_float64)


def batch_size(tree) -> int:
    """Size of the leading batch axis shared by the batched leaves (1 if none)."""
    sizes = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(tree) if np.ndim(x) > 0}
    if len(sizes) > 1:
        raise ValueError(f"batched leaves disagree on the batch size: {sorted(sizes)}")
    return sizes.pop() if sizes else 1


def broadcast(tree, size: int):
    """Give every leaf a leading axis of ``size`` (scalars are repeated), ready for vmap."""
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (size,) + jnp.shape(x)[1:] if jnp.ndim(x) else (size,)),
        tree,
    )


def in_axes_of(tree):
    """vmap ``in_axes`` pytree batching only the leaves that carry a leading axis."""
    return jax.tree_util.tree_map(lambda x: 0 if jnp.ndim(x) > 0 else None, tree)
