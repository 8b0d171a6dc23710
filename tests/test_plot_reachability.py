"""The reachability arc-length map: straights (where v_grip is unbounded and R = 0 says
nothing) are masked, and the colour scale ends at the data's peak, not beyond it."""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import xarray as xr

import jaxdrift
from jaxdrift.plotting.reachability import plot_ratio_map_run, ratio_on_arc_grid

matplotlib.use("Agg")


def _rds(track, v):
    """Two laps at constant speeds ``v`` (m/s), sampled every 0.1 m over the whole lap."""
    s = np.linspace(0.0, float(track.length), 800)
    dims = ("lap", "step")
    return xr.Dataset(
        {
            "s": (dims, np.tile(s, (2, 1))),
            "v": (dims, np.outer(v, np.ones(s.size))),
            "valid": (dims, np.ones((2, s.size), bool)),
        },
        coords={"lap": [1, 2]},
        attrs={"mu": 0.6, "g": 9.81},
    )


def test_straights_are_masked_and_the_scale_ends_at_the_data():
    track = jaxdrift.paper80()
    rds = _rds(track, [1.0, 2.0])
    s, R = ratio_on_arc_grid(rds, track)
    straight = np.asarray(track.curvature(s)) == 0.0
    assert straight.any() and (~straight).any()
    assert np.isnan(R[:, straight]).all() and np.isfinite(R[:, ~straight]).all()
    fig, ax, art = plot_ratio_map_run(rds, track)
    top = float(np.nanmax(R))
    assert top < 1.0 and art["mesh"].norm.vmax == 1.0  # R = 1 stays on the bar
    assert art["mesh"].get_array().mask[..., straight].all()
    assert "straight" in art["straight"].get_label()
    plt.close(fig)
    # faster: the scale follows the data past 1
    _, R = ratio_on_arc_grid(_rds(track, [2.0, 4.0]), track)
    fig, ax, art = plot_ratio_map_run(_rds(track, [2.0, 4.0]), track)
    assert 1.0 < np.nanmax(R) <= art["mesh"].norm.vmax < np.nanmax(R) + 0.05
    plt.close(fig)
