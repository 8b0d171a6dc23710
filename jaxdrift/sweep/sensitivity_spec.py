"""Spec keys of a global-sensitivity study, validated before any work.

``kind = "sensitivity"`` samples continuous factors with SALib instead of a grid::

    kind = "sensitivity"
    laps = 12
    [sweep]
    mu = {range = [0.5, 1.0]}                       # a factor (any namespace)
    "controller.R_delta" = {range = [6.0, 54.0], scale = "log"}  # uniform in log10
    "detector.beta_th_deg" = {range = [6.0, 10.0]}
    method = ["be_lmpc"]                            # discrete axes: one value each
    [sensitivity]
    method = "morris"          # morris | sobol
    samples = 10               # morris: trajectories (>= 2); sobol: base points (2^k >= 2)
    # levels = 4               # morris: grid levels (even, 2-16)
    # second_order = false     # sobol: S2 as well (N (2D + 2) instances, not N (D + 2))
    # seed = 0                 # the design's and the bootstrap's
    outputs = ["max_abs_beta_deg", "share_above", "first_drift_lap", "lap_time"]
    # lap = 12                 # lap_time / bound_ratio: the lap read (default: the last)
    # beta_level_deg = 8       # share_above: the sideslip level (default: the detector's)
    # confidence = 0.95        # of the bootstrap intervals
    # resamples = 1000         # bootstrap resamples

The design's keys (method, samples, levels, second_order, seed, the ranges) fix what is
computed; the others (:data:`ANALYSIS_KEYS`) only what is read from it, so changing them
reuses every stored chunk.
"""

from __future__ import annotations

from jaxdrift.sweep.boundary_spec import check_int, check_number
from jaxdrift.sweep.sensitivity import METHODS, SCALES, Design, Factor

# output -> what it is, per instance (jaxdrift.sweep.sensitivity_study.outputs reads them)
OUTPUTS = {
    "lap_time": "lap time at `lap` (s)",
    "bound_ratio": "lap time at `lap` over the minimum-time bound (needs bound = true)",
    "max_abs_beta_deg": "largest |beta| over the learning laps, lap 3 on (deg)",
    "share_above": "share of the learning laps' samples with |beta| above beta_level_deg",
    "first_drift_lap": "first accepted lap labelled drift; laps + 1 where none",
}
DESIGN_KEYS = ("method", "samples", "levels", "second_order", "seed", "ranges")
ANALYSIS_KEYS = ("outputs", "lap", "beta_level_deg", "confidence", "resamples")
_KEYS = DESIGN_KEYS + ANALYSIS_KEYS
MAX_SAMPLES = 1 << 16
MAX_FACTORS = 64
_WHOLE_BUDGET = ("lap_time", "bound_ratio", "max_abs_beta_deg", "share_above")


def _factor(name, v, err) -> list:
    """``[low, high, scale]`` of a ``{range = [a, b], scale = ...}`` table."""
    from jaxdrift.sweep.axes import AxisError, check_values, parse_axis

    if not isinstance(v, dict) or "range" not in v or not set(v) <= {"range", "scale"}:
        raise err(
            f"sweep.{name}: a factor is {{range = [a, b]}} (optionally scale = "
            f'"log"); discrete axes take one value'
        )
    r = v["range"]
    if not (isinstance(r, list) and len(r) == 2):
        raise err(f"sweep.{name}.range: expected [a, b]")
    a, b = (check_number(f"sweep.{name}.range", x, err) for x in r)
    if not a < b:
        raise err(f"sweep.{name}.range = [{a:g}, {b:g}]: needs a < b")
    scale = v.get("scale", "linear")
    if scale not in SCALES:
        raise err(f"sweep.{name}.scale = {scale!r}; allowed: {', '.join(SCALES)}")
    if scale == "log" and a <= 0:
        raise err(f"sweep.{name}.range = [{a:g}, {b:g}]: a log factor needs a > 0")
    try:
        ax = parse_axis(name)
        if ax.static or ax.target in ("method", "track", "model_friction"):
            raise err(f"sweep.{name}: a factor needs a continuous axis, not {name!r}")
        check_values(name, [a, b])
    except AxisError as e:
        raise err(f"sweep.{e}") from None
    return [a, b, scale]


def parse_sensitivity(data: dict, sweep_raw: dict, laps: int, err):
    """Split ``[sweep]`` into discrete axes of one value (returned) and factors, and
    validate ``[sensitivity]``; returns ``(discrete sweep, sensitivity dict)``."""
    if data.get("kind") != "sensitivity":
        raise err('[sensitivity] belongs to kind = "sensitivity"')
    raw = data.get("sensitivity")
    if not isinstance(raw, dict):
        raise err('kind = "sensitivity" needs a [sensitivity] table (method, samples, outputs)')
    for k in raw:
        if k not in _KEYS:
            raise err(f"[sensitivity] unknown key {k!r}; allowed: {', '.join(_KEYS)}")
    resolved = raw.get("ranges", {})  # a stored spec (spec.json) keeps the factors here
    if not isinstance(resolved, dict):
        raise err("sensitivity.ranges: expected a table {axis = {range = [a, b]}}")
    sweep_raw = {**resolved, **sweep_raw}
    discrete, ranges = {}, {}
    for name, v in sweep_raw.items():
        if isinstance(v, dict) and not ({"linspace", "logspace"} & set(v)):
            ranges[name] = _factor(name, v, err)
        elif isinstance(v, list) and len(v) > 1:
            raise err(
                f"sweep.{name}: {len(v)} values; a sensitivity study's discrete axes "
                f"take one value (give {name} as {{range = [a, b]}} to make it a "
                "factor, or run one study per value)"
            )
        elif isinstance(v, dict):
            raise err(f"sweep.{name}: a factor is {{range = [a, b]}}, not a grid")
        else:
            discrete[name] = v
    if not ranges:
        raise err('kind = "sensitivity": give at least one [sweep] factor as {range = [a, b]}')
    if len(ranges) > MAX_FACTORS:
        raise err(f"kind = 'sensitivity': {len(ranges)} factors; allowed: 1 to {MAX_FACTORS}")
    method = raw.get("method")
    if method not in METHODS:
        raise err(f"sensitivity.method = {method!r}; allowed: {', '.join(METHODS)}")
    if "samples" not in raw:
        what = "trajectories (>= 2)" if method == "morris" else "base points (a power of 2)"
        raise err(f"sensitivity.samples: missing (the {method} design's {what})")
    samples = raw["samples"]
    if method == "morris":
        check_int("sensitivity.samples", samples, 2, MAX_SAMPLES, err)
    elif (
        isinstance(samples, bool)
        or not isinstance(samples, int)
        or samples < 2
        or samples > MAX_SAMPLES
        or samples & (samples - 1)
    ):
        raise err(
            f"sensitivity.samples = {samples!r}; allowed: a power of 2 in [2, "
            f"{MAX_SAMPLES}] (Sobol' points keep their balance only then)"
        )
    levels = raw.get("levels", 4)
    if "levels" in raw and method != "morris":
        raise err('sensitivity.levels: belongs to method = "morris"')
    if (
        isinstance(levels, bool)
        or not isinstance(levels, int)
        or not 2 <= levels <= 16
        or (levels % 2)
    ):
        raise err(
            f"sensitivity.levels = {levels!r}; allowed: an even integer in [2, 16] "
            "(Morris's step spans levels/2 grid intervals: an odd count puts it off the grid)"
        )
    second = raw.get("second_order", False)
    if not isinstance(second, bool):
        raise err(f"sensitivity.second_order = {second!r}; allowed: true, false")
    if second and method != "sobol":
        raise err('sensitivity.second_order: belongs to method = "sobol"')
    seed = check_int("sensitivity.seed", raw.get("seed", 0), 0, 2**32 - 1, err)
    outputs = raw.get("outputs")
    if not isinstance(outputs, list) or not outputs:
        raise err(f"sensitivity.outputs: expected a list of {', '.join(OUTPUTS)}")
    for o in outputs:
        if o not in OUTPUTS:
            raise err(f"sensitivity.outputs: {o!r} is unknown; allowed: {', '.join(OUTPUTS)}")
    if len(set(outputs)) < len(outputs):
        raise err("sensitivity.outputs: an output is named twice")
    lap = check_int("sensitivity.lap", raw.get("lap", laps), 3, laps, err)
    level = raw.get("beta_level_deg")
    if level is None:
        level = (data.get("detector") or {}).get("beta_th_deg", 8.0)
    level = check_number("sensitivity.beta_level_deg", level, err)
    if not 0 < level < 90:
        raise err(f"sensitivity.beta_level_deg = {level:g}; allowed: in (0, 90) deg")
    conf = check_number("sensitivity.confidence", raw.get("confidence", 0.95), err)
    if not 0.5 <= conf < 1:
        raise err(f"sensitivity.confidence = {conf:g}; allowed: in [0.5, 1)")
    resamples = check_int("sensitivity.resamples", raw.get("resamples", 1000), 10, 100_000, err)
    if "bound_ratio" in outputs and data.get("bound", "auto") not in (True, "multistart"):
        raise err(
            f'sensitivity.outputs: bound_ratio needs bound = true (or "multistart"): '
            f"every sample is its own plant; bound = {data.get('bound', 'auto')!r} "
            "solves few or none"
        )
    stop = data.get("stop", "budget")
    if stop not in ("budget", ["budget"], []) and set(outputs) & set(_WHOLE_BUDGET):
        raise err(
            f"stop = {stop!r}: outputs {', '.join(o for o in outputs if o in _WHOLE_BUDGET)} "
            'read laps a stopped run never drives; allowed: "budget" (or only '
            "first_drift_lap as the output)"
        )
    if data.get("replicates", 1) != 1:
        raise err("replicates: a sensitivity study samples its own points; allowed: 1")
    sens = dict(
        method=method,
        samples=samples,
        seed=seed,
        ranges={n: {"range": [a, b], "scale": s} for n, (a, b, s) in ranges.items()},
        outputs=list(outputs),
        lap=lap,
        beta_level_deg=level,
        confidence=conf,
        resamples=resamples,
    )
    if method == "morris":
        sens["levels"] = levels
    else:
        sens["second_order"] = second
    return (discrete or {"method": ["be_lmpc"]}), sens


def design_of(sens: dict) -> Design:
    """The :class:`~jaxdrift.sweep.sensitivity.Design` of a resolved ``[sensitivity]``."""
    factors = tuple(
        Factor(n, *v["range"], v.get("scale", "linear")) for n, v in sens["ranges"].items()
    )
    return Design(
        sens["method"],
        factors,
        sens["samples"],
        sens.get("levels", 4),
        sens.get("second_order", False),
        sens.get("seed", 0),
    )


def n_runs(sens: dict) -> int:
    """Instances of the design (without sampling it)."""
    return design_of(sens).n_runs
