"""Named tracks and user tracks defined as data (segments, dicts, TOML files).

A user track is a mapping::

    name = "stadium"
    half_width = 0.75            # m, optional (default 0.75)
    [[segments]]
    length = 10.0                # m, a straight
    [[segments]]
    radius = 2.0                 # m; arcs may be given as radius + signed angle ...
    angle_deg = 180.0            # positive = left turn
    [[segments]]
    length = 10.0
    curvature = 0.0              # ... or as length + curvature [1/m]

Arcs given by ``radius``/``angle_deg`` get their length as angle x radius in full
precision, which is what lets a hand-written loop close to round-off.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

from jaxdrift.track.geometry import Track


def _arc(angle_deg: float, radius_m: float) -> tuple[float, float]:
    """(length [m], curvature [1/m]) of an arc; positive angle turns left."""
    return math.radians(abs(angle_deg)) * radius_m, math.copysign(1.0 / radius_m, angle_deg)


# SPEC section 2: straights solved so that the loop closes and totals 80.48 m.
PAPER80_SEGMENTS: tuple[tuple[float, float], ...] = (
    (18.623729233866051, 0.0),  # 0  start/finish straight
    _arc(90.0, 3.0),  # 1
    (0.608666090903724, 0.0),  # 2
    _arc(60.0, 2.5),  # 3
    _arc(-60.0, 2.5),  # 4
    (1.0, 0.0),  # 5
    _arc(90.0, 2.0),  # 6
    _arc(-45.0, 3.0),  # 7
    _arc(45.0, 3.0),  # 8
    (22.381088546746764, 0.0),  # 9  longest straight
    _arc(180.0, 1.5),  # 10 hairpin, the critical corner
    (2.0, 0.0),  # 11
    _arc(-90.0, 2.0),  # 12
    _arc(60.0, 3.0),  # 13
    _arc(-60.0, 3.0),  # 14
    _arc(90.0, 2.5),  # 15
)
"""``(length [m], curvature [1/m])`` of each segment of the default track."""

PAPER80_HALF_WIDTH = 0.75  # m, from the paper


def track_from_segments(
    lengths: Sequence[float],
    curvatures: Sequence[float],
    half_width: float = 0.75,
    name: str = "user",
    closure_tol: float = 1e-6,
) -> Track:
    """Track from segment lengths ``(S,)`` [m] and curvatures ``(S,)`` [1/m].

    Starts at the origin heading +X. Raises ``ValueError`` if a length is not
    positive or the loop does not close to ``closure_tol`` (m and rad).
    """
    return Track.from_segments(lengths, curvatures, half_width, name, closure_tol)


def paper80() -> Track:
    """The project's default 80.48 m track (SPEC section 2)."""
    lengths, curvatures = zip(*PAPER80_SEGMENTS, strict=True)
    return track_from_segments(lengths, curvatures, PAPER80_HALF_WIDTH, name="paper80")


def _segment(entry: Mapping, i: int) -> tuple[float, float]:
    keys = set(entry)
    if {"radius", "angle_deg"} <= keys and "length" not in keys:
        radius = float(entry["radius"])
        if not radius > 0.0:
            raise ValueError(f"segment {i}: radius must be positive, got {radius}")
        return _arc(float(entry["angle_deg"]), radius)
    if "length" in keys and keys <= {"length", "curvature"}:
        return float(entry["length"]), float(entry.get("curvature", 0.0))
    raise ValueError(
        f"segment {i}: give either 'length' (+ optional 'curvature') or "
        f"'radius' + 'angle_deg', got keys {sorted(keys)}"
    )


def track_from_dict(spec: Mapping, default_name: str = "user") -> Track:
    """Track from a mapping ``{"name", "half_width", "segments": [...]}`` (see module doc).

    A top-level ``"track"`` table is unwrapped, so a study's config can nest it.
    """
    if "track" in spec and isinstance(spec["track"], Mapping):
        spec = spec["track"]
    segments = spec.get("segments")
    if not segments:
        raise ValueError("track definition needs a non-empty 'segments' list")
    pairs = [_segment(entry, i) for i, entry in enumerate(segments)]
    return track_from_segments(
        [p[0] for p in pairs],
        [p[1] for p in pairs],
        half_width=float(spec.get("half_width", 0.75)),
        name=str(spec.get("name", default_name)),
        closure_tol=float(spec.get("closure_tol", 1e-6)),
    )


STADIUM = {
    "name": "stadium",
    "half_width": 0.75,
    "segments": [{"length": 4.0}, {"radius": 1.5, "angle_deg": 180.0},
                 {"length": 4.0}, {"radius": 1.5, "angle_deg": 180.0}],
}  # fmt: skip


def stadium() -> Track:
    """A 17.4 m stadium (4 m straights, half circles of radius 1.5 m): short laps for quick
    studies, tests and notebooks."""
    return track_from_dict(STADIUM)


_NAMED = {"paper80": paper80, "stadium": stadium}
NAMED_TRACKS = tuple(_NAMED)


def load_track(name_or_path: str | Path) -> Track:
    """A named track (``"paper80"``) or one read from a ``.toml`` file."""
    key = str(name_or_path)
    if key in _NAMED:
        return _NAMED[key]()
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.is_file():
        with path.open("rb") as f:
            return track_from_dict(tomllib.load(f), default_name=path.stem)
    raise ValueError(f"unknown track {key!r}: use one of {sorted(_NAMED)} or a .toml file path")
