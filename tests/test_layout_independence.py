"""An instance's result does not depend on how the work was laid out: alone, at lane 0 and
at the last lane of a wide batch of other instances, in chunks of two sizes, in a lane
refilled after another instance, and recomputed by a resumed chunk, it gives the same bits
(every field of its lap book and record, its sample count, and every variable of its
Dataset: trajectories, forces, per-lap metrics, counters, status).

XLA on CPU rounds a vmapped computation otherwise at another batch shape (reductions, small
products, ``atan``; studies/benchmarks/layout_bits.py); the driver therefore runs every
phase on groups of ``LANE_WIDTH`` lanes (jaxdrift.qp.lanes). Stadium, 3 laps (two follower
laps and one MPC lap), DAQP; the fused step (structured_jit) is the slow variant.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.results import batch_dataset
from jaxdrift.sweep import chunk as chunk_module
from jaxdrift.sweep.chunk import simulate_chunk
from jaxdrift.track import stadium

CP = jaxdrift.ControllerParams()
LAPS = 3
MU = 0.9  # the instance followed through the layouts
OTHERS = tuple(float(m) for m in np.linspace(0.6, 1.2, 14))  # never 0.9 exactly
WIDE = 16  # two groups of lanes: lane 0 and the last lane sit at both ends of a group


@pytest.fixture(scope="module")
def track():
    return stadium()


def _run(track, mus, backend="daqp", **kw):
    return run_batch(
        jaxdrift.VehicleParams(mu=jnp.asarray(mus)), CP, track, n_laps=LAPS, backend=backend, **kw
    )


def _bits(a):
    a = np.asarray(a)
    return a.view(np.uint64) if a.dtype == np.float64 else a


def assert_same_lane(run, lane, ref, ref_lane=0):
    """Lane ``lane`` of ``run`` holds the bits of lane ``ref_lane`` of ``ref``."""
    n = int(ref.n_samples[ref_lane])
    assert int(run.n_samples[lane]) == n
    for name, a, b in zip(ref.book._fields, ref.book, run.book, strict=True):
        np.testing.assert_array_equal(_bits(b[lane]), _bits(a[ref_lane]), err_msg=f"book.{name}")
    for name, a, b in zip(ref.rec._fields, ref.rec, run.rec, strict=True):
        if a is None and b is None:  # a field the record does not keep (plans)
            continue
        np.testing.assert_array_equal(
            _bits(b[lane, :n]), _bits(a[ref_lane, :n]), err_msg=f"record.{name}"
        )


def assert_same_instance(ds, ref, instance=None):
    """Every data variable of one instance of ``ds`` has the bits of ``ref``'s (one
    instance); a wider Dataset's extra laps and steps are the other instances' padding."""
    one = ds.isel(instance=[0]) if instance is None else ds.sel(instance=[instance])
    at = {d: slice(0, ref.sizes[d]) for d in ("lap", "step")}
    assert not one["valid"].values.sum() - ref["valid"].values.sum()  # nothing valid beyond
    for name in ref.data_vars:
        b = one[name]
        a, b = ref[name].values, b.isel({d: at[d] for d in b.dims if d in at}).values
        np.testing.assert_array_equal(_bits(b), _bits(a), err_msg=name)


@pytest.fixture(scope="module")
def alone(track):
    return _run(track, [MU])


@pytest.fixture(scope="module")
def wide(track):
    """The instance at lane 0 and at the last lane of a batch of other instances."""
    return _run(track, [MU, *OTHERS, MU])


@pytest.fixture(scope="module")
def chunk_alone(track):
    return simulate_chunk(("mu",), [(MU,)], [2], track, LAPS, "daqp", {}, {})[0]


def test_lanes_of_a_wide_batch_give_the_instance_its_bits_alone(alone, wide):
    assert_same_lane(wide, 0, alone)
    assert_same_lane(wide, WIDE - 1, alone)


def test_a_lane_refilled_after_another_instance_gives_its_bits_alone(track, alone):
    run = _run(track, [OTHERS[0], MU], slots=1)  # MU starts when the first one is done
    assert int(run.n_samples[0]) and int(run.book.lap[0]) == LAPS
    assert_same_lane(run, 1, alone)


def test_chunks_of_two_sizes_give_the_same_dataset(track, chunk_alone):
    rows = [(OTHERS[0],), (OTHERS[-1],), (MU,)]
    ds, _ = simulate_chunk(("mu",), rows, [0, 1, 2], track, LAPS, "daqp", {}, {})
    assert_same_instance(ds, chunk_alone, instance=2)


def test_the_dataset_of_a_wide_batch_labels_each_lane_as_alone(track, wide, chunk_alone):
    ds = batch_dataset(
        wide, jaxdrift.VehicleParams(mu=jnp.asarray([MU, *OTHERS, MU])), CP, track, "be_lmpc"
    )
    assert_same_instance(ds, chunk_alone, instance=0)
    assert_same_instance(ds, chunk_alone, instance=WIDE - 1)


def test_a_resumed_chunk_recomputes_an_instance_with_its_bits(tmp_path, chunk_alone):
    """Continuous batching stores each instance as it finishes; a chunk interrupted after
    the first one runs the two left (in other lanes of a narrower batch) when resumed."""
    from jaxdrift.storage.store import load_dataset
    from jaxdrift.sweep.worker import ChunkTask, parts_folder, run_chunk

    task = ChunkTask(
        study="t",
        index=0,
        instances=(0, 1, 2),
        names=("mu",),
        values=((OTHERS[0],), (OTHERS[-1],), (MU,)),
        vehicle={},
        controller={},
        track="stadium",
        laps=LAPS,
        backend="daqp",
        max_lap_steps=3000,
        path=str(tmp_path / "chunk_00000.nc"),
        slots=2,
    )

    class Interrupted(Exception):
        pass

    real = chunk_module.simulate_chunk

    def stop_after_first(*args, on_instance=None, **kw):
        def keep(part):
            on_instance(part)
            raise Interrupted

        return real(*args, on_instance=keep, **kw)

    chunk_module.simulate_chunk = stop_after_first
    try:
        with pytest.raises(Interrupted):
            run_chunk(task)
    finally:
        chunk_module.simulate_chunk = real
    assert len(list(parts_folder(task.path).glob("instance_*.nc"))) == 1
    summary = run_chunk(task)
    assert summary["resumed_instances"] == 1
    assert_same_instance(load_dataset(task.path), chunk_alone, instance=2)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["structured_jit", "structured", "clarabel"])
def test_the_other_backends_give_an_instance_its_bits_alone(track, backend):
    """The fused step (one chunk per group of lanes), the structured host solver (its
    batch solver on groups of lanes) and Clarabel (one sparsity-pattern cache for every
    lane): alone, at both ends of a wide batch, refilled."""
    ref = _run(track, [MU], backend)
    wide = _run(track, [MU, *OTHERS[:8], MU], backend)
    assert_same_lane(wide, 0, ref)
    assert_same_lane(wide, 9, ref)
    refilled = _run(track, [OTHERS[0], MU], backend, slots=1)
    assert_same_lane(refilled, 1, ref)


def test_a_host_solver_is_handed_each_matrix_with_its_own_pattern():
    """Clarabel and PIQP take CSC matrices from one converter per backend, shared by the
    lanes of a batch: a pattern grown over earlier instances kept explicit zeros, which
    moved Clarabel's solution (1.9e-12 on a follower-run QP). Each conversion is now the
    matrix's own ``csc_matrix``, whatever was converted before."""
    import scipy.sparse as sp

    from jaxdrift.qp.problem import CscConverter

    rng = np.random.default_rng(0)
    M = rng.normal(size=(20, 30)) * (rng.random((20, 30)) < 0.3)
    fuller = np.where(M == 0, 1e-3, M)
    convert = CscConverter()
    convert(fuller)
    for got in (convert(M), CscConverter()(M)):
        want = sp.csc_matrix(M)
        assert got.nnz == np.count_nonzero(M)
        np.testing.assert_array_equal(got.indptr, want.indptr)
        np.testing.assert_array_equal(got.indices, want.indices)
        np.testing.assert_array_equal(_bits(got.data), _bits(want.data))


def test_workers_run_with_the_callers_instruction_set_cap(monkeypatch):
    """An ``--xla_cpu_max_isa`` cap changes results' last bits: a worker started for a study
    keeps the caller's XLA flags (they were replaced by the one-thread flags) and adds the
    one-thread flags it does not set."""
    from jaxdrift.sweep.worker import THREAD_ENV, worker_env

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX")
    flags = worker_env(None)["XLA_FLAGS"].split()
    assert flags[0] == "--xla_cpu_max_isa=AVX"
    assert set(THREAD_ENV["XLA_FLAGS"].split()) <= set(flags)


@pytest.mark.slow
def test_a_worker_and_this_process_give_the_same_bits(tmp_path, track):
    """A worker runs with the one-thread XLA flags (sweep.worker.THREAD_ENV), a serial study
    in this process without them: Eigen's threads moved the structured solver's results by
    3.8e-11 until the engine compiled with one Eigen thread everywhere (qp.lanes). At
    mu = 0.8 the stadium's MPC lap moves (0.9 happens to keep its bits)."""
    import os
    import subprocess
    import sys

    from jaxdrift.sweep.worker import worker_env

    code = (
        "import sys, numpy as np, jax.numpy as jnp, jaxdrift\n"
        "from jaxdrift.sim.driver import run_batch\nfrom jaxdrift.track import stadium\n"
        "r = run_batch(jaxdrift.VehicleParams(mu=jnp.asarray([0.8])), "
        f"jaxdrift.ControllerParams(), stadium(), n_laps={LAPS}, backend='structured_jit')\n"
        "np.savez(sys.argv[1], t=r.book.lap_time[0], X=r.rec.X[0])\n"
    )
    out = tmp_path / "worker.npz"
    env = {**os.environ, **worker_env(None), "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, "-c", code, str(out)], env=env, check=True, timeout=900)
    here = _run(track, [0.8], "structured_jit")
    there = np.load(out)
    np.testing.assert_array_equal(_bits(there["t"]), _bits(here.book.lap_time[0]))
    np.testing.assert_array_equal(_bits(there["X"]), _bits(here.rec.X[0]))
