"""The docs' Python examples against the code: each parses, each of its imports resolves,
each call of a jaxdrift function passes keywords that function takes (for ``run``,
``sweep`` and ``study``, the options of their command), and each name it uses is defined
in the example, imported by it or one of the names a page's prose introduces. A renamed
function, option or keyword fails here instead of leaving a stale example.

The examples are not run: they start runs and studies of minutes. What they call is
resolved without calling it.
"""

import argparse
import ast
import builtins
import importlib
import inspect
import re
from pathlib import Path

import pytest

import jaxdrift
from jaxdrift import api, commands

DOCS = Path(__file__).resolve().parents[1] / "docs"
BLOCK = re.compile(r"^( *)```python\n(.*?)^\1```", re.S | re.M)
# names a page's prose gives the example (results its earlier steps made); nothing else
# may be left undefined
GIVEN = {"run_06", "run_08", "X", "U", "ds"}
COMMANDS = {"run": "run", "sweep": "sweep", "study": "study"}


def _blocks():
    """Each example with the page's examples before it (a page's examples build on each
    other, as a reader runs them in turn)."""
    for page in sorted(DOCS.rglob("*.md")):
        before = ""
        for i, m in enumerate(BLOCK.finditer(page.read_text())):
            indent = len(m.group(1))
            code = "\n".join(line[indent:] for line in m.group(2).splitlines())
            yield pytest.param(code, before, id=f"{page.relative_to(DOCS)}#{i}")
            before += code + "\n"


EXAMPLES = list(_blocks())


def test_the_docs_have_python_examples_to_check():
    assert len(EXAMPLES) >= 7


def _resolve(node, scope):
    """The object a call's function names (``jaxdrift.select``, ``VehicleParams``), or
    None when it is no jaxdrift object found without running the example."""
    if isinstance(node, ast.Name):
        obj = scope.get(node.id)
    elif isinstance(node, ast.Attribute):
        base = _resolve(node.value, scope)
        obj = getattr(base, node.attr, None) if base is not None else None
    else:
        return None
    mod = getattr(obj, "__module__", "") or getattr(obj, "__name__", "")
    return obj if str(mod).startswith("jaxdrift") else None


def _option_names(command: str) -> set[str]:
    top = commands.build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest for a in sub.choices[command]._actions if a.option_strings} - {"help"}


@pytest.mark.parametrize(("code", "before"), EXAMPLES)
def test_a_doc_example_names_what_the_code_has(code, before):
    check_example(code, before)


def check_example(code: str, before: str = "") -> None:
    """Fails (AssertionError, or the import's error) where ``code`` names what the code
    does not have; ``before``: the page's examples before it."""
    tree = ast.parse(code)  # a syntax error fails here
    scope = {}
    defined = set(GIVEN) | set(dir(builtins))
    for node in [*ast.walk(ast.parse(before)), *ast.walk(tree)]:
        if isinstance(node, ast.Import):
            for alias in node.names:
                mod = importlib.import_module(alias.name)
                scope[alias.asname or alias.name.split(".")[0]] = (
                    mod if alias.asname else importlib.import_module(alias.name.split(".")[0])
                )
        elif isinstance(node, ast.ImportFrom):
            mod = importlib.import_module(node.module)
            for alias in node.names:
                assert hasattr(mod, alias.name), f"{node.module} has no {alias.name}"
                scope[alias.asname or alias.name] = getattr(mod, alias.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            defined.add(node.id)
        elif isinstance(node, ast.FunctionDef | ast.ClassDef):
            defined.add(node.name)
        elif isinstance(node, ast.arg):
            defined.add(node.arg)
    defined |= set(scope)
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    assert not used - defined, f"names the example never defines: {sorted(used - defined)}"
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
        fn = _resolve(call.func, scope)
        if fn is None or not callable(fn):
            continue
        keywords = [k.arg for k in call.keywords if k.arg is not None]
        name = getattr(fn, "__name__", "")
        if getattr(fn, "__module__", "") == api.__name__ and name in COMMANDS:
            allowed = set(inspect.signature(fn).parameters) | _option_names(COMMANDS[name])
            unknown = set(keywords) - allowed
            assert not unknown, f"jaxdrift.{name}() takes no {sorted(unknown)}"
            continue
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):  # a builtin or a class without a signature
            continue
        if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
            continue
        unknown = set(keywords) - set(sig.parameters)
        assert not unknown, f"{name}() takes no {sorted(unknown)}"


def test_the_checker_finds_a_renamed_keyword_and_an_undefined_name():
    bad = "import jaxdrift\njaxdrift.run(mu=0.6, lapz=4)\n"
    with pytest.raises(AssertionError, match="takes no"):
        check_example(bad)
    with pytest.raises(AssertionError, match="never defines"):
        check_example("import jaxdrift\njaxdrift.select(res)\n")
    with pytest.raises(AssertionError, match="has no"):
        check_example("from jaxdrift import no_such_name\n")
    assert jaxdrift.select  # the names the checks above rely on
