"""Random image shifts: each sample is its padded image cut at an offset within [-pad, pad]."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from vtp.model import PerceptionModule
from vtp.model.augment import random_shift
from vtp.model.cvae import CVAEConfig
from vtp.sim.layout import FINGER


def test_each_image_is_a_crop_of_its_padded_self():
    images = torch.rand(16, 3, 12, 12, generator=torch.Generator().manual_seed(0))
    shifted = random_shift(images, 3, torch.Generator().manual_seed(1))
    padded = F.pad(images, (3, 3, 3, 3), mode="replicate")
    offsets = set()
    for i in range(16):
        hits = [(dy, dx) for dy in range(7) for dx in range(7)
                if torch.equal(padded[i, :, dy:dy + 12, dx:dx + 12], shifted[i])]
        assert hits, i
        offsets.add(hits[0])
    assert len(offsets) > 1  # not one offset for the whole batch
    assert torch.equal(random_shift(images, 0), images)
    with pytest.raises(ValueError, match="square"):
        random_shift(torch.zeros(1, 3, 8, 6), 2)
    with pytest.raises(ValueError, match="image_shift"):
        PerceptionModule(CVAEConfig(["vision"], ["force"]), image_shift=-1, layout=FINGER.to_json())
