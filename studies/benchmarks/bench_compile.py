"""What compilation costs a run, per backend: cold, from the persistent cache, and as a share
of a small run and of the main job.

Run::

    python studies/benchmarks/bench_compile.py            # small run and main job, ~6 min
    python studies/benchmarks/bench_compile.py --small    # the small run only, ~1 min

Every row is a fresh Python process (so nothing is compiled in memory yet) with its own
compilation cache folder: ``cold`` starts from an empty folder, ``cached`` runs the same
command again on the folder the cold run filled. Rows:

- small run: ``run_batch`` of one stadium instance (mu = 0.8, 3 laps: two follower laps and
  one MPC lap). ``compile`` is what JAX's compile log says went to tracing, lowering and
  XLA compilation (``jax_log_compiles``), summed over every jitted function; ``largest``
  names the function that took most of it.
- main job: ``jaxdrift run --no-bound`` (paper80, mu = 0.6, 12 laps, its report and
  figures; ``--no-bound`` because the lap-time bound is solved once and cached on disk, so
  it would be timed on the first run only), wall time of the command.

The backends are run in the same call, one after another, so their ratios share the
machine's load (printed before and after each row).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

BACKENDS = ("daqp", "structured_jit", "clarabel")

SMALL = """
import logging, sys, time
import jax, jax.numpy as jnp
jax.config.update("jax_log_compiles", True)
logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stderr)
import jaxdrift
from jaxdrift.storage.cache import enable_compilation_cache
from jaxdrift.sim.driver import run_batch
from jaxdrift.track import stadium
enable_compilation_cache(sys.argv[2])
t0 = time.perf_counter()
r = run_batch(jaxdrift.VehicleParams(mu=jnp.asarray([0.8])), jaxdrift.ControllerParams(),
              stadium(), n_laps=3, backend=sys.argv[1])
print("WALL", time.perf_counter() - t0, "LAP", float(r.book.lap_time[0][-1]))
"""

LOG = re.compile(
    r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation) "
    r"(?:of )?(?:jit\()?([\w<>]+)\)?(?: for jit)? in ([0-9.e-]+) sec"
)


def load() -> str:
    return f"{os.getloadavg()[0]:.2f}"


def small(backend: str, cache: str) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("JAXDRIFT_XLA_CACHE", None)
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", SMALL, backend, cache], env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(f"{backend}: small run failed\n{done.stderr[-3000:]}")
    per: dict[str, float] = {}
    for _stage, name, sec in LOG.findall(done.stderr):
        per[name] = per.get(name, 0.0) + float(sec)
    run_wall = float(done.stdout.split("WALL")[1].split()[0])
    lap = float(done.stdout.split("LAP")[1].split()[0])
    top = max(per, key=per.get) if per else "-"
    return {
        "process": wall,
        "run": run_wall,
        "compile": sum(per.values()),
        "top": top,
        "top_s": per.get(top, 0.0),
        "lap": lap,
    }


def main_job(backend: str, cache: str, out: str) -> float:
    env = dict(os.environ, JAXDRIFT_XLA_CACHE=cache, JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "jaxdrift", "run", "--no-bound", "--backend", backend,
           "--out", out]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{backend}: jaxdrift run failed\n{done.stderr[-3000:]}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--small", action="store_true", help="the small run only")
    ap.add_argument(
        "--backends",
        default="daqp,structured_jit",
        help=f"comma-separated, of {', '.join(BACKENDS)}",
    )
    args = ap.parse_args(argv)
    backends = [b for b in args.backends.split(",") if b]
    for b in backends:
        if b not in BACKENDS:
            ap.error(f"--backends: {b!r}; allowed: {', '.join(BACKENDS)}")
    import jax

    print(
        f"machine: {platform.processor() or platform.machine()} | "
        f"{len(os.sched_getaffinity(0))} cores | python {platform.python_version()} | "
        f"jax {jax.__version__}\n"
    )
    print("Small run (stadium, 1 instance, 3 laps), a fresh process per row:\n")
    print(
        "| backend | cache | compile (s) | largest | run (s) | process (s) | last lap (s) | load |"
    )
    print("|---|---|---:|---|---:|---:|---:|---|")
    with tempfile.TemporaryDirectory() as tmp:
        laps = {}
        for b in backends:
            cache = os.path.join(tmp, f"xla_{b}")
            for label in ("cold", "cached"):
                l0 = load()
                r = small(b, cache)
                laps.setdefault(b, r["lap"])
                print(
                    f"| {b} | {label} | {r['compile']:.1f} | {r['top']} {r['top_s']:.1f} | "
                    f"{r['run']:.1f} | {r['process']:.1f} | {r['lap']:.6f} | "
                    f"{l0}-{load()} |",
                    flush=True,
                )
        if not args.small:
            print(
                "\nMain job (`jaxdrift run --no-bound`: paper80, mu = 0.6, 12 laps, report "
                "and figures), wall time of the command:\n"
            )
            print("| backend | cold (s) | cached (s) | load |")
            print("|---|---:|---:|---|")
            for b in backends:
                cache = os.path.join(tmp, f"main_{b}")
                l0 = load()
                walls = [main_job(b, cache, os.path.join(tmp, f"run_{b}_{i}")) for i in range(2)]
                print(f"| {b} | {walls[0]:.1f} | {walls[1]:.1f} | {l0}-{load()} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
