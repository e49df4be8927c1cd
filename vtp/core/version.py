"""The version of vtp, which every file it writes records."""

__version__ = "0.1.0"
"""vtp's version, as every file it writes records it (dataset.json, checkpoints, reports)."""
