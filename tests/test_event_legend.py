"""The lap-event raster says what "recoverable" means where its symbols are read."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxdrift.plotting.events import plot_event_raster  # noqa: E402


def test_the_legend_explains_recoverable():
    fig, _, art = plot_event_raster(np.array([["G", "D", "X"]]), np.array([1, 2, 3]), ["a"])
    title = art["legend"].get_title().get_text()
    assert "recoverable: the complete lap is accepted into the safe set" in title
    texts = [t.get_text() for t in art["legend"].get_texts()]
    assert texts[:3] == ["recoverable grip (G)", "recoverable drift (D)", "rejected (X)"]
    plt.close(fig)
