"""The docs site: it builds with warnings as errors, its generated reference pages follow
the code, and every "SPEC section N" the code cites is a section of the repository's own
specification page."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS))

import reference_blocks  # noqa: E402


def test_the_site_builds_with_warnings_as_errors(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    # the notebooks rendered without running them: test_notebooks runs them
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-q",
            "-b",
            "html",
            "-D",
            "nb_execution_mode=off",
            str(DOCS),
            str(tmp_path / "html"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    html = tmp_path / "html"
    for page in (
        "index",
        "tutorials/main-case",
        "tutorials/boundary-study",
        "reference/cli",
        "reference/spec-keys",
        "reference/api",
        "reference/schema",
        "explanation/spec",
        "findings/exact-physics",
        "benchmarks",
        "notebooks/00_quickstart",
        "notebooks/03_reachability",
    ):
        assert (html / f"{page}.html").is_file(), page
    # the figures the pages show are copied into the site, not left as broken links
    assert (html / "_images" / "main_overview.png").is_file()
    api = (html / "reference" / "api.html").read_text()
    assert "plant_step" in api and "VehicleParams" in api  # autodoc found the front door


def test_the_cli_reference_is_every_subcommands_help():
    from jaxdrift.cli import build_parser

    text = reference_blocks.cli_reference()
    names = [name for name, _ in reference_blocks._subcommands(build_parser())]
    assert {"run", "sweep", "study", "bound", "figure"} <= set(names)
    for name in names:
        assert f"## jaxdrift {name}\n" in text, name
    assert "animate" in text and "compare" in text  # the figure command's choices
    assert "--set" in text and "--laps" in text


def test_the_spec_key_reference_lists_every_field_with_its_range():
    import dataclasses

    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.sweep import spec

    text = reference_blocks.spec_reference()
    for cls in (VehicleParams, ControllerParams):
        for f in dataclasses.fields(cls):
            if f.name != "model":
                assert f"| `{f.name}` |" in text, f.name
    for key in spec._TOP | set(spec._DETECTOR):
        assert f"`{key}`" in text, key
    # ranges and defaults come from the classes: mu's range, N's integer range
    assert re.search(r"\| `mu` \| 1 \| [^|]+ \| 0.6 \| \(0, 3\] \|", text), "mu row"
    assert "| `N` | 1 | prediction horizon (samples) | 25 | integer 2..200 |" in text


def test_the_schema_reference_is_the_variable_table_written_into_files():
    from jaxdrift.sim.results import LAP_META, TRAJ_META

    text = reference_blocks.schema_reference()
    for name, (units, long_name) in {**TRAJ_META, **LAP_META}.items():
        assert f"| `{name}` | {units} | {long_name.replace('|', chr(92) + '|')} |" in text, name


def test_an_unknown_block_is_refused_naming_the_page_and_the_known_ones():
    with pytest.raises(ValueError, match=r"a/page: unknown block 'nope'; known: cli, "):
        reference_blocks.fill_blocks("x\n<!-- jaxdrift:nope -->\n", "a/page")
    assert reference_blocks.fill_blocks("plain text\n") == "plain text\n"


CITATION = re.compile(r"SPEC (?:section|sec\.|§)\s*(\d+)")


def test_every_spec_citation_in_the_code_is_a_section_of_the_docs_spec_page():
    spec_page = (DOCS / "explanation" / "spec.md").read_text()
    sections = {int(n) for n in re.findall(r"^## (\d+)\. ", spec_page, flags=re.MULTILINE)}
    assert sections >= set(range(1, 9))
    cited = {}
    for path in [*ROOT.joinpath("jaxdrift").rglob("*.py"), *ROOT.joinpath("studies").rglob("*")]:
        if path.is_file() and path.suffix in (".py", ".toml", ".md"):
            for n in CITATION.findall(path.read_text(errors="replace")):
                cited.setdefault(int(n), path.relative_to(ROOT).as_posix())
    assert cited, "no citation found: the pattern no longer matches the code's"
    missing = {n: where for n, where in cited.items() if n not in sections}
    assert not missing, f"cited sections absent from docs/explanation/spec.md: {missing}"
