"""Keep a study's small output tables with the repository, for the findings pages to quote.

Run::

    python studies/store_outputs.py results/real_circuits real_circuits

copies the tables a study wrote (every ``.csv`` up to 1 MB, and ``run_record.json``,
``spec.json``, ``identity.json``) from its output folder into ``studies/outputs/NAME/``.
Track files are written relative to the repository (or by their name, if outside it), so
the stored tables do not depend on where the study ran. The findings pages read these
files through the ``{measured}`` role (docs/measured.py): storing a new run's outputs makes
every sentence that quotes a number it changed fail the docs build until it is rewritten.
``results.nc`` and the chunks stay out (hundreds of MB); the stored identity names the
study's inputs, so the same command remakes them.
"""

from __future__ import annotations

import argparse
import csv
import io
import re
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUTPUTS = ROOT / "studies" / "outputs"
KEEP_JSON = ("run_record.json", "spec.json", "identity.json")
MAX_BYTES = 1_000_000


def portable(cell: str) -> str:
    """A track file's path relative to the repository, or its name outside it."""
    if not cell.endswith(".toml") or not cell.startswith("/"):  # only absolute paths
        return cell
    path = Path(cell)
    try:
        return path.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return path.name


def portable_csv(text: str) -> str:
    rows = list(csv.reader(io.StringIO(text)))
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows([[portable(c) for c in r] for r in rows])
    return out.getvalue()


def store(results: Path, name: str, outputs: Path = OUTPUTS) -> list[Path]:
    """Copy ``results``' tables to ``outputs/name``; return the files written."""
    if not re.fullmatch(r"[a-z0-9_]+", name):
        raise SystemExit(f"store_outputs.py: name {name!r}; allowed: lower-case letters, digits, _")
    if not results.is_dir():
        raise SystemExit(f"store_outputs.py: {results} is not a folder")
    dest = outputs / name
    if results.resolve() == dest.resolve():
        raise SystemExit(f"store_outputs.py: {results} is the stored output itself")
    every = sorted(results.glob("*.csv"))
    tables = [p for p in every if p.stat().st_size <= MAX_BYTES]
    for p in every:
        if p not in tables:
            print(
                f"store_outputs.py: {p.name} left out (over {MAX_BYTES:,} bytes)", file=sys.stderr
            )
    if not tables:
        raise SystemExit(
            f"store_outputs.py: {results} holds no .csv table (is it a study's output?)"
        )
    # everything is read before the old copy goes: a stored output is one run's, never a mix
    contents = {p.name: portable_csv(p.read_text()) for p in tables}
    for fname in KEEP_JSON:
        if (results / fname).is_file():
            contents[fname] = (results / fname).read_text().replace(str(ROOT) + "/", "")
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    written = []
    for fname, text in contents.items():
        (dest / fname).write_text(text)
        written.append(dest / fname)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="a study's output folder")
    parser.add_argument("name", help="the stored output's name, e.g. real_circuits")
    ns = parser.parse_args(argv)
    written = store(ns.results, ns.name)
    print(
        f"stored {len(written)} files in {(OUTPUTS / ns.name).relative_to(ROOT)}", file=sys.stderr
    )


if __name__ == "__main__":
    main()
