"""The minimum-time bound's status of each instance: the one value that tables, figures,
CSV files and the terminal read to say whether a bound is there and, if not, why.

A result holds it as ``bound_status`` beside ``lap_time_bound`` (same dims): ``"solved"``,
``"failed: <reason>"`` (IPOPT did not solve that plant) or ``"not computed: <reason>"``
(bounds off, CasADi missing, too many new plants for ``bound = "auto"``). Files written
before the variable existed carry the reasons only in the bound's ``note`` attribute, joined
over every instance; :func:`bound_status` derives the per-instance value from it.
"""

from __future__ import annotations

import re

import numpy as np
import xarray as xr

SOLVED = "solved"
FAILED = "failed"
NOT_COMPUTED = "not computed"
NAMED_MAX = 8  # instances a note names; past it, it counts them


def status_of_note(bound: float, note: str) -> str:
    """The status of one instance from its bound (s, NaN when missing) and note."""
    note = str(note or "").strip()
    if np.isfinite(bound) and not note.startswith((FAILED, NOT_COMPUTED)):
        return SOLVED
    if note.startswith(FAILED):
        return note
    if note.startswith(NOT_COMPUTED):
        # "not computed (X)" and "not computed: X" read alike
        rest = note[len(NOT_COMPUTED) :].strip().removeprefix(":").strip()
        if rest.startswith("(") and rest.endswith(")"):
            rest = rest[1:-1]
        return f"{NOT_COMPUTED}: {rest}" if rest else NOT_COMPUTED
    return f"{FAILED}: {note}" if note else NOT_COMPUTED


def bound_status(ds) -> xr.DataArray | None:
    """Each instance's bound status (over the dims of ``lap_time_bound``), or None when
    ``ds`` holds no bound at all."""
    if "lap_time_bound" not in ds:
        return None
    if "bound_status" in ds:
        return ds["bound_status"].astype(str)
    bound = ds["lap_time_bound"]
    note = str(bound.attrs.get("note", ""))
    # one joined note for every instance: a finite bound was solved whatever it says
    values = np.vectorize(
        lambda b: status_of_note(b, "" if np.isfinite(b) else note), otypes=[object]
    )(bound.values.astype(float))
    return xr.DataArray(values.astype(str), dims=bound.dims, coords=bound.coords)


def is_solved(status) -> np.ndarray:
    return np.asarray(status).astype(str) == SOLVED


def cell_text(status: str) -> str:
    """What a table cell shows in place of a missing bound: the status without the hints
    after its first ``;`` and IPOPT's status by its name (``failed: IPOPT
    Maximum_CpuTime_Exceeded``); a table's notes give the status in full."""
    text = str(status).split(";")[0].strip()
    return re.sub(r"IPOPT did not converge(?: from any start)? \((.*)\)$", r"IPOPT \1", text)


def missing_note(statuses, names=None) -> list[str]:
    """Table notes for the instances without a bound: each distinct status once, with the
    instances it holds for (``names``, one label per status entry) or their count."""
    statuses = [str(s) for s in np.ravel(np.asarray(statuses, dtype=object))]
    names = list(names) if names is not None else [None] * len(statuses)
    notes = []
    for status in dict.fromkeys(s for s in statuses if s != SOLVED):
        who = [n for s, n in zip(statuses, names, strict=True) if s == status]
        named = [n for n in who if n]
        if named and len(named) == len(who) and len(who) <= NAMED_MAX:
            which = "; ".join(named)
        else:
            which = f"{len(who)} instance{'s' * (len(who) != 1)}"
        notes.append(f"No minimum-time bound for {which}: {status}.")
    return notes


__all__ = ["FAILED", "NOT_COMPUTED", "SOLVED", "bound_status", "cell_text", "is_solved",
           "missing_note", "status_of_note"]  # fmt: skip
