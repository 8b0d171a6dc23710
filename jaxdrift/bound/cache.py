"""Minimum-time solutions cached on disk, keyed by what determines them.

The key hashes the track's geometry and friction map (not its name), every vehicle
constant, the limits taken from ``ControllerParams``, the mesh and solver settings and
:data:`FORMULATION`, which changes whenever the transcription does. Floats enter as
``float.hex`` so equal numbers give equal keys and nothing is lost to printing.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from jaxdrift.storage import store
from jaxdrift.storage.cache import secure_cache_dir

CACHE_ENV = "JAXDRIFT_BOUND_CACHE"
# Bump when the NLP changes in a way that changes its solution.
FORMULATION = "ms-arclength-zoh-1"
LIMIT_FIELDS = ("delta_max", "ddelta_max", "a_d_max", "a_b_max", "v_max", "beta_max", "r_max")


def default_cache_dir() -> Path | None:
    """``$JAXDRIFT_BOUND_CACHE`` (``off`` disables), else ``~/.cache/jaxdrift/bound``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return None if env.lower() == "off" else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxdrift" / "bound"


def _floats(a) -> list[str]:
    return [float(v).hex() for v in np.asarray(a, dtype=np.float64).ravel()]


def case_key(track, vehicle: dict, cp, options: dict) -> str:
    """Hex SHA-256 of the content that fixes one minimum-time solution."""
    content = {
        "formulation": FORMULATION,
        "track": {name: _floats(getattr(track, name)) for name in track.defining_leaves()},
        "vehicle": {k: float(v).hex() for k, v in sorted(vehicle.items())},
        "limits": {k: float(np.asarray(getattr(cp, k))).hex() for k in LIMIT_FIELDS},
        "options": {k: (float(v).hex() if isinstance(v, float) else v)
                    for k, v in sorted(options.items())},
    }  # fmt: skip
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def checked(cache_dir: Path | None) -> Path | None:
    """``cache_dir`` created private (0700) and refused
    (:class:`~jaxdrift.storage.cache.CacheDirError`) where another user could write it or
    replace it: an entry planted there would be read back as a bound."""
    if cache_dir is None:
        return None
    secure_cache_dir(str(cache_dir), what="bound cache", env=CACHE_ENV)
    return Path(cache_dir)


def load(key: str, cache_dir: Path | None):
    """The cached Dataset for ``key``, or None (also for an entry that does not open or
    fails the checksum stored with it: it is solved again and overwritten)."""
    cache_dir = checked(cache_dir)
    if cache_dir is None:
        return None
    path = cache_dir / f"{key}.nc"
    if not path.is_file():
        return None
    try:
        ds = store.load_dataset(path)
    except (OSError, ValueError):
        return None
    return ds if store.checksum_problem(ds) is None else None


def save(key: str, ds, cache_dir: Path | None) -> Path | None:
    """Store ``ds`` under ``key`` with the checksum of its data (atomically, see
    ``store.save_checked``)."""
    cache_dir = checked(cache_dir)
    if cache_dir is None:
        return None
    return store.save_checked(ds, cache_dir / f"{key}.nc")
