"""Plots (one ``plot_<stage>.py`` per stage) and the HTML report.

The ``plot_*`` modules import matplotlib at their top (they are imported only to draw); this
package does not, since the commands import ``report.html`` and ``report.outputs`` before they
know whether anything is drawn. Figures always use the Agg backend.
"""

from __future__ import annotations

from pathlib import Path


def new_figure(width_in: float = 7.0, height_in: float = 6.0, *, projection: str | None = None):
    """A figure and one axes on the Agg backend (no display needed)."""
    # Local: pyplot costs ~630 ms (python -X importtime) against a ~270 ms start-up, and
    # importing any report module imports this package.
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(width_in, height_in), dpi=110)
    ax = fig.add_subplot(1, 1, 1, projection=projection)
    return fig, ax


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` as PNG at ``path`` and release it."""
    import matplotlib.pyplot as plt  # local: see new_figure

    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
    return path
