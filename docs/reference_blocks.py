"""A Sphinx extension: the reference pages are generated from the code at build time.

A page asks for a generated block with a marker comment on a line of its own,
``<!-- jaxdrift:NAME -->``; :data:`BLOCKS` maps each NAME to the function that writes it.
So the CLI reference is the parser's own help, the spec keys are the spec reader's tables
with the parameter classes' defaults and ranges, and the Dataset schema is the variable
table that :mod:`jaxdrift.sim.results` writes into every file: none of it is a copy that
could fall behind.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^[ \t]*<!--\s*jaxdrift:([a-z_]+)\s*-->[ \t]*$", re.MULTILINE)
HELP_WIDTH = "96"  # argparse wraps at $COLUMNS; fixed, so the page is the same everywhere


def _table(header: tuple[str, ...], rows) -> str:
    def cell(x) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _subcommands(parser):
    import argparse

    for action in parser._actions:  # argparse keeps its subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def cli_reference() -> str:
    """Every subcommand's ``--help``, nested ones included, as the parser prints it."""
    from jaxdrift.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_WIDTH
    try:
        root = build_parser()
        out = ["## jaxdrift", "", "```text", root.format_help().rstrip(), "```", ""]
        todo = [(f"jaxdrift {name}", sub) for name, sub in _subcommands(root)]
        while todo:
            name, parser = todo.pop(0)
            out += [f"## {name}", "", "```text", parser.format_help().rstrip(), "```", ""]
            todo[:0] = [(f"{name} {n}", s) for n, s in _subcommands(parser)]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


def _default(value) -> str:
    import numpy as np

    arr = np.asarray(value)
    if arr.dtype.kind in "fc" and arr.ndim == 0:
        v = float(arr)
        return "inf" if math.isinf(v) else f"{v:g}"
    return str(value.item() if hasattr(value, "item") and arr.ndim == 0 else value)


def _param_rows(cls, meta: dict, int_ranges: dict) -> list[tuple]:
    from jaxdrift.params import describe_range as _describe

    ranges = cls._ranges()
    inf_ok = cls._inf_ok() if hasattr(cls, "_inf_ok") else frozenset()
    default = cls()
    rows = []
    for f in dataclasses.fields(cls):
        if f.name == "model":
            continue
        units, text = meta.get(f.name, ("", ""))
        if f.name in int_ranges:
            lo, hi = int_ranges[f.name]
            allowed = f"integer {lo}..{hi}"
        elif f.name in ranges:
            allowed = _describe(ranges[f.name])
            if f.name in inf_ok:
                allowed = allowed[:-4] + "inf] (inf: none)"
        else:
            allowed = ""
        rows.append((f"`{f.name}`", units, text, _default(getattr(default, f.name)), allowed))
    return rows


def spec_reference() -> str:
    """The study file's keys: top level (with :class:`StudySpec`'s defaults), kinds, and the
    parameter sections with each field's unit, meaning, default and allowed range."""
    from jaxdrift.params import INT_RANGES, ControllerParams, VehicleParams
    from jaxdrift.sim.detector import DetectorParams
    from jaxdrift.sim.results import CONTROLLER_META, DETECTOR_META, VEHICLE_META
    from jaxdrift.sweep import spec

    fields = {f.name: f for f in dataclasses.fields(spec.StudySpec)}

    def top_default(name: str) -> str:
        f = fields.get(name)
        if f is None:
            return (
                "(section)"
                if name
                in {
                    "sweep",
                    "vehicle",
                    "controller",
                    "detector",
                    "thresholds",
                    "reachability",
                    "model",
                    "boundary",
                    "perturbation",
                }
                else ""
            )
        if f.default is not dataclasses.MISSING:
            return repr(f.default)
        if f.default_factory is not dataclasses.MISSING:
            return repr(f.default_factory())
        return "required"

    out = ["## Top-level keys", "",
           _table(("key", "default"), [(f"`{k}`", top_default(k)) for k in sorted(spec._TOP)]),
           "", "## kind", "", ", ".join(f"`{k}`" for k in spec.KINDS), "",
           "## [vehicle] (and [model], the controller's model)", "",
           _table(("key", "unit", "meaning", "default", "allowed"),
                  [("`model`", "", "the model's class ([vehicle] only)",
                    "the single-track model", spec.MODEL_KEY),
                   *_param_rows(VehicleParams, VEHICLE_META, {})]),
           "", "## [controller]", "",
           _table(("key", "unit", "meaning", "default", "allowed"),
                  _param_rows(ControllerParams, CONTROLLER_META, INT_RANGES)),
           "", "## [detector]", ""]  # fmt: skip
    det = DetectorParams()

    def det_default(key: str) -> str:  # the spec takes the sideslip threshold in degrees
        if key == "beta_th_deg":
            return f"{math.degrees(float(det.beta_th_rad)):g}"
        return _default(getattr(det, key))

    out.append(
        _table(
            ("key", "unit", "meaning", "default"),
            [(f"`{k}`", *DETECTOR_META[k], det_default(k)) for k in spec._DETECTOR],
        )
    )
    reach = [(f"`{k}`", kind, unit) for k, (kind, unit) in spec._REACH.items()]
    out += ["", "## [reachability]", "", _table(("key", "one value or an axis", "unit"), reach)]
    return "\n".join(out) + "\n"


def schema_reference() -> str:
    """The variables :mod:`jaxdrift.sim.results` writes, with units and long names."""
    from jaxdrift.sim import results as R

    out = []
    for title, meta in (
        ("Per sample (dims: instance, sample)", R.TRAJ_META),
        ("Per lap (dims: instance, lap)", R.LAP_META),
        ("Per instance", R.INSTANCE_META),
        ("Per replicate", R.REPLICATE_META),
        ("Plans, with --record-plans (dims: lap, step, node, state)", R.PLAN_META),
    ):
        rows = [(f"`{k}`", *(v if isinstance(v, tuple) else (v,))) for k, v in meta.items()]
        width = max(len(r) for r in rows)
        header = ("variable", "unit", "long name", "", "")[:width]
        out += [f"## {title}", "", _table(header, [r + ("",) * (width - len(r)) for r in rows]), ""]
    return "\n".join(out)


BLOCKS = {"cli": cli_reference, "spec_keys": spec_reference, "schema": schema_reference}

# <!-- jaxdrift:benchmark SCRIPT [table=N] [args="..."] -->: one table a benchmark printed,
# from every recorded run of it (studies/benchmarks/record.py)
BENCH_MARKER = re.compile(r"^[ \t]*<!--\s*jaxdrift:benchmark\s+(.+?)\s*-->[ \t]*$", re.MULTILINE)
BENCH_DIR = ROOT / "studies" / "benchmarks"


def _bench_options(text: str, where: str) -> tuple[str, dict]:
    words = shlex.split(text)
    script, opts = words[0], {"table": "1", "args": None}
    for word in words[1:]:
        key, sep, value = word.partition("=")
        if not sep or key not in opts:
            raise ValueError(
                f'{where}: benchmark marker option {word!r}; allowed: table=N, args="..."'
            )
        opts[key] = value
    if not opts["table"].isdigit() or int(opts["table"]) < 1:
        raise ValueError(
            f"{where}: benchmark marker table={opts['table']}; allowed: an integer >= 1"
        )
    return script, opts


def _machine(m: dict) -> str:
    cpu = re.sub(r"\s+", " ", str(m.get("cpu", "?"))).replace("(R)", "").replace("(TM)", "")
    cpu = re.sub(r" (CPU|Processor)\b", "", cpu).split(" @ ")[0]
    return f"{cpu}, {m.get('cores', '?')} cores"


def benchmark_table(
    text: str, where: str = "", records_dir: Path | None = None, note_dependency=None
) -> str:
    """The table ``table=N`` (1-based) of every recorded run of a benchmark script, newest
    first, each row with the run's date, commit, machine and load; runs whose table has
    another header get a table of their own. No recorded run is an error: the page would
    show nothing measured."""
    if str(BENCH_DIR) not in sys.path:
        sys.path.insert(0, str(BENCH_DIR))
    import record as bench_record

    script, opts = _bench_options(text, where)
    folder = records_dir or bench_record.RECORDS
    if note_dependency is not None:  # a new recorded run rebuilds the page
        note_dependency(str(folder / f"{Path(script).stem}.jsonl"))
    records = bench_record.load(script, folder)
    if opts["args"] is not None:
        want = shlex.split(opts["args"])
        records = [r for r in records if r["args"] == want]
    n = int(opts["table"])
    picked = [(r, r["tables"][n - 1]) for r in records if len(r["tables"]) >= n]
    if not picked:
        args = f" with args {opts['args']!r}" if opts["args"] is not None else ""
        how = f"python studies/benchmarks/record.py {Path(script).stem}.py {opts['args'] or ''}"
        raise ValueError(
            f"{where}: no recorded run of {script}{args} printed a table {n}; "
            f"record one with {how.rstrip()}"
        )
    groups: dict[tuple, list] = {}
    for rec, table in reversed(picked):  # newest first
        groups.setdefault(tuple(table["header"]), []).append((rec, table))
    out = []
    for header, runs in groups.items():
        caption = runs[0][1]["caption"]
        if caption and not caption.startswith("|"):
            out += [f"*{caption.strip('*')}* (the latest run's line above its table)", ""]
        rows = []
        for rec, table in runs:
            sha = rec.get("commit") or "?"
            if rec.get("dirty"):
                sha += "+"
            load = f"{rec['load_mean']:.1f} (max {rec['load_max']:.1f})"
            cmd = " ".join([Path(rec["script"]).stem, *rec["args"]])
            for row in table["rows"]:
                rows.append(
                    (rec["date"][:10], f"`{sha}`", _machine(rec["machine"]), load, f"`{cmd}`", *row)
                )
        out += [_table(("date", "commit", "machine", "load", "run", *header), rows), ""]
    return "\n".join(out)


def fill_blocks(text: str, where: str = "", note_dependency=None) -> str:
    """``text`` with every marker replaced by its generated block."""

    def fill(match: re.Match) -> str:
        name = match.group(1)
        if name not in BLOCKS:
            raise ValueError(f"{where}: unknown block {name!r}; known: {', '.join(sorted(BLOCKS))}")
        return BLOCKS[name]()

    text = MARKER.sub(fill, text)
    return BENCH_MARKER.sub(
        lambda m: benchmark_table(m.group(1), where, note_dependency=note_dependency), text
    )


def _source_read(app, docname, source):
    source[0] = fill_blocks(source[0], docname, note_dependency=app.env.note_dependency)


def setup(app):
    app.connect("source-read", _source_read)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
