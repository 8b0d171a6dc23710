"""The command line's help path: fast (no JAX imported), every default shown, a user-facing
description with examples, choices from the backend registry, and --version."""

import argparse
import json
import subprocess
import sys

import pytest

from jaxdrift import cli, commands

COMMANDS = ("run", "sweep", "study", "figure", "figures", "bound")

# Runs the CLI's help in a fresh interpreter and reports which modules it loaded.
PROBE = """
import json, sys
from jaxdrift import cli
rc = cli.main(sys.argv[1:])
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "xarray"))
print(json.dumps({"rc": rc, "heavy": heavy}))
"""


def _probe(*argv):
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "argv", [["--help"], ["run", "--help"], ["sweep", "--help"], ["--version"]]
)
def test_help_and_version_import_no_jax(argv):
    got = _probe(*argv)
    assert got["rc"] == 0
    assert got["heavy"] == [], got["heavy"]


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"]])
def test_the_module_entry_point_imports_no_jax(argv):
    # python -m jaxdrift runs what the console script runs; -X importtime lists every
    # module the interpreter loaded, whatever loaded it.
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "jaxdrift", *argv],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert "usage: jaxdrift" in out.stdout
    loaded = [
        line.rsplit("|", 1)[-1].strip()
        for line in out.stderr.splitlines()
        if line.startswith("import time:")
    ]
    assert "jaxdrift.cli" in loaded
    assert not [m for m in loaded if m.split(".")[0] in ("jax", "jaxlib")]


def test_the_probe_sees_jax_when_it_is_imported():
    # The check above would pass vacuously if the probe could not see a loaded JAX.
    code = PROBE.replace("from jaxdrift import cli", "from jaxdrift import cli; import jax")
    out = subprocess.run(
        [sys.executable, "-c", code, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert "jax" in json.loads(out.stdout.strip().splitlines()[-1])["heavy"]


def test_the_package_still_runs_in_float64():
    code = (
        "import jaxdrift, jax.numpy as jnp; "
        "print(jaxdrift.VehicleParams().mu.dtype, jnp.zeros(1).dtype)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.split() == ["float64", "float64"]
    # jax imported before jaxdrift: the flag is set on the loaded module instead
    code = "import jax; import jaxdrift, jax.numpy as jnp; print(jnp.zeros(1).dtype)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        env={"PATH": "/usr/bin:/bin"},
    )
    assert out.stdout.strip() == "float64"


def test_version(capsys):
    from importlib import metadata

    import jaxdrift

    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"jaxdrift {jaxdrift.__version__}"
    assert jaxdrift.__version__ == metadata.version("jaxdrift")


@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_help_shows_defaults_and_examples(capsys, cmd):
    assert cli.main([cmd, "--help"]) == 0
    out = capsys.readouterr().out
    assert "examples:" in out and f"jaxdrift {cmd}" in out.split("examples:")[1]
    parser = cli.build_parser()
    sub = parser._subparsers._group_actions[0].choices[cmd]
    text = " ".join(out.split())  # argparse wraps lines
    for action in sub._actions:
        if action.default in (None, "", False, argparse.SUPPRESS) or not action.option_strings:
            continue
        assert f"(default: {action.default})" in text, (cmd, action.dest)


def test_top_level_help_is_for_users(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "parse and dispatch" not in out  # the module docstring is for maintainers
    assert "examples:" in out and "--version" in out
    for cmd in COMMANDS:
        assert cmd in out


def test_backend_names_read_from_the_registry_source(monkeypatch):
    from jaxdrift.qp.backends import registry

    monkeypatch.delitem(sys.modules, "jaxdrift.qp.backends.registry")
    assert commands.backend_names() == sorted(registry.BACKENDS)
    # a registry whose literal cannot be read: the import answers instead
    monkeypatch.setattr(commands, "REGISTRY", commands.REGISTRY.with_name("no_such_file.py"))
    monkeypatch.setitem(registry.BACKENDS, "fakeqp", registry.BACKENDS["daqp"])
    assert "fakeqp" in commands.backend_names()


def test_method_names_are_the_rules_methods():
    from jaxdrift.sim.rules import METHODS

    assert list(commands.METHOD_NAMES) == list(METHODS)


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_backend_help_says_when_the_fused_step_pays_off(command, capsys):
    """--backend structured_jit read "faster" and spent its first minute compiling."""
    assert cli.main([command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "pays off only for long" in text and "compilation cache" in text
