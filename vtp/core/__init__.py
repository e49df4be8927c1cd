"""The data contract: the sample schema, a robot's layout, the modalities' specs, file names, config loading.

``register_modality`` (vtp.core.modalities) adds a modality of a robot's own from outside the package. It is
imported on first use, so that `vtp --help`, which reads vtp.core's lighter modules, imports no numpy.
"""

__all__ = ["ModalitySpec", "register_modality", "unregister_modality"]


def __getattr__(name: str):
    if name in __all__:
        from vtp.core import modalities

        return getattr(modalities, name)
    raise AttributeError(f"module 'vtp.core' has no attribute {name!r}")
