"""The scale bar the planner's pictures share (planning/drawing.py)."""

from __future__ import annotations

import numpy as np
import pytest

from planning.drawing import draw_scale_bar, nice_length_m


@pytest.mark.parametrize(
    ("target_m", "expected_m"),
    [(1.0, 1.0), (1.99, 1.0), (2.0, 2.0), (4.9, 2.0), (5.0, 5.0), (9.99, 5.0), (10.0, 10.0),
     (0.37, 0.2), (0.051, 0.05)],
)
def test_nice_length_is_the_largest_1_2_5_step_not_above_the_target(target_m: float, expected_m: float) -> None:
    assert nice_length_m(target_m) == pytest.approx(expected_m)


def test_the_bar_is_drawn_at_its_length_in_pixels_and_says_it() -> None:
    img = np.full((60, 400, 3), 255, np.uint8)
    # 250 px of map at 50 px/m: a fifth is 1 m
    length_m = draw_scale_bar(img, 20, 30, 250.0, 50.0, (0, 0, 0))
    assert length_m == 1.0
    bar_row = np.flatnonzero(img[30, :78, 0] == 0)
    # the bar runs 50 px from x = 20 (a 3 px line has round caps of 2 px)
    assert set(range(20, 71)) <= set(bar_row.tolist())
    assert bar_row.min() >= 17 and bar_row.max() <= 73
    # the label starts 8 px after its end
    assert not (img[30, 74:78, 0] == 0).any()
    assert (img[20:36, 78:140, 0] < 128).any(), "the length label is drawn right of the bar"
