"""A study's identity: everything that changes its computed chunks, and nothing else.

A stored chunk may be reused only by a study that would compute the same bits. That is the
spec's simulation part (:meth:`~jaxdrift.sweep.spec.StudySpec.simulation_dict`), the
*contents* of its track (a track file edited between two runs is a different study, while
the same file reached by another path is not), and the versions of the packages whose
numerics the chunks depend on, with a digest of the engine's own source (an edited editable
install keeps its version number). The report part (name, kind, relabelling thresholds,
``[reachability]``) never reaches a chunk, so changing it only rewrites the report.

Each chunk file carries the digest of the identity it was computed under; the study folder
keeps the whole identity in ``identity.json``, so a refusal can say what changed.
"""

from __future__ import annotations

import hashlib
import json
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

from jaxdrift.storage.scope import numerics_scope

# Distribution that solves each backend's QPs (its version can change the bits); the
# structured backends' own solver is the engine's, their fallback is DAQP.
BACKEND_PACKAGES = {"clarabel": "clarabel", "daqp": "daqp", "piqp": "piqp", "structured": "daqp",
                    "structured_jit": "daqp"}  # fmt: skip


def track_digest(track) -> str:
    """SHA-256 (hex, 16 digits) of a track's segments, width and friction map, in float64."""
    h = hashlib.sha256()
    for name in track.defining_leaves():
        leaf = np.ascontiguousarray(np.asarray(getattr(track, name), dtype=np.float64))
        h.update(f"{name}{leaf.shape}".encode())
        h.update(leaf.tobytes())
    return h.hexdigest()[:16]


# Parts of the package that never reach a chunk: what reads, draws or reports stored results,
# the command line, and the bound (attached to results.nc at export, cached on its own key).
NOT_ENGINE = ("report", "plotting", "bound", "cli", "commands.py", "jobs.py", "api.py",
              "notebook_data.py", "__main__.py")  # fmt: skip


@lru_cache(maxsize=4)
def engine_digest(root: str | None = None) -> str:
    """SHA-256 (hex, 16 digits) of the engine's source files as installed (``root``: the
    package folder, default this one). An editable install keeps its version number
    while its code changes, so the version alone cannot tell two engines apart."""
    base = Path(root) if root else Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(base.rglob("*.py")):
        rel = path.relative_to(base)
        if rel.parts[0] in NOT_ENGINE:
            continue
        h.update(rel.as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def versions(backend: str) -> dict[str, str]:
    """Versions of the packages whose numerics a chunk depends on, the digest of the
    engine's own source (``jaxdrift_source``), and the CPU architecture and instruction set
    XLA compiles for (``machine``, ``isa``: :mod:`jaxdrift.storage.scope`), which decide
    last bits as much as versions do."""
    scope = numerics_scope()
    out = {"jaxdrift_source": engine_digest(), "machine": scope["machine"], "isa": scope["isa"]}
    for name in ("jaxdrift", "jax", "jaxlib", BACKEND_PACKAGES.get(backend, backend)):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def digest(simulation: dict) -> str:
    """A short stable digest of a simulation identity."""
    text = json.dumps(simulation, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def study_identity(spec, track, load_track=None) -> dict:
    """``{"simulation": ..., "report": ..., "digest": ...}`` of ``spec`` on ``track`` (the
    track it names, loaded); ``digest`` covers the simulation part only. A ``track`` sweep
    axis adds the digest of each swept track (``swept_tracks``, by value), loaded with
    ``load_track(name)`` (required then: this floor imports no track code)."""
    simulation = {**spec.simulation_dict(), "track": track_digest(track),
                  "versions": versions(spec.backend)}  # fmt: skip
    if "track" in spec.sweep:
        if load_track is None:
            raise ValueError("study_identity: a track axis needs load_track to digest them")
        simulation["swept_tracks"] = {v: track_digest(load_track(v)) for v in spec.sweep["track"]}
    return {"simulation": simulation, "report": spec.report_dict(), "digest": digest(simulation)}


def _short(value, width: int = 60) -> str:
    text = json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= width else text[: width - 3] + "..."


def changes(old: dict, new: dict, track: str = "", prefix: str = "") -> list[str]:
    """What differs between two identity parts, one short phrase per key (``track``: how
    to name the track whose contents changed)."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if a == b:
            continue
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict) and key != "sweep":
            out += changes(a, b, track, prefix=f"{name}.")
        elif key == "track" and not prefix:
            out.append(f"contents of track {track!r} (digest {a} -> {b})")
        else:
            out.append(f"{name}: {_short(a)} -> {_short(b)}")
    return out
