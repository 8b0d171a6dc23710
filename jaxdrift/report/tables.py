"""Report tables: a :class:`Table` written as Markdown and CSV, the per-instance summary
rows every kind shares, and how values are written in cells and file names."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxdrift.storage import store

SUMMARY_COLS = [("first", "first drift lap", "d"), ("final", "final recoverable lap", "d"),
                ("time", "lap time (s)", ".2f"), ("t_bound", "bound (s)", ".2f"),
                ("ratio", "time / bound", ".2f"), ("beta", "max |beta| (deg)", ".2f"),
                ("rho", "max rho_r", ".3f"), ("vmax", "peak speed (m/s)", ".3f"),
                ("n_drift", "drift laps", "d"), ("n_rejected", "rejected laps", "d"),
                ("state", "final state", "")]  # fmt: skip
DEFINITIONS = (
    "Final values are those of the final recoverable (last accepted) lap; the final "
    "state is that of the last lap driven (Limit grip: max |beta| >= beta_th "
    "without sustained joint criterion). The bound is the minimum-time lap of the "
    "same plant on the same track (`jaxdrift bound`); where there is none its cell "
    "says why (`failed: ...` or `not computed: ...`)."
)
# A row's bound status (jaxdrift.analysis.bound_status) stands in the bound's cell when
# there is no number, and gets a column of its own in the CSV, whose bound column stays numeric.
BOUND_KEY, STATUS_KEY = "t_bound", "bound_status"
STATUS_COL = (STATUS_KEY, "bound status", "")
# Table headings of the drift thresholds (keys of jaxdrift.analysis.relabel.THRESHOLDS).
THRESH_LABEL = {"beta_th_deg": "beta_th (deg)", "r_th": "r_th (rad/s)", "rho_th": "rho_th",
                "t_d": "T_d (s)"}  # fmt: skip


@dataclass
class Table:
    """A report table: ``columns`` are ``(key, heading, format)``; format ``""`` = str."""

    title: str
    header: str
    columns: list
    rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @staticmethod
    def _missing(v) -> bool:
        return v is None or (isinstance(v, float) and not math.isfinite(v))

    def markdown(self) -> str:
        heads = [h.replace("|", "\\|") for _, h, _ in self.columns]
        align = "|" + "|".join("---:" if f else ":---" for _, _, f in self.columns) + "|"
        lines = [f"# {self.title}", "", self.header, "", "| " + " | ".join(heads) + " |", align]
        for row in self.rows:
            cells = [cell_text(row, k, f).replace("|", "\\|") for k, _, f in self.columns]
            lines.append("| " + " | ".join(cells) + " |")
        notes = self.notes + self._bound_notes()
        if notes:
            lines += [""] + [f"- {n}" for n in notes]
        return "\n".join(lines) + "\n"

    def _bound_notes(self) -> list[str]:
        """The full reason of every missing bound the rows show (their cells show it up to
        its first ';'), when a bound column is shown."""
        if not any(k == BOUND_KEY for k, _, _ in self.columns):
            return []
        from jaxdrift.analysis.bound_status import SOLVED, missing_note

        rows = [r for r in self.rows if r.get(STATUS_KEY, SOLVED) != SOLVED]
        return missing_note(
            [r[STATUS_KEY] for r in rows], [r.get("instance_name", "") for r in rows]
        )

    def csv_columns(self) -> list:
        """The columns of the CSV: the table's, and the bound status beside its bound."""
        keys = [k for k, _, _ in self.columns]
        if BOUND_KEY not in keys or STATUS_KEY in keys:
            return self.columns
        at = keys.index(BOUND_KEY) + 1
        return self.columns[:at] + [STATUS_COL] + self.columns[at:]

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        cols = self.csv_columns()
        w.writerow([h for _, h, _ in cols])
        for row in self.rows:
            vals = [row.get(k) for k, _, _ in cols]
            w.writerow(
                [
                    "" if self._missing(v) else (round(v, 6) if isinstance(v, float) else v)
                    for v in vals
                ]
            )
        return buf.getvalue()

    def write(self, stem: Path) -> list[Path]:
        return [
            store.save_text(self.markdown(), stem.with_suffix(".md")),
            store.save_text(self.csv(), stem.with_suffix(".csv")),
        ]


def cell_text(row: dict, key: str, fmt: str) -> str:
    """One cell of ``row`` as text: ``row[key + ":text"]`` where the row gives one (a value
    written with the digits its uncertainty supports; the CSV keeps the value), ``-`` where
    the value is missing, except a bound, where the row's bound status says why."""
    if row.get(f"{key}:text") is not None:
        return str(row[f"{key}:text"])
    v = row.get(key)
    if Table._missing(v):
        status = row.get(STATUS_KEY)
        if key == BOUND_KEY and status is not None:
            from jaxdrift.analysis.bound_status import cell_text as status_cell

            return status_cell(status)
        return "-"
    return format(v, fmt) if fmt else str(v)


def lap_or_none(v):
    return None if v is None or int(v) < 0 else int(v)


def fmt_value(v) -> str:
    if isinstance(v, float | np.floating):
        return f"{float(v):g}"
    return str(v)


def safe(v) -> str:
    """A value as a file-name part: no dots (``store`` appends suffixes), no spaces."""
    return fmt_value(v).replace(".", "p").replace(" ", "").replace("-", "m")


def num(v) -> str:
    """A swept value for labels: ``0.6``, ``1.0``, ``0.4127`` (at least one decimal)."""
    text = f"{float(v):.4g}"
    return text if ("." in text or "e" in text) else text + ".0"


def paren(text: str) -> str:
    return f" ({text})" if text else ""


def instance_bounds(view) -> np.ndarray:
    """Each instance's minimum-time lap (s) over the swept grid; NaN where not computed."""
    if "lap_time_bound" not in view.ds:
        return np.full(view.shape, np.nan)
    ref = view.ds["lap_time"].isel(lap=0, drop=True)
    return view.ds["lap_time_bound"].broadcast_like(ref).transpose(*view.dims).values


def instance_bound_status(view) -> np.ndarray | None:
    """Each instance's bound status over the swept grid (:mod:`jaxdrift.analysis.
    bound_status`), or None when the result holds no bound."""
    from jaxdrift.analysis.bound_status import bound_status

    status = bound_status(view.ds)
    if status is None:
        return None
    ref = view.ds["lap_time"].isel(lap=0, drop=True)
    return status.broadcast_like(ref).transpose(*view.dims).values.astype(str)


def instance_name(view, vals: dict) -> str:
    """``mu = 0.8, plant.tire = magic_formula``: the values of the dims that vary."""
    varying = [d for d in view.dims if view.ds.sizes[d] > 1] or view.dims
    return ", ".join(f"{d} = {fmt_value(vals[d])}" for d in varying)


def with_bound_status(row: dict, status, name: str = "") -> dict:
    """``row`` with its instance's bound status (None: the result holds no bound); a bound
    that is not solved has no ratio."""
    if status is None:
        return row
    row.update(bound_status=str(status), instance_name=name)
    if status != "solved":
        for key in (k for k in ("t_bound", "ratio") if k in row):
            row[key] = float("nan")
    return row


def summary_rows(view) -> list[dict]:
    rows = []
    bound = instance_bounds(view)
    status = instance_bound_status(view)
    for idx, vals in view.instances():
        row = {d: (str(v) if _is_word(v) or d == "method" else float(v)) for d, v in vals.items()}
        row.update(
            first=lap_or_none(view.first[idx]),
            final=lap_or_none(view.final_lap[idx]),
            time=float(view.final_time[idx]),
            t_bound=float(bound[idx]),
            ratio=float(view.final_time[idx]) / float(bound[idx]),
            beta=float(view.final_beta[idx]),
            rho=float(view.final_rho[idx]),
            vmax=float(view.final_vmax[idx]),
            state=str(view.final_state[idx]),
            n_drift=int(np.sum(view.events[idx] == "D")),
            n_rejected=int(np.sum(view.events[idx] == "X")),
        )
        rows.append(
            with_bound_status(
                row, None if status is None else status[idx], instance_name(view, vals)
            )
        )
    return rows


def _is_word(v) -> bool:
    """A string-valued axis value (a tyre law, a speed equation, a method)."""
    return isinstance(v, str | np.str_)


def dim_cols(view):
    """Columns of the swept dims: words as they are, numbers to four digits."""
    return [
        (d, d, "" if d == "method" or any(_is_word(v) for v in view.coords[d]) else ".4g")
        for d in view.dims
    ]


def csv_text(rows) -> str:
    """Rows (the first one the header) as CSV text."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()
