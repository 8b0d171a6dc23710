"""The steering oscillation of exact-kinematics BE-LMPC (issue 37): what the plans say, and
whether the remedies remove it. Prints its figures; paper80, mu = 0.6, N = 40.

    python studies/oscillation_mechanism.py mechanism --laps 8
        one instance with the exact model and one with the paper's speed equation in the
        controller (plant exact in both), every plan kept (jaxdrift.analysis.oscillation):
        per lap, steps at the rate limit, plans that zigzag, plans overturned by the next
        one, first moves along the first stage's linearised speed gain dv/ddelta and that
        gain's sign flips, the linearisation's speed sensitivities and how much speed the
        plans promise that their inputs do not give (signed, m/s).
    python studies/oscillation_mechanism.py remedies --laps 10 [--backend structured_jit]
        one batch: no remedy, steering-rate cost at two weights, a trust region, the
        linearised speed row without its lateral entries (speed_sensitivity 0, the
        intervention that tests the mechanism); per lap, the lap time, the steering
        activity (jaxdrift.analysis.steering) and the sideslip (peak, where, shares above
        10 and 20 deg). --only picks remedies by name; --kinematics paper runs them with
        the paper's speed equation in plant and model (does its drift survive them?).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import jaxdrift
from jaxdrift.analysis.oscillation import lap_summary, plan_measures, speed_error, trace_plans
from jaxdrift.analysis.steering import steering_activity
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.timings import Timings


def _activity(run, i, cp, length=None):
    """Per lap: (lap time, steps at the rate limit, reversals, steering travel) of instance
    ``i``; with the track ``length`` (m) also (peak |beta| in deg, its arc length in m,
    shares of the lap's samples above 10 and 20 deg of sideslip)."""
    rows = []
    for lap in range(int(run.book.lap[i])):
        s, e = int(run.book.lap_start[i, lap]), int(run.book.lap_end[i, lap])
        d = np.asarray(run.rec.U[i, s:e, 1])
        a = steering_activity(d, np.ones_like(d, bool), float(cp.ddelta_max), float(cp.Ts))
        row = (float(run.book.lap_time[i, lap]), float(a["at_rate_fraction"]),
               float(a["reversal_fraction"]), float(a["total_variation"]))  # fmt: skip
        if length is not None:
            beta = np.degrees(np.abs(np.asarray(run.rec.X[i, s:e, 5])))
            j = int(np.argmax(beta))
            row += (
                float(beta[j]),
                float(np.asarray(run.rec.S[i, s + j]) % length),
                float(np.mean(beta > 10.0)),
                float(np.mean(beta > 20.0)),
            )
        rows.append(row)
    return rows


def mechanism(laps: int, N: int, mu: float, save: str = "") -> None:
    cp = jaxdrift.ControllerParams(N=N)
    plant = jaxdrift.VehicleParams.of(mu=mu, kinematics="exact")
    for name in ("exact", "paper"):
        model = jaxdrift.VehicleParams.of(mu=mu, kinematics=name)
        t0 = time.time()
        run, tr = trace_plans(plant, cp, jaxdrift.paper80(), laps, model=model)
        m = plan_measures(tr)
        err = speed_error(tr, model, cp)
        promise = speed_error(tr, model, cp, signed=True)
        s = lap_summary(tr, m, {"speed_error": err, "speed_promise": promise})
        act = _activity(run, 0, cp)
        print(f"\n# plant exact, model {name}: {time.time() - t0:.0f} s, {len(tr.status)} plans")
        cols = (
            "zigzag",
            "overturned",
            "plan_reversals",
            "along_gain",
            "gain_flip",
            "flip_when_reversing",
            "dv_dbeta",
            "dv_ddelta",
            "speed_error",
            "speed_promise",
        )
        print("lap | time (s) | at rate | reversals | " + " | ".join(cols))
        for lap in range(2, laps):
            t, at, rev, _ = act[lap]
            vals = " | ".join(f"{s[c][lap]:.3f}" for c in cols)
            print(f"{lap} | {t:.2f} | {at:.2f} | {rev:.2f} | {vals}")
        if save:  # every plan and reading, for analysis beyond the table
            np.savez(
                f"{save}/oscillation_{name}_N{N}_mu{mu}.npz",
                **tr._asdict(),
                speed_error=err,
                speed_promise=promise,
                **m,
            )


# name, R_ddelta, delta_trust (rad), speed_sensitivity
REMEDIES = (
    ("none", 0.0, math.inf, 1.0),
    ("R_ddelta 10", 10.0, math.inf, 1.0),
    ("R_ddelta 100", 100.0, math.inf, 1.0),
    ("delta_trust 0.02", 0.0, 0.02, 1.0),
    ("speed_sensitivity 0", 0.0, math.inf, 0.0),
)


def remedies(
    laps: int,
    N: int,
    mu: float,
    backend: str,
    only: str = "",
    save: str = "",
    kinematics: str = "exact",
) -> None:
    import jax.numpy as jnp

    chosen = [r for r in REMEDIES if not only or r[0] in only.split(",")]
    fields = ("R_ddelta", "delta_trust", "speed_sensitivity")
    cols = {name: jnp.array([r[j] for r in chosen]) for j, name in enumerate(fields, 1)}
    cp = jaxdrift.ControllerParams(N=N, **cols)
    plant = jaxdrift.VehicleParams.of(mu=mu, kinematics=kinematics)  # the model is the plant
    timings = Timings()
    t0 = time.time()
    run = run_batch(plant, cp, jaxdrift.paper80(), n_laps=laps, backend=backend, timings=timings)
    if save:
        np.savez(
            f"{save}/remedies_N{N}_mu{mu}_{len(chosen)}x{laps}.npz",
            lap_time=run.book.lap_time,
            U=run.rec.U,
            X=run.rec.X,
            S=run.rec.S,
            lap_start=run.book.lap_start,
            lap_end=run.book.lap_end,
        )
    print(f"# {time.time() - t0:.0f} s; QP counts:", timings.qp)
    track = jaxdrift.paper80()
    for i, (name, *_) in enumerate(chosen):
        rows = _activity(run, i, cp, float(track.length))
        print(
            f"\n## {name} (failed {int(run.book.failed[i])}, accepted "
            f"{int(np.sum(run.book.accepted[i]))}/{laps})"
        )
        print(
            "lap | time (s) | at rate | reversals | travel (rad) | peak |beta| (deg) | at s "
            "(m) | > 10 deg | > 20 deg"
        )
        for lap, (t, at, rev, tv, pk, s_pk, f10, f20) in enumerate(rows):
            print(
                f"{lap} | {t:.2f} | {at:.3f} | {rev:.2f} | {tv:.2f} | {pk:.1f} | {s_pk:.1f} | "
                f"{f10:.2f} | {f20:.2f}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("mechanism", "remedies"))
    ap.add_argument("--laps", type=int, default=8)
    ap.add_argument("--N", type=int, default=40)
    ap.add_argument("--mu", type=float, default=0.6)
    ap.add_argument("--backend", default="structured_jit")
    ap.add_argument("--only", default="", help="remedies by name, comma-separated")
    ap.add_argument("--save", default="", help="a folder to keep the runs in (.npz)")
    ap.add_argument(
        "--kinematics",
        default="exact",
        choices=("exact", "paper"),
        help="remedies: the speed equation of plant and model",
    )
    a = ap.parse_args()
    if a.what == "mechanism":
        mechanism(a.laps, a.N, a.mu, a.save)
    else:
        remedies(a.laps, a.N, a.mu, a.backend, a.only, a.save, a.kinematics)


if __name__ == "__main__":
    main()
