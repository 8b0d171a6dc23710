"""Study progress moves inside a chunk: workers report finished laps, not just chunks."""

import numpy as np

from jaxdrift.sweep import progress as lap_progress
from jaxdrift.sweep.spec import parse_spec
from jaxdrift.sweep.study import run_study


def test_markers_round_trip_and_never_raise(tmp_path):
    chunk = tmp_path / "chunk_00000.nc"
    assert lap_progress.read(chunk) == 0.0
    lap_progress.write(chunk, 0.25)
    assert lap_progress.read(chunk) == 0.25
    lap_progress.write(chunk, 7.0)  # clipped: a share
    assert lap_progress.read(chunk) == 1.0
    lap_progress.clear(chunk)
    assert not lap_progress.marker_path(chunk).exists()
    lap_progress.write(tmp_path / "missing" / "chunk.nc", 0.5)  # unwritable: ignored


def test_a_study_reports_laps_from_inside_its_chunk_in_a_worker_process(tmp_path):
    """One chunk of two instances, three laps each, in a worker process: the callback sees
    laps finish one by one (more calls than chunks), counts never go down, and it ends at
    instance-laps in all; no marker is left behind."""
    spec = parse_spec({"name": "p", "kind": "sweep", "track": "stadium", "laps": 3,
                       "backend": "daqp", "scheduler": "processes", "workers": 1,
                       "chunk_size": 2, "bound": False, "output": str(tmp_path / "p"),
                       "sweep": {"mu": [0.6, 1.0]}})  # fmt: skip
    calls = []
    run_study(spec, progress=lambda done, total: calls.append((done, total)), log=lambda *a: None)
    done = np.array([c[0] for c in calls])
    assert {c[1] for c in calls} == {6}
    assert done[-1] == 6 and np.all(np.diff(done) > 0)
    inside = done[(done > 0) & (done < 6)]
    assert inside.size >= 2, calls  # laps counted before the chunk completed
    assert not list((tmp_path / "p" / "chunks").glob("*.progress"))
