"""Figures saved atomically (a reader never sees a half-written PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sare.atomic import atomic_write_bytes


def save_figure(fig: Any, path: Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
