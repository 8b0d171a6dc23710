"""Which lines of the package the test suite reaches, and which a change to the suite loses.

Moving tests out of the default suite (to ``-m slow``), or giving one smaller shapes, must
not leave a line of ``jaxdrift`` that only they reached. This measures it with coverage.py
(>= 7.10: ``pip install 'coverage>=7.10'``), the suite's subprocesses included (CLI runs,
worker processes, Dask workers and notebook kernels: ``patch = subprocess`` and
multiprocessing support, so every Python process the suite starts records what it ran).

Run::

    # the default suite as it is now, and the tests it no longer runs (-m slow)
    python studies/benchmarks/suite_coverage.py run after
    python studies/benchmarks/suite_coverage.py run slow -m slow
    # the default suite of an older commit's tests, against this checkout's package
    python studies/benchmarks/suite_coverage.py run before --rev 54f82cc
    # lines `before` reaches that `after` does not (exit 1 if any)
    python studies/benchmarks/suite_coverage.py compare before after
    # lines only the slow tests reach
    python studies/benchmarks/suite_coverage.py compare slow after

``run NAME`` leaves ``results/suite_coverage/NAME.json`` (coverage's JSON report) and a
``NAME.log`` with pytest's output; ``-m`` is pytest's marker expression (default: the
suite's own, ``not slow``) and ``-k``/``--tests`` narrow the run. With ``--rev REV`` the
tests, notebooks and studies are those of commit ``REV`` (``git archive``, without its
``jaxdrift/``), run against the package of this checkout, so that line numbers agree: the
"before" of a change to the tests alone. ``--only-changed`` then runs only the test files
that differ between ``REV`` and this checkout (the others reach the same lines either way).

``compare A B [C ...]`` prints, per file, the lines ``A`` reaches that none of ``B, C, ...``
reach. The sound argument for moving tests: default(before) is contained in default(after)
united with the moved tests, so ``compare before after`` is the check, and ``compare slow
after`` names what only the opt-in tests still reach.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "results" / "suite_coverage"

RCFILE = """\
[run]
source_pkgs = jaxdrift
parallel = true
branch = false
patch = subprocess, _exit
concurrency = thread, multiprocessing
sigterm = true
data_file = {data}
disable_warnings = no-data-collected, module-not-imported, module-not-measured, couldnt-parse

[report]
ignore_errors = true
"""


def _changed_tests(rev: str) -> list[str]:
    """Test files of this checkout that differ from ``rev`` (added ones included)."""

    def git(*args):
        return subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.split()

    diff = git("diff", "--name-only", rev, "--", "tests")
    new = git("ls-files", "--others", "--exclude-standard", "tests")
    return sorted({p for p in diff + new if Path(p).name.startswith("test_")})


def _tree_at(rev: str, where: Path) -> Path:
    """Commit ``rev``'s files without its package, extracted into ``where``."""
    archive = where / "tree.tar"
    with open(archive, "wb") as f:
        subprocess.run(["git", "archive", "--format=tar", rev], cwd=ROOT, stdout=f, check=True)
    tree = where / "tree"
    with tarfile.open(archive) as tar:
        # the folder's own entry too: an empty jaxdrift/ in the working directory would be
        # a namespace package shadowing the installed one
        members = [
            m
            for m in tar.getmembers()
            if m.name != "jaxdrift" and not m.name.startswith("jaxdrift/")
        ]
        tar.extractall(tree, members=members, filter="data")
    archive.unlink()
    return tree


def run(args) -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    data_dir = Path(tempfile.mkdtemp(prefix=f"suite_coverage_{args.name}_"))
    rc_path = data_dir / "coveragerc"
    rc_path.write_text(RCFILE.format(data=data_dir / ".coverage"))
    root, tests = ROOT, args.tests
    if args.rev:
        root = _tree_at(args.rev, data_dir)
        if args.only_changed:
            old = subprocess.run(
                ["git", "ls-tree", "-r", "--name-only", args.rev, "tests"],
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.split()
            tests = [p for p in _changed_tests(args.rev) if p in old]
    env = {**os.environ, "COVERAGE_RCFILE": str(rc_path)}
    # The package is this checkout's (an editable install): in a tree from --rev there is
    # none to shadow it, and the working directory holds no jaxdrift/ either way.
    cmd = [sys.executable, "-m", "coverage", "run", f"--rcfile={rc_path}", "-m", "pytest",
           "-q", "-p", "no:cacheprovider", "-m", args.marks, *(tests or [])]  # fmt: skip
    if args.k:
        cmd += ["-k", args.k]
    log = OUT / f"{args.name}.log"
    print(f"{' '.join(cmd)}\n  in {root}; pytest's output in {log}", flush=True)
    with open(log, "w") as f:
        done = subprocess.run(cmd, cwd=root, env=env, stdout=f, stderr=subprocess.STDOUT)
    print(log.read_text().strip().splitlines()[-1])
    cov = [sys.executable, "-m", "coverage"]
    subprocess.run([*cov, "combine", "-q", f"--rcfile={rc_path}"], cwd=root, env=env, check=True)
    report = OUT / f"{args.name}.json"
    subprocess.run(
        [*cov, "json", "-q", f"--rcfile={rc_path}", "-o", str(report)],
        cwd=root,
        env=env,
        check=True,
    )
    total = json.loads(report.read_text())["totals"]
    print(
        f"{args.name}: {total['covered_lines']} of {total['num_statements']} statements "
        f"({total['percent_covered']:.1f} %) -> {report}"
    )
    return done.returncode


def _lines(name: str) -> dict[str, set[int]]:
    report = json.loads((OUT / f"{name}.json").read_text())
    out = {}
    for path, info in report["files"].items():
        rel = path[path.index("jaxdrift/") :] if "jaxdrift/" in path else path
        out[rel] = set(info["executed_lines"])
    return out


def compare(args) -> int:
    first = _lines(args.a)
    others = [_lines(n) for n in args.b]
    lost = {}
    for path, lines in sorted(first.items()):
        reached = set().union(*(o.get(path, set()) for o in others))
        if lines - reached:
            lost[path] = sorted(lines - reached)
    n = sum(len(v) for v in lost.values())
    print(f"lines {args.a} reaches that {' or '.join(args.b)} do not: {n}")
    for path, lines in lost.items():
        text = (ROOT / path).read_text().splitlines() if (ROOT / path).is_file() else []
        print(f"  {path}: {len(lines)}")
        for i in lines:
            print(f"    {i:5d}  {text[i - 1].strip() if i <= len(text) else ''}")
    return 1 if n else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the suite under coverage")
    r.add_argument("name")
    r.add_argument("-m", dest="marks", default="not slow", help="pytest marker expression")
    r.add_argument("-k", default=None, help="pytest -k expression")
    r.add_argument("--rev", default=None, help="the tests of this commit")
    r.add_argument(
        "--only-changed",
        action="store_true",
        help="with --rev: only the test files changed since it",
    )
    r.add_argument("--tests", nargs="*", default=None, help="test files or ids")
    c = sub.add_parser("compare", help="lines A reaches that none of B reach")
    c.add_argument("a")
    c.add_argument("b", nargs="+")
    args = ap.parse_args(argv)
    return run(args) if args.cmd == "run" else compare(args)


if __name__ == "__main__":
    sys.exit(main())
