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
DEFINITIONS = ("Final values are those of the final recoverable (last accepted) lap; the final "
               "state is that of the last lap driven (Limit grip: max |beta| >= beta_th "
               "without sustained joint criterion). The bound is the minimum-time lap of the "
               "same plant on the same track (`jaxdrift bound`); '-' where it was not "
               "computed.")  # fmt: skip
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
        def cell(v, fmt):
            if self._missing(v):
                return "-"
            return format(v, fmt) if fmt else str(v).replace("|", "\\|")

        heads = [h.replace("|", "\\|") for _, h, _ in self.columns]
        align = "|" + "|".join("---:" if f else ":---" for _, _, f in self.columns) + "|"
        lines = [f"# {self.title}", "", self.header, "", "| " + " | ".join(heads) + " |", align]
        for row in self.rows:
            lines.append("| " + " | ".join(cell(row.get(k), f) for k, _, f in self.columns) + " |")
        if self.notes:
            lines += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([h for _, h, _ in self.columns])
        for row in self.rows:
            vals = [row.get(k) for k, _, _ in self.columns]
            w.writerow(["" if self._missing(v) else (round(v, 6) if isinstance(v, float) else v)
                        for v in vals])  # fmt: skip
        return buf.getvalue()

    def write(self, stem: Path) -> list[Path]:
        return [store.save_text(self.markdown(), stem.with_suffix(".md")),
                store.save_text(self.csv(), stem.with_suffix(".csv"))]  # fmt: skip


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


def summary_rows(view) -> list[dict]:
    rows = []
    bound = instance_bounds(view)
    for idx, vals in view.instances():
        row = {d: (str(v) if _is_word(v) or d == "method" else float(v)) for d, v in vals.items()}
        row.update(first=lap_or_none(view.first[idx]), final=lap_or_none(view.final_lap[idx]),
                   time=float(view.final_time[idx]), t_bound=float(bound[idx]),
                   ratio=float(view.final_time[idx]) / float(bound[idx]),
                   beta=float(view.final_beta[idx]),
                   rho=float(view.final_rho[idx]), vmax=float(view.final_vmax[idx]),
                   state=str(view.final_state[idx]),
                   n_drift=int(np.sum(view.events[idx] == "D")),
                   n_rejected=int(np.sum(view.events[idx] == "X")))  # fmt: skip
        rows.append(row)
    return rows


def _is_word(v) -> bool:
    """A string-valued axis value (a tyre law, a speed equation, a method)."""
    return isinstance(v, str | np.str_)


def dim_cols(view):
    """Columns of the swept dims: words as they are, numbers to four digits."""
    return [(d, d, "" if d == "method" or any(_is_word(v) for v in view.coords[d]) else ".4g")
            for d in view.dims]  # fmt: skip


def csv_text(rows) -> str:
    """Rows (the first one the header) as CSV text."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()
