"""Throughput of the batched plant step and the batched 25-step linearisation on XLA CPU.

Run::

    python studies/benchmarks/bench_plant.py                 # B = 1 8 64 256
    python studies/benchmarks/bench_plant.py --quick --batches 8 64

Each batch instance has its own state and friction, ``VehicleParams(mu=linspace(0.4, 1.2,
B))``, vmapped with ``in_axes_of(params)``. Every mode runs in a fresh subprocess, because
the core set and ``XLA_FLAGS`` must be fixed before jax starts:

- ``default``: all cores, one CPU device (what the engine gets without doing anything);
- ``1-core``: the same, pinned to core 0 with ``os.sched_setaffinity``;
- ``2-dev``: ``--xla_force_host_platform_device_count=2``, batch sharded over a 1-D mesh
  of the two CPU devices (``NamedSharding(mesh, P('b'))``), B >= 2 only.

An instance-step is one 0.05 s control period (10 RK4 substeps) for ``plant_step`` and one
horizon point for ``linearize`` (B * 25 per call). Compile time is the first call including
``block_until_ready``; steady state is the median over repeats of the time per call, each
call blocked. CPU % is process CPU time / wall time in the timed loop (200 % = two busy
cores). Numbers are noisy when other jobs share the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HORIZON = 25
MODES = ("default", "1-core", "2-dev")


def _inputs(B, rng):
    """Realistic batched states and inputs: x (B,6), u (B,2), X (B,25,6), U (B,25,2)."""
    import numpy as np

    def states(*shape):
        lo = np.array([-10.0, -10.0, -np.pi, 1.5, -1.0, -0.2])
        hi = np.array([10.0, 10.0, np.pi, 3.0, 1.0, 0.2])
        return rng.uniform(lo, hi, (*shape, 6))

    def controls(*shape):
        return rng.uniform([-1.0, -0.3], [1.0, 0.3], (*shape, 2))

    return states(B), controls(B), states(B, HORIZON), controls(B, HORIZON)


def _time_calls(fn, args, repeats, min_repeat_s):
    """(first-call s, median s/call, CPU fraction) of ``fn(*args)``, every call blocked."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0

    # Calls per repeat so that one repeat lasts at least min_repeat_s.
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    n_calls = max(1, int(min_repeat_s / max(time.perf_counter() - t0, 1e-7)))

    per_call, cpu, wall = [], 0.0, 0.0
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n_calls):
            jax.block_until_ready(fn(*args))
        dt = time.perf_counter() - t0
        cpu += time.process_time() - c0
        wall += dt
        per_call.append(dt / n_calls)
    return compile_s, statistics.median(per_call), cpu / wall


def child(mode, batches, repeats, min_repeat_s):
    """Run every measurement of one mode in this process; print one JSON row per case."""
    if mode == "1-core":
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # before jax sizes its pools
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    import jaxdrift
    from jaxdrift.params import in_axes_of

    rng = np.random.default_rng(0)
    for B in batches:
        ndev = len(jax.devices())
        if mode == "2-dev" and (B < ndev or B % ndev):
            continue
        params = jaxdrift.VehicleParams(mu=jnp.linspace(0.4, 1.2, B))
        axes = (0, 0, in_axes_of(params))
        step = jax.vmap(jaxdrift.plant_step, in_axes=axes)
        lin = jax.vmap(jaxdrift.linearize, in_axes=axes)
        x, u, X, U = (jnp.asarray(a) for a in _inputs(B, rng))
        jit_kw = {}
        if mode == "2-dev":
            mesh = Mesh(np.array(jax.devices()), ("b",))
            batched, replicated = NamedSharding(mesh, P("b")), NamedSharding(mesh, P())
            p_shard = jax.tree_util.tree_map(
                lambda a, b=batched, r=replicated: b if jnp.ndim(a) else r, params
            )
            jit_kw = dict(in_shardings=(batched, batched, p_shard), out_shardings=batched)
            x, u, X, U = (jax.device_put(a, batched) for a in (x, u, X, U))
            params = jax.device_put(params, p_shard)
        for name, fn, args, points in (
            ("plant_step", step, (x, u, params), B),
            ("linearize", lin, (X, U, params), B * HORIZON),
        ):
            compile_s, call_s, cpu = _time_calls(jax.jit(fn, **jit_kw), args, repeats, min_repeat_s)
            row = dict(
                mode=mode,
                fn=name,
                B=B,
                compile_s=compile_s,
                call_s=call_s,
                points=points,
                cpu=cpu,
                devices=ndev,
            )
            print("ROW " + json.dumps(row), flush=True)


def _spawn(mode, B, args):
    env = dict(os.environ)
    if mode == "2-dev":
        env["XLA_FLAGS"] = (
            env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
        ).strip()
    cmd = [sys.executable, __file__, "--child", mode, "--repeats", str(args.repeats),
           "--min-repeat-s", str(args.min_repeat_s), "--batches", str(B)]  # fmt: skip
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode:
        print(f"mode {mode} failed (rc {out.returncode}):\n{out.stderr[-2000:]}", file=sys.stderr)
    return [json.loads(line[4:]) for line in out.stdout.splitlines() if line.startswith("ROW ")]


def _table(rows):
    print("| fn | mode | B | compile s | µs/call | instance-steps/s | µs/instance-step | CPU % |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        rate = r["points"] / r["call_s"]
        print(
            f"| {r['fn']} | {r['mode']} | {r['B']} | {r['compile_s']:.2f} "
            f"| {1e6 * r['call_s']:,.1f} | {rate:,.0f} | {1e6 / rate:.3f} "
            f"| {100 * r['cpu']:.0f} |"
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 64, 256])
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats per case")
    ap.add_argument("--quick", action="store_true", help="fewer, shorter repeats")
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--min-repeat-s", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child", choices=MODES, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.repeats is None:
        args.repeats = 5 if args.quick else 15
    if args.min_repeat_s is None:
        args.min_repeat_s = 0.02 if args.quick else 0.05
    if args.child:
        child(args.child, args.batches, args.repeats, args.min_repeat_s)
        return

    import jax

    print(
        f"# bench_plant: os.cpu_count()={os.cpu_count()}, "
        f"affinity={len(os.sched_getaffinity(0))} cores, jax {jax.__version__}, "
        f"backend {jax.default_backend()}, load avg {os.getloadavg()[0]:.2f}"
    )
    print(
        f"# repeats={args.repeats}, >= {args.min_repeat_s * 1e3:.0f} ms per repeat; plant_step"
        " = 1 period (10 RK4 substeps); linearize counts B*25 horizon points\n"
    )
    # One process per (B, mode), B-major, so the modes of one B run close together in time.
    rows = [r for B in args.batches for mode in args.modes for r in _spawn(mode, B, args)]
    rows.sort(key=lambda r: (r["fn"] != "plant_step", r["B"], MODES.index(r["mode"])))
    _table(rows)
    print(f"\n# load avg after the run: {os.getloadavg()[0]:.2f} (> 0 means other jobs competed)")

    by = {(r["fn"], r["mode"], r["B"]): r for r in rows}
    print(
        "\nThroughput ratios (> 1: the first mode is faster); linearize per instance-horizon"
        " (25 points), µs, as default / 1-core / 2-dev:\n"
    )
    print("| fn | B | default / 1-core | 2-dev / default | µs/instance-horizon |")
    print("|---|---:|---:|---:|---:|")
    for fn in ("plant_step", "linearize"):
        for B in args.batches:
            got = [by.get((fn, mode, B)) for mode in MODES]
            d, one, two = got
            if d is None:
                continue
            r1 = f"{one['call_s'] / d['call_s']:.2f}" if one else "-"
            r2 = f"{d['call_s'] / two['call_s']:.2f}" if two else "-"
            per = " / ".join(f"{1e6 * g['call_s'] / B:,.1f}" if g else "-" for g in got)
            print(f"| {fn} | {B} | {r1} | {r2} | {per if fn == 'linearize' else '-'} |")


if __name__ == "__main__":
    main()
