"""The look every figure shares: colours, event markers, method line styles, colormaps,
threshold labels, and the small axes helpers the figure families build on.

Nothing relies on hue alone: grip and drift differ in lightness as well as hue, lap events
in marker shape and fill, methods in line style and marker, and maps use sequential
greyscale-safe colormaps (cividis, viridis); "no drift lap" cells are hatched white, which
no colormap value resembles.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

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


def luminance(rgba) -> float:
    r, g, b = rgba[:3]
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def figure(nrows=1, ncols=1, figsize=(12.0, 4.0), **kw):
    """A constrained-layout figure and its axes array (for multi-panel study figures)."""
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, layout="constrained", squeeze=False,
                             **kw)  # fmt: skip
    return fig, axes
