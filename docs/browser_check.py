"""The docs site in a real headless browser: screenshots of a few pages, and checks of what
their JavaScript-rendered DOM shows.

Usage (from the repository root)::

    python3 docs/browser_check.py --out /tmp/browser_shots
    python3 docs/browser_check.py --html docs/_build/html --out /tmp/browser_shots
    python3 docs/browser_check.py --out /tmp/shots --page findings/paper.html

Without ``--html`` the site is built first into a temporary folder
(``python3 -m sphinx -W -q -b html -D nb_execution_mode=off docs DIR``: the notebooks
rendered without running them); ``--html DIR`` checks a site already built. The site is
served on 127.0.0.1 (Sphinx's search needs http, not file://) and Chromium renders each
page once (``--headless --dump-dom --screenshot``, a fresh profile each time, no
background networking), writing ``home.png``, ``tutorial.png``, ``reference.png`` and
``search.png`` (and one PNG per ``--page``) into ``--out`` (default
``docs/_build/browser-check``).

What is checked, from the DOM after the page's scripts ran:

- every page (the API reference included) finished loading, raised no JavaScript error,
  and every file it asked the server for exists (``/favicon.ico`` aside); its screenshot
  is a PNG and not blank (Pillow, when installed: more than a handful of colours);
- figures are shown: every ``<img>`` was decoded by the browser (``naturalWidth > 0``) and
  its file is served as an image; the home page and the tutorial have at least one;
- code is highlighted: the tutorial has a ``div.highlight`` block with Pygments token spans
  that the stylesheet colours (at least two colours other than the block's own);
- the search works: ``search.html?q=friction`` (``--query``) lists at least one result, and
  every result links to a page of the site.

The server adds a small script to each HTML page it serves: at the page's ``load`` event it
writes what only the browser knows (each image's ``naturalWidth``, the token colours of each
code block, the JavaScript errors) into ``data-check-*`` attributes, which ``--dump-dom``
then carries out. The screenshots are ``--window-size`` tall (the tutorial's is tall
enough to show its figure and its highlighted code).

Chromium: ``--chromium PATH``, else ``$CHROMIUM``, else ``chromium`` / ``chromium-browser``
/ ``google-chrome`` on PATH. The report lists each page, what passed and the screenshot;
the exit status is 0 when every check passed, 1 when one failed (each failure one line,
the last line the first reason), 2 when the check cannot run (no Chromium, the build
failed). It takes about 20 s (the build half of it; about 10 s with ``--html``).
``tests/test_docs_browser.py`` runs it (``pytest -m slow``)."""

from __future__ import annotations

import argparse
import functools
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from html.parser import HTMLParser
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote, unquote, urljoin, urlsplit

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DEFAULT_OUT = DOCS / "_build" / "browser-check"

# --disable-background-networking and its kin: on a closed network Chromium otherwise waits
# on its own update, sync and field-trial requests
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--mute-audio",
)
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
MIN_TOKEN_COLOURS = 2  # distinct colours of a highlighted block's tokens, besides its own
MIN_SHOT_COLOURS = 8  # a blank (or one-colour) screenshot has fewer
IGNORED_MISSING = {"/favicon.ico"}  # Chromium asks for it; Sphinx's site has none

# Runs in every served page, before the page's own scripts: records script errors, and at
# the load event (then every 200 ms, so late changes count) writes what only the browser
# knows into data-check-* attributes, which --dump-dom carries out.
PROBE = """<script>(function () {
  var errors = [];
  window.addEventListener("error", function (e) {
    if (e instanceof ErrorEvent) errors.push(String(e.message));
  }, true);
  window.addEventListener("unhandledrejection", function (e) {
    errors.push("unhandled rejection: " + String(e.reason));
  });
  function mark() {
    document.querySelectorAll("img").forEach(function (img) {
      img.setAttribute("data-check-natural-width", String(img.naturalWidth));
      img.setAttribute("data-check-complete", img.complete ? "1" : "0");
    });
    document.querySelectorAll("div.highlight pre").forEach(function (pre) {
      var own = getComputedStyle(pre).color, colours = {};
      pre.querySelectorAll("span[class]").forEach(function (s) {
        var c = getComputedStyle(s).color;
        if (c !== own) colours[c] = 1;
      });
      pre.setAttribute("data-check-colours", String(Object.keys(colours).length));
    });
    document.documentElement.setAttribute("data-check-errors", errors.join(" | "));
    document.documentElement.setAttribute("data-check-loaded", "1");
  }
  window.addEventListener("load", function () { mark(); setInterval(mark, 200); });
})();</script>"""


class CheckError(Exception):
    """The check cannot run (exit status 2): no Chromium, the build failed."""


@dataclass(frozen=True)
class Page:
    """One page to render: its name (the screenshot's), its URL below the site's root, the
    window it is rendered in, and what it must show besides loading cleanly."""

    name: str
    url: str
    window: tuple[int, int] = (1280, 1600)
    figures: bool = False  # at least one <img>
    code: bool = False  # highlighted code blocks
    search: bool = False  # search results


def default_pages(query: str = "friction") -> list[Page]:
    return [
        Page("home", "index.html", (1280, 1800), figures=True),
        Page("tutorial", "tutorials/main-case.html", (1280, 2400), figures=True, code=True),
        Page("reference", "reference/api.html", (1280, 1600)),
        Page("search", f"search.html?q={quote(query)}", (1280, 1600), search=True),
    ]


# ---- reading the rendered DOM -------------------------------------------------------------


@dataclass
class Image:
    src: str
    natural_width: int | None  # None: the probe did not measure it
    complete: bool


@dataclass
class CodeBlock:
    language: str  # from the wrapper's highlight-<language> class; "" when unknown
    tokens: int  # Pygments token spans (whitespace "w" spans not counted)
    colours: int | None  # distinct token colours besides the block's own; None: not measured


@dataclass
class PageFacts:
    """What a rendered page shows, as read from its DOM dump."""

    title: str = ""
    loaded: bool = False  # the probe ran at the load event
    js_errors: str = ""
    images: list[Image] = field(default_factory=list)
    blocks: list[CodeBlock] = field(default_factory=list)
    results: list[str] = field(default_factory=list)  # each search result's first link
    search_summary: str = ""


def _classes(attrs: dict[str, str | None]) -> list[str]:
    return (attrs.get("class") or "").split()


class _DomReader(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.facts = PageFacts()
        self._language = ""
        self._highlight_pending = False  # a div.highlight opened; its <pre> comes next
        self._block: CodeBlock | None = None
        self._search_depth = 0  # open <ul> levels inside ul.search
        self._result_open = False  # inside a result's <li>, its link not yet seen
        self._in_title = False
        self._in_summary = False

    def handle_starttag(self, tag: str, attr_list: list[tuple[str, str | None]]) -> None:
        attrs = dict(attr_list)
        classes = _classes(attrs)
        if tag == "html":
            self.facts.loaded = attrs.get("data-check-loaded") == "1"
            self.facts.js_errors = attrs.get("data-check-errors") or ""
        elif tag == "title":
            self._in_title = True
        elif tag == "img":
            width = attrs.get("data-check-natural-width")
            self.facts.images.append(
                Image(
                    src=attrs.get("src") or "",
                    natural_width=int(width) if width and width.isdigit() else None,
                    complete=attrs.get("data-check-complete") == "1",
                )
            )
        elif tag == "div":
            for name in classes:
                if name.startswith("highlight-"):
                    self._language = name.removeprefix("highlight-")
            if "highlight" in classes:
                self._highlight_pending = True
        elif tag == "pre" and self._highlight_pending:
            colours = attrs.get("data-check-colours")
            self._block = CodeBlock(
                self._language, 0, int(colours) if colours and colours.isdigit() else None
            )
            self.facts.blocks.append(self._block)
            self._highlight_pending = False
            self._language = ""
        elif tag == "span" and self._block is not None:
            if any(name != "w" for name in classes):
                self._block.tokens += 1
        elif tag == "ul":
            if self._search_depth or "search" in classes:
                self._search_depth += 1
        elif tag == "li" and self._search_depth == 1:
            self._result_open = True
        elif tag == "a" and self._result_open and attrs.get("href"):
            self.facts.results.append(attrs["href"] or "")
            self._result_open = False
        elif tag == "p" and "search-summary" in classes:
            self._in_summary = True

    def handle_endtag(self, tag: str) -> None:
        if tag == "title":
            self._in_title = False
        elif tag == "pre":
            self._block = None
        elif tag == "ul" and self._search_depth:
            self._search_depth -= 1
        elif tag == "li":
            self._result_open = False
        elif tag == "p":
            self._in_summary = False

    def handle_data(self, data: str) -> None:
        if self._in_title:
            self.facts.title += data
        elif self._in_summary:
            self.facts.search_summary += data


def read_dom(html: str) -> PageFacts:
    """What a page shows, from its DOM as Chromium's ``--dump-dom`` writes it (after the
    page's scripts and the probe ran)."""
    reader = _DomReader()
    reader.feed(html)
    reader.close()
    facts = reader.facts
    facts.title = " ".join(facts.title.split())
    facts.search_summary = " ".join(facts.search_summary.split())
    return facts


# ---- the checks: None when it passed, else the reason in one line --------------------------


def check_loaded(facts: PageFacts) -> str | None:
    if not facts.loaded:
        return "the page did not reach its load event within the time budget (no probe mark)"
    if facts.js_errors:
        return f"JavaScript error: {facts.js_errors}"
    return None


def check_figures(facts: PageFacts, required: bool) -> str | None:
    if required and not facts.images:
        return "no figure (<img>) on the page"
    for image in facts.images:
        if image.natural_width is None:
            return f"figure {image.src} was not measured (the probe did not see it)"
        if image.natural_width <= 0:
            return f"figure {image.src} did not load (naturalWidth 0)"
    return None


def check_code(facts: PageFacts) -> str | None:
    if not facts.blocks:
        return "no code block (div.highlight) on the page"
    tokenised = [block for block in facts.blocks if block.tokens]
    if not tokenised:
        return f"none of the {len(facts.blocks)} code blocks has Pygments token spans"
    coloured = max((block.colours or 0) for block in tokenised)
    if coloured < MIN_TOKEN_COLOURS:
        return (
            f"Pygments tokens are not coloured: at most {coloured} token colours in a block "
            f"(want {MIN_TOKEN_COLOURS}; pygments.css not applied?)"
        )
    return None


def result_page(base_url: str, href: str) -> str | None:
    """The site path (``tutorials/main-case.html``) a search result links to, or None when
    it does not link to an HTML page of the same site."""
    target = urlsplit(urljoin(base_url, href))
    if target.netloc != urlsplit(base_url).netloc or not target.path.endswith(".html"):
        return None
    return unquote(target.path).lstrip("/")


def check_search(facts: PageFacts, base_url: str, site: Path | None = None) -> str | None:
    if not facts.results:
        summary = f" ({facts.search_summary})" if facts.search_summary else ""
        return f"the search listed no result{summary}"
    for href in facts.results:
        page = result_page(base_url, href)
        if page is None:
            return f"search result {href!r} does not link to a page of the site"
        if site is not None and not (site / page).is_file():
            return f"search result {href!r} links to a missing page {page}"
    return None


def image_kind(data: bytes) -> str | None:
    """The image format of a file's first bytes (png, svg, gif, jpeg, webp), or None."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data.startswith((b"GIF87a", b"GIF89a")):
        return "gif"
    if data.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    head = data[:1000].lstrip().lower()
    if head.startswith((b"<svg", b"<?xml")) and b"<svg" in head:
        return "svg"
    return None


def png_size(data: bytes) -> tuple[int, int] | None:
    if image_kind(data) != "png" or len(data) < 24:
        return None
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def check_served_images(facts: PageFacts, page_url: str) -> tuple[str | None, list[str]]:
    """Fetches each figure as the browser did: (the first failure or None, a note per
    figure such as ``main_overview.png 2400x1000``)."""
    notes = []
    for image in facts.images:
        url = urljoin(page_url, image.src)
        try:
            with urllib.request.urlopen(url, timeout=10) as answer:
                data = answer.read()
        except (urllib.error.URLError, OSError) as error:
            return f"figure {image.src} is not served: {error}", notes
        kind = image_kind(data)
        if kind is None:
            return f"figure {image.src} is served but is not an image ({len(data)} bytes)", notes
        size = png_size(data)
        name = image.src.rsplit("/", 1)[-1]
        notes.append(f"{name} {size[0]}x{size[1]}" if size else f"{name} ({kind})")
    return None, notes


def check_screenshot(path: Path) -> str | None:
    if not path.is_file() or image_kind(path.read_bytes()[:16]) != "png":
        return f"no PNG screenshot written at {path}"
    try:
        from PIL import Image as PILImage
    except ImportError:  # the matplotlib dependency brings Pillow; without it, not checked
        return None
    with PILImage.open(path) as shot:
        small = shot.convert("RGB").resize((shot.width // 4 or 1, shot.height // 4 or 1))
        colours = small.getcolors(maxcolors=MIN_SHOT_COLOURS)
    if colours is not None:  # None: more colours than that
        return f"the screenshot {path.name} is blank ({len(colours)} colours)"
    return None


# ---- serving the site ---------------------------------------------------------------------


def inject_probe(html: str) -> str:
    """The page with the probe script placed first in its <head>."""
    match = re.search(r"<head\b[^>]*>", html, flags=re.IGNORECASE)
    if match is None:
        return PROBE + html
    return html[: match.end()] + PROBE + html[match.end() :]


class _SiteHandler(SimpleHTTPRequestHandler):
    """Serves the built site, the probe added to each HTML page; logs each request's status
    on the server instead of stderr."""

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        path = Path(self.translate_path(self.path))
        if urlsplit(self.path).path.endswith("/"):
            path = path / "index.html"
        if path.suffix == ".html" and path.is_file():
            body = inject_probe(path.read_text(encoding="utf-8")).encode("utf-8")
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)
            return
        super().do_GET()

    def log_request(self, code: int | str = "-", size: int | str = "-") -> None:
        try:
            status = int(code)
        except (TypeError, ValueError):
            status = 0
        self.server.requests.append((urlsplit(self.path).path, status))  # type: ignore[attr-defined]

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002
        pass


class SiteServer:
    """The site on 127.0.0.1 (a free port) in a background thread; a context manager.
    ``requests`` lists each (path, status) served so far."""

    def __init__(self, site: Path) -> None:
        handler = functools.partial(_SiteHandler, directory=str(site))
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.httpd.requests = []  # type: ignore[attr-defined]
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, args=(0.05,), daemon=True)

    @property
    def requests(self) -> list[tuple[str, int]]:
        return self.httpd.requests  # type: ignore[attr-defined]

    def __enter__(self) -> SiteServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=5)


def missing_files(requests: list[tuple[str, int]]) -> list[str]:
    """The paths a page asked for that were not served (status other than 2xx/3xx)."""
    return sorted({path for path, status in requests if not 200 <= status < 400} - IGNORED_MISSING)


# ---- Chromium ------------------------------------------------------------------------------


def find_chromium(explicit: str | None = None) -> str | None:
    """``explicit``, else ``$CHROMIUM``, else the first Chromium or Chrome on PATH."""
    for candidate in (explicit, os.environ.get("CHROMIUM")):
        if candidate:
            return shutil.which(candidate) or (candidate if Path(candidate).is_file() else None)
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def chromium_version(chromium: str) -> str:
    try:
        done = subprocess.run(
            [chromium, "--version"], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return "?"
    return done.stdout.strip() or "?"


def render(
    chromium: str,
    url: str,
    screenshot: Path,
    window: tuple[int, int],
    budget_ms: int = 5000,
    timeout_s: float = 90,
) -> str:
    """The page's DOM after its scripts ran (``budget_ms`` of virtual time, the network's
    waits not counted), its screenshot written to ``screenshot``; one Chromium run with a
    fresh profile."""
    screenshot.parent.mkdir(parents=True, exist_ok=True)
    screenshot.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(
        prefix="browser-check-profile-", ignore_cleanup_errors=True
    ) as profile:
        command = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={window[0]},{window[1]}",
            f"--virtual-time-budget={budget_ms}",
            f"--screenshot={screenshot}",
            "--dump-dom",
            url,
        ]
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=timeout_s, check=False
            )
        except subprocess.TimeoutExpired as error:
            raise CheckError(f"Chromium took over {timeout_s:.0f} s on {url}") from error
    if done.returncode != 0 or not done.stdout.strip():
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        last = lines[-1] if lines else "no output"
        raise CheckError(f"Chromium failed on {url} (exit {done.returncode}): {last}")
    return done.stdout


# ---- the whole check -------------------------------------------------------------------------


def build_site(target: Path) -> float:
    """Builds the docs into ``target`` (notebooks not run); the seconds it took."""
    start = time.perf_counter()
    command = [
        sys.executable,
        "-m",
        "sphinx",
        "-W",
        "-q",
        "-b",
        "html",
        "-D",
        "nb_execution_mode=off",
        str(DOCS),
        str(target),
    ]
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, check=False)
    if done.returncode != 0:
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        raise CheckError("the docs build failed: " + (lines[-1] if lines else "no output"))
    return time.perf_counter() - start


@dataclass
class PageResult:
    page: Page
    screenshot: Path
    passed: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


def check_page(
    chromium: str, server: SiteServer, site: Path, page: Page, out: Path, budget_ms: int
) -> PageResult:
    result = PageResult(page, out / f"{page.name}.png")
    url = server.url + page.url
    before = len(server.requests)
    dom = render(chromium, url, result.screenshot, page.window, budget_ms)
    facts = read_dom(dom)

    def record(name: str, reason: str | None) -> None:
        if reason is None:
            result.passed.append(name)
        else:
            result.failures.append(reason)

    record("loaded, no script error", check_loaded(facts))
    missing = missing_files(server.requests[before:])
    record("every file served", f"missing files: {', '.join(missing)}" if missing else None)
    record("screenshot", check_screenshot(result.screenshot))
    if facts.images or page.figures:
        reason = check_figures(facts, page.figures)
        notes: list[str] = []
        if reason is None:
            reason, notes = check_served_images(facts, url)
        count = len(facts.images)
        shown = f"{count} figure{'s' if count != 1 else ''} shown"
        record(f"{shown} ({', '.join(notes)})" if notes else shown, reason)
    if page.code:
        tokenised = [block for block in facts.blocks if block.tokens]
        colours = max((block.colours or 0 for block in tokenised), default=0)
        record(
            f"code highlighted ({len(tokenised)} of {len(facts.blocks)} blocks with Pygments "
            f"tokens, up to {colours} colours)",
            check_code(facts),
        )
    if page.search:
        shown = len(facts.results)
        first = facts.results[0] if facts.results else ""
        record(f"search: {shown} results, first {first}", check_search(facts, url, site))
    return result


def run_check(
    site: Path, out: Path, chromium: str, pages: list[Page], budget_ms: int = 5000
) -> list[PageResult]:
    out.mkdir(parents=True, exist_ok=True)
    with SiteServer(site) as server:
        return [check_page(chromium, server, site, page, out, budget_ms) for page in pages]


def report_lines(results: list[PageResult]) -> list[str]:
    """The report: per page its state, URL and screenshot, then each check passed or failed."""
    lines = []
    for result in results:
        state = "ok  " if not result.failures else "FAIL"
        lines.append(f"  {state} {result.page.name}: {result.page.url} -> {result.screenshot}")
        lines.extend(f"         passed: {name}" for name in result.passed)
        lines.extend(f"         FAILED: {reason}" for reason in result.failures)
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--html", type=Path, help="a built site (default: build one)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="screenshots' folder")
    parser.add_argument("--chromium", help="the browser (default: $CHROMIUM, else PATH)")
    parser.add_argument("--query", default="friction", help="the search page's query")
    parser.add_argument(
        "--page",
        action="append",
        default=[],
        metavar="URL",
        help="one more page to check, below the site's root (repeatable)",
    )
    parser.add_argument(
        "--budget-ms", type=int, default=5000, help="virtual time each page gets (ms)"
    )
    args = parser.parse_args(argv)
    start = time.perf_counter()
    chromium = find_chromium(args.chromium)
    if chromium is None:
        print("browser check cannot run: no Chromium found (--chromium or $CHROMIUM)")
        return 2
    pages = default_pages(args.query)
    for url in args.page:
        name = re.sub(r"[^A-Za-z0-9]+", "-", url.removesuffix(".html")).strip("-")
        pages.append(Page(name, url, (1280, 2400)))
    try:
        with tempfile.TemporaryDirectory(prefix="browser-check-html-") as scratch:
            if args.html is None:
                site = Path(scratch) / "html"
                built = build_site(site)
                origin = f"built in {built:.1f} s"
            else:
                site = args.html.resolve()
                if not (site / "index.html").is_file():
                    raise CheckError(f"{site} holds no built site (no index.html)")
                origin = str(site)
            print(f"browser check: site {origin}; {chromium_version(chromium)}")
            results = run_check(site, args.out.resolve(), chromium, pages, args.budget_ms)
    except CheckError as error:
        print(f"browser check cannot run: {error}")
        return 2
    for line in report_lines(results):
        print(line)
    failures = [f"{r.page.name}: {reason}" for r in results for reason in r.failures]
    passed = sum(len(r.passed) for r in results)
    elapsed = time.perf_counter() - start
    if failures:
        more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
        print(f"browser check failed: {failures[0]}{more}")
        return 1
    print(f"browser check passed: {passed} checks on {len(results)} pages in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
