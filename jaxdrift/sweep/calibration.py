"""What an instance-step costs on this machine, measured by the studies that ran here.

Every chunk records the instance-steps it drove and the seconds it took
(``chunk_run`` in its file). After a study, those figures are kept per backend, horizon
``N`` and batch width (lanes) in ``step_cost.json`` beside the compilation cache, and the
next estimate reads them (:func:`step_cost`): the cost a worker saw, with the other
workers busy beside it and the first chunk's compilation included, as a user will see it.

Where this machine has no figure for the case, the nearest measured one is scaled by the
batch-width curve of docs/benchmarks.md (per instance-step ~ ``a + b / B``: 2.38, 0.95
and 0.73 ms at B = 1, 8, 64 on one process) and linearly in ``N``; with nothing measured
at all, the documented figure for the backend (``jobs.STEP_COST_S``) is scaled the same way.

The file decides whether a long study starts unasked, so it is read as untrusted input:
it is ignored (with a warning) where another user wrote it or could replace it (the
caches' rule, :func:`jaxdrift.storage.cache.check_cache_file`), and each figure is kept
only when it is a number of seconds in [:data:`MIN_STEP_S`, :data:`MAX_STEP_S`]; the others
are ignored with a warning that names the entry. It is written private (0600).
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from pathlib import Path

KEEP = 24  # measurements kept per case (the newest)
_A, _B = 0.746, 1.634  # ms per instance-step ~ a + b / B, one process (docs/benchmarks.md)
README_B, README_N = 16, 25  # the case jobs.STEP_COST_S describes


def _width_factor(B: int) -> float:
    return _A + _B / max(int(B), 1)


ENV = "JAXDRIFT_CALIBRATION"  # a file to use instead, or "off"


def calibration_file() -> Path | None:
    """``step_cost.json`` beside the compilation cache (None where the cache is off);
    ``JAXDRIFT_CALIBRATION`` names another file, or ``off``."""
    from jaxdrift.storage.cache import default_cache_dir

    env = os.environ.get(ENV)
    if env:
        return None if env.lower() == "off" else Path(env)
    cache = default_cache_dir()
    return None if cache is None else Path(cache).parent / "step_cost.json"


def _key(backend: str, N: int, B: int) -> str:
    return f"{backend}|N={int(N)}|B={int(B)}"


_KEY = re.compile(r"^(\w+)\|N=([1-9]\d*)\|B=([1-9]\d*)$")
# Plausible seconds per instance-step: the fastest measured here is the fused step's 0.26 ms
# (B = 256, docs/benchmarks.md), the slowest clarabel's ~7 ms at B = 1. A tenth of the one
# and 140 times the other leave room for faster and slower machines; a figure outside is a
# damaged or planted file (a cost of 0 made a 6-hour sweep start unasked as "28 s").
MIN_STEP_S, MAX_STEP_S = 2e-5, 1.0
ALLOWED = f"seconds per instance-step, a number in [{MIN_STEP_S:g}, {MAX_STEP_S:g}]"


def _warn(message: str) -> None:
    print(f"jaxdrift: warning: {message}", file=sys.stderr)


def _quiet(message: str) -> None:
    pass


def _plausible(value) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and MIN_STEP_S <= value <= MAX_STEP_S
    )


def _shown(value) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def clean(data, where: str = "step_cost.json", warn=_warn) -> dict:
    """The entries of ``data`` that are figures of this module: ``backend|N=..|B=..`` ->
    a list of plausible costs (:data:`ALLOWED`). The rest is left out, each with one line
    to ``warn`` that names ``where`` and the entry."""
    if not isinstance(data, dict):
        warn(
            f"{where}: expected an object of 'backend|N=..|B=..' -> [{ALLOWED}], got "
            f"{_shown(data)}; ignored"
        )
        return {}
    out = {}
    for key, costs in data.items():
        if not _KEY.match(str(key)):
            warn(f"{where}: entry {_shown(key)} is not 'backend|N=<int>|B=<int>'; ignored")
            continue
        if not isinstance(costs, list):
            warn(
                f"{where}: entry {key!r} is {_shown(costs)}; allowed: a list of {ALLOWED}; ignored"
            )
            continue
        good = [float(v) for v in costs if _plausible(v)]
        if len(good) < len(costs):
            bad = next(v for v in costs if not _plausible(v))
            warn(
                f"{where}: entry {key!r}: {len(costs) - len(good)} of {len(costs)} figures "
                f"ignored (e.g. {_shown(bad)}); allowed: {ALLOWED}"
            )
        if good:
            out[key] = good
    return out


def load(path: Path | None = None, warn=_warn) -> dict:
    """The plausible figures of ``path`` (default :func:`calibration_file`), or ``{}``: for
    a missing file silently, and with a line to ``warn`` for one that does not parse, or
    that another user wrote or could replace (it is then not read at all)."""
    from jaxdrift.storage.cache import CacheDirError, check_cache_file

    path = calibration_file() if path is None else path
    if path is None or not Path(path).exists():
        return {}
    try:
        check_cache_file(str(path), "step cost file", ENV)
        data = json.loads(Path(path).read_text())
    except CacheDirError as err:
        warn(f"{err}; ignored")
        return {}
    except (OSError, ValueError) as err:  # UnicodeDecodeError is a ValueError
        why = err.strerror if isinstance(err, OSError) else str(err).split(":")[0]
        warn(f"{path}: not a JSON file of step costs ({why}); ignored")
        return {}
    return clean(data, str(path), warn)


def record(runs: dict, backend: str, cases: dict, path: Path | None = None) -> None:
    """Keep the per-instance-step cost of each chunk in ``runs`` (chunk index -> its
    ``chunk_run``) under ``cases[index]`` = ``(N, batch width)`` (:func:`case_of`). Never
    raises: a calibration that cannot be written only makes the next estimate less sure."""
    from jaxdrift.storage.cache import CacheDirError, check_above, make_folders

    path = calibration_file() if path is None else path
    if path is None:
        return
    path = Path(path)
    data = load(path, warn=_quiet)  # the estimate before the study has said what it left out
    for index, run in runs.items():
        try:
            steps, seconds = float(run.get("steps", 0)), float(run.get("seconds", 0.0))
        except (AttributeError, TypeError, ValueError):
            continue
        if steps > 0 and _plausible(seconds / steps) and index in cases:
            costs = data.setdefault(_key(backend, *cases[index]), [])
            costs.append(seconds / steps)
            del costs[:-KEEP]
    try:
        from jaxdrift.storage import store

        make_folders(str(path.parent), 0o700)
        # Not where another user could put their own file in its place (a file of theirs
        # at the name is replaced: the folder is ours).
        check_above(str(path), f"step cost file {path}", f"set {ENV}=FILE", kind="file")
        store.save_text(json.dumps(data, indent=1, sort_keys=True), path, mode=0o600)
    except (OSError, CacheDirError):
        pass


def step_cost(backend: str, N: int, B: int, default_s: float, data: dict | None = None):
    """``(seconds per instance-step on one worker, where the figure comes from)``."""
    data = load() if data is None else clean(data, warn=_quiet)  # never trusted as given
    exact = data.get(_key(backend, N, B))
    if exact:
        costs = sorted(exact)
        return costs[len(costs) // 2], f"measured here ({len(costs)} chunks)"
    near = []
    for key, costs in data.items():
        b, n, w = _KEY.match(key).groups()
        n, w = int(n), int(w)
        if b == backend and costs:
            near.append((abs(n - N) / max(N, 1) + abs(w - B) / max(B, 1), n, w, costs))
    if near:
        _, n, w, costs = min(near)
        med = sorted(costs)[len(costs) // 2]
        scaled = med * _width_factor(B) / _width_factor(w) * N / n
        return scaled, f"scaled from N = {n}, B = {w} measured here"
    scaled = default_s * _width_factor(B) / _width_factor(README_B) * N / README_N
    return scaled, "from the timings in docs/benchmarks.md"


def case_of(task) -> tuple[int, int]:
    """``(N, batch width)`` of a chunk task (``N`` swept or fixed, lanes or instances)."""
    from jaxdrift.params import ControllerParams

    if "controller.N" in task.names:
        N = task.values[0][task.names.index("controller.N")]
    else:
        N = task.controller.get("N", ControllerParams().N)
    return int(N), int(task.slots or len(task.instances))


__all__ = ["calibration_file", "case_of", "clean", "load", "record", "step_cost"]
