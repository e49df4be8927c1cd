"""vtp: visuo-tactile predictive models for soft robots."""

from vtp.core.version import __version__

__all__ = ["DatasetWriter", "Predictor", "__version__"]


def __getattr__(name: str):
    # imported on first use: `vtp --help` and the commands that need no model stay free of torch's import time
    if name == "Predictor":
        from vtp.inference.predictor import Predictor

        return Predictor
    if name == "DatasetWriter":
        from vtp.data.dataset_writer import DatasetWriter

        return DatasetWriter
    raise AttributeError(f"module 'vtp' has no attribute {name!r}")
