"""One colour per fragment (shared by the GLB, the PLY and the preview) and a probability colour map."""

from __future__ import annotations

import numpy as np

#: fragment colours (RGB, uint8), cycled for more than 14 fragments
PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40], [128, 0, 0]],
    dtype=np.uint8,
)
#: matplotlib colour map of probabilities (0 = dark blue, 1 = yellow; readable in greyscale)
PROBABILITY_CMAP = "viridis"


def fragment_rgba(i: int) -> np.ndarray:
    """(4,) uint8 colour of fragment ``i``."""
    return np.r_[PALETTE[i % len(PALETTE)], 255].astype(np.uint8)


def probability_rgba(p: np.ndarray) -> np.ndarray:
    """(n, 4) uint8 colours of probabilities ``p`` (clipped to [0, 1]) under :data:`PROBABILITY_CMAP`."""
    from matplotlib import colormaps

    return (colormaps[PROBABILITY_CMAP](np.clip(np.asarray(p, dtype=np.float64), 0.0, 1.0)) * 255).round().astype(np.uint8)
