"""Array namespaces the model's equations are written against: JAX and CasADi.

The tyre laws and the single-track body (:mod:`jaxdrift.vehicle.plant`) are written
once, against ``ops``; the closed loop evaluates them with :data:`JAX` and the
minimum-time bound builds its CasADi graph from the same functions with
:func:`casadi_ops`. :data:`JAX` hands out the ``jax.numpy`` functions themselves, so
a law written against it traces to exactly the graph it would as plain ``jnp`` code.
"""

from __future__ import annotations

from types import SimpleNamespace

import jax.numpy as jnp

JAX = SimpleNamespace(
    sqrt=jnp.sqrt,
    tan=jnp.tan,
    arcsin=jnp.arcsin,
    sin=jnp.sin,
    cos=jnp.cos,
    arctan=jnp.arctan,
    arctan2=jnp.arctan2,
    tanh=jnp.tanh,
    abs=jnp.abs,
    sign=jnp.sign,
    maximum=jnp.maximum,
    minimum=jnp.minimum,
    clip=jnp.clip,
    where=jnp.where,
    pi=jnp.pi,
)


def casadi_ops(ca) -> SimpleNamespace:
    """The same namespace over CasADi symbolics (``ca`` is the ``casadi`` module)."""
    return SimpleNamespace(
        sqrt=ca.sqrt,
        tan=ca.tan,
        arcsin=ca.asin,
        sin=ca.sin,
        cos=ca.cos,
        arctan=ca.atan,
        arctan2=ca.atan2,
        tanh=ca.tanh,
        abs=ca.fabs,
        sign=ca.sign,
        maximum=ca.fmax,
        minimum=ca.fmin,
        clip=lambda a, lo, hi: ca.fmin(ca.fmax(a, lo), hi),
        where=lambda c, a, b: ca.if_else(c, a, b),
        pi=ca.pi,
    )
