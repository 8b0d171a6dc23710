"""Spec keys of stop rules and of boundary studies, validated before any work.

A boundary study (``kind = "boundary"``) asks where a target crosses a level instead of
evaluating a dense grid::

    kind = "boundary"
    laps = 12
    stop = ["first_drift"]           # the default for drift targets: a drifted run is done
    [sweep]
    mu = {range = [0.4, 1.2]}        # a continuous axis (any namespace)
    lambda_x = {range = [0.0, 1.0]}
    method = ["be_lmpc"]             # discrete axes stay lists: one learner per value
    [boundary]
    target = "drift_within"          # drift_within | first_drift_lap | bound_ratio | reachability
    budget = 96                      # most instances per learner
    batch = 16                       # points per round (one batch; >= 2^ranges, the corners)
    resolution = {mu = 0.025, lambda_x = 0.1}
    # level = 0.5                    # the crossing sought (defaults per target)
    # lap = 12                       # bound_ratio / reachability: the lap read (default last)
    # method = "auto"                # auto | ksection (1-D) | adaptive

Targets (per instance; :func:`jaxdrift.analysis.boundary.targets` reads them from results):
``drift_within`` is 1 where an accepted lap drifts within ``laps`` (else 0, level 0.5);
``first_drift_lap`` is that lap, ``laps + 1`` where none (level ``laps + 0.5``);
``bound_ratio`` the lap time over the minimum-time bound at ``lap`` (level required);
``reachability`` R = v_att / v_grip at the critical corner on ``lap`` (level 1).

With ``replicates = K`` (and a ``[perturbation]``, as for a grid) a boundary study over one
range axis asks for the *band* where the probability of ``drift_within`` lies between two
levels (``band = [0.05, 0.95]``): each point is asked with ``start`` replicates (4) and
more only while its 95 % Wilson interval straddles a level and is wider than
``half_width`` (0.1), up to K; ``budget`` counts instances (point-replicates). See
:class:`~jaxdrift.sweep.boundary.BandSampler`.
"""

from __future__ import annotations

import math

from jaxdrift.sim import stop as stop_rules

TARGETS = ("drift_within", "first_drift_lap", "bound_ratio", "reachability")
METHODS = ("auto", "ksection", "adaptive")
BAND_KEYS = ("band", "half_width", "start")  # a replicated boundary study's (the band's)
_KEYS = ("target", "budget", "batch", "resolution", "level", "lap", "method", "ranges", *BAND_KEYS)
DEFAULT_BATCH = 16


def check_int(key, v, lo, hi, err):
    """``v`` if it is an integer in ``[lo, hi]`` (not a bool), else ``err`` naming ``key``."""
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise err(f"{key} = {v!r}; allowed: integer in [{lo}, {hi}]")
    return v


def check_number(key, v, err):
    """``v`` as a float if it is a finite number (not a bool), else ``err`` naming ``key``."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise err(f"{key} = {v!r}; expected a finite number")
    return float(v)


def stop_keys(data: dict, err):
    """``(stop rules, settle_tol, slots)`` from a spec mapping (see :mod:`jaxdrift.sim.stop`)."""
    raw = data.get("stop", "budget")
    if raw == "budget" and data.get("kind") == "boundary" and "stop" not in data:
        target = (data.get("boundary") or {}).get("target")
        raw = ["first_drift"] if target in ("drift_within", "first_drift_lap") else "budget"
    try:
        rules = stop_rules.parse_rules(raw)
        tol = stop_rules.check_settle_tol(data.get("settle_tol", stop_rules.DEFAULT_SETTLE_TOL))
    except ValueError as e:
        raise err(str(e)) from None
    slots = data.get("slots")
    if slots is not None:
        check_int("slots", slots, 1, 4096, err)
    return rules, tol, slots


def parse_boundary(data: dict, sweep_raw: dict, laps: int, err):
    """Split ``[sweep]`` into discrete axes (returned) and ranges, and validate
    ``[boundary]``; returns ``(discrete sweep, boundary dict)``."""
    from jaxdrift.sweep.axes import AxisError, check_values, parse_axis

    if data.get("kind") != "boundary":
        raise err('[boundary] belongs to kind = "boundary"')
    raw = data.get("boundary")
    if not isinstance(raw, dict):
        raise err('kind = "boundary" needs a [boundary] table (target, budget, resolution)')
    for k in raw:
        if k not in _KEYS:
            raise err(f"[boundary] unknown key {k!r}; allowed: {', '.join(_KEYS)}")
    discrete, ranges = {}, {}
    # A resolved spec (spec.json) keeps the ranges in [boundary]; read them as [sweep]'s.
    resolved = raw.get("ranges", {})
    if not isinstance(resolved, dict):
        raise err("boundary.ranges: expected a table {axis = [a, b]}")
    sweep_raw = {**{k: {"range": v} for k, v in resolved.items()}, **sweep_raw}
    for name, v in sweep_raw.items():
        if isinstance(v, dict) and "range" in v:
            if set(v) != {"range"}:
                raise err(f"sweep.{name}: a continuous axis is {{range = [a, b]}}")
            r = v["range"]
            if not (isinstance(r, list) and len(r) == 2):
                raise err(f"sweep.{name}.range: expected [a, b]")
            a, b = (check_number(f"sweep.{name}.range", x, err) for x in r)
            if not a < b:
                raise err(f"sweep.{name}.range = [{a:g}, {b:g}]: needs a < b")
            try:
                ax = parse_axis(name)
                if ax.static or ax.target in ("method", "track", "model_friction"):
                    raise err(f"sweep.{name}: a range needs a continuous axis, not {name!r}")
                check_values(name, [a, b])
            except AxisError as e:
                raise err(f"sweep.{e}") from None
            ranges[name] = [a, b]
        else:
            discrete[name] = v
    if not ranges:
        raise err('kind = "boundary": give at least one [sweep] axis as {range = [a, b]}')
    if len(ranges) > 2:
        raise err(f"kind = 'boundary': {len(ranges)} ranges; allowed: 1 or 2 continuous axes")
    target = raw.get("target")
    if target not in TARGETS:
        raise err(f"boundary.target = {target!r}; allowed: {', '.join(TARGETS)}")
    # Round one asks the 2^d corners of the d range axes in one batch (BoundarySampler).
    # chunk_size only splits a round into chunks (as in any study), so it never sets or
    # refuses the batch: a key the user did not write is never the one a message names.
    key = "boundary.batch"
    batch = raw.get("batch", DEFAULT_BATCH)
    corners = 2 ** len(ranges)
    check_int(key, batch, 1, 256, err)
    if batch < corners:
        what = "both ends of the range" if corners == 2 else f"the {corners} corners of the ranges"
        raise err(
            f"{key} = {batch!r}; allowed: integer in [{corners}, 256] (round one asks "
            f"{what} in one batch)"
        )
    if "budget" not in raw:
        raise err("boundary.budget: missing (the most instances to run, at least one batch)")
    budget = check_int("boundary.budget", raw["budget"], 1, 100_000, err)
    if budget < batch:
        raise err(f"boundary.budget = {budget} is below one batch (boundary.batch = {batch})")
    res_raw = raw.get("resolution")
    if not isinstance(res_raw, dict):
        raise err(
            f"boundary.resolution: expected a table {{axis = spacing}} for {', '.join(ranges)}"
        )
    resolution = {}
    for k in res_raw:
        if k not in ranges:
            raise err(f"boundary.resolution: {k!r} is not a range axis ({', '.join(ranges)})")
    for name, (a, b) in ranges.items():
        if name not in res_raw:
            raise err(f"boundary.resolution.{name}: missing")
        r = check_number(f"boundary.resolution.{name}", res_raw[name], err)
        if not 0 < r < b - a:
            raise err(f"boundary.resolution.{name} = {r:g}; allowed: in (0, {b - a:g})")
        resolution[name] = r
    lap = check_int("boundary.lap", raw.get("lap", laps), 1, laps, err)
    default_level = {"drift_within": 0.5, "first_drift_lap": laps + 0.5, "reachability": 1.0}
    if "level" not in raw and target not in default_level:
        raise err(f"boundary.level: required for target = {target!r}")
    level = check_number("boundary.level", raw.get("level", default_level.get(target)), err)
    method = raw.get("method", "auto")
    if method not in METHODS:
        raise err(f"boundary.method = {method!r}; allowed: {', '.join(METHODS)}")
    if method == "ksection" and len(ranges) != 1:
        raise err("boundary.method = 'ksection' needs exactly one range axis")
    if method == "adaptive" and len(ranges) != 2:
        raise err(
            "boundary.method = 'adaptive' needs two range axes; one range uses "
            "'ksection' (or 'auto')"
        )
    boundary = dict(
        target=target,
        budget=budget,
        batch=batch,
        ranges=ranges,
        resolution=resolution,
        level=level,
        lap=lap,
        method=method,
    )
    boundary.update(_band(data, raw, ranges, target, budget, batch, err))
    return (discrete or {"method": ["be_lmpc"]}), boundary


def _band(data: dict, raw: dict, ranges: dict, target: str, budget: int, batch: int, err):
    """The band keys of a replicated boundary study (``replicates = K``: K the most
    replicates of a point), resolved with their defaults; {} without replicates (so a
    boundary study without them keeps its identity)."""
    from jaxdrift.sweep.boundary import BAND, BAND_HALF_WIDTH, BAND_START

    k = data.get("replicates", 1)
    given = [key for key in BAND_KEYS if key in raw]
    if not isinstance(k, int) or isinstance(k, bool) or k < 2:
        if given:
            raise err(
                f"boundary.{given[0]}: belongs to a band, asked with replicates = K "
                "(an integer in [2, 1000], the most replicates of a point)"
            )
        return {}
    if len(ranges) != 1:
        raise err(
            f"replicates = {k} on a boundary study asks for a probability band along "
            f"one range axis; this spec has {len(ranges)} (allowed: 1)"
        )
    if target != "drift_within":
        raise err(
            f"replicates = {k} on a boundary study: target = {target!r}; allowed: "
            "drift_within (the band of its probability)"
        )
    if data.get("bound", "auto") in (True, "multistart"):
        raise err(
            f"bound = {data['bound']!r}: a band study (replicates = {k}) attaches no "
            'minimum-time bound; allowed: false, "auto"'
        )
    band = raw.get("band", list(BAND))
    number = lambda b: isinstance(b, int | float) and not isinstance(b, bool)  # noqa: E731
    ok = isinstance(band, list) and len(band) == 2 and all(map(number, band))
    if not ok or not 0 < band[0] < band[1] < 1:
        raise err(f"boundary.band = {band!r}; allowed: [low, high] with 0 < low < high < 1")
    half = raw.get("half_width", BAND_HALF_WIDTH)
    if isinstance(half, bool) or not isinstance(half, int | float) or not 0 < half <= 0.5:
        raise err(f"boundary.half_width = {half!r}; allowed: a number in (0, 0.5]")
    start = check_int("boundary.start", raw.get("start", min(BAND_START, k)), 2, k, err)
    if budget < batch * start:
        raise err(
            f"boundary.budget = {budget} is below round one's {batch} points x "
            f"{start} replicates (boundary.batch x boundary.start)"
        )
    return {"band": [float(band[0]), float(band[1])], "half_width": float(half), "start": start}
