"""An option or a choice that is not there is named by the subcommand it was given to, with
the nearest one that is: ``jaxdrift run --tyre fiala`` said only "jaxdrift: unrecognized
arguments: --tyre fiala". Parsing only: nothing runs."""

import pytest

from jaxdrift import cli


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (
            ["run", "--tyre", "fiala"],
            "jaxdrift run: unrecognized arguments: --tyre fiala; did you mean --tire? "
            "('jaxdrift run --help' lists its options)",
        ),
        (
            ["sweep", "--mu=0.6", "--lapz=3", "--no-bounds"],
            "jaxdrift sweep: unrecognized arguments: --lapz=3 --no-bounds; did you mean --laps for "
            "--lapz, --no-bound for --no-bounds?",
        ),
        (
            ["bound", "--zzz"],
            "jaxdrift bound: unrecognized arguments: --zzz ('jaxdrift bound "
            "--help' lists its options)",
        ),
        (
            ["swep"],
            "invalid choice: 'swep' (choose from 'run', 'sweep', 'study', 'figure', "
            "'figures', 'track', 'bound'); did you mean 'sweep'?",
        ),
        # a prefix of an option is not taken for it: --lap 3 started a 12-lap run as --laps 3
        (
            ["run", "--lap", "3"],
            "jaxdrift run: unrecognized arguments: --lap 3; did you mean --laps?",
        ),
        (
            ["run", "--tire", "fialaa"],
            "jaxdrift run: argument --tire: invalid choice: 'fialaa' "
            "(choose from 'fiala', 'magic_formula'); did you mean 'fiala'?",
        ),
    ],
)
def test_the_near_match_is_suggested_in_one_line(argv, says, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and len(err.splitlines()) == 1, err
