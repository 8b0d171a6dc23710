"""Where an MPC step's time goes inside XLA: self time per source function of the engine.

Run::

    python studies/benchmarks/profile_step.py [--batch 64] [--backend structured_jit]
                                              [--steps 100]

The set-up of ``bench_engine.py`` (stadium, BE-LMPC, ``mu = linspace(0.6, 1.2, B)``). Two
runs are traced with ``jax.profiler`` after a run that compiled what they use: one stopped
3 steps into the MPC phase, one ``--steps`` later; the difference of the two is the MPC
window alone (the follower laps and the run's start and end cancel). Each XLA operation's
self time (its time less that of the operations it ran inside it, per thread) is charged to
the innermost engine function of its stack in the compiled module (the HLO dump's stack
frames, written to a temporary folder), and printed per instance-step: per file, then per
function. Operations with no stack (library calls XLA emits itself) are named by their kind.

The sum over XLA's threads can exceed the wall time (XLA runs independent operations on
its two threads side by side) and leaves out the host: the wall time by difference is
printed beside it. Works with any backend; for the host loop the solves run outside XLA.
"""

from __future__ import annotations

import argparse
import collections
import glob
import os
import re
import sys
import tempfile
import time

DUMP = tempfile.mkdtemp(prefix="jaxdrift_hlo_")
# the dump must be asked for before JAX starts its backend
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_dump_to={DUMP} "
    "--xla_dump_hlo_as_text --xla_dump_hlo_module_re=.*chunk.*|.*prep.*"
).strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxdrift  # noqa: E402
from jaxdrift.qp import get_backend  # noqa: E402
from jaxdrift.sim.driver import run_batch  # noqa: E402
from jaxdrift.sim.timings import Timings  # noqa: E402
from jaxdrift.track import stadium  # noqa: E402

SKIP = 3
_SECTIONS = ("FileNames", "FunctionNames", "FileLocations", "StackFrames")


def stack_frames(path: str) -> dict[str, str]:
    """``{instruction name: "file:function"}`` of its innermost stack frame in an HLO text
    dump (the module's FileNames / FunctionNames / FileLocations / StackFrames tables)."""
    files, funcs, locs, frames, where = {}, {}, {}, {}, {}
    section = None
    with open(path) as f:
        for line in f:
            s = line.strip()
            if s in _SECTIONS:
                section = s
                continue
            row = re.match(r"^(\d+) (.*)$", s)
            if section and row:
                i, rest = int(row[1]), row[2]
                if section == "FileNames":
                    files[i] = rest.strip('"').split("/jaxdrift/")[-1]
                elif section == "FunctionNames":
                    funcs[i] = rest.strip('"')
                elif section == "FileLocations":
                    m = re.search(r"file_name_id=(\d+) function_name_id=(\d+)", rest)
                    locs[i] = (int(m[1]), int(m[2]))
                else:
                    frames[i] = int(re.search(r"file_location_id=(\d+)", rest)[1])
                continue
            section = None
            m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .*stack_frame_id=(\d+)", line)
            if m:
                where.setdefault(m[1], int(m[2]))
    out = {}
    for name, frame in where.items():
        if frame in frames and frames[frame] in locs:
            fi, fu = locs[frames[frame]]
            out[name] = f"{files.get(fi, '?')}:{funcs.get(fu, '?')}"
    return out


def self_times(trace_dir: str) -> collections.Counter:
    """Self time (ns) per XLA operation name over XLA's compute threads in a trace."""
    path = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))[-1]
    data = jax.profiler.ProfileData.from_file(path)
    own: collections.Counter = collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            if "XLAEigen" not in line.name:
                continue
            events = sorted(
                ((e.start_ns, e.start_ns + e.duration_ns, e.name) for e in line.events),
                key=lambda e: (e[0], -e[1]),
            )
            stack: list = []
            for start, end, name in events:
                while stack and stack[-1][1] <= start:
                    stack.pop()
                if stack:  # nested: its time is not its parent's own
                    own[stack[-1][2]] -= end - start
                own[name] += end - start
                stack.append((start, end, name))
    return own


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--backend", default="structured_jit")
    ap.add_argument("--steps", type=int, default=100, help="MPC steps in the window")
    ap.add_argument("--top", type=int, default=25, help="functions listed")
    args = ap.parse_args()
    B = args.batch
    cp, track = jaxdrift.ControllerParams(), stadium()
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(0.6, 1.2, B))

    def run(steps, trace=None):
        timings = Timings()
        if trace:
            jax.profiler.start_trace(trace)
        t0 = time.perf_counter()
        out = run_batch(
            vp,
            cp,
            track,
            n_laps=6,
            backend=get_backend(args.backend),
            timings=timings,
            max_steps=steps,
        )
        wall = time.perf_counter() - t0
        if trace:
            jax.profiler.stop_trace()
        return wall, timings.as_dict(), out

    _, _, probe = run(900)  # compiles; the follower laps end at the first MPC step
    first = min(int(jnp.flatnonzero(jnp.asarray(m) == 1)[0]) for m in probe.rec.mode)
    run(first + SKIP + 2)
    traces = tempfile.mkdtemp(prefix="jaxdrift_trace_")
    wa, ta, _ = run(first + SKIP, os.path.join(traces, "a"))
    wb, tb, _ = run(first + SKIP + args.steps, os.path.join(traces, "b"))
    qps = tb["steps"] - ta["steps"]
    names: dict[str, str] = {}
    for path in glob.glob(os.path.join(DUMP, "*cpu_after_optimizations.txt")):
        names.update(stack_frames(path))
    a, b = self_times(os.path.join(traces, "a")), self_times(os.path.join(traces, "b"))
    by_fn: collections.Counter = collections.Counter()
    for op in b:
        by_fn[names.get(op, f"({op.split('.')[0]})")] += b[op] - a.get(op, 0)
    total = sum(by_fn.values())
    by_file: collections.Counter = collections.Counter()
    for fn, ns in by_fn.items():
        by_file[fn.split(":")[0]] += ns
    print(
        f"{args.backend}, B = {B}, {args.steps} MPC steps ({qps} QPs), load "
        f"{os.getloadavg()[0]:.2f}, XLA_FLAGS {os.environ['XLA_FLAGS']!r}"
    )
    print(
        f"wall by difference: {1e3 * (wb - wa) / qps:.3f} ms / instance-step; XLA threads' "
        f"self time: {total / 1e6 / qps:.3f} ms / instance-step\n"
    )
    # as tables, so that studies/benchmarks/record.py keeps them for the benchmarks page
    print("per file (XLA self time)\n")
    print("| file | ms / instance-step | share |")
    print("|---|---:|---:|")
    for fn, ns in by_file.most_common(12):
        print(f"| {fn} | {ns / 1e6 / qps:.4f} | {100 * ns / total:.1f} % |")
    print("\nper function (XLA self time)\n")
    print("| function | ms / instance-step | share |")
    print("|---|---:|---:|")
    for fn, ns in by_fn.most_common(args.top):
        print(f"| `{fn}` | {ns / 1e6 / qps:.4f} | {100 * ns / total:.1f} % |")


if __name__ == "__main__":
    sys.exit(main())
