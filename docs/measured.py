"""A Sphinx extension: the numbers a findings page quotes are checked against the study's
stored output, so a result that changes fails the build instead of leaving a stale sentence.

A page writes a measured number as a role whose text names where the number comes from and
what the page says it is::

    {measured}`real_circuits/instances.csv[track=paper80, mu=0.6].first_drift_lap = 8`
    {measured}`max real_circuits/sweep_laps_tidy.csv[lap=12].max_abs_beta_deg = 38.3`
    {measured}`count real_circuits/sweep_laps_tidy.csv[accepted=1] = 288`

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
    r"(?:\.(?P<column>[A-Za-z0-9_]+))?\s*=\s*(?P<quoted>.+?)\s*$"
)


class MeasuredError(ValueError):
    """A quoted number that its stored output does not give (or cannot be looked up)."""


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _matches(cell: str, want: str, column: str) -> bool:
    if column == "track" and ("/" in cell or cell.endswith(".toml")):
        cell = Path(cell).stem
    a, b = _number(cell), _number(want)
    if a is not None and b is not None:
        return a == b
    return cell.strip() == want.strip()


def _rows(path: Path) -> list[dict]:
    if path.suffix == ".csv":
        with path.open(newline="") as f:
            return list(csv.DictReader(f))
    if path.suffix == ".json":
        data = json.loads(path.read_text())
        return data if isinstance(data, list) else [data]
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


def _pick(file: str, filters: str | None, text: str, outputs: Path) -> list[dict]:
    """The rows of a stored output that the filters keep."""
    path = outputs / file
    if not path.is_file():
        shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
        raise MeasuredError(f"{text!r}: no stored output {shown}")
    rows = _rows(path)
    if filters:
        for item in (f.strip() for f in filters.split(",") if f.strip()):
            negate = "!=" in item
            key, sep, want = (s.strip() for s in item.replace("!=", "=", 1).partition("="))
            if not sep:
                raise MeasuredError(f"{text!r}: filter {item!r}; write column=value")
            if rows and key not in rows[0]:
                raise MeasuredError(
                    f"{text!r}: {file} has no column {key!r}; it has {', '.join(rows[0])}"
                )
            rows = [r for r in rows if _matches(str(r.get(key, "")), want, key) != negate]
    return rows


def look_up(text: str, outputs: Path = OUTPUTS):
    """The stored value a role's text names, and the text the page quotes."""
    m = PATTERN.match(text)
    if not m:
        raise MeasuredError(
            f"{text!r}: write [AGGREGATE ]STUDY/FILE[column=value, ...].COLUMN = QUOTED"
        )
    agg, file, filters, column, quoted = m.group("agg", "file", "filters", "column", "quoted")
    if agg is not None and agg not in AGGREGATES:
        raise MeasuredError(f"{text!r}: aggregate {agg!r}; allowed: {', '.join(AGGREGATES)}")
    rows = _pick(file, filters, text, outputs)
    if agg == "count":
        return len(rows), quoted
    if column is None:
        raise MeasuredError(f"{text!r}: name the column (.COLUMN) the number is read from")
    if rows and column not in rows[0]:
        raise MeasuredError(f"{text!r}: {file} has no column {column!r}")
    values = [r[column] for r in rows]
    if agg is None:
        if len(values) != 1:
            raise MeasuredError(
                f"{text!r}: the filters pick {len(values)} rows of {file}; pick one, or aggregate"
            )
        return values[0], quoted
    numbers = [v for v in (_number(str(x)) for x in values) if v is not None]
    if not numbers:
        raise MeasuredError(f"{text!r}: no numeric {column!r} in the picked rows")
    reduce = {
        "min": min,
        "max": max,
        "sum": sum,
        "mean": lambda xs: sum(xs) / len(xs),
    }[agg]
    return reduce(numbers), quoted


def check(text: str, outputs: Path = OUTPUTS) -> str:
    """The quoted text, if the stored output gives it; else :class:`MeasuredError`."""
    stored, quoted = look_up(text, outputs)
    if not agrees(stored, quoted):
        raise MeasuredError(f"{text!r}: the stored output says {stored!r}, the page {quoted!r}")
    return quoted


# <!-- jaxdrift:table STUDY/FILE[filters] columns=a,b,c --> on a line of its own: the
# stored rows themselves as a table, for a page that shows a whole table of a study
TABLE_MARKER = re.compile(r"^<!-- jaxdrift:table (.+?) -->$", re.MULTILINE)


def _shown(value: str) -> str:
    x = _number(value)
    if x is None:
        return value if value.strip() else "-"
    if len(value.strip()) <= 5:  # as the study wrote it: 0.6, 12, 38.0
        return value.strip()
    return f"{x:.3f}" if abs(x) < 100 else f"{x:.1f}"


def stored_table(text: str, outputs: Path = OUTPUTS) -> str:
    """A Markdown table of a stored output's rows (picked by the role's filters) and
    columns (``columns=a,b,c``, every column if left out); longer numbers to 3 decimals."""
    spec, _, opts = text.partition(" columns=")
    m = re.match(r"^\s*(?P<file>[^\s\[]+?\.(?:csv|json))(?:\[(?P<filters>[^\]]*)\])?\s*$", spec)
    if not m:
        raise MeasuredError(f"{text!r}: write STUDY/FILE[column=value, ...] columns=a,b,c")
    rows = _pick(m.group("file"), m.group("filters"), text, outputs)
    if not rows:
        raise MeasuredError(f"{text!r}: the filters pick no row")
    columns = [c.strip() for c in opts.split(",")] if opts.strip() else list(rows[0])
    for c in columns:
        if c not in rows[0]:
            raise MeasuredError(f"{text!r}: {m.group('file')} has no column {c!r}")
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_shown(str(r[c])) for c in columns) + " |")
    return "\n".join(lines)


def fill_tables(text: str, where: str = "", outputs: Path = OUTPUTS) -> str:
    def fill(match: re.Match) -> str:
        try:
            return stored_table(match.group(1), outputs)
        except MeasuredError as err:
            raise MeasuredError(f"{where}: {err}") from None

    return TABLE_MARKER.sub(fill, text)


def _source_read(app, docname, source):
    source[0] = fill_tables(source[0], docname)


def measured_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    from docutils import nodes

    try:
        shown = check(text)
    except MeasuredError as err:
        msg = inliner.reporter.error(f"measured: {err}", line=lineno)
        return [inliner.problematic(rawtext, rawtext, msg)], [msg]
    return [nodes.Text(shown)], []


def setup(app):
    app.add_role("measured", measured_role)
    app.connect("source-read", _source_read)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
