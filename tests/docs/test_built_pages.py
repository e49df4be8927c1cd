"""The documentation site as a reader sees it: the built pages (`mkdocs build`) hold no tracker references, no
machine's absolute paths and no Python dicts printed as cells, and each results page of the navigation opens
with its question, its answer, its table, the command, the date and the simulator revision.

The site is built once into a temporary folder, or the one `make docs` built (site/) is read where it is newer
than everything it is built from.
"""

from __future__ import annotations

import html
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import REPO, missing_in_ci

SITE = REPO / "site"
SOURCES = [REPO / "docs", REPO / "vtp", REPO / "mkdocs.yml"]  # the pages, the docstrings, the config
# what a page's text must not hold, by what it is, and whether a code block (a command's verbatim output, such as
# LightningCLI's --help with its dict defaults) may hold it
FORBIDDEN = {
    "a tracker reference": (re.compile(r"(?<![\w&#/])#\d+\b|\btracker\b", re.IGNORECASE), False),
    "a machine's absolute path": (re.compile(r"sqlite:////|(?<![\w.~])/(?:work|tmp|root|home)/"), False),
    "a Python dict printed as text or a cell": (re.compile(r"\{'[^']*': "), True),
}
# the opening of a results page: these, in this order, before its first section
OPENING = ("**Question:**", "**Answer:**", "| --- |", "**Command:**", "**Date:**", "**Simulator revision:**")


def newest(paths: list[Path]) -> float:
    return max((f.stat().st_mtime for p in paths for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file()),
               default=0.0)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The built site: site/ where it is newer than its sources, else a build of its own."""
    if (SITE / "index.html").is_file() and newest([SITE]) > newest(SOURCES):
        return SITE
    if shutil.which("mkdocs", path=str(Path(sys.executable).parent)) is None:
        missing_in_ci("mkdocs (the docs extra: pip install -e '.[docs]')")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([str(Path(sys.executable).parent / "mkdocs"), "build", "--quiet", "-d", str(out)],
                          cwd=REPO, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, f"mkdocs build failed:\n{proc.stderr[-3000:]}"
    return out


def page_text(page: Path, code: bool = True) -> str:
    """A built page's article as text: its tags dropped, its entities decoded (what a reader reads); without its
    code blocks unless ``code``."""
    source = page.read_text(encoding="utf-8")
    article = re.search(r"<article\b[^>]*>(.*?)</article>", source, flags=re.S)
    text = article.group(1) if article else ""
    if not code:
        text = re.sub(r"<pre\b.*?</pre>", " ", text, flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", " ", text))


@pytest.mark.parametrize("what", list(FORBIDDEN))
def test_no_built_page_holds(site, what):
    pages = sorted(site.rglob("*.html"))
    assert len(pages) > 100, f"{site} holds only {len(pages)} pages: is it a whole build?"
    pattern, allowed_in_code = FORBIDDEN[what]
    found = [f"{page.relative_to(site)}: {match.group(0)!r}" for page in pages
             for match in pattern.finditer(page_text(page, code=not allowed_in_code))]
    assert not found, f"{len(found)} pages' places hold {what}: {found[:20]}"


def test_config_keys_do_not_break_in_their_column(site):
    page = next(p for p in (site / "reference" / "configs.html", site / "reference" / "configs" / "index.html")
                if p.is_file())
    rows = re.findall(r"<tr>\s*<td>(.*?)</td>", page.read_text(encoding="utf-8"), flags=re.S)
    keys = [cell for cell in rows if "(section)" not in cell and re.match(r"<code[ >]", cell)
            and not cell.startswith("<code>configs/") and not cell.startswith("<code>sweeps/")]
    assert len(keys) > 100, f"the config reference's tables hold {len(keys)} keys"
    breaking = [re.sub(r"<[^>]+>", "", cell) for cell in keys if "white-space: nowrap" not in cell]
    assert not breaking, f"config keys the browser may break mid-word: {breaking[:10]}"


def nav_pages(section: str) -> list[str]:
    """The markdown files under one section of mkdocs.yml's navigation."""
    class Loader(yaml.SafeLoader):  # mkdocs.yml may name Python objects (!!python/name:...): read them as None
        pass

    Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
    nav = yaml.load((REPO / "mkdocs.yml").read_text(), Loader=Loader)["nav"]

    def files(node) -> list[str]:
        if isinstance(node, str):
            return [node]
        if isinstance(node, list):
            return [f for item in node for f in files(item)]
        return [f for value in node.values() for f in files(value)]

    return next(files(entry[section]) for entry in nav if isinstance(entry, dict) and section in entry)


def test_results_pages_open_with_question_answer_table_command_date_revision():
    pages = [p for p in nav_pages("Results") if p != "results/index.md"]
    assert len(pages) > 10, f"the Results navigation lists {pages}"
    wrong = []
    for page in pages:
        opening = (REPO / "docs" / page).read_text(encoding="utf-8").split("\n## ")[0]
        places = [opening.find(mark) for mark in OPENING]
        if -1 in places or places != sorted(places):
            missing = [mark for mark, at in zip(OPENING, places) if at == -1]
            wrong.append(f"{page}: " + (f"lacks {missing}" if missing else "has them out of order"))
    assert not wrong, f"results pages that do not open as docs/results/index.md says: {wrong}"
