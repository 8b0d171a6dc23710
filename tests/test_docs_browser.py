"""The docs site in a headless browser (docs/browser_check.py): the whole check, opt-in
(``pytest -m slow``: it builds the site and runs Chromium), and by default its pure parts,
the reading of a rendered DOM and the checks on what it shows, on hand-written pages."""

import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS))

import browser_check as bc  # noqa: E402

PNG_1x1 = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
    "1f15c4890000000d4944415478da63f8cfc0f01f0005000201a5f6d5b90000000049454e44ae426082"
)


def rendered(body: str, loaded: bool = True, errors: str = "") -> str:
    """A page as --dump-dom writes it once the probe ran (or not)."""
    marks = f' data-check-errors="{errors}" data-check-loaded="1"' if loaded else ""
    return f"<html{marks}><head><title>A page</title></head><body>{body}</body></html>"


SEARCH_WITH_RESULTS = rendered(
    '<div id="search-results"><h2>Search Results</h2>'
    '<p class="search-summary">Search finished, found 2 pages matching the search query.</p>'
    '<ul role="list" class="search">'
    '<li class="kind-object"><a href="reference/api.html#jaxdrift.Track.friction" '
    'data-score="16">jaxdrift.Track.<span class="highlighted">friction</span></a>'
    "<span> (Python method, in Python API)</span></li>"
    '<li class="kind-text"><a href="tutorials/main-case.html">The main case</a>'
    '<p class="context">...a <span class="highlighted">friction</span> sweep...</p>'
    '<ul><li><a href="elsewhere.html">a nested list is not a result</a></li></ul></li>'
    "</ul></div>"
)
SEARCH_WITHOUT_RESULTS = rendered(
    '<div id="search-results"><h2>Search Results</h2>'
    '<p class="search-summary">Your search did not match any documents.</p>'
    '<ul role="list" class="search"></ul></div>'
)
BASE = "http://127.0.0.1:8000/search.html?q=friction"


def test_search_results_are_read_from_the_rendered_list():
    facts = bc.read_dom(SEARCH_WITH_RESULTS)
    assert facts.loaded and facts.title == "A page"
    assert facts.results == [
        "reference/api.html#jaxdrift.Track.friction",
        "tutorials/main-case.html",
    ]
    assert facts.search_summary.startswith("Search finished, found 2 pages")
    assert bc.check_search(facts, BASE) is None
    assert bc.result_page(BASE, facts.results[0]) == "reference/api.html"


def test_a_search_without_results_fails_with_the_pages_own_summary():
    facts = bc.read_dom(SEARCH_WITHOUT_RESULTS)
    assert facts.results == []
    assert bc.check_search(facts, BASE) == (
        "the search listed no result (Your search did not match any documents.)"
    )
    # a page still searching (the list not yet there) has no result either
    assert bc.check_search(bc.read_dom(rendered("<p>Searching</p>")), BASE) is not None


def test_a_search_result_must_link_to_a_page_of_the_site(tmp_path):
    outside = rendered(
        '<ul class="search"><li><a href="https://example.org/x.html">x</a></li></ul>'
    )
    assert "does not link to a page" in bc.check_search(bc.read_dom(outside), BASE)
    not_html = rendered('<ul class="search"><li><a href="_static/a.js">x</a></li></ul>')
    assert "does not link to a page" in bc.check_search(bc.read_dom(not_html), BASE)
    (tmp_path / "reference").mkdir()
    (tmp_path / "reference" / "api.html").write_text("<html></html>")
    facts = bc.read_dom(SEARCH_WITH_RESULTS)
    assert bc.check_search(facts, BASE, tmp_path) == (
        "search result 'tutorials/main-case.html' links to a missing page tutorials/main-case.html"
    )
    (tmp_path / "tutorials").mkdir()
    (tmp_path / "tutorials" / "main-case.html").write_text("<html></html>")
    assert bc.check_search(facts, BASE, tmp_path) is None


def test_figures_pass_only_when_the_browser_decoded_every_one():
    shown = rendered(
        '<img alt="a" src="../_images/a.png" data-check-natural-width="900" '
        'data-check-complete="1"><img src="b.svg" data-check-natural-width="40">'
    )
    facts = bc.read_dom(shown)
    assert [(i.src, i.natural_width) for i in facts.images] == [
        ("../_images/a.png", 900),
        ("b.svg", 40),
    ]
    assert bc.check_figures(facts, required=True) is None
    broken = rendered(
        '<img src="a.png" data-check-natural-width="900">'
        '<img alt="gone" src="../_images/gone.png" data-check-natural-width="0">'
    )
    assert bc.check_figures(bc.read_dom(broken), required=True) == (
        "figure ../_images/gone.png did not load (naturalWidth 0)"
    )
    unmeasured = rendered('<img src="a.png">')
    assert "was not measured" in bc.check_figures(bc.read_dom(unmeasured), required=False)
    nothing = bc.read_dom(rendered("<p>no figure</p>"))
    assert bc.check_figures(nothing, required=True) == "no figure (<img>) on the page"
    assert bc.check_figures(nothing, required=False) is None


def test_code_is_highlighted_only_with_coloured_pygments_tokens():
    def block(spans: str, colours: str | None) -> str:
        mark = f' data-check-colours="{colours}"' if colours is not None else ""
        return (
            f'<div class="highlight-bash notranslate"><div class="highlight">'
            f"<pre{mark}>{spans}</pre></div></div>"
        )

    tokens = (
        '<span></span>git<span class="w"> </span><span class="o">&amp;&amp;</span> '
        '<span class="nb">cd</span>'
    )
    facts = bc.read_dom(rendered(block(tokens, "3") + block("plain text", "0")))
    assert [(b.language, b.tokens, b.colours) for b in facts.blocks] == [
        ("bash", 2, 3),
        ("bash", 0, 0),
    ]
    assert bc.check_code(facts) is None
    # tokens, but the stylesheet did not colour them
    assert "not coloured" in bc.check_code(bc.read_dom(rendered(block(tokens, "0"))))
    # only whitespace spans: a block Pygments did not tokenise
    bare = block('<span></span>text<span class="w"> </span>more', "0")
    assert "has Pygments token spans" in bc.check_code(bc.read_dom(rendered(bare)))
    # a <pre> outside div.highlight is no highlighted block
    assert bc.check_code(bc.read_dom(rendered("<pre><span class='o'>+</span></pre>"))) == (
        "no code block (div.highlight) on the page"
    )


def test_a_page_the_probe_never_marked_or_with_a_script_error_fails():
    assert "load event" in bc.check_loaded(bc.read_dom(rendered("<p>x</p>", loaded=False)))
    failed = bc.read_dom(rendered("<p>x</p>", errors="Uncaught ReferenceError: f is not defined"))
    assert bc.check_loaded(failed) == "JavaScript error: Uncaught ReferenceError: f is not defined"
    assert bc.check_loaded(bc.read_dom(rendered("<p>x</p>"))) is None


def test_image_formats_and_png_sizes_are_read_from_the_first_bytes():
    assert bc.image_kind(PNG_1x1) == "png" and bc.png_size(PNG_1x1) == (1, 1)
    assert (
        bc.image_kind(b'<?xml version="1.0"?>\n<svg xmlns="http://www.w3.org/2000/svg">') == "svg"
    )
    assert bc.image_kind(b"GIF89a....") == "gif"
    assert bc.image_kind(b"<!DOCTYPE html><html>not found</html>") is None
    assert bc.png_size(b"GIF89a") is None


def test_the_server_adds_the_probe_to_html_pages_and_logs_missing_files(tmp_path):
    (tmp_path / "index.html").write_text('<html><head lang="en"><title>t</title></head></html>')
    (tmp_path / "_images").mkdir()
    (tmp_path / "_images" / "a.png").write_bytes(PNG_1x1)
    with bc.SiteServer(tmp_path) as server:
        page = urllib.request.urlopen(server.url + "index.html?q=x", timeout=5).read().decode()
        assert page.startswith('<html><head lang="en"><script>') and "data-check-loaded" in page
        assert urllib.request.urlopen(server.url, timeout=5).read().decode() == page
        assert urllib.request.urlopen(server.url + "_images/a.png", timeout=5).read() == PNG_1x1
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(server.url + "_images/gone.png", timeout=5)
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(server.url + "favicon.ico", timeout=5)
        assert bc.missing_files(server.requests) == ["/_images/gone.png"]
        facts = bc.read_dom(rendered('<img src="_images/a.png" data-check-natural-width="1">'))
        assert bc.check_served_images(facts, server.url + "index.html") == (None, ["a.png 1x1"])
        gone = bc.read_dom(rendered('<img src="_images/gone.png">'))
        reason, _ = bc.check_served_images(gone, server.url + "index.html")
        assert reason.startswith("figure _images/gone.png is not served: HTTP Error 404")
    assert bc.inject_probe("<p>no head</p>").startswith("<script>")


def test_no_chromium_is_a_clear_refusal(monkeypatch, capsys):
    monkeypatch.setattr(bc, "find_chromium", lambda explicit=None: None)
    assert bc.main(["--html", str(ROOT)]) == 2
    assert "no Chromium found" in capsys.readouterr().out


@pytest.mark.slow
def test_the_site_in_a_headless_browser(tmp_path):
    """Builds the site, renders the home page, a tutorial, the API reference and a search in
    Chromium, and checks figures, highlighted code and search results (about 25 s)."""
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    chromium = bc.find_chromium()
    if chromium is None:
        pytest.skip("no Chromium (chromium, chromium-browser, google-chrome or $CHROMIUM)")
    out = tmp_path / "shots"
    done = subprocess.run(
        [sys.executable, str(DOCS / "browser_check.py"), "--out", str(out), "--chromium", chromium],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "browser check passed" in done.stdout
    for name in ("home", "tutorial", "reference", "search"):
        assert bc.image_kind((out / f"{name}.png").read_bytes()[:16]) == "png", name
