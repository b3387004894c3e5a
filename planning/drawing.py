"""What the planner's pictures share: a scale-bar length and the bar itself.

``room.png`` (:mod:`planning.maps.render`), ``dose.png`` (:mod:`planning.dose.render`) and
``route.png`` (:mod:`planning.route.planner`) each carry a scale bar of a round length, about a
fifth of the map's width. OpenCV only; nothing of the planner is imported.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["draw_scale_bar", "nice_length_m"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def nice_length_m(target_m: float) -> float:
    """1, 2 or 5 times a power of ten, the largest not above ``target_m``."""
    power = 10.0 ** math.floor(math.log10(target_m))
    for m in (5.0, 2.0, 1.0):
        if m * power <= target_m:
            return m * power
    return power


def draw_scale_bar(
    img: NDArray[np.uint8],
    x0_px: int,
    y_px: int,
    map_width_px: float,
    px_per_m: float,
    colour: tuple[int, int, int],
) -> float:
    """Draw a bar of a round length (about a fifth of ``map_width_px``) from ``(x0_px, y_px)``.

    The bar is 3 px thick with 12 px end ticks and its length in metres to its right, in
    ``colour``. Returns the length drawn, in metres.
    """
    length_m = nice_length_m(map_width_px / px_per_m / 5.0)
    length_px = int(round(length_m * px_per_m))
    cv2.line(img, (x0_px, y_px), (x0_px + length_px, y_px), colour, 3)
    for xe in (x0_px, x0_px + length_px):
        cv2.line(img, (xe, y_px - 6), (xe, y_px + 6), colour, 1)
    cv2.putText(img, f"{length_m:g} m", (x0_px + length_px + 8, y_px + 5), _FONT, 0.45, colour, 1, cv2.LINE_AA)
    return length_m
