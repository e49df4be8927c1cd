"""The flow colour wheel (vtp.core.flow_colours): the usual HSV wheel at a fixed scale, so that frames compare."""

from __future__ import annotations

import numpy as np
import pytest

from vtp.core.flow_colours import flow_to_rgb


def test_flow_to_rgb_colour_wheel():
    flow = np.array([[0.0, 0.0], [2.0, 0.0], [10.0, 0.0], [0.0, 2.0], [-1.0, 0.0]], dtype=np.float32)
    rgb = flow_to_rgb(flow, max_magnitude=2.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (5, 3)
    assert rgb[0].tolist() == [255, 255, 255]  # no motion: white
    assert rgb[1].tolist() == [255, 0, 0] and rgb[2].tolist() == [255, 0, 0]  # +x at full scale: red, clipped beyond
    assert rgb[3].tolist() != rgb[1].tolist()  # direction changes hue
    assert rgb[4].min() > 0  # half the scale: half saturated
    assert flow_to_rgb(np.zeros((3, 4, 2)), 1.0).shape == (3, 4, 3)
    with pytest.raises(ValueError):
        flow_to_rgb(flow, 0.0)
