"""Chunks of different extents merge into a results file whose padding follows the schema
(NaN, False, -1, ''), never a fill a reader could mistake for data."""

import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.results import batch_dataset, fill_value, hand_run
from jaxdrift.sweep.run import combine_chunks
from jaxdrift.track import stadium


def _chunk(lengths, instance, mu):
    """A one-instance chunk Dataset of laps with the given sample counts."""
    track = stadium()
    L = float(track.length)
    K = sum(lengths) + 1
    starts = np.cumsum((0,) + tuple(lengths[:-1]))
    ends = starts + np.array(lengths)
    s = np.concatenate(
        [i * L + np.linspace(0, L, n, endpoint=False) for i, n in enumerate(lengths)]
        + [[len(lengths) * L]]
    )
    X = np.zeros((K, 6))
    X[:, 3] = 2.0
    run = hand_run(
        X=X,
        U=np.zeros((K, 2)),
        s_unwrapped=s,
        e_y=np.zeros(K),
        qp_status=np.zeros(K, int),
        mode=np.ones(K, int),
        lap_start=starts,
        lap_end=ends,
        lap_time=np.full(len(lengths), 5.0),
        accepted=np.ones(len(lengths), bool),
        reject=np.zeros(len(lengths), int),
        eta=np.zeros(len(lengths)),
    )
    vp = jaxdrift.VehicleParams(mu=mu)
    ds = batch_dataset(run, vp, jaxdrift.ControllerParams(), track, "be_lmpc")
    return ds.assign_coords(instance=[instance], mu=("instance", [mu]))


def test_merged_chunks_pad_every_variable_by_the_schema():
    short, long = _chunk((50, 40), 0, 0.6), _chunk((80, 120, 70), 1, 0.8)
    ds = combine_chunks([long, short])
    assert ds.sizes["lap"] == 3 and ds.sizes["step"] == 120
    assert ds.instance.values.tolist() == [0, 1]
    pad = ~ds.valid.isel(instance=0).values  # what instance 0 never had
    lap_pad = np.array([False, False, True])
    for name, var in ds.data_vars.items():
        dtype = short[name].dtype
        assert var.dtype == dtype, name  # never promoted (no NaN in an int)
        fill = fill_value(dtype)
        v = var.isel(instance=0).values
        if var.dims[1:] == ("lap", "step"):
            got = v[pad]
        elif var.dims[1:] == ("lap",):
            got = v[lap_pad]
        else:
            continue
        if isinstance(fill, float):
            assert np.isnan(got).all(), name
        else:
            assert (got == fill).all(), (name, got[:3])
    one = ds.isel(instance=0)
    assert list(one.event.values) == ["G", "G", ""] and not bool(one.accepted[2])
    assert int(one.n_steps[2]) == -1 and int(one.qp_status.min()) == -1
    assert not bool((one.sustained_drift | one.in_drift_set).values[pad].any())
    # a missing instance (a failed chunk) is padded the same way
    full = combine_chunks([long], n_instances=2)
    assert full.n_steps.dtype == np.int64 and (full.n_steps.isel(instance=0) == -1).all()
    assert (full.event.isel(instance=0) == "").all() and not full.valid.isel(instance=0).any()


@pytest.mark.parametrize("order", [(0.05, 0.6), (0.6, 0.05)])
def test_a_study_whose_instances_stop_early_reads_true_values_only(tmp_path, order):
    """The reported repro: mu = 0.05 stops after two laps, mu = 0.6 drives three."""
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.sweep.study import run_study

    spec = parse_spec(
        {
            "name": "lowmu",
            "kind": "sweep",
            "track": "stadium",
            "laps": 3,
            "output": str(tmp_path / "s"),
            "scheduler": "serial",
            "sweep": {"mu": list(order)},
        }
    )
    ds = run_study(spec, log=lambda *_: None)
    assert not bool((ds.valid & np.isnan(ds.X)).any())
    for flag in ("valid", "sustained_drift", "in_drift_set"):
        assert not bool((ds[flag] & np.isnan(ds.X)).any()), flag
    bad, good = ds.sel(mu=0.05), ds.sel(mu=0.6)
    assert int(bad.failure) == 3 and str(bad.failure_reason.values) == (
        "initial laps were not accepted"
    )
    assert int(good.failure) == 0 and str(good.failure_reason.values) == ""
    assert str(bad.event.values[2]) == "" and not bool(bad.accepted[2])
    assert int(bad.n_steps[2]) == -1 and int(ds.qp_status.min()) == -1 and int(ds.mode.min()) == -1
    assert "failed" not in ds.attrs  # per instance, never one instance's text for all
    assert ds.lap_time.dims == ("mu", "lap")  # swept dims first


def test_a_chunk_holding_other_swept_values_is_computed_again(tmp_path):
    """The same instance indices after the grid's axes were reordered are other instances:
    a stored chunk is trusted only if its swept values are the task's, value by value."""
    import xarray as xr

    from jaxdrift.storage import store
    from jaxdrift.sweep.study_parts import unsound
    from jaxdrift.sweep.worker import ChunkTask

    path = tmp_path / "chunk_00000.nc"
    ds = xr.Dataset(
        {"lap_time": (("instance", "lap"), np.ones((2, 3)))},
        coords={
            "instance": [0, 1],
            "mu": ("instance", [0.6, 0.6]),
            "method": ("instance", ["be_lmpc", "grip"]),
        },
        attrs={"study_identity": "abc"},
    )
    store.save_checked(ds, path)

    def task(names, values):
        return ChunkTask(
            study="s",
            index=0,
            instances=(0, 1),
            names=names,
            values=values,
            vehicle={},
            controller={},
            track="paper80",
            laps=3,
            backend="daqp",
            max_lap_steps=3000,
            path=str(path),
            cache_dir=None,
            model=None,
            detector={},
            model_friction="scalar",
            identity="abc",
            track_digest="",
        )

    assert unsound(task(("mu", "method"), ((0.6, "be_lmpc"), (0.6, "grip")))) is None
    why = unsound(task(("method", "mu"), (("be_lmpc", 0.6), ("be_lmpc", 0.8))))
    assert why == "holds method = ['be_lmpc', 'grip'], not ['be_lmpc', 'be_lmpc']"
    why = unsound(task(("mu", "method"), ((0.6, "be_lmpc"), (0.8, "grip"))))
    assert why == "holds mu = [0.6, 0.6], not [0.6, 0.8]"
