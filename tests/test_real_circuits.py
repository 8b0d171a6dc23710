"""The real-circuit study's corner finder (studies/real_circuits.py) on tracks whose corners
are known in closed form."""

import math

import numpy as np
import pytest

from jaxdrift.track import stadium, track_from_segments


@pytest.fixture(scope="module")
def rc():
    from stand_in import study_script

    return study_script("real_circuits")


def test_the_stadium_has_two_hairpins_where_its_half_circles_are(rc):
    tr = stadium()
    cs = rc.corners(tr)
    half = math.pi * 1.5
    assert len(cs) == 2
    L, ds = float(tr.length), float(tr.length) / 8000
    for (a, b, r), start in zip(cs, (4.0, 8.0 + half), strict=True):
        assert abs(a - start) <= ds and abs(b - (start + half)) <= 2 * ds
        assert r == pytest.approx(1.5, rel=1e-9) and rc.kind_of(r) == "hairpin"
    s = np.array([1.0, 5.0, 4.0 + half + 1.0, 9.0 + half, L - 0.5])  # the last: corner 2
    assert rc.corner_of(s, cs, L).tolist() == [-1, 0, -1, 1, 1]


def test_corners_closer_than_the_gap_are_one(rc):
    """A rounded rectangle (sides 4 and 1 m, quarter arcs of 3 m radius): each end's two
    quarters, 1 m apart, are one medium corner with gap = 2 m, two with gap = 0.5 m."""
    q = 0.5 * math.pi * 3.0
    tr = track_from_segments([4.0, q, 1.0, q, 4.0, q, 1.0, q], [0, 1 / 3, 0, 1 / 3] * 2)
    joined, apart = rc.corners(tr), rc.corners(tr, gap=0.5)
    assert len(joined) == 2 and len(apart) == 4
    assert [rc.kind_of(r) for _, _, r in joined] == ["medium", "medium"]
    assert joined[0][1] - joined[0][0] == pytest.approx(2 * q + 1.0, abs=0.01)
    # the start line inside a corner: the run across it is still one corner
    shifted = track_from_segments(
        [0.5 * q, 1.0, q, 4.0, q, 1.0, q, 4.0, 0.5 * q],
        [1 / 3, 0, 1 / 3, 0, 1 / 3, 0, 1 / 3, 0, 1 / 3],
    )
    cs = rc.corners(shifted)
    assert len(cs) == 2 and cs[0][1] < cs[0][0]  # the first wraps across the line
