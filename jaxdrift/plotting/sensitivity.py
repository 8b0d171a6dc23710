"""Bars of global-sensitivity indices with their confidence intervals."""

from __future__ import annotations

import numpy as np


def plot_indices(ax, factors, series, title: str = "", ylabel: str = ""):
    """One group of bars per factor, one bar per series, each with its interval.

    Args:
      ax: matplotlib axes.
      factors: ``(D,)`` factor names, in the order drawn (the caller ranks them).
      series: ``[(label, values (D,), half_widths (D,))]``; NaN values are drawn as gaps,
        NaN half-widths without error bars.
    Returns:
      The bar containers, one per series.
    """
    x = np.arange(len(factors), dtype=float)
    width = 0.8 / max(len(series), 1)
    bars = []
    for k, (label, values, half) in enumerate(series):
        values = np.asarray(values, float)
        half = np.asarray(half, float)
        err = np.where(np.isfinite(half), half, 0.0)
        bars.append(
            ax.bar(
                x + (k - (len(series) - 1) / 2) * width,
                np.nan_to_num(values),
                width,
                yerr=err,
                capsize=3,
                label=label,
            )
        )
    ax.set_xticks(x, list(factors), rotation=30, ha="right")
    ax.axhline(0.0, color="0.3", lw=0.6)
    if title:
        ax.set_title(title, fontsize=10)
    if ylabel:
        ax.set_ylabel(ylabel)
    if len(series) > 1:
        ax.legend(fontsize=8)
    return bars
