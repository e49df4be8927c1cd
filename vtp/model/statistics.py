"""The dataset statistics a model holds (vtp.data.normalization.Statistics), under ``stats`` in its state dict:
``stats.mean_{modality}`` and ``stats.std_{modality}``. A checkpoint that holds them under the ``norm_`` keys of a
vtp before 0.1.0 is refused when it is read (vtp.model.checkpoint.refuse_older).
"""

from __future__ import annotations

from vtp.data.normalization import Statistics

__all__ = ["Statistics"]
