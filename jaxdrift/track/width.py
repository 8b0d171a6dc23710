"""Drivable width along a track: left and right half-widths as a periodic profile in ``s``.

A profile is three float64 arrays carried by :class:`~jaxdrift.track.geometry.Track`:
knots ``wd_s (K,)`` [m] in ``[0, L)``, strictly increasing, and the half-widths to the left
(``wd_left``) and to the right (``wd_right``) of the centreline there [m], interpolated
linearly and periodically in ``s`` (as the friction profile is). ``K = 0`` means none: the
track's scalar ``half_width`` applies on both sides, and every consumer takes the branch it
took before profiles existed, so a constant-width track computes the same bits.

The corridor at ``s`` is ``-right(s) <= e_y <= left(s)`` (``e_y`` positive to the left).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from jaxdrift.track import friction as _fr

# Above any 1/10-scale circuit's half-width by far; a larger value is a unit slip (mm, or a
# full-scale file imported without its scale).
WIDTH_MAX = 50.0


def _half_width(label: str, value) -> np.ndarray:
    w = _fr.finite_floats(label, value)
    if np.any(w <= 0.0) or np.any(w > WIDTH_MAX):
        raise ValueError(
            f"{label} = {np.asarray(value).tolist()!r}; allowed: half-widths in "
            f"(0, {WIDTH_MAX:g}] m"
        )
    return w


def _max_on(s_knots, w_knots, a: float, b: float, L: float) -> float:
    """Largest value of the periodic piecewise-linear profile on ``[a, b]`` (within one lap)."""
    inside = w_knots[(s_knots >= a) & (s_knots <= b)]
    ends = np.interp(
        [a, b], np.concatenate([s_knots - L, s_knots, s_knots + L]), np.tile(w_knots, 3)
    )
    return float(np.max(np.concatenate([inside, ends])))


def check_inner_edges(track, s_knots, left, right, label: str = "width") -> None:
    """Refuse a profile whose inner edge crosses itself in a corner: on every arc the width on
    the inside of the turn must stay below the arc's radius.

    Raises ``ValueError`` naming the segment, the side, the width and the radius.
    """
    L = float(track.length)
    for i, (s0, ell, k) in enumerate(
        zip(
            np.asarray(track.seg_s0),
            np.asarray(track.seg_length),
            np.asarray(track.seg_kappa),
            strict=True,
        )
    ):
        if k == 0.0:
            continue
        side, w = ("left", left) if k > 0.0 else ("right", right)
        w_max = _max_on(s_knots, w, float(s0), float(s0 + ell), L)
        if w_max >= 1.0 / abs(k):
            raise ValueError(
                f"{label}: the {side} half-width reaches {w_max:.4g} m on segment {i} "
                f"(s = {s0:.4g}-{s0 + ell:.4g} m), not below its corner radius "
                f"{1.0 / abs(k):.4g} m; the inner edge would cross itself"
            )


def attach(
    track, s: Sequence[float], left: Sequence[float], right: Sequence[float], label: str = "width"
):
    """``track`` with the width profile ``(s, left, right)`` (new Track; geometry and
    friction kept). ``half_width`` becomes the largest half-width on either side.

    Raises:
        ValueError: naming ``width.s`` / ``width.left`` / ``width.right`` for knots outside
            ``[0, L]`` or not strictly increasing, lists of unequal length, half-widths
            not in ``(0, WIDTH_MAX]`` m, or an inner edge that crosses itself in a corner.
    """
    L = float(track.length)
    knots, vals = _fr.validate_knots(
        s, {"left": (left, _half_width), "right": (right, _half_width)}, L, label
    )
    check_inner_edges(track, knots, vals["left"], vals["right"], label)
    f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731
    widest = max(float(np.max(vals["left"])), float(np.max(vals["right"])))
    return dataclasses.replace(
        track,
        half_width=f64(widest),
        wd_s=f64(knots),
        wd_left=f64(vals["left"]),
        wd_right=f64(vals["right"]),
    )


def width_table(track) -> dict:
    """A track's widths as plain data for reports: ``{"constant": half_width}`` or
    ``{"s": [...], "left": [...], "right": [...]}`` (m)."""
    if not track.has_width_profile:
        return {"constant": float(track.half_width)}
    return {k: np.asarray(getattr(track, f"wd_{k}")).tolist() for k in ("s", "left", "right")}


__all__ = ["WIDTH_MAX", "attach", "check_inner_edges", "width_table"]
