"""Threads or processes: which use of the machine's cores runs the closed loop fastest.

Run::

    python studies/benchmarks/bench_cores.py                 # B = 64, DAQP and fused
    python studies/benchmarks/bench_cores.py --batch 16 --steps 60

The set-up of ``bench_engine.py`` (stadium, BE-LMPC, ``mu = linspace(0.6, 1.2, B)``, the MPC
window timed by the difference of two runs). Each row is a fresh process with its own
environment, so XLA's thread pool is set before its CPU client starts:

- ``1 process, XLA threads``: one process, XLA's default intra-op threads (one per core);
- ``1 process, 1 thread``: one process, one XLA thread and one BLAS thread;
- ``2 processes, XLA threads``: two spawned processes with B/2 instances each, each with
  XLA's default threads (so more threads than cores);
- ``2 processes, 1 thread`` (what a sweep's workers run: ``jaxdrift.sweep.worker``
  ``THREAD_ENV``): two processes with B/2 instances each, one thread each.

Printed per backend: ms of wall time per instance-step and the speed against the sweep's
layout (``vs sweep``: above 1 is faster than what a sweep does today). A sweep would gain
from another layout only where that row is above 1 by more than the noise between two
repeats (``--repeats``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
LAYOUTS = (
    ("1 process, XLA threads", 1, False),
    ("1 process, 1 thread", 1, True),
    ("2 processes, XLA threads", 2, False),
    ("2 processes, 1 thread (a sweep's workers)", 2, True),
)
THREAD_KEYS = ("XLA_FLAGS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def environment(one_thread: bool) -> dict:
    from jaxdrift.sweep.worker import THREAD_ENV, worker_xla_flags

    env = {k: v for k, v in os.environ.items() if k not in THREAD_KEYS}
    # keep an instruction-set cap of the caller's (it changes bits, not threads)
    caller = [f for f in os.environ.get("XLA_FLAGS", "").split() if "max_isa" in f]
    if one_thread:
        env.update(THREAD_ENV, XLA_FLAGS=worker_xla_flags(" ".join(caller)))
    elif caller:
        env["XLA_FLAGS"] = " ".join(caller)
    return env


def child(backend: str, procs: int, B: int, steps: int, first: int) -> None:
    """One row, in this (fresh) process: print its figures as JSON on the last line."""
    sys.path.insert(0, str(HERE))
    import bench_engine as E

    if procs == 1:
        w = E.window_by_difference(B, backend, steps, first)
    else:
        w = E._window_pair(B, backend, steps, first)
    print(json.dumps({"ms": 1e3 * w["wall"] / w["qps"], "cpu": w["cpu"] / w["wall"]}))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100, help="MPC steps timed per row")
    ap.add_argument("--backends", default="daqp,structured_jit")
    ap.add_argument("--repeats", type=int, default=1, help="runs of every row (noise)")
    ap.add_argument("--child", nargs=5, metavar=("BACKEND", "PROCS", "B", "STEPS", "FIRST"))
    args = ap.parse_args(argv)
    if args.child:
        backend, procs, B, steps, first = args.child
        child(backend, int(procs), int(B), int(steps), int(first))
        return
    if args.batch < 2 or args.batch % 2:
        sys.exit(f"--batch {args.batch}; allowed: an even integer >= 2")
    sys.path.insert(0, str(HERE))
    import bench_engine

    first = bench_engine.first_mpc_step()  # the same for every row: found once
    print(
        f"stadium, BE-LMPC, B = {args.batch}, {args.steps} MPC steps timed by difference, "
        f"{os.cpu_count()} cores; every row a fresh process\n"
    )
    print("| backend | layout | ms wall / instance-step | vs sweep | CPU % | load |")
    print("|---|---|---:|---:|---:|---:|")
    for backend in args.backends.split(","):
        rows = []
        for _ in range(args.repeats):
            for name, procs, one in LAYOUTS:
                cmd = [sys.executable, __file__, "--child", backend, str(procs),
                       str(args.batch), str(args.steps), str(first)]  # fmt: skip
                done = subprocess.run(
                    cmd, env=environment(one), capture_output=True, text=True, cwd=HERE
                )
                if done.returncode != 0:
                    sys.exit(f"{backend}, {name}: failed\n{done.stderr[-2000:]}")
                got = json.loads(done.stdout.strip().splitlines()[-1])
                rows.append((name, got, os.getloadavg()[0]))
        sweep = [g["ms"] for n, g, _ in rows if n == LAYOUTS[-1][0]]
        ref = sum(sweep) / len(sweep)
        for name, got, load in rows:
            print(
                f"| {backend} | {name} | {got['ms']:.3f} | {ref / got['ms']:.2f}x | "
                f"{100 * got['cpu']:.0f} | {load:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
