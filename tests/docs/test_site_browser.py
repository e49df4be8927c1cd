"""The documentation site in a real browser: Debian's Chromium, headless, driven by Playwright.

The site is opened as a person opens it, from disk (``file://.../index.html``) and over HTTP (a server on
localhost). From the home page the nav's links lead to the install page and the command reference, and the
search box finds ``DatasetWriter``. On every page of the nav, no code block is wider than its column at a
1400 px window. Throughout, a console error, an image that did not load, or a request to any host but this
machine fails the test: the site must work offline.

The site is the one `make docs` built into site/ (`make test` builds it first); where there is none, one is built
into a temporary folder. Playwright drives /usr/bin/chromium (`apt-get install chromium`) and never downloads a
browser of its own.
"""

from __future__ import annotations

import functools
import http.server
import posixpath
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import pytest

from conftest import REPO, missing_in_ci

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]  # a page stuck for two minutes is stuck

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync"]
WINDOW = {"width": 1400, "height": 900}
LOCAL = {"127.0.0.1", "localhost"}
# the code blocks (and the scrolling code inside each) whose content is wider than the block
OVERFLOWING = """() => [...document.querySelectorAll('.md-content pre, .md-content pre > code')]
    .filter(e => e.scrollWidth > e.clientWidth + 1)
    .map(e => e.textContent.split('\\n')[0].slice(0, 80))"""
BROKEN_IMAGES = "() => [...document.images].filter(i => i.complete && i.naturalWidth === 0).map(i => i.src)"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """site/, or a build of its own where there is none. Not --strict: what this test checks is the browser's
    view of the pages, and `make docs` fails on a warning already."""
    built = REPO / "site"
    if (built / "index.html").is_file():
        return built
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--no-strict", "--quiet", "-d", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, f"mkdocs build failed:\n{proc.stderr[-3000:]}"
    return out


@pytest.fixture(scope="module")
def browser() -> Iterator:
    if not CHROMIUM.is_file():
        missing_in_ci(f"no browser at {CHROMIUM} (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing_in_ci("playwright is not installed (the test extra: pip install -e '.[test]')")
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture(scope="module")
def http_root(site) -> Iterator[str]:
    """The site served over HTTP from localhost, for the test's while."""
    handler = functools.partial(Quiet, directory=str(site))
    with http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        yield f"http://127.0.0.1:{server.server_address[1]}/"
        server.shutdown()


class Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # the requests are the test's, not news
        pass


@pytest.fixture(params=["file", "http"])
def root(request, site) -> str:
    """The site's root URL, from disk or over HTTP."""
    return site.as_uri() + "/" if request.param == "file" else request.getfixturevalue("http_root")


class Watched:
    """A browser page whose console errors, uncaught exceptions, failed loads and requests to other hosts are
    kept, to be asserted empty at the end."""

    def __init__(self, browser, javascript: bool = True):
        self.context = browser.new_context(viewport=WINDOW, java_script_enabled=javascript)
        self.page = self.context.new_page()
        self.page.set_default_timeout(10_000)  # a local page not there in 10 s is stuck, not slow
        self.problems: list[str] = []
        self.page.on("console", lambda m: m.type == "error" and self.problems.append(f"console: {m.text}"))
        self.page.on("pageerror", lambda e: self.problems.append(f"uncaught: {e}"))
        self.page.on("request", self.check_request)
        self.page.on("requestfailed", self.check_failure)

    def check_request(self, request) -> None:
        url = urlparse(request.url)
        if url.scheme in ("file", "data", "blob", "about") or url.hostname in LOCAL:
            return
        self.problems.append(f"request to another host: {request.url}")

    def check_failure(self, request) -> None:
        if request.failure != "net::ERR_ABORTED":  # a load the next page's navigation cut short
            self.problems.append(f"failed: {request.url} ({request.failure})")

    def open(self, url: str) -> None:
        self.page.goto(url)
        self.check_images()

    def heading(self) -> str:
        return self.page.locator(".md-content h1").first.inner_text()

    def check_images(self) -> None:
        self.problems += [f"broken image on {self.page.url}: {src}" for src in self.page.evaluate(BROKEN_IMAGES)]

    def click_nav(self, url: str) -> None:
        """Click the primary nav's link to the page at ``url``, opening the nav's sections that hold it first."""
        here, there = urlparse(self.page.url).path, urlparse(url).path
        href = f"a.md-nav__link[href='{posixpath.relpath(there, posixpath.dirname(here))}']"
        nav = self.page.locator("nav.md-nav--primary")
        link = nav.locator(href).first
        # the nested sections holding it, but not the top-level ones, which a wide window shows open as headings
        toggles = nav.locator(f"li.md-nav__item--nested:not(.md-nav__item--section):has({href}) > label.md-nav__link")
        for label in toggles.all():
            if not link.is_visible():
                label.click()
        with self.page.expect_navigation():
            link.click()
        assert self.page.url == url, f"the nav's link to {url} led to {self.page.url}"
        self.check_images()


@pytest.fixture
def watched(browser) -> Iterator[Watched]:
    tab = Watched(browser)
    yield tab
    tab.context.close()


def test_the_nav_leads_to_install_and_the_commands_and_search_finds(watched, root):
    watched.open(root + "index.html")
    watched.click_nav(root + "getting-started/install.html")
    assert watched.heading().startswith("Install")
    watched.click_nav(root + "reference/cli.html")
    assert watched.heading().startswith("Commands")
    watched.click_nav(root + "reference/commands/training.html")
    help_block = watched.page.locator("details", has_text="Full vtp fit --help").first
    help_block.locator("summary").click()
    assert "--trainer.max_epochs" in help_block.inner_text(), "the folded `vtp fit --help` does not open"

    search = watched.page.locator("input.md-search__input")
    search.click()
    search.press_sequentially("DatasetWriter")
    results = watched.page.locator(".md-search-result__item")
    results.first.wait_for(timeout=10_000)
    assert "DatasetWriter" in results.first.inner_text()
    assert watched.problems == []


def test_no_code_block_overflows_its_column_on_the_nav_pages(browser, site):
    """Every page of the nav, none with a broken image or a request to another host either. Laid out by its CSS
    alone: its scripts change no block's width, and running them on each page would take most of the test's time."""
    watched = Watched(browser, javascript=False)
    watched.open(site.as_uri() + "/index.html")
    links = watched.page.eval_on_selector_all("nav.md-nav--primary a.md-nav__link[href]", "as => as.map(a => a.href)")
    pages = sorted({link.split("#")[0] for link in links})
    assert len(pages) > 20, f"the nav lists {len(pages)} pages"
    overflowing = {}
    for url in pages:
        watched.open(url)
        if blocks := watched.page.evaluate(OVERFLOWING):
            overflowing[url.removeprefix(site.as_uri())] = blocks
    watched.context.close()
    assert overflowing == {}, f"code blocks wider than the column at {WINDOW['width']} px: {overflowing}"
    assert watched.problems == []
