"""A Sphinx extension: the numbers a findings page quotes are checked against the study's
stored output, so a result that changes fails the build instead of leaving a stale sentence.

A page writes a measured number as a role whose text names where the number comes from and
what the page says it is::

    {measured}`real_circuits/instances.csv[track=paper80, mu=0.6].first_drift_lap = 8`
    {measured}`max real_circuits/sweep_laps_tidy.csv[lap=12].max_abs_beta_deg = 26.9`
    {measured}`count real_circuits/sweep_laps_tidy.csv[accepted=1] = 288`
    {measured}`friction_sweep/table4_paper_vs_jaxdrift.csv[mu=0.6]."lap time (s), jaxdrift" = 25.11`

The page shows the quoted value (``8``). The path is under ``studies/outputs`` (the stored
outputs: the small tables a study writes, kept with the repository by
``studies/store_outputs.py``). The filters pick rows: ``column=value`` keeps the rows
whose value is equal as a number, or as text (``column=`` the empty ones), ``column!=value``
the others; a track matches its file name without folder and suffix. Without an aggregate
the filters must leave exactly one row; ``min``, ``max``, ``mean``, ``sum`` and ``count``
reduce the picked rows. The stored value matches the quoted one when it rounds to it at the quoted
number of decimals (``18.9`` accepts 18.94, not 18.96); an empty cell is quoted as ``-``.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUTPUTS = ROOT / "studies" / "outputs"
AGGREGATES = ("min", "max", "mean", "sum", "count")
PATTERN = re.compile(
    r"^\s*(?:(?P<agg>[a-z]+)\s+)?(?P<file>[^\s\[]+?\.(?:csv|json))(?:\[(?P<filters>[^\]]*)\])?"
    r'(?:\.(?:(?P<column>[A-Za-z0-9_]+)|"(?P<qcolumn>[^"]+)"))?\s*=\s*(?P<quoted>.+?)\s*$'
)


class MeasuredError(ValueError):
    """A quoted number that its stored output does not give (or cannot be looked up)."""


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _cell(value) -> str:
    """A stored value as the text a filter compares: JSON null is empty, booleans lower."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def _matches(cell: str, want: str, column: str) -> bool:
    if column == "track":  # a track file is named by its stem on either side
        cell, want = (
            Path(t).stem if ("/" in t or t.endswith(".toml")) else t for t in (cell, want)
        )
    a, b = _number(cell), _number(want)
    if a is not None and b is not None:
        # a grid value typed as printed (0.9) matches its stored form (0.8999999999999999)
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return cell.strip().lower() == want.strip().lower() if want.strip().lower() in (
        "true", "false") else cell.strip() == want.strip()  # fmt: skip


def _rows(path: Path) -> tuple[list[dict], list[str]]:
    """The rows of a stored output and its columns (a CSV's header; for JSON, every key)."""
    if path.suffix == ".csv":
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            return list(reader), list(reader.fieldnames or [])
    if path.suffix == ".json":
        data = json.loads(path.read_text())
        rows = data if isinstance(data, list) else [data]
        return rows, list(dict.fromkeys(k for r in rows for k in r))
    raise MeasuredError(f"{path.name}: a stored output is a .csv or .json file")


def _decimals(quoted: str) -> int:
    mantissa = quoted.lower().split("e")[0]
    return len(mantissa.split(".")[1]) if "." in mantissa else 0


def agrees(stored, quoted: str) -> bool:
    """Whether a stored value is what the page quotes, at the quoted precision."""
    if stored is None or (isinstance(stored, str) and stored.strip() == ""):
        return quoted.strip() in ("-", "none")
    if isinstance(stored, float) and math.isnan(stored):
        return quoted.strip() in ("-", "none")
    value, want = _number(str(stored)), _number(quoted)
    if value is None or want is None:
        return str(stored).strip() == quoted.strip()
    if "e" in quoted.lower():  # quoted in scientific notation: the same significant digits
        digits = _decimals(quoted)
        return f"{value:.{digits}e}" == f"{want:.{digits}e}"
    digits = _decimals(quoted)
    return f"{value:.{digits}f}" == f"{want:.{digits}f}"


def _pick(
    file: str, filters: str | None, text: str, outputs: Path, note_dependency=None
) -> tuple[list[dict], list[str]]:
    """The rows of a stored output that the filters keep."""
    path = outputs / file
    if not path.is_file():
        shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
        raise MeasuredError(f"{text!r}: no stored output {shown}")
    rows, columns = _rows(path)
    if filters:
        for item in (f.strip() for f in filters.split(",") if f.strip()):
            negate = "!=" in item
            key, sep, want = (s.strip() for s in item.replace("!=", "=", 1).partition("="))
            if not sep:
                raise MeasuredError(f"{text!r}: filter {item!r}; write column=value")
            if key not in columns:
                raise MeasuredError(
                    f"{text!r}: {file} has no column {key!r}; it has {', '.join(columns)}"
                )
            rows = [r for r in rows if _matches(_cell(r.get(key)), want, key) != negate]
    if note_dependency is not None:
        note_dependency(str(path))
    return rows, columns


def look_up(text: str, outputs: Path = OUTPUTS, note_dependency=None):
    """The stored value a role's text names, and the text the page quotes."""
    m = PATTERN.match(text)
    if not m:
        raise MeasuredError(
            f"{text!r}: write [AGGREGATE ]STUDY/FILE[column=value, ...].COLUMN = QUOTED"
        )
    agg, file, filters, column, quoted = m.group("agg", "file", "filters", "column", "quoted")
    column = column if column is not None else m.group("qcolumn")  # ."a name, with spaces"
    if agg is not None and agg not in AGGREGATES:
        raise MeasuredError(f"{text!r}: aggregate {agg!r}; allowed: {', '.join(AGGREGATES)}")
    rows, columns = _pick(file, filters, text, outputs, note_dependency)
    if column is not None and column not in columns:
        raise MeasuredError(f"{text!r}: {file} has no column {column!r}")
    if agg == "count":  # rows, or with a column its non-empty cells
        if column is None:
            return len(rows), quoted
        return sum(_cell(r.get(column)).strip() != "" for r in rows), quoted
    if column is None:
        raise MeasuredError(f"{text!r}: name the column (.COLUMN) the number is read from")
    values = [r.get(column) for r in rows]
    if agg is None:
        if len(values) != 1:
            raise MeasuredError(
                f"{text!r}: the filters pick {len(values)} rows of {file}; pick one, or aggregate"
            )
        return values[0], quoted
    if not values:
        raise MeasuredError(f"{text!r}: the filters pick no row of {file}")
    # empty cells are skipped; a cell that is there but no finite number is an error, so
    # that a ratio which blew up cannot drop out of a max unseen
    cells = [_cell(x).strip() for x in values]
    odd = [c for c in cells if c and _number(c) is None]
    if odd:
        raise MeasuredError(f"{text!r}: {column!r} holds {odd[0]!r}, not a finite number")
    numbers = [float(c) for c in cells if c]
    if not numbers:
        raise MeasuredError(f"{text!r}: every picked {column!r} is empty")
    reduce = {
        "min": min,
        "max": max,
        "sum": sum,
        "mean": lambda xs: sum(xs) / len(xs),
    }[agg]
    return reduce(numbers), quoted


def check(text: str, outputs: Path = OUTPUTS, note_dependency=None) -> str:
    """The quoted text, if the stored output gives it; else :class:`MeasuredError`.
    ``note_dependency(path)`` is told the file read (Sphinx rebuilds the page when it
    changes)."""
    stored, quoted = look_up(text, outputs, note_dependency)
    if not agrees(stored, quoted):
        raise MeasuredError(f"{text!r}: the stored output says {stored!r}, the page {quoted!r}")
    return quoted


# <!-- jaxdrift:table STUDY/FILE[filters] columns=a,b,c --> on a line of its own: the
# stored rows themselves as a table, for a page that shows a whole table of a study
TABLE_MARKER = re.compile(r"^[ \t]*<!--\s*jaxdrift:table\s+(.+?)\s*-->[ \t]*$", re.MULTILINE)


def _shown(value: str) -> str:
    x = _number(value)
    if x is None:
        return value.replace("|", "\\|") if value.strip() else "-"
    if len(value.strip()) <= 5:  # as the study wrote it: 0.6, 12, 38.0
        return value.strip()
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return f"{x:.3f}" if 0.01 <= abs(x) < 100 else f"{x:.4g}"


def stored_table(text: str, outputs: Path = OUTPUTS, note_dependency=None) -> str:
    """A Markdown table of a stored output's rows (picked by the role's filters) and
    columns (``columns=a,b,c``, every column if left out); longer numbers to 3 decimals."""
    spec, _, opts = text.partition(" columns=")
    m = re.match(r"^\s*(?P<file>[^\s\[]+?\.(?:csv|json))(?:\[(?P<filters>[^\]]*)\])?\s*$", spec)
    if not m:
        raise MeasuredError(f"{text!r}: write STUDY/FILE[column=value, ...] columns=a,b,c")
    rows, have = _pick(m.group("file"), m.group("filters"), text, outputs, note_dependency)
    if not rows:
        raise MeasuredError(f"{text!r}: the filters pick no row")
    # columns=a,b or, for names with commas or spaces, columns="max |beta| (deg), paper",b
    columns = [c.strip() for c in next(csv.reader([opts.strip()]))] if opts.strip() else have
    for c in columns:
        if c not in have:
            raise MeasuredError(f"{text!r}: {m.group('file')} has no column {c!r}")
    head = [c.replace("|", "\\|") for c in columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_shown(_cell(r.get(c))) for c in columns) + " |")
    return "\n".join(lines)


def fill_tables(text: str, where: str = "", outputs: Path = OUTPUTS, note_dependency=None) -> str:
    def fill(match: re.Match) -> str:
        try:
            return stored_table(match.group(1), outputs, note_dependency)
        except MeasuredError as err:
            raise MeasuredError(f"{where}: {err}") from None

    return TABLE_MARKER.sub(fill, text)


# a marker-like comment still there once every extension filled its own (reference_blocks
# reads the page first) is a typo, which the page would otherwise drop without a word
LEFTOVER = re.compile(r"^[ \t]*<!--\s*jaxdrift:", re.MULTILINE)


def check_leftovers(text: str, where: str = "") -> None:
    for m in LEFTOVER.finditer(text):
        line = text[: m.start()].count("\n") + 1
        snippet = text[m.start() : text.find("-->", m.start()) + 3]
        raise MeasuredError(f"{where}:{line}: unknown or malformed marker {snippet!r}")


def _source_read(app, docname, source):
    source[0] = fill_tables(source[0], docname, note_dependency=app.env.note_dependency)
    check_leftovers(source[0], docname)


def measured_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    from docutils import nodes

    env = getattr(inliner.document.settings, "env", None)
    try:
        shown = check(text, note_dependency=env.note_dependency if env is not None else None)
    except MeasuredError as err:
        msg = inliner.reporter.error(f"measured: {err}", line=lineno)
        return [inliner.problematic(rawtext, rawtext, msg)], [msg]
    return [nodes.Text(shown)], []


def setup(app):
    app.add_role("measured", measured_role)
    app.connect("source-read", _source_read)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
