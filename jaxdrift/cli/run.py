"""``jaxdrift run``: the main case with a lap bar, then the files it wrote."""

from __future__ import annotations

import sys
from pathlib import Path

from jaxdrift.commands import UsageError, checking, run_overrides


def cmd_run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    from jaxdrift import jobs
    from jaxdrift.report.progress import LapProgress
    from jaxdrift.sim.timings import Timings
    from jaxdrift.storage.cache import CacheDirError

    with checking():
        controller, detector = run_overrides(args.set, args.mu)
        # shared with jaxdrift.run(): the same checks, in the same words
        vp, model, cp, det, track, track_file = jobs.run_inputs(
            args.mu,
            args.lambda_x,
            args.track,
            args.tire,
            args.kinematics,
            args.mf_sliding,
            args.model_mu,
            args.model_tire,
            args.model_kinematics,
            controller,
            detector,
        )
        jobs.check_run_caches()  # before the first step, not after the last lap
        jobs.check_output_dir(args.out)
    # The bar reads the driver's own counters: "compiling" until its first step has run,
    # then the steps of the lap under way; it closes when the simulation ends. Laps count
    # alike: the main case's follower laps and learning laps took 12-13 s of wall each,
    # the learning laps' fewer steps costing more each (the QP).
    timings = Timings()
    follower_lap = float(track.length) / float(cp.v_follow) / float(cp.Ts)
    bar = LapProgress(
        args.laps,
        f"{args.method} mu={args.mu:g}",
        compiled=lambda: timings.warmup > 0,
        steps=lambda: timings.loop_steps,
        lap_steps=follower_lap,
    )

    def progress(done, total):
        bar.update(done)
        if done >= total:  # the simulation is over: the bar stops counting here
            bar.close()

    def stage(text):
        bar.close()  # every stage comes after the last lap (or a Ctrl-C)
        print(text, file=sys.stderr)

    try:
        out = jobs.run_and_report(
            vp,
            cp,
            track,
            method=args.method,
            n_laps=args.laps,
            out_dir=Path(args.out),
            backend=args.backend,
            progress=progress,
            model=model,
            model_friction=args.model_friction,
            stage=stage,
            on_interrupt="stop",
            track_file=track_file,
            timings=timings,
            detector=det,
            record_plans=args.record_plans,
        )
    except CacheDirError as err:  # made unsafe while the laps ran: they are saved (the note)
        raise UsageError("; ".join([str(err), *getattr(err, "__notes__", [])])) from err
    finally:
        bar.close()
    if out["text"]:
        print(out["text"])
    for path in out["paths"]:
        print(f"wrote {path}")
    if out["interrupted"]:
        saved = (
            f"the completed laps ({out['laps_done']}) are saved, marked partial, in {args.out}"
            if out["laps_done"]
            else "no lap was completed; nothing saved"
        )
        print(f"jaxdrift run: interrupted; {saved}", file=sys.stderr)
        return 130
    return 0 if not out["failed"] else 1
