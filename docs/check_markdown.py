"""Check that the site's pages render as written: the lists Python-Markdown would flatten.

Python-Markdown, which mkdocs renders with, nests a list only when it is indented 4 spaces under its item. A list
indented less (2 or 3 spaces, as GitHub and CommonMark take it) joins its parent's list as items of its own, and a
list right after a line of a paragraph, with no blank line between, is run into the paragraph as text. Each such
list is printed as one line, `FILE:LINE: what is wrong: the fix`; the exit status is 1 if there is any, 0 if none,
and 2 for a path that is not there. `make docs` runs it before the build.

usage: python docs/check_markdown.py [FILE_OR_FOLDER ...]    (default: docs/)
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Iterator
from pathlib import Path

ITEM = re.compile(r"^( *)([-*+]|\d+[.)]) +\S")
FENCE = re.compile(r"^ *(```|~~~)")
NEST = 4  # the indent Python-Markdown nests a list at
# lines that are not a paragraph's, though a list may follow them directly: headings, tables, HTML, admonitions
NOT_PARAGRAPH = ("#", "|", "<", "!!!", "???", ">")
ADMONITION = ("!!!", "???")  # an admonition or a details block: its body is indented NEST under it


def indent_of(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def findings(text: str) -> Iterator[tuple[int, str]]:
    """(line number, message) for each list in ``text`` that Python-Markdown renders otherwise than written."""
    lines = text.splitlines()
    start = 0
    if lines and lines[0].strip() == "---":  # front matter
        start = next((i + 1 for i in range(1, len(lines)) if lines[i].strip() == "---"), 0)
    items: list[tuple[int, int]] = []  # the open list items: (indent, line number), outermost first
    bodies: list[int] = []  # the indents of the open admonitions' and details' bodies, outermost first
    previous, blank, fence = "", True, None
    for number, line in enumerate(lines[start:], start + 1):
        if fence is not None:  # inside a fenced code block
            if line.strip().startswith(fence):
                fence, previous, blank = None, "", False
            continue
        if match := FENCE.match(line):
            fence = match[1]
            continue
        if not line.strip():
            blank = True
            continue
        indent = indent_of(line)
        while bodies and indent < bodies[-1]:
            bodies.pop()
        if blank:  # after a blank line, text indented less than an item's content ends that item's list
            while items and indent < items[-1][0] + NEST:
                if ITEM.match(line) and indent >= items[-1][0]:
                    break
                items.pop()
        item = ITEM.match(line)
        if item and not items and indent >= (bodies[-1] if bodies else 0) + NEST and blank:
            item = None  # an indented code block
        if item:
            parent = next((it for it in reversed(items) if it[0] < indent), None)
            if parent is not None and indent - parent[0] < NEST:
                yield number, (f"a list indented {indent - parent[0]} spaces under the item of line {parent[1]}, which "
                               f"Python-Markdown flattens into that item's list: indent it {parent[0] + NEST} spaces "
                               f"({NEST} more than that item)")
            elif not items and not blank and indent_of(previous) == indent \
                    and not previous.strip().startswith(NOT_PARAGRAPH):
                yield number, ("a list right after a paragraph's line, which Python-Markdown runs into the "
                               "paragraph as text: put a blank line before it")
            while items and items[-1][0] >= indent:
                items.pop()
            items.append((indent, number))
        elif line.lstrip().startswith(ADMONITION):
            bodies.append(indent + NEST)
        previous, blank = line, False


def pages(paths: list[Path]) -> Iterator[Path]:
    for path in paths:
        yield from sorted(path.rglob("*.md")) if path.is_dir() else [path]


def main(argv: list[str]) -> int:
    paths = [Path(a) for a in argv] or [Path(os.path.relpath(Path(__file__).resolve().parent))]  # docs/
    if missing := [str(p) for p in paths if not p.exists()]:
        print(f"check_markdown: error: no such file or folder: {', '.join(missing)} (give pages or folders of "
              "them)", file=sys.stderr)
        return 2
    found = 0
    for page in pages(paths):
        for number, message in findings(page.read_text(encoding="utf-8")):
            print(f"{page}:{number}: {message}")
            found += 1
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
