"""The camera image sizes the model's image encoder takes, for the model that builds it and the importer that
writes the images.

Each strided layer of the encoder halves the image (and each of the flow decoder's doubles it back), so an
image of ``layers`` such layers is a multiple of ``2**layers`` pixels a side: 64 or 80 for the four of the
shipped configs, not 84 or 72.
"""

from __future__ import annotations

ENCODER_LAYERS = 4
"""The strided layers of the shipped configs' image encoder (the length of their ``cnn_channels``)."""


def image_size_problem(size: int, layers: int = ENCODER_LAYERS) -> str | None:
    """Why an encoder of ``layers`` strided layers cannot take square images of ``size`` pixels a side, naming
    the sizes it takes on either side; None where it takes them."""
    step = 2**layers
    if size >= step and size % step == 0:
        return None
    below, above = size // step * step, (size // step + 1) * step
    sizes = f"{below} or {above}" if below else f"{above} or more"
    return (f"image size {size} is not a multiple of {step} (the image encoder's {layers} strided layers each halve "
            f"it): use {sizes}")


def nearest_image_size(size: int, layers: int = ENCODER_LAYERS) -> int:
    """The size an encoder of ``layers`` strided layers takes that is nearest to ``size`` (the larger of two as
    near), and at least the smallest it takes."""
    step = 2**layers
    return max(step, (size + step // 2) // step * step)
