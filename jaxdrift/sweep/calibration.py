"""What an instance-step costs on this machine, measured by the studies that ran here.

Every chunk records the instance-steps it drove and the seconds it took
(``chunk_run`` in its file). After a study, those figures are kept per backend, horizon
``N`` and batch width (lanes) in ``step_cost.json`` beside the compilation cache, and the
next estimate reads them (:func:`step_cost`): the cost a worker saw, with the other
workers busy beside it and the first chunk's compilation included, as a user will see it.

Where this machine has no figure for the case, the nearest measured one is scaled by the
batch-width curve of README "Benchmarks" (per instance-step ~ ``a + b / B``: 2.38, 0.95
and 0.73 ms at B = 1, 8, 64 on one process) and linearly in ``N``; with nothing measured
at all, the README's figure for the backend (``jobs.STEP_COST_S``) is scaled the same way.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

KEEP = 24  # measurements kept per case (the newest)
_A, _B = 0.746, 1.634  # ms per instance-step ~ a + b / B, one process (README "Benchmarks")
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


def load(path: Path | None = None) -> dict:
    path = calibration_file() if path is None else path
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, TypeError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def record(runs: dict, backend: str, cases: dict, path: Path | None = None) -> None:
    """Keep the per-instance-step cost of each chunk in ``runs`` (chunk index -> its
    ``chunk_run``) under ``cases[index]`` = ``(N, batch width)`` (:func:`case_of`). Never
    raises: a calibration that cannot be written only makes the next estimate less sure."""
    path = calibration_file() if path is None else path
    if path is None:
        return
    data = load(path)
    for index, run in runs.items():
        steps, seconds = run.get("steps", 0), run.get("seconds", 0.0)
        if steps > 0 and seconds > 0 and index in cases:
            costs = data.setdefault(_key(backend, *cases[index]), [])
            costs.append(seconds / steps)
            del costs[:-KEEP]
    try:
        from jaxdrift.storage import store

        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        store.save_text(json.dumps(data, indent=1, sort_keys=True), path)
    except OSError:
        pass


def step_cost(backend: str, N: int, B: int, default_s: float, data: dict | None = None):
    """``(seconds per instance-step on one worker, where the figure comes from)``."""
    data = load() if data is None else data
    exact = data.get(_key(backend, N, B))
    if exact:
        costs = sorted(exact)
        return costs[len(costs) // 2], f"measured here ({len(costs)} chunks)"
    near = []
    for key, costs in data.items():
        try:
            b, n, w = key.split("|")
            n, w = int(n[2:]), int(w[2:])
        except ValueError:
            continue
        if b == backend and costs:
            near.append((abs(n - N) / max(N, 1) + abs(w - B) / max(B, 1), n, w, costs))
    if near:
        _, n, w, costs = min(near)
        med = sorted(costs)[len(costs) // 2]
        scaled = med * _width_factor(B) / _width_factor(w) * N / n
        return scaled, f"scaled from N = {n}, B = {w} measured here"
    scaled = default_s * _width_factor(B) / _width_factor(README_B) * N / README_N
    return scaled, "from the timings in README 'Benchmarks'"


def case_of(task) -> tuple[int, int]:
    """``(N, batch width)`` of a chunk task (``N`` swept or fixed, lanes or instances)."""
    from jaxdrift.params import ControllerParams

    if "controller.N" in task.names:
        N = task.values[0][task.names.index("controller.N")]
    else:
        N = task.controller.get("N", ControllerParams().N)
    return int(N), int(task.slots or len(task.instances))


__all__ = ["calibration_file", "case_of", "load", "record", "step_cost"]
