"""Every Python example of the docs, run: each page's examples in turn in one namespace, as a
reader runs them, in a fresh folder. The results the prose points to before an example makes
them (a main run at ``results/main``, a friction study at ``results/friction_sweep``, the
runs ``run_06`` / ``run_08``, a plan ``X`` / ``U``) are made first by small runs of the
same kind (stadium, 3 or 8 laps), so every call runs for real against files of the real
schema.
Opt-in (``-m slow``, a few minutes): the examples start runs and sweeps.
"""

import os
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
BLOCK = re.compile(r"^( *)```python\n(.*?)^\1```", re.S | re.M)


def pages():
    for page in sorted(DOCS.rglob("*.md")):
        blocks = []
        for m in BLOCK.finditer(page.read_text()):
            indent = len(m.group(1))
            blocks.append("\n".join(line[indent:] for line in m.group(2).splitlines()))
        if blocks:
            yield pytest.param(blocks, id=str(page.relative_to(DOCS)))


PAGES = list(pages())


def test_the_docs_have_pages_with_examples():
    assert len(PAGES) >= 3


@pytest.fixture(scope="module")
def given(tmp_path_factory):
    """The results the pages' prose gives their examples."""
    import jaxdrift

    where = tmp_path_factory.mktemp("docs_given")
    small = dict(laps=3, track="stadium", backend="daqp", bound=False, progress=False)
    # the main run as the pages read it: its lap 8 is plotted
    run_06 = jaxdrift.run(mu=0.6, out=str(where / "results" / "main"), **{**small, "laps": 8})
    run_08 = jaxdrift.run(mu=0.8, out=str(where / "run_08"), **small)
    jaxdrift.sweep({"mu": [0.6, 1.0]}, out=str(where / "results" / "friction_sweep"), **small)
    N = int(jaxdrift.ControllerParams().N)
    X = np.zeros((N, 6))
    X[:, 3] = 2.0
    U = np.zeros((N, 2))
    return where, {"run_06": run_06, "run_08": run_08, "X": X, "U": U}


@pytest.mark.slow
@pytest.mark.parametrize("blocks", PAGES)
def test_every_example_of_a_page_runs(blocks, given, tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    where, names = given
    (tmp_path / "results").mkdir()
    for name in ("main", "friction_sweep"):
        os.symlink(where / "results" / name, tmp_path / "results" / name)
    os.symlink(ROOT / "studies", tmp_path / "studies")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("JAXDRIFT_PROGRESS", "text")
    scope = dict(names)
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"example {i}", "exec"), scope)
        except Exception as err:  # name the example that failed, with its code
            raise AssertionError(f"example {i} failed: {err!r}\n{code}") from err
