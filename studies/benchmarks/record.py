"""Run a benchmark script and keep the tables it prints, with the machine, date and load.

Run::

    python studies/benchmarks/record.py bench_qp.py
    python studies/benchmarks/record.py bench_engine.py --fused --quick

The script runs as it would on its own (its output is shown as it comes); every Markdown
table it prints is then appended, as one JSON line per run, to
``studies/benchmarks/records/<script>.jsonl``. The benchmarks page of the docs renders its
tables from these files (``<!-- jaxdrift:benchmark SCRIPT [TABLE] [ARGS] -->`` in a page),
so a figure on that page is always one a script printed, next to when, where and under what
load it was measured. A run that fails is not recorded.

The load is the 1-minute load average, read when the script starts, every 5 s while it
runs, and when it ends; on a 2-core machine a load above 2 means the benchmark shared its
cores, and the ratios a script prints (against a baseline in the same run) are then the
figures to compare, not the absolute times.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import subprocess
import sys
import threading
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
RECORDS = HERE / "records"
# a Markdown table row: starts and ends with a pipe
ROW = re.compile(r"^\s*\|.*\|\s*$")
RULE = re.compile(r"^\s*\|(\s*:?-+:?\s*\|)+\s*$")


def split_row(line: str) -> list[str]:
    """The cells of one table row (escaped pipes kept inside their cell)."""
    inner = line.strip()[1:-1]
    cells = re.split(r"(?<!\\)\|", inner)
    return [c.strip().replace("\\|", "|") for c in cells]


def tables(text: str) -> list[dict]:
    """Every Markdown table in ``text``: its header, rows, and the line before it (caption)."""
    lines = text.splitlines()
    found = []
    i = 0
    while i < len(lines) - 1:
        if ROW.match(lines[i]) and RULE.match(lines[i + 1]):
            header = split_row(lines[i])
            caption = ""
            for back in range(i - 1, -1, -1):
                if lines[back].strip():
                    # the line above, unless it is a row of the table before
                    caption = "" if ROW.match(lines[back]) else lines[back].strip()
                    break
            j = i + 2
            rows = []
            # a row followed by a rule is the header of the next table
            while (
                j < len(lines)
                and ROW.match(lines[j])
                and not (j + 1 < len(lines) and RULE.match(lines[j + 1]))
            ):
                cells = split_row(lines[j])
                # a short row is padded, a long one cut: the header decides the width
                rows.append((cells + [""] * len(header))[: len(header)])
                j += 1
            found.append({"caption": caption, "header": header, "rows": rows})
            i = j
        else:
            i += 1
    return found


def machine() -> dict:
    """What the figures depend on: CPU model, cores, memory, platform, JAX version."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gib = None
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        mem_gib = round(pages * size / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        pass
    try:
        import jax

        jax_version = jax.__version__
    except ImportError:
        jax_version = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": mem_gib,
        "platform": f"{platform.system()} {platform.machine()}",
        "python": platform.python_version(),
        "jax": jax_version,
    }


def commit() -> dict:
    """The repository's commit and whether the working tree differed from it."""

    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
        return done.stdout.strip() if done.returncode == 0 else ""

    sha = git("rev-parse", "--short=7", "HEAD")
    # the records and stored outputs themselves do not make a run's code differ
    dirty = bool(
        git("status", "--porcelain", "--", "jaxdrift", "studies",
            ":(exclude)studies/benchmarks/records", ":(exclude)studies/outputs")
    )  # fmt: skip
    return {"commit": sha or None, "dirty": dirty}


class LoadWatch:
    """The 1-minute load average, sampled in a thread while the benchmark runs."""

    def __init__(self, every_s: float = 5.0):
        self.every_s = every_s
        self.samples = [os.getloadavg()[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)

    def _watch(self):
        while not self._stop.wait(self.every_s):
            self.samples.append(os.getloadavg()[0])

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.samples.append(os.getloadavg()[0])

    def summary(self) -> dict:
        s = self.samples
        return {
            "load_start": round(s[0], 2),
            "load_mean": round(sum(s) / len(s), 2),
            "load_max": round(max(s), 2),
            "load_end": round(s[-1], 2),
        }


def run(script: str, args: list[str], out: Path | None = None) -> dict:
    """Run ``script`` (a file beside this one, or a path) with ``args``; return its record.

    The record is appended to ``out`` (default ``records/<script stem>.jsonl``) only if the
    script exits 0 and printed at least one table.
    """
    path = Path(script).resolve()
    if not path.is_file():
        path = HERE / script
    if not path.is_file():
        known = sorted(p.name for p in HERE.glob("*.py") if p.name != "record.py")
        raise SystemExit(f"record.py: no benchmark {script!r}; known: {', '.join(known)}")
    started = dt.datetime.now(dt.UTC)
    printed: list[str] = []
    with LoadWatch() as watch:
        proc = subprocess.Popen(
            [sys.executable, str(path), *args],
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},  # its lines as they come
        )
        assert proc.stdout is not None
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            printed.append(line)
        rc = proc.wait()
    wall = (dt.datetime.now(dt.UTC) - started).total_seconds()
    record = {
        "script": path.name,
        "args": args,
        "date": started.strftime("%Y-%m-%dT%H:%M:%SZ"),
        "wall_s": round(wall, 1),
        **commit(),
        "machine": machine(),
        **watch.summary(),
        "tables": tables("".join(printed)),
    }
    if rc != 0:
        raise SystemExit(f"record.py: {path.name} exited {rc}; nothing recorded")
    if not record["tables"]:
        raise SystemExit(f"record.py: {path.name} printed no table; nothing recorded")
    out = out or RECORDS / f"{path.stem}.jsonl"
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("a") as f:
        f.write(json.dumps(record) + "\n")
    shown = out.relative_to(ROOT) if out.is_relative_to(ROOT) else out
    print(
        f"\nrecorded {len(record['tables'])} table(s) in {shown}"
        f" (load {record['load_start']} -> {record['load_end']}, max {record['load_max']})",
        file=sys.stderr,
    )
    return record


def load(script: str, records: Path = RECORDS) -> list[dict]:
    """Every recorded run of ``script`` (with or without ``.py``), oldest first."""
    stem = Path(script).stem
    path = records / f"{stem}.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        usage="record.py [--out FILE] SCRIPT [ARGS ...]",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="records file (default: records/SCRIPT.jsonl)"
    )
    parser.add_argument("script", help="a benchmark beside this file, e.g. bench_qp.py")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the script's own arguments")
    ns = parser.parse_args(argv)
    run(ns.script, ns.args, ns.out)


if __name__ == "__main__":
    main()
