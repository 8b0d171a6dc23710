"""Friction along a track: piecewise-constant patches over a base value or a periodic profile.

A map is five float64 arrays carried by :class:`~jaxdrift.track.geometry.Track`: patches
``(s_start, s_end, mu)`` of shape ``(P,)`` each and a tabulated profile ``(s, mu)`` of shape
``(Q,)`` each; ``P = 0`` / ``Q = 0`` means none. Evaluation at one arc length ``s``:

1. the profile, interpolated linearly and periodically in ``s``, if ``Q > 0``, else the
   caller's ``mu_base``;
2. then every patch containing ``s`` overrides it, later patches winning. A patch covers
   ``[s_start, s_end)``, or ``[s_start, L) + [0, s_end)`` when ``s_start > s_end`` (it
   crosses the start/finish line).

Where nothing applies the result is ``mu_base`` itself, and a map of one constant value
(a patch over ``[0, L)``, or a constant profile) returns that value exactly: each step is
a select or ``f0 + t * 0``, never an arithmetic blend of different numbers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

# A map coordinate this close to L (m) is taken as L: users write the rounded lap length.
_S_TOL = 1e-6


def finite_floats(label: str, values) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{label} = {values!r} is not a number (or list of numbers)") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{label} = {values!r} must be finite")
    return arr


def _arc_length(label: str, value, L: float) -> float:
    s = float(finite_floats(label, value))
    if not -_S_TOL <= s <= L + _S_TOL:
        raise ValueError(f"{label} = {s!r} m is outside the lap [0, {L:.9g}] m")
    return L if s >= L - _S_TOL else max(s, 0.0)


# Above any tyre-road pair (racing slicks reach about 2): a larger value is a typo or a
# unit slip, and the bound's solver and the plant's slip angles misbehave long before.
MU_MAX = 3.0


def _friction(label: str, value) -> np.ndarray:
    mu = finite_floats(label, value)
    if np.any(mu <= 0.0):
        raise ValueError(f"{label} = {value!r} must be positive")
    if np.any(mu > MU_MAX):
        raise ValueError(f"{label} = {value!r}; allowed: friction in (0, {MU_MAX:g}]")
    return mu


def validate_patches(patches: Sequence, L: float, label: str = "patches"):
    """Patches ``[(s_start, s_end, mu), ...]`` -> three float64 arrays ``(P,)``.

    Raises ``ValueError`` naming ``label[i]`` and the offending item when an arc length is
    outside ``[0, L]`` m, ``s_start == s_end`` (empty, or a full lap: write ``0, L``), or
    ``mu`` is not positive and finite.
    """
    rows = []
    for i, patch in enumerate(patches):
        try:
            s_start, s_end, mu = patch
        except (TypeError, ValueError):
            raise ValueError(f"{label}[{i}] = {patch!r}: expected (s_start, s_end, mu)") from None
        a = _arc_length(f"{label}[{i}].s_start", s_start, L)
        b = _arc_length(f"{label}[{i}].s_end", s_end, L)
        a = 0.0 if a == L else a  # the start line, reached from the other side
        if a == b:
            raise ValueError(
                f"{label}[{i}]: s_start = s_end = {a:g} m (mod L) is ambiguous; "
                f"a full lap is s_start = 0, s_end = L = {L:.9g}"
            )
        rows.append((a, b, float(_friction(f"{label}[{i}].mu", mu))))
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    return arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy()


def validate_knots(s, values: dict, L: float, label: str):
    """Periodic knots ``s (Q,)`` [m] and their value lists -> float64 arrays, ``s`` in ``[0, L)``.

    ``values`` maps each value list's name to ``(list, checker)``, where ``checker(label,
    list)`` returns the validated float64 array. ``s`` must be strictly increasing within
    ``[0, L]``; a knot at ``s = L`` is the knot at ``s = 0`` of the next lap, so it must
    repeat the values at ``s = 0`` when both are given (and is moved to ``0`` otherwise).
    Returns ``(s, {name: values})``.
    """
    s = np.atleast_1d(finite_floats(f"{label}.s", s))
    vals = {k: np.atleast_1d(check(f"{label}.{k}", v)) for k, (v, check) in values.items()}
    if s.ndim != 1 or s.size == 0 or any(v.ndim != 1 or v.size != s.size for v in vals.values()):
        names = " and ".join(f"{label}.{k}" for k in ("s", *vals))
        shapes = " and ".join(str(a.shape) for a in (s, *vals.values()))
        raise ValueError(
            f"{names} must be 1-D lists of one equal, non-zero length; got shapes {shapes}"
        )
    if np.any(np.diff(s) <= 0.0):
        raise ValueError(f"{label}.s must be strictly increasing, got {s.tolist()}")
    for j in (0, -1):
        _arc_length(f"{label}.s[{j % s.size}]", s[j], L)
    s = np.clip(s, 0.0, L)
    if s.size > 1 and s[-1] >= L - _S_TOL:
        if s[0] == 0.0:
            for k, v in vals.items():
                if v[-1] != v[0]:
                    raise ValueError(
                        f"{label}: the knot at s = L ({k} {v[-1]:g}) must repeat the one at "
                        f"s = 0 ({v[0]:g}); the profile is periodic"
                    )
            s, vals = s[:-1], {k: v[:-1] for k, v in vals.items()}
        else:
            s = np.concatenate([[0.0], s[:-1]])
            vals = {k: np.concatenate([[v[-1]], v[:-1]]) for k, v in vals.items()}
    elif s[-1] >= L - _S_TOL:  # a single knot at L
        s = np.zeros(1)
    return s.copy(), {k: v.copy() for k, v in vals.items()}


def validate_profile(s, mu, L: float, label: str = "profile"):
    """Profile knots ``s (Q,)`` [m], ``mu (Q,)`` -> two float64 arrays with ``s`` in ``[0, L)``
    (:func:`validate_knots` with friction values)."""
    s, vals = validate_knots(s, {"mu": (mu, _friction)}, L, label)
    return s, vals["mu"]


def attach(track, patches: Sequence = (), profile=None, labels=("patches", "profile")):
    """``track`` with its friction map replaced by ``patches`` and ``profile`` (new Track).

    Args:
        track: a :class:`~jaxdrift.track.geometry.Track`; its geometry is kept.
        patches: ``[(s_start, s_end, mu), ...]`` [m, m, -]; each covers ``[s_start,
            s_end)``, or crosses the start line when ``s_start > s_end``; later patches
            win where they overlap. ``(0, L, mu)`` is the whole lap.
        profile: ``(s, mu)``, knots ``(Q,)`` [m] strictly increasing in ``[0, L]`` and
            values ``(Q,)``; linear, periodic in ``s``. It replaces the caller's base
            friction wherever no patch applies.

    Raises:
        ValueError: naming the entry (``patches[i].mu``, ``profile.s``, ...) for arc
            lengths outside ``[0, L]``, empty patches, non-positive or non-finite
            friction, or a profile that is not strictly increasing. ``labels`` name
            the patches and the profile in messages (a TOML file says ``friction``).
    """
    L = float(track.length)
    s_start, s_end, mu = validate_patches(patches, L, labels[0])
    prof_s, prof_mu = np.zeros(0), np.zeros(0)
    if profile is not None:
        try:
            knots_s, knots_mu = profile
        except (TypeError, ValueError):
            raise ValueError(f"{labels[1]} must be a pair (s, mu) of equal-length lists") from None
        prof_s, prof_mu = validate_profile(knots_s, knots_mu, L, labels[1])
    f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731
    return dataclasses.replace(
        track,
        fr_s_start=f64(s_start),
        fr_s_end=f64(s_end),
        fr_mu=f64(mu),
        fr_prof_s=f64(prof_s),
        fr_prof_mu=f64(prof_mu),
    )


def profile_value(s, knots_s, knots_mu, L):
    """Periodic piecewise-linear interpolation of ``(knots_s, knots_mu)`` at wrapped ``s``."""
    xe = jnp.concatenate([knots_s[-1:] - L, knots_s, knots_s[:1] + L])
    fe = jnp.concatenate([knots_mu[-1:], knots_mu, knots_mu[:1]])
    i = jnp.clip(jnp.searchsorted(xe, s, side="right"), 1, xe.shape[0] - 1)
    x0, x1, f0, f1 = xe[i - 1], xe[i], fe[i - 1], fe[i]
    # f0 + t (f1 - f0), never (1 - t) f0 + t f1: equal knots then give f0 exactly.
    return f0 + (s - x0) / (x1 - x0) * (f1 - f0)


def patch_value(s, s_start, s_end, mu_patch, mu_below):
    """``mu_below`` overridden by the last patch containing wrapped ``s`` (patches ``(P,)``)."""
    n = s_start.shape[0]
    # Explicit broadcasting: s (...) against patches (P,) -> (..., P).
    sc = s[..., None]
    a, b = (jnp.reshape(v, (1,) * s.ndim + (n,)) for v in (s_start, s_end))
    inside = jnp.where(a <= b, (sc >= a) & (sc < b), (sc >= a) | (sc < b))
    last = n - 1 - jnp.argmax(inside[..., ::-1], axis=-1)
    return jnp.where(jnp.any(inside, axis=-1), mu_patch[last], mu_below)


def friction_map_table(track) -> dict:
    """A track's friction map as plain data for reports.

    Returns ``{"patches": [{"s_start", "s_end", "mu", "wraps"}, ...], "profile": [{"s",
    "mu"}, ...]}``: floats (m, -) in the order evaluated, ``wraps`` true for a patch
    crossing the start line. Both lists are empty for a track without a map.
    """
    patches = [
        {"s_start": float(a), "s_end": float(b), "mu": float(m), "wraps": bool(a > b)}
        for a, b, m in zip(
            np.asarray(track.fr_s_start),
            np.asarray(track.fr_s_end),
            np.asarray(track.fr_mu),
            strict=True,
        )
    ]
    profile = [
        {"s": float(a), "mu": float(m)}
        for a, m in zip(np.asarray(track.fr_prof_s), np.asarray(track.fr_prof_mu), strict=True)
    ]
    return {"patches": patches, "profile": profile}


def describe_friction(track) -> str:
    """One line for reports, e.g. ``"friction: patch 58-68 m mu 0.6"``."""
    table = friction_map_table(track)
    parts = [f"patch {p['s_start']:g}-{p['s_end']:g} m mu {p['mu']:g}" for p in table["patches"]]
    if table["profile"]:
        mus = [k["mu"] for k in table["profile"]]
        parts.insert(0, f"profile of {len(mus)} knots, mu {min(mus):g}-{max(mus):g}")
    return "friction: " + ("; ".join(parts) if parts else "uniform (base mu)")


__all__ = [
    "attach", "describe_friction", "friction_map_table", "patch_value", "profile_value",
    "validate_knots", "validate_patches", "validate_profile",
]  # fmt: skip
