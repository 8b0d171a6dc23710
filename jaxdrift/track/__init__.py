"""Closed tracks: geometry services (:class:`Track`) and the track library."""

from jaxdrift.track.geometry import Track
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
    "NAMED_TRACKS",
    "PAPER80_SEGMENTS",
    "Track",
    "load_track",
    "paper80",
    "stadium",
    "track_from_dict",
    "track_from_segments",
]
