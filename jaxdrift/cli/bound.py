"""``jaxdrift bound``: minimum-time laps, one line per solve on stderr, then the table."""

from __future__ import annotations

import sys
from pathlib import Path

from jaxdrift.commands import MESH_RANGE, UsageError, bound_frictions, bound_limits


def cmd_bound(args) -> int:
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track import load_track

    try:
        mus = bound_frictions(args.mu)
        kin = "exact" if args.exact_speed else args.kinematics
        vps = [
            VehicleParams.of(mu=mu, tire=args.tire, kinematics=kin, mf_sliding=args.mf_sliding)
            for mu in mus
        ]
        cp = ControllerParams(**bound_limits(args.limit))
        track = load_track(args.track)
        from jaxdrift import jobs

        jobs.check_output_dir(args.out)  # before the solve, not after it
        if not MESH_RANGE[0] <= args.mesh <= MESH_RANGE[1]:
            raise ValueError(
                f"--mesh {args.mesh}; allowed: {MESH_RANGE[0]} to {MESH_RANGE[1]} intervals"
            )
    except ValueError as err:
        named = (
            str(err)
            if str(err).startswith(("--out", "--mesh", "--limit", "--mu"))
            else (f"--mu {args.mu!r} / --track / --limit: {err}")
        )
        # raised, not printed: main prints it in one line, or its traceback with --debug
        raise UsageError(named) from err
    allowed = ("centreline", "kinematics", "neighbour", "sliding")
    starts = (
        allowed
        if args.starts == "all"
        else tuple(v.strip() for v in args.starts.split(",") if v.strip())
    )
    if not starts or any(v not in allowed for v in starts):
        raise UsageError(
            f"--starts {args.starts!r}; allowed: all, or a comma list of {', '.join(allowed)}"
        )
    try:
        from jaxdrift.bound import min_time_lap, write_results
    except ImportError as err:
        raise UsageError(str(err)) from err
    try:
        results = [
            solve_bound(min_time_lap, track, vp, cp, args, f"{i + 1}/{len(vps)}")
            for i, vp in enumerate(vps)
        ]
        if starts != ("centreline",):
            results = multistart_bounds(track, vps, cp, args, starts, results)
    except ImportError as err:
        raise UsageError(str(err)) from err
    table, paths = write_results(results, Path(args.out), track.name)
    print(table)
    for path in paths:
        print(f"wrote {path}")
    return 0 if all(ds.attrs["success"] for ds in results) else 1


def solve_bound(min_time_lap, track, vp, cp, args, which: str):
    """One ``jaxdrift bound`` case, with a line on stderr naming the plant before the solve
    (seconds to minutes) and one with its outcome and time after it."""
    import time

    from jaxdrift.bound.gap import plant_text

    print(f"minimum-time bound {which}: {plant_text(track, vp, args.mesh)} ...", file=sys.stderr)
    t0 = time.perf_counter()
    ds = min_time_lap(
        track, vp, cp, n_mesh=args.mesh, use_cache=not args.no_cache, retry_failed=args.retry_failed
    )
    took = time.perf_counter() - t0
    cached = " (from the cache)" if int(ds.attrs.get("from_cache", 0)) else ""
    if int(ds.attrs.get("success", 0)):
        outcome = f"{float(ds.attrs['lap_time_s']):.3f} s, solved in {took:.0f} s{cached}"
    else:
        outcome = (
            f"failed: IPOPT did not converge ({ds.attrs.get('ipopt_status', '?')}) "
            f"after {took:.0f} s{cached}; no lap to report"
        )
    print(f"minimum-time bound {which}: {outcome}", file=sys.stderr)
    return ds


def multistart_bounds(track, vps, cp, args, starts, single):
    """Each friction value solved from ``starts``, its neighbours in ``--mu`` (sorted) as the
    neighbour starts; one line per start on stderr."""
    from jaxdrift.bound.multistart import friction_neighbours, multistart_lap

    mus = [float(vp.mu) for vp in vps]
    out = list(single)
    for i in sorted(range(len(vps)), key=lambda i: mus[i]):
        nbs = [single[j] for j in friction_neighbours(mus, i) if int(single[j].attrs["success"])]
        print(f"mu = {float(vps[i].mu):g}: {len(starts)} starts", file=sys.stderr)
        out[i] = multistart_lap(
            track,
            vps[i],
            cp,
            n_mesh=args.mesh,
            starts=starts,
            neighbours=nbs,
            use_cache=not args.no_cache,
            log=lambda m: print(m, file=sys.stderr),
        )
    return out
