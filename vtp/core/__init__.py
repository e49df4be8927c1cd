"""The data contract: the sample schema, a robot's layout, the modalities' specs, file names, config loading.

``register_modality`` (vtp.core.modalities) adds a modality of a robot's own from outside the package.
"""

from vtp.core.modalities import ModalitySpec, register_modality, unregister_modality

__all__ = ["ModalitySpec", "register_modality", "unregister_modality"]
