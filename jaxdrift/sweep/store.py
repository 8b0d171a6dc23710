"""The one place that writes files: datasets, tables and figures."""

from __future__ import annotations

import os
import uuid
from pathlib import Path


def save_figure(fig, stem: str | Path, formats=("png", "pdf"), dpi=150) -> list[Path]:
    """Write ``fig`` as ``stem.png`` and ``stem.pdf`` (parents created); returns the paths."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in formats:
        path = stem.with_suffix("." + ext)
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    return paths


def save_text(text: str, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def save_dataset(ds, path: str | Path) -> Path:
    """Write an ``xarray.Dataset`` as NetCDF-4 (h5netcdf engine), atomically.

    The file is written next to ``path`` under a temporary name and renamed into place,
    so a reader never sees a half-written file and an interrupted write leaves no debris
    at ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Same folder, so the rename stays on one file system and is atomic.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        ds.to_netcdf(tmp, engine="h5netcdf")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_dataset(path: str | Path):
    """Read a dataset written by ``save_dataset`` fully into memory (file closed after)."""
    import xarray as xr

    return xr.load_dataset(Path(path), engine="h5netcdf")
