"""The bound's further starts (issue 37): the relaxed steering-rate problem's lap tightened
back (``continuation``) and a 40 deg slide (``deep_sliding``), asked for by name."""

import numpy as np
import pytest

import jaxdrift
from jaxdrift.track import stadium

pytest.importorskip("casadi", reason='the bound extra: pip install -e ".[bound]"')

from jaxdrift.bound import min_time_lap  # noqa: E402
from jaxdrift.bound.multistart import (  # noqa: E402
    EXTRA_STARTS,
    RELAX_RATE,
    STARTS,
    multistart_lap,
    relaxed_rate,
)

COARSE = 60


def test_the_extra_starts_are_named_not_default():
    assert not set(EXTRA_STARTS) & set(STARTS)
    with pytest.raises(ValueError, match="continuation"):
        multistart_lap(stadium(), jaxdrift.VehicleParams(), starts=("bogus",))
    cp = jaxdrift.ControllerParams()
    assert float(relaxed_rate(cp).ddelta_max) == RELAX_RATE * float(cp.ddelta_max)
    assert float(relaxed_rate(cp).delta_max) == float(cp.delta_max)


@pytest.mark.slow  # three IPOPT solves on a coarse mesh
def test_the_continuation_start_solves_the_real_problem_from_the_relaxed_one(tmp_path):
    trk, vp, cp = stadium(), jaxdrift.VehicleParams(mu=0.8), jaxdrift.ControllerParams()
    ms = multistart_lap(
        trk,
        vp,
        n_mesh=COARSE,
        starts=("centreline", "continuation", "deep_sliding"),
        cache_dir=tmp_path,
    )
    a = ms.attrs
    assert a["starts"].split(";") == ["centreline", "continuation", "deep_sliding"]
    times, ok = np.asarray(a["start_lap_times_s"]), np.asarray(a["start_success"]) == 1
    assert ok.all() and a["lap_time_s"] == times.min()
    relaxed = min_time_lap(
        trk, vp, relaxed_rate(cp), n_mesh=COARSE, cache_dir=tmp_path, check_replay=False
    )
    # the relaxed problem is a relaxation: its optimum is no slower than any real lap
    assert float(relaxed.attrs["lap_time_s"]) <= times.min() + 1e-6
    # every start's lap keeps the real steering-rate limit (the ocp's rows, wrapping
    # across the start line), the best one included
    d, dt = np.asarray(ms["delta"]), np.asarray(ms["dt"])
    step = np.abs(np.roll(d, -1) - d)
    limit = float(cp.ddelta_max) * 0.5 * (dt + np.roll(dt, -1))
    assert np.all(step <= limit * (1 + 1e-6) + 1e-9)
