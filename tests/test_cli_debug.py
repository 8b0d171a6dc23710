"""``--debug`` after every command, ``bound`` included (``jaxdrift bound --debug`` was an
unknown option, and its refusals were printed where --debug could not reach them)."""

import pytest

from jaxdrift import cli, commands


@pytest.mark.parametrize("argv", [["bound", "--mu", "7"], ["bound", "--starts", "foo"]])
def test_bound_refusals_are_one_line_or_a_traceback_with_debug(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jaxdrift bound: ") and len(err.splitlines()) == 1, err
    with pytest.raises(commands.UsageError):
        cli.main([*argv, "--debug"])
