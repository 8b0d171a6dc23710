"""The one place that writes files: datasets, tables and figures.

Datasets and text are written atomically: the bytes go to a temporary file beside the
target (``.NAME.PID.HEX.tmp``), which is renamed into place, so a reader never sees a
half-written file and a failed write leaves the previous file as it was. A NetCDF file is
first made in memory: HDF5 writing straight into a file system that runs full crashed the
process (a segfault, no message), while a plain write of ready bytes fails with ``ENOSPC``
like any other, and its size is known before the first byte, so a full disk is named
before anything is written.
"""

from __future__ import annotations

import errno
import os
import re
import uuid
from pathlib import Path

TMP_SUFFIX = ".tmp"
_TMP_NAME = re.compile(r"^\..+\.\d+\.[0-9a-f]{8}\.tmp$")  # what save_bytes names them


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


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def free_bytes(folder: str | Path) -> int:
    """Bytes this user may still write in ``folder``'s file system."""
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


def save_bytes(data: bytes | memoryview, path: str | Path) -> Path:
    """Write ``data`` to ``path`` atomically (parents created).

    Raises:
        OSError: ``ENOSPC`` naming the bytes needed and free when they do not fit (nothing
            is written then); any other write error as it came, with the temporary file
            removed and a file already at ``path`` untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    size = memoryview(data).nbytes
    free = free_bytes(path.parent)
    if size > free:
        raise OSError(errno.ENOSPC, f"No space left on device: {_mb(size)} needed, "
                      f"{_mb(free)} free", str(path))  # fmt: skip
    # Same folder, so the rename stays on one file system and is atomic.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}{TMP_SUFFIX}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_text(text: str, path: str | Path) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`save_bytes`)."""
    return save_bytes(text.encode(), path)


def save_dataset(ds, path: str | Path) -> Path:
    """Write an ``xarray.Dataset`` as NetCDF-4 (h5netcdf engine), atomically.

    Made in memory first, then written by :func:`save_bytes`: a full disk is an ``OSError``
    naming the space needed, an existing file at ``path`` stays intact, and no temporary
    file stays behind.
    """
    return save_bytes(_netcdf_bytes(ds), path)


def _netcdf_bytes(ds) -> memoryview:
    try:
        import dask
    except ImportError:
        return ds.to_netcdf(engine="h5netcdf")
    # In a Dask worker xarray guards a write with a cluster-wide lock named after its
    # target, and the scheduler knows no lock for an in-memory target (RuntimeError). This
    # target is private to the call, so a lock of this process is enough.
    with dask.config.set(scheduler="synchronous"):
        return ds.to_netcdf(engine="h5netcdf")


def remove_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files a write killed mid-way left in ``folder``; returns them.

    Only for a folder no one else writes into at the time (a study holds its lock).
    """
    gone = []
    for tmp in Path(folder).glob(f".*{TMP_SUFFIX}"):
        if _TMP_NAME.match(tmp.name) and tmp.is_file():
            tmp.unlink(missing_ok=True)
            gone.append(tmp)
    return gone


def remove(paths) -> None:
    """Delete files (those that are gone already are fine)."""
    for path in paths:
        Path(path).unlink(missing_ok=True)


def remove_folder(folder: str | Path) -> None:
    """Delete a folder of files written here (instance parts), and the folder itself."""
    folder = Path(folder)
    if folder.is_dir():
        remove(p for p in folder.iterdir() if p.is_file())
        folder.rmdir()


def load_dataset(path: str | Path):
    """Read a dataset written by ``save_dataset`` fully into memory (file closed after)."""
    import xarray as xr

    return xr.load_dataset(Path(path), engine="h5netcdf")


def load_attrs(path: str | Path) -> dict:
    """The global attributes of a NetCDF file, without reading its variables."""
    import h5netcdf

    with h5netcdf.File(Path(path), "r") as f:
        return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
