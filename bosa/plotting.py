"""Figures drawn without a display and saved atomically."""

from __future__ import annotations

from pathlib import Path

from bosa import atomic


def axes(figsize: tuple[float, float] = (7, 4.5)):
    """A new (figure, axes) on matplotlib's file-only backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=figsize)


def save(fig, path: str | Path, dpi: int = 120) -> Path:
    """Lay out, write to `path` (its suffix names the format) and close `fig`."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.tight_layout()
    with atomic.replacing(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.removeprefix("."))
    plt.close(fig)
    return path
