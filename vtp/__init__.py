"""vtp: visuo-tactile predictive models for soft robots."""

__version__ = "0.1.0"

__all__ = ["Predictor", "__version__"]


def __getattr__(name: str):
    # imported on first use: `vtp --help` and the commands that need no model stay free of torch's import time
    if name == "Predictor":
        from vtp.predictor import Predictor

        return Predictor
    raise AttributeError(f"module 'vtp' has no attribute {name!r}")
