"""Named tracks and user tracks defined as data (segments, dicts, TOML files).

A user track is a mapping (a TOML file, or the same keys as a dict)::

    name = "stadium"             # optional (default: the file's stem)
    half_width = 0.75            # m, optional (default 0.75); below every corner radius
    closure_tol = 1e-6           # m and rad, optional; at most 1e-3
    [[segments]]
    length = 10.0                # m, a straight
    [[segments]]
    radius = 2.0                 # m; arcs may be given as radius + signed angle ...
    angle_deg = 180.0            # positive = left turn
    [[segments]]
    length = 10.0
    curvature = 0.0              # ... or as length + curvature [1/m]

    # Optional friction map mu(s) (jaxdrift.track.friction), s in [0, L] m:
    [[friction]]                 # a patch, repeatable; later patches win
    s_start = 58.0               # m; s_start > s_end crosses the start/finish line
    s_end = 68.0                 # m; 0 to L is the whole lap
    mu = 0.6
    [friction_profile]           # tabulated, linear and periodic in s; replaces the
    s = [0.0, 20.0, 40.0]        # base mu where no patch applies (m, strictly increasing)
    mu = [0.9, 0.7, 0.9]

    # Optional width profile (jaxdrift.track.width), instead of half_width:
    [width]                      # half-widths left and right of the centreline, linear
    s = [0.0, 30.0, 60.0]        # and periodic in s (m, strictly increasing)
    left = [0.75, 0.5, 0.9]      # m; on every arc the inner side stays below its radius
    right = [0.75, 0.6, 0.9]     # m

Arcs given by ``radius``/``angle_deg`` get their length as angle x radius in full
precision, which is what lets a hand-written loop close to round-off. Unknown keys, in
any table, are errors: a misspelt ``widht`` would otherwise be dropped without a word.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

from jaxdrift.track import friction as fr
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
    width=None,
) -> Track:
    """Track from segment lengths ``(S,)`` [m] and curvatures ``(S,)`` [1/m].

    Starts at the origin heading +X. ``width``: ``(s, left, right)`` knots and half-widths
    [m] instead of ``half_width``. Raises ``ValueError`` if a length is not positive, the
    loop does not close to ``closure_tol`` (m and rad), or a width is refused.
    """
    return Track.from_segments(lengths, curvatures, half_width, name, closure_tol, width)


def paper80() -> Track:
    """The project's default 80.48 m track (SPEC section 2)."""
    lengths, curvatures = zip(*PAPER80_SEGMENTS, strict=True)
    return track_from_segments(lengths, curvatures, PAPER80_HALF_WIDTH, name="paper80")


_TRACK_KEYS = {
    "name",
    "half_width",
    "closure_tol",
    "segments",
    "friction",
    "friction_profile",
    "width",
    "base",
}
_WIDTH_KEYS = ("s", "left", "right")
_PATCH_KEYS = ("s_start", "s_end", "mu")
_PROFILE_KEYS = ("s", "mu")


def _table(value, where: str) -> Mapping:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: expected a table of keys, got {value!r}")
    return value


def _number(table: Mapping, key: str, where: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}.{key} = {value!r} is not a number")
    return float(value)


def _unknown(table: Mapping, allowed, where: str) -> None:
    extra = sorted(set(table) - set(allowed))
    if extra:
        raise ValueError(f"{where}: unknown keys {extra}; allowed: {sorted(allowed)}")


def _lists(spec: Mapping, key: str, keys: tuple, need: str) -> tuple:
    """The lists of table ``spec[key]``, one per name of ``keys`` (all of them, no other)."""
    table = _table(spec[key], key)
    _unknown(table, keys, key)
    if set(table) != set(keys):
        raise ValueError(f"{key}: needs {need}")
    return tuple(table[k] for k in keys)


def _segment(entry, i: int) -> tuple[float, float]:
    where = f"segments[{i}]"
    keys = set(_table(entry, where))
    if keys == {"radius", "angle_deg"}:
        radius = _number(entry, "radius", where)
        if not radius > 0.0:
            raise ValueError(f"{where}: radius must be positive, got {radius}")
        return _arc(_number(entry, "angle_deg", where), radius)
    if "length" in keys and keys <= {"length", "curvature"}:
        curvature = _number(entry, "curvature", where) if "curvature" in keys else 0.0
        return _number(entry, "length", where), curvature
    raise ValueError(
        f"{where}: give either 'length' (+ optional 'curvature') or "
        f"'radius' + 'angle_deg', got keys {sorted(keys)}"
    )


def _patch(entry, i: int) -> tuple[float, float, float]:
    where = f"friction[{i}]"
    _unknown(_table(entry, where), _PATCH_KEYS, where)
    missing = [k for k in _PATCH_KEYS if k not in entry]
    if missing:
        raise ValueError(f"{where}: missing keys {missing}; a patch is s_start, s_end, mu")
    return tuple(_number(entry, k, where) for k in _PATCH_KEYS)


def track_from_dict(spec: Mapping, default_name: str = "user") -> Track:
    """Track from a mapping ``{"name", "half_width", "segments": [...], "friction": [...],
    "friction_profile": {...}}`` (see the module doc for every key and its unit).

    A top-level ``"track"`` table is unwrapped, so a study's config can nest it.

    Raises:
        ValueError: naming the key, for unknown keys, values that are not numbers, and
            everything :meth:`Track.from_segments` and :meth:`Track.with_friction` reject.
    """
    if "track" in spec and isinstance(spec["track"], Mapping):
        spec = spec["track"]
    _unknown(spec, _TRACK_KEYS, "track")
    if "base" in spec:
        # A named track's geometry with a friction map of this file's own (friction studies).
        base = spec["base"]
        if base not in _NAMED:
            raise ValueError(f"track: base = {base!r}; allowed: {', '.join(_NAMED)}")
        if {"segments", "half_width", "closure_tol", "width"} & set(spec):
            raise ValueError(
                "track: 'base' takes the named track's geometry; drop 'segments', "
                "'half_width', 'width' and 'closure_tol'"
            )
        geo = _NAMED[base]()
        track = type(geo)(
            **{
                **{f: getattr(geo, f) for f in geo.__dataclass_fields__},
                "name": str(spec.get("name", default_name)),
            }
        )
    else:
        segments = spec.get("segments")
        if not segments or not isinstance(segments, list | tuple):
            raise ValueError("track definition needs a non-empty 'segments' list")
        pairs = [_segment(entry, i) for i, entry in enumerate(segments)]
        width = None
        if "width" in spec:
            width = _lists(spec, "width", _WIDTH_KEYS, "the lists 's', 'left' and 'right' (m)")
            if "half_width" in spec:
                raise ValueError("track: give 'half_width' or a [width] profile, not both")
        track = track_from_segments(
            [p[0] for p in pairs],
            [p[1] for p in pairs],
            half_width=_number(spec, "half_width", "track") if "half_width" in spec else 0.75,
            name=str(spec.get("name", default_name)),
            closure_tol=_number(spec, "closure_tol", "track") if "closure_tol" in spec else 1e-6,
            width=width,
        )
    if "friction" not in spec and "friction_profile" not in spec:
        return track
    patches = spec.get("friction", [])
    if not isinstance(patches, list | tuple):
        raise ValueError("friction: expected a list of patches ([[friction]] tables)")
    profile = None
    if "friction_profile" in spec:
        profile = _lists(spec, "friction_profile", _PROFILE_KEYS, "both 's' and 'mu' lists")
    patches = [_patch(e, i) for i, e in enumerate(patches)]
    return fr.attach(track, patches, profile, labels=("friction", "friction_profile"))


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
    """A named track (``"paper80"``) or one read from a TOML file (see the module doc).

    Raises:
        ValueError: one line: ``'x' is neither a known track name (paper80, stadium) nor
            a file``; or, for a file, its path, then the line and column of a TOML syntax
            error or the key at fault.
    """
    key = str(name_or_path)
    if key in _NAMED:
        return _NAMED[key]()
    path = Path(name_or_path)
    if not path.is_file():
        what = "a directory, not a track file" if path.is_dir() else "neither a known track "
        if not path.is_dir():
            what += f"name ({', '.join(NAMED_TRACKS)}) nor a file"
        raise ValueError(f"{key!r} is {what}")
    try:
        with path.open("rb") as f:
            spec = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        # tomllib ends its message with "(at line L, column C)"; lead with the place.
        m = re.search(r"\(at line (\d+), column (\d+)\)$", str(e))
        msg = str(e)[: m.start()].rstrip() if m else str(e)
        at = f", line {m[1]}, column {m[2]}" if m else ""
        raise ValueError(f"track file {str(path)!r}{at}: invalid TOML: {msg}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"track file {str(path)!r} is not UTF-8 text: {e.reason}") from None
    try:
        return track_from_dict(spec, default_name=path.stem)
    except ValueError as e:
        raise ValueError(f"track file {str(path)!r}: {e}") from None
