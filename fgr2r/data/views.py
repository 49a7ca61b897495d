"""The 36 views of a Matterport3D panorama, in the order of the official features file.

View ``ix`` has heading index ``ix % 12`` (30 degree steps, clockwise from +y) and elevation
index ``ix // 12`` (-30, 0, +30 degrees). The view nearest a direction is, on this separable
grid, the rounding of heading and elevation each on its own.
"""

from __future__ import annotations

import numpy as np

VIEW_STEP = np.pi / 6  # radians (30 degrees) between neighbouring view headings and elevations


def nearest_view(heading: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """View index (0..35, int64) whose centre is nearest the absolute direction: ``heading``
    radians clockwise from +y (any range), ``elevation`` radians above the horizon (clipped to
    the three levels)."""
    h = np.mod(np.rint(np.mod(heading, 2 * np.pi) / VIEW_STEP), 12)
    level = np.clip(np.rint(elevation / VIEW_STEP) + 1, 0, 2)
    return (h + 12 * level).astype(np.int64)
