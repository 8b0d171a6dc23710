"""A stand-in for the engine in tests of a study's round loop: a chunk file with the
variables a boundary or band study reads, and the drift lap a rule gives each instance."""

import json

import numpy as np
import xarray as xr

from jaxdrift.storage import store


def write_chunk(task, first_drift_lap, laps: int = 6):
    """Store ``task``'s chunk (every instance answered, ``laps`` laps of 5 s) with
    ``first_drift_lap (n,)`` (-1: none), as a worker would; the summary run_chunk returns."""
    n = len(task.instances)
    ds = xr.Dataset(
        {
            "first_drift_lap": ("instance", np.asarray(first_drift_lap)),
            "failure": ("instance", np.zeros(n, int)),
            "laps_done": ("instance", np.full(n, laps)),
            "lap_time": (("instance", "lap"), np.full((n, laps), 5.0)),
            "valid": (("instance", "lap", "step"), np.ones((n, laps, 2), bool)),
        },
        coords={
            "instance": list(task.instances),
            "lap": np.arange(1, laps + 1),
            "step": [0, 1],
            **{m: ("instance", [r[j] for r in task.values]) for j, m in enumerate(task.names)},
        },
        attrs={"study_identity": task.identity, "chunk_run": json.dumps({"steps": 0})},
    )
    store.save_checked(ds, task.path)
    return {"index": task.index, "instances": list(task.instances)}


def column(task, name: str) -> np.ndarray:
    """The values of axis ``name`` over ``task``'s instances."""
    return np.array([r[task.names.index(name)] for r in task.values])


def load_shipped_spec(path, tmp_path):
    """``load_spec(path)`` for a study of ``studies/``; one whose track files are downloaded
    data (studies/tracks/real/, absent from a clone until ``real_circuits.py import``) is
    loaded from a copy in ``tmp_path`` beside stadium stand-ins of those files."""
    import shutil
    import tomllib
    from pathlib import Path

    from jaxdrift.sweep.spec import load_spec
    from jaxdrift.track import stadium
    from jaxdrift.track.importer import write_track

    path = Path(path)
    raw = tomllib.loads(path.read_text())
    files = [
        t
        for t in [raw.get("track"), *raw.get("sweep", {}).get("track", [])]
        if isinstance(t, str) and t.endswith(".toml")
    ]
    missing = [t for t in files if not (path.parent / t).is_file()]
    if not missing:
        return load_spec(path)
    copy = tmp_path / path.name
    shutil.copy(path, copy)
    for t in missing:
        (tmp_path / t).parent.mkdir(parents=True, exist_ok=True)
        write_track(stadium(), tmp_path / t, source="stand-in")
    return load_spec(copy)


def study_script(name: str):
    """The module of ``studies/<name>.py`` (a script, not a package), loaded from its file."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
