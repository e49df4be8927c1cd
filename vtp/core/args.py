"""Command-line parsing for vtp's argparse verbs: a bad option is one line and exit 2, before any work.

``ArgumentParser`` is argparse's, except that an error prints ``PROG: error: MESSAGE`` alone (no usage
block; ``--help`` still shows it). ``integer(min=...)`` and ``number(min=..., gt=...)`` are ``type=``
functions that check a value's range as it is parsed::

    p.add_argument("--threads", type=integer(min=1), default=1)
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (`{self.prog} --help` lists the options)\n")


def _bound(value: float, min: float | None, gt: float | None) -> str | None:
    if min is not None and value < min:
        return f"at least {min}"
    if gt is not None and not value > gt:
        return f"greater than {gt}"
    return None


def integer(min: int | None = None, gt: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer of at least ``min`` (greater than ``gt``)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (bound := _bound(value, min, gt)) is not None:
            raise argparse.ArgumentTypeError(f"must be {bound}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def number(min: float | None = None, gt: float | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number of at least ``min`` (greater than ``gt``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        if (bound := _bound(value, min, gt)) is not None:
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def comma_list(kind: Callable[[str], float]) -> Callable[[str], str]:
    """An argparse type: a comma-separated list (``1,2,4``), each value checked by ``kind``; the text
    itself is returned, for the verb to split as before."""
    def parse(text: str) -> str:
        values = [t.strip() for t in text.split(",") if t.strip()]
        if not values:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        for v in values:
            kind(v)
        return text

    parse.__name__ = "list"
    return parse
