"""The look every figure shares: colours, event markers, method line styles, colormaps,
threshold labels, and the small axes helpers the figure families build on.

Nothing relies on hue alone: grip and drift differ in lightness as well as hue, lap events
in marker shape and fill, methods in line style and marker, and maps use sequential
greyscale-safe colormaps (cividis, viridis); "no drift lap" cells are hatched white, which
no colormap value resembles.
"""

from __future__ import annotations

import re

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import NullLocator

GRIP = "#1f4e8c"  # dark blue
DRIFT = "#e8705a"  # light red: lighter than GRIP in greyscale too
REJECT = "#c8c8c8"
DRIFT_MARK = "#c0001a"  # joint-criterion samples on the map
SHADE = "#f8c8c0"
THRESH = "0.45"  # threshold and limit lines

MAP = "cividis"
FRACTION_MAP = "viridis"
NONE_HATCH = "////"
# (marker, facecolor, edgecolor, size): grip open circle, drift filled square, rejected cross.
EVENT_STYLE = {
    "G": ("o", "white", GRIP, 42),
    "D": ("s", DRIFT_MARK, DRIFT_MARK, 42),
    "X": ("x", "0.1", "0.1", 46),
}
EVENT_LABEL = {"G": "recoverable grip (G)", "D": "recoverable drift (D)", "X": "rejected (X)"}
# Method lines: style, marker, colour (dark / mid / light grey-equivalents).
LINE_STYLES = [("-", "o", "0.05"), ("--", "s", GRIP), (":", "^", "#d9822b"),
               ("-.", "D", "#7a9c3a"), ((0, (5, 1, 1, 1)), "v", "0.5")]  # fmt: skip
# Axis labels of the drift thresholds (keys of jaxdrift.analysis.relabel.THRESHOLDS).
THRESH_TEX = {"beta_th_deg": r"$\beta_{\rm th}$ (deg)", "r_th": r"$r_{\rm th}$ (rad/s)",
              "rho_th": r"$\rho_{\rm th}$ (-)", "t_d": r"$T_{\rm d}$ (s)"}  # fmt: skip
THRESH_SYMBOL = {"beta_th_deg": r"$\beta_{\rm th}$", "r_th": r"$r_{\rm th}$",
                 "rho_th": r"$\rho_{\rm th}$", "t_d": r"$T_{\rm d}$"}  # fmt: skip


def close(fig) -> None:
    """Release a figure (the reports never import matplotlib themselves)."""
    plt.close(fig)


def axes_or_new(ax, figsize):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax.figure, ax


def cell_edges(c) -> np.ndarray:
    """Cell edges around (possibly non-uniform) centres."""
    c = np.asarray(c, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]])


def thin_ticks(ax, positions, labels, axis="y", max_ticks=16):
    step = max(1, int(np.ceil(len(positions) / max_ticks)))
    setter = ax.set_yticks if axis == "y" else ax.set_xticks
    setter(positions[::step], labels[::step])


def value_labels(values, min_digits=2, max_digits=10) -> list[str]:
    """Tick labels of swept values with the fewest significant digits that keep distinct
    values distinct (``0``, ``1``; ``0.6``, ``0.8``; ``10.595``, ``10.63``)."""
    v = np.asarray(values, dtype=float)
    n_distinct = np.unique(v[np.isfinite(v)]).size
    for p in range(min_digits, max_digits + 1):
        # positional, never 8e+02 for a horizon weight of 800
        labels = [
            np.format_float_positional(x, precision=p, fractional=False, trim="-")
            if np.isfinite(x)
            else str(x)
            for x in v
        ]
        if len({t for t, x in zip(labels, v, strict=True) if np.isfinite(x)}) == n_distinct:
            return labels
    return labels


def distinct_format(values, fmt: str) -> str:
    """``fmt`` (``"{:.1f}"``, ``"{:.0%}"``) with as many more decimals as distinct values need
    to read differently: cells of 10.595 s and 10.630 s must not both say 10.6."""
    m = re.fullmatch(r"\{:\.(\d+)([f%])\}", fmt)
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if m is None or v.size < 2:
        return fmt
    distinct = np.unique(v).size
    for extra in range(0, 5):
        out = f"{{:.{int(m[1]) + extra}{m[2]}}}"
        if len({out.format(x) for x in v}) == distinct:
            return out
    return out


def value_ticks(ax, values, axis="x", max_ticks=12) -> None:
    """Ticks at the swept values only (every k-th past ``max_ticks``), labelled to differ:
    a map over two values reads 0 and 1, not -0.5 ... 1.5 in quarter steps."""
    v = np.asarray(values, dtype=float)
    step = max(1, int(np.ceil(v.size / max_ticks)))
    pos = v[::step]
    labels = value_labels(pos)
    getattr(ax, f"set_{axis}ticks")(pos, labels)
    getattr(ax, f"{axis}axis").set_minor_locator(NullLocator())


def axis_label(name, long_name=None, units=None) -> str:
    """``"front share of the longitudinal force, lambda_x (-)"``: the stored ``long_name``
    and ``units`` attributes of an axis, not only its name; ``"1"`` reads as ``(-)``."""
    text = name if not long_name else f"{long_name}, {name}"
    if units is None or units == "":
        return text
    return f"{text} ({'-' if units == '1' else units})"


def legend_below(ax, gap_pt=34.0, **kw):
    """A legend a fixed distance below the axes (under its tick labels and x label), whatever
    the axes' height: one placed in axes fraction lands on the x label of a short axes."""
    from matplotlib.transforms import offset_copy

    where = offset_copy(ax.transAxes, fig=ax.figure, y=-gap_pt, units="points")
    kw = {"fontsize": 7, "frameon": False, "borderaxespad": 0.0, **kw}
    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), bbox_transform=where, **kw)


def luminance(rgba) -> float:
    r, g, b = rgba[:3]
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def figure(nrows=1, ncols=1, figsize=(12.0, 4.0), **kw):
    """A constrained-layout figure and its axes array (for multi-panel study figures)."""
    fig, axes = plt.subplots(
        nrows, ncols, figsize=figsize, layout="constrained", squeeze=False, **kw
    )
    return fig, axes
