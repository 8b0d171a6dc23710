"""Record what the vehicle model produces, and check a later tree against the record.

A change that moves the plant's equations (a new module layout, a new model interface)
must leave the default model's numbers bit for bit. This script drives closed loops that
cover each code path the studies use and stores every per-lap and per-sample array:

- the main case (paper80, mu 0.6, 12 laps, Clarabel), as ``jaxdrift run`` drives it;
- a mismatch batch (plant mu 0.5 / 0.6 / 0.8 under a model at 0.6, DAQP, stadium);
- the exact speed equation (plant and model), DAQP, stadium;
- a friction patch the model knows (``model_friction = "map"``), DAQP.

    python studies/benchmarks/model_reference.py record /tmp/model_before.npz
    python studies/benchmarks/model_reference.py check /tmp/model_before.npz

``check`` reruns the same cases and compares every array for exact equality (NaN equal to
NaN); it prints the arrays that differ, and by how much the lap times and states do, and
exits 1 if any does. ``functions PATH`` writes the default suite's reference
(``tests/data/default_model_reference.npz``: forces, vector field, one control period and
the linearisation at 156 states, for both speed equations), with the numerics' scope it was
recorded in (:func:`jaxdrift.storage.scope.numerics_scope`: CPU architecture, the
instruction set XLA compiled for, jax and jaxlib); ``verify PATH`` compares this tree's
functions with it: bit for bit where the scope is the recorded one, within
:data:`SCOPE_RTOL` of each point's largest entry elsewhere.

    python studies/benchmarks/model_reference.py verify tests/data/default_model_reference.npz
    XLA_FLAGS=--xla_cpu_max_isa=SSE4_2 python studies/benchmarks/model_reference.py verify ...
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

# Across instruction sets (other vector widths, FMA or not) each operation may round once
# differently, and the linearisation's Jacobian chain and ZOH Taylor series carry that to
# a few hundred ulps of a point's largest entry: measured between AVX2 and SSE4.2/AVX at the
# 156 points, at most 5.1e-14 (paper/B, 228 ulps); AVX-512 against AVX2 6.7e-15. The bound
# is 20 x the largest measured, and 1e4 x below any change of the model's equations.
SCOPE_RTOL = 1e-12
SCOPE_KEY = "_scope"


def _cases():
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.sweep.axes import batch_params
    from jaxdrift.track import load_track

    cp = ControllerParams()

    def params(names, rows, vehicle=None):
        plant, model, cp_b, _ = batch_params(names, rows, vehicle or {}, {})
        return plant, model, cp_b

    plant, model, cp_m = params(["plant.mu", "model.mu"], [(0.5, 0.6), (0.6, 0.6), (0.8, 0.6)])
    exact_plant, _, _ = params(["kinematics"], [("exact",)])
    return [
        (
            "main",
            dict(
                plant=VehicleParams(mu=0.6),
                cp=cp,
                track=load_track("paper80"),
                n_laps=12,
                backend="clarabel",
            ),
        ),
        (
            "mismatch",
            dict(
                plant=plant,
                model=model,
                cp=cp_m,
                track=load_track("stadium"),
                n_laps=8,
                backend="daqp",
            ),
        ),
        (
            "exact",
            dict(plant=exact_plant, cp=cp, track=load_track("stadium"), n_laps=8, backend="daqp"),
        ),
        (
            "patch",
            dict(
                plant=VehicleParams(mu=0.8),
                cp=cp,
                track=load_track("studies/tracks/paper80_patch_corner.toml"),
                n_laps=6,
                backend="daqp",
                model_friction="map",
            ),
        ),
    ]


def _arrays(run) -> dict[str, np.ndarray]:
    out = {}
    for part, tree in (("book", run.book), ("rec", run.rec)):
        for name in tree._fields:
            out[f"{part}.{name}"] = np.asarray(getattr(tree, name))
    out["n_samples"] = np.asarray(run.n_samples)
    return out


def drive() -> dict[str, np.ndarray]:
    from jaxdrift.sim.driver import run_batch

    out = {}
    for name, kw in _cases():
        t0 = time.perf_counter()
        run = run_batch(**kw)
        for k, v in _arrays(run).items():
            out[f"{name}/{k}"] = v
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return out


def reference_points(n: int = 160, seed: int = 7):
    """Random states and inputs over the envelope the studies reach: speeds from walking
    pace (the kinematic blend) to 9 m/s, sideslip to 70 deg, both slip angles under 85 deg
    (past 90 deg the tyre law itself changed on purpose)."""
    rng = np.random.default_rng(seed)
    X = np.column_stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-3, 3, n),
            rng.uniform(0.2, 9.0, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-1.2, 1.2, n),
        ]
    )
    U = np.column_stack([rng.uniform(-5, 4.5, n), rng.uniform(-0.41, 0.41, n)])
    keep = np.max(np.abs(slip_angles(X, U)), axis=0) < np.radians(85)
    return X[keep], U[keep]


def slip_angles(X, U, lf=0.16, lr=0.17):
    """``(alpha_f, alpha_r)`` (rad) of states ``X (n, 6)`` under inputs ``U (n, 2)``."""
    vx, vy = X[:, 3] * np.cos(X[:, 5]), X[:, 3] * np.sin(X[:, 5])
    return np.arctan2(vy + lf * X[:, 4], vx) - U[:, 1], np.arctan2(vy - lr * X[:, 4], vx)


def model_functions(kinematics: str) -> dict[str, np.ndarray]:
    """Forces, vector field, one control period and the ZOH linearisation at
    :func:`reference_points`, for the default tyre and ``kinematics``."""
    import jax

    from jaxdrift.params import VehicleParams
    from jaxdrift.vehicle import axle_forces, dynamics, linearize_point, plant_step

    p = VehicleParams.of(mu=0.7, kinematics=kinematics)
    X, U = reference_points()
    run = lambda f: jax.jit(jax.vmap(f, in_axes=(0, 0, None)))(X, U, p)  # noqa: E731
    out = {f"forces.{k}": np.asarray(v) for k, v in run(axle_forces).items()}
    out["xdot"] = np.asarray(run(dynamics))
    out["step"] = np.asarray(run(plant_step))
    A, B, c = run(linearize_point)
    out.update(A=np.asarray(A), B=np.asarray(B), c=np.asarray(c))
    return {f"{kinematics}/{k}": v for k, v in out.items()}


def recorded_scope(ref) -> dict | None:
    """The numerics' scope stored with a reference (None: recorded before scopes were)."""
    return json.loads(str(ref[SCOPE_KEY])) if SCOPE_KEY in ref else None


def compare_functions(ref, got: dict, kinematics: str | None = None):
    """Compare :func:`model_functions` output ``got`` with the reference ``ref`` (a mapping
    of arrays). Returns ``(mode, failures)``: ``mode`` is ``"bits"`` where the reference's
    scope is this process's, else ``"within SCOPE_RTOL (<what differs>)"``; ``failures``
    lists each array that breaks it. A control period that ends past 90 deg of tyre slip
    is left out of ``*/step`` (the tyre law changed there on purpose after the record)."""
    from jaxdrift.storage.scope import scope_differences

    scope = recorded_scope(ref)
    moved = ["no scope recorded"] if scope is None else scope_differences(scope)
    mode = "bits" if not moved else f"within {SCOPE_RTOL:g} ({'; '.join(moved)})"
    X, U = reference_points()
    failures = []
    names = [
        k for k in ref if k != SCOPE_KEY and (kinematics is None or k.startswith(kinematics + "/"))
    ]
    for k in sorted(set(names) | set(got)):
        if k not in got or k not in names:
            failures.append(f"{k}: only in {'the reference' if k in names else 'this tree'}")
            continue
        v, want = np.asarray(got[k]), np.asarray(ref[k])
        if k.endswith("/step"):
            below = np.max(np.abs(slip_angles(want, U)), axis=0) < np.radians(85)
            v, want = v[below], want[below]
        if v.shape != want.shape:
            failures.append(f"{k}: shape {v.shape} against {want.shape}")
        elif mode == "bits":
            n = int(np.sum(~((v == want) | (np.isnan(v) & np.isnan(want)))))
            if n:
                failures.append(f"{k}: {n} of {v.size} elements differ in their bits")
        else:
            d = np.abs(v - want).reshape(len(v), -1)
            scale = np.max(np.abs(want).reshape(len(want), -1), axis=1, keepdims=True)
            worst = float(np.max(d / np.maximum(scale, np.finfo(float).tiny)))
            if not worst <= SCOPE_RTOL:
                failures.append(f"{k}: {worst:.2e} of a point's largest entry > {SCOPE_RTOL:g}")
    return mode, failures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["record", "check", "functions", "verify"])
    ap.add_argument("path")
    args = ap.parse_args(argv)
    if args.action in ("functions", "verify"):
        import jax

        jax.config.update("jax_enable_x64", True)
        got = {**model_functions("paper"), **model_functions("exact")}
    if args.action == "functions":  # the default suite's reference (tests/data)
        from jaxdrift.storage.scope import numerics_scope

        scope = json.dumps(numerics_scope(), sort_keys=True)
        np.savez_compressed(args.path, **got, **{SCOPE_KEY: np.array(scope)})
        print(
            f"recorded {len(got)} arrays at {len(reference_points()[0])} points in "
            f"{args.path}, scope {scope}"
        )
        return 0
    if args.action == "verify":
        mode, failures = compare_functions(dict(np.load(args.path)), got)
        print(f"{len(got)} arrays compared {mode}: {len(failures)} fail")
        for line in failures:
            print("  " + line)
        return 1 if failures else 0
    got = drive()
    if args.action == "record":
        np.savez_compressed(args.path, **got)
        print(f"recorded {len(got)} arrays in {args.path}")
        return 0
    ref = dict(np.load(args.path))
    bad = []
    for k in sorted(set(ref) | set(got)):
        if k not in got or k not in ref:
            bad.append(f"{k}: only in {'record' if k in ref else 'this tree'}")
        elif ref[k].shape != got[k].shape or not np.array_equal(ref[k], got[k], equal_nan=True):
            bad.append(f"{k}: differs")
    print(f"{len(ref)} arrays recorded, {len(got)} driven, {len(bad)} differ")
    for line in bad[:30]:
        print("  " + line)
    for name, _ in _cases():  # how far apart, where they differ
        lt, x = (f"{name}/book.lap_time", f"{name}/rec.X")
        if lt in ref and lt in got and not np.array_equal(ref[lt], got[lt], equal_nan=True):
            print(
                f"  {name}: lap times differ by up to {np.nanmax(np.abs(ref[lt] - got[lt])):.2e} s,"
                f" states by up to {np.nanmax(np.abs(ref[x] - got[x])):.2e}"
            )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
