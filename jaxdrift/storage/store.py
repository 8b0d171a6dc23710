"""The one place that writes files: datasets, tables and figures.

Datasets and text are written atomically: the bytes go to a temporary file beside the
target (``.NAME.PID.HEX.tmp``), which is renamed into place, so a reader never sees a
half-written file and a failed write leaves the previous file as it was. A NetCDF file is
first made in memory: HDF5 writing straight into a file system that runs full crashed the
process (a segfault, no message), while a plain write of ready bytes fails with ``ENOSPC``
like any other, and its size is known before the first byte, so a full disk is named
before anything is written.

No write follows a symbolic link: the temporary file is created new, never opened through
a name someone planted, and the rename replaces a link at the target instead of writing
to the file it names. Folders are made writable by this user only, and one another user
could change is refused (:func:`folder_problem`).
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import tempfile
import uuid
from pathlib import Path

import numpy as np

from jaxdrift.storage.cache import CacheDirError, check_output_folder, make_folders

TMP_SUFFIX = ".tmp"
_TMP_NAME = re.compile(r"^\..+\.\d+\.[0-9a-f]{8}\.tmp$")  # what save_bytes names them


def save_figure(fig, stem: str | Path, formats=("png", "pdf"), dpi=150) -> list[Path]:
    """Write ``fig`` as ``stem.png`` and ``stem.pdf`` (parents created); returns the paths.

    Drawn in memory, then written by :func:`save_bytes`: a full disk is an ``OSError``
    naming the space needed (not an image library's traceback), and a figure is never
    left half-written."""
    import io

    stem = Path(stem)
    paths = []
    for ext in formats:
        path = stem.with_suffix("." + ext)
        buf = io.BytesIO()
        fig.savefig(buf, dpi=dpi, format=ext)
        save_bytes(buf.getbuffer(), path)
        paths.append(path)
    return paths


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def free_bytes(folder: str | Path) -> int:
    """Bytes this user may still write in ``folder``'s file system."""
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


# Folders made for results: readable by all, writable by this user only, whatever the umask
# (one the group could write would be refused by the rule of jaxdrift.storage.cache).
OUTPUT_MODE = 0o755


def folder_problem(folder: str | Path) -> str | None:
    """Why ``folder`` cannot hold this program's output (it is a file, the root of the
    file system, cannot be created or written, or another user could change it:
    :func:`jaxdrift.storage.cache.check_output_folder`), or None; it is created when
    missing (:data:`OUTPUT_MODE`)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        return f"{str(folder)!r} is a file, not a folder"
    if folder.resolve() == Path(folder.resolve().anchor):
        return f"{str(folder)!r} is the root of the file system; name a folder for the results"
    try:  # another user who can change it could redirect what is written there
        check_output_folder(folder, label=repr(str(folder)))
        make_folders(folder, OUTPUT_MODE)
        check_output_folder(folder, label=repr(str(folder)))
    except CacheDirError as err:
        return str(err)
    except OSError as err:
        return f"{str(folder)!r}: cannot create it ({err.strerror})"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"{str(folder)!r} is not writable"
    try:  # a permission check alone is blind to read-only mounts, /proc and the like
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        return f"{str(folder)!r} is not writable ({err.strerror or type(err).__name__})"
    return None


def save_bytes(data: bytes | memoryview, path: str | Path, mode: int = 0o666) -> Path:
    """Write ``data`` to ``path`` atomically (parents created, :data:`OUTPUT_MODE`).

    No link is followed: the temporary file is created new (``O_EXCL | O_NOFOLLOW``) and
    renamed over ``path``, which replaces a link found there rather than writing through
    it. ``mode``: the new file's permissions, less the umask.

    Raises:
        OSError: ``ENOSPC`` naming the bytes needed and free when they do not fit (nothing
            is written then); ``FileExistsError`` when something already sits at the
            temporary name (a planted link: left alone); any other write error as it came,
            with the temporary file removed and a file already at ``path`` untouched.
    """
    path = Path(path)
    make_folders(path.parent, OUTPUT_MODE)
    size = memoryview(data).nbytes
    free = free_bytes(path.parent)
    if size > free:
        raise OSError(
            errno.ENOSPC,
            f"No space left on device: {_mb(size)} needed, {_mb(free)} free",
            str(path),
        )
    # Same folder, so the rename stays on one file system and is atomic.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}{TMP_SUFFIX}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    try:
        with open(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_text(text: str, path: str | Path, mode: int = 0o666) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`save_bytes`)."""
    return save_bytes(text.encode(), path, mode)


def save_dataset(ds, path: str | Path) -> Path:
    """Write an ``xarray.Dataset`` as NetCDF-4 (h5netcdf engine), atomically.

    Made in memory first, then written by :func:`save_bytes`: a full disk is an ``OSError``
    naming the space needed, an existing file at ``path`` stays intact, and no temporary
    file stays behind.
    """
    return save_bytes(_netcdf_bytes(ds), path)


CHECKSUM_ATTR = "data_sha256"


def data_digest(ds) -> str:
    """SHA-256 (hex) of every variable of ``ds`` (data and coordinates): names, dims and
    values. NaNs are hashed as one canonical NaN and text as text, so that the digest of a
    Dataset and of its NetCDF file read back agree; attributes are not covered."""
    h = hashlib.sha256()
    for name in sorted(map(str, ds.variables)):
        var = ds.variables[name]
        a = np.asarray(var.values)
        h.update(f"{name}{var.dims}{a.shape}".encode())
        if a.dtype.kind in "OUS":
            h.update("\x1f".join(map(str, a.ravel().tolist())).encode())
            continue
        if a.dtype.kind in "fc":
            a = np.where(np.isnan(a), np.nan, a)  # one NaN, whatever its payload or sign
        h.update(a.dtype.str.encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def save_checked(ds, path: str | Path) -> Path:
    """:func:`save_dataset` with the digest of the data stored in the file
    (``attrs[CHECKSUM_ATTR]``), so a later reader can tell whether it changed since."""
    ds = ds.copy(deep=False)
    ds.attrs[CHECKSUM_ATTR] = data_digest(ds)
    return save_dataset(ds, path)


def checksum_problem(ds) -> str | None:
    """Why ``ds`` (read from a :func:`save_checked` file) fails its checksum, or None."""
    stored = ds.attrs.get(CHECKSUM_ATTR)
    if not stored:
        return "carries no checksum (written by an earlier version)"
    if data_digest(ds) != stored:
        return "does not match its checksum (its data changed after it was written)"
    return None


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
