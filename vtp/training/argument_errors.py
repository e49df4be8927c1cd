"""LightningCLI's report of a bad `vtp fit | validate | test | predict` argument, in one line.

Its parser (jsonargparse, told not to exit: vtp.training.lightning_cli.run_lightning) raises an ArgumentError
whose message lists every type of a union it tried, each one's error and the value's repr. The causes of that
error, innermost last, name the keys the parser went through (``model``, then ``latent_dim`` inside the
model's class) and the error that decided it; the line is the option those keys make
(``--model.init_args.network.latent_dim``) and that error.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

_UNION = "Does not validate against any of the Union subtypes"
_KEY = re.compile(r'Parser key "([^"]+)":')
_CLASS = re.compile(r"Problem with given class_path '([^']+)':")
_EXPECTED = re.compile(r"Expected a (.+?)\. Got value: (.*)", re.S)
_OPTION = re.compile(r"Option '([^']+)' is not accepted")
_SUBTYPES = re.compile(r"^\s*Subtypes: \[(.*)\]$", re.M)
_TYPED_TEXT = re.compile(r"^\s*Given value type: <class 'str'>\n\s*Given value: (.*)$", re.M)  # what was typed


def argument_error_line(err: BaseException) -> str:
    """``err`` (jsonargparse's ArgumentError) as ``--OPTION: what is wrong``, or its own message in one line
    where it names no option (unrecognized arguments, a config file that is not YAML)."""
    keys: list[str] = []
    class_path = None  # the class whose arguments the keys after it belong to
    in_class = True  # the next key is the first, or one of class_path's arguments
    union = None  # the innermost union tried, unless the error lies within one of its classes
    for node in _causes(err):
        text = str(node).lstrip()
        if (key := _KEY.match(text)) and in_class:
            keys.append(key[1])
            in_class = False
        elif found := _CLASS.match(text):
            class_path, in_class, union = found[1], True, None
        elif text.startswith(_UNION):
            union = text
    if not keys:
        return _one_line(str(err))
    cause = str(node).strip()  # the innermost: the error that decided it
    if expected := _EXPECTED.match(cause):
        subtypes, typed = (_SUBTYPES.search(union), _TYPED_TEXT.search(union)) if union else (None, None)
        types = _type_names(subtypes[1] if subtypes else expected[1])
        what = f"expected {types}, got {typed[1] if typed else _one_line(expected[2])}"
    elif (option := _OPTION.match(cause)) and class_path and in_class:
        keys.append(option[1])
        what = f"not an option of {class_path}"
    elif class_path and in_class:  # the class itself: not found, not importable
        what = f"{class_path}: {_one_line(cause)}"
    else:
        what = _one_line(cause)
    return f"--{'.init_args.'.join(keys)}: {what}"


def _causes(err: BaseException) -> Iterator[BaseException]:
    seen: set[int] = set()
    node: BaseException | None = err
    while node is not None and id(node) not in seen:
        seen.add(id(node))
        yield node
        node = node.__cause__ or node.__context__


def _type_names(types: str) -> str:
    """``<class 'int'>, <class 'NoneType'>`` as a user reads it: ``int``; a Literal's values as ``one of ...``;
    NoneType left out (the default of an optional setting, not a value to give)."""
    names, values = [], []
    for part in _split(types):
        if part.startswith(("typing.Literal[", "Literal[")):
            values += _split(part[part.index("[") + 1:-1])
        elif (name := re.sub(r"<class '(?:\w+\.)*(\w+)'>", r"\1", part)) != "NoneType":
            names.append(re.sub(r"(?:\w+\.)+(\w+)", r"\1", name))  # list[Callback], not its module path
    if values:
        names.append(f"one of {', '.join(values)}")
    return " or ".join(names) or "None"


def _split(items: str) -> list[str]:
    """``a, list[b, c], d`` at its top-level commas."""
    parts, depth, start = [], 0, 0
    for i, char in enumerate(items):
        depth += {"[": 1, "]": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(items[start:i].strip())
            start = i + 1
    return [*parts, items[start:].strip()] if items.strip() else parts


def _one_line(text: str) -> str:
    text = " ".join(line.strip() for line in text.splitlines() if line.strip())
    return text[0].lower() + text[1:] if re.match(r"[A-Z][a-z]", text) else text
