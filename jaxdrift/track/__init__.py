"""Closed tracks: geometry services (:class:`Track`) and the track library."""

from jaxdrift.track.friction import describe_friction, friction_map_table
from jaxdrift.track.geometry import CLOSURE_TOL_MAX, Track
from jaxdrift.track.library import (
    NAMED_TRACKS,
    PAPER80_SEGMENTS,
    load_track,
    paper80,
    stadium,
    track_from_dict,
    track_from_segments,
)

__all__ = [
    "CLOSURE_TOL_MAX",
    "NAMED_TRACKS",
    "PAPER80_SEGMENTS",
    "Track",
    "describe_friction",
    "friction_map_table",
    "load_track",
    "paper80",
    "stadium",
    "track_from_dict",
    "track_from_segments",
]
