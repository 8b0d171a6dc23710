"""Command line: dispatch and print only.

The grammar (every sub-command, option and help text), the option values' readers and the
checks the API shares are in :mod:`jaxdrift.commands`; here each sub-command gets its
handler (one module per sub-command family: ``run``, ``study`` for sweep and study,
``bound``, ``figure`` for figure, figures and track), which checks what is its own, calls
the engine and prints.

A user's mistake (a value out of range, a missing file, a folder that cannot be written)
is reported as one line on stderr naming the option or key, with exit status 2, before
any work; ``--debug`` shows its traceback instead. Ctrl-C exits with status 130.
"""

from __future__ import annotations

import argparse
import os
import re
import sys

from jaxdrift.cli import bound, figure, run, study
from jaxdrift.commands import UsageError
from jaxdrift.commands import build_parser as build_grammar


def _dash_hint(argv: list[str], message: str) -> str:
    """argparse takes ``--mu -1,0.6`` for two options; say how to pass such a value."""
    m = re.match(r"argument (-[-\w]+)(?:/\S+)?: expected one argument", message)
    if m and m[1] in argv:
        i = argv.index(m[1])
        if i + 1 < len(argv) and re.match(r"-[\d.]", argv[i + 1]):
            return f"; a value that starts with '-' needs '=': {m[1]}={argv[i + 1]}"
    return ""


def _subcommand(parser, argv: list[str]):
    """The (sub)parser ``argv`` reaches (``figure animate`` included), and its prog."""
    for word in argv:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word.startswith("-"):
            continue
        if word not in subs[0].choices:
            break
        parser = subs[0].choices[word]
    return parser


def _near_hint(parser, argv: list[str], err: UsageError) -> tuple[str, str]:
    """``(prog, hint)`` for an option or a choice that is not there: an unknown option is
    named by the subcommand it was given to (argparse names only ``jaxdrift``) with the
    nearest option of that subcommand, an invalid choice with the nearest allowed one."""
    import difflib

    message, prog = str(err), err.prog
    if message.startswith("unrecognized arguments:"):
        sub = _subcommand(parser, argv)
        prog = sub.prog
        known = [o for a in sub._actions for o in a.option_strings if o.startswith("--")]
        near = {}
        for word in message.split(":", 1)[1].split():
            if word.startswith("-"):
                name = word.split("=")[0]
                match = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
                near.update({name: match[0]} if match else {})
        one = len(near) == 1 and len(re.findall(r"(?:^|\s)-", message.split(":", 1)[1])) == 1
        hint = (
            f"; did you mean {next(iter(near.values()))}?"
            if one
            else "; did you mean " + ", ".join(f"{m} for {w}" for w, m in near.items()) + "?"
            if near
            else ""
        )
        return prog, hint + f" ('{prog} --help' lists its options)"
    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if m:
        allowed = re.findall(r"'([^']*)'", m[2])
        match = difflib.get_close_matches(m[1], allowed, n=1, cutoff=0.6)
        return prog, f"; did you mean '{match[0]}'?" if match else ""
    return prog, ""


# The module and handler of each sub-command, looked up when the parser is built (a test
# may stand in for a handler).
HANDLERS = {
    "run": (run, "cmd_run"),
    "sweep": (study, "cmd_sweep"),
    "study": (study, "cmd_study"),
    "figure": (figure, "cmd_figure"),
    "figures": (figure, "cmd_figures"),
    "bound": (bound, "cmd_bound"),
    "track": (figure, "cmd_track"),
}


def build_parser() -> argparse.ArgumentParser:
    """The grammar (:func:`jaxdrift.commands.build_parser`) with each sub-command's
    handler as its ``func`` (looked up when the parser is built)."""
    parser = build_grammar()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, (module, handler) in HANDLERS.items():
        sub.choices[name].set_defaults(func=getattr(module, handler))
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        prog, near = _near_hint(parser, argv, err)
        print(f"{prog}: {err}{_dash_hint(argv, str(err))}{near}", file=sys.stderr)
        return 2
    except SystemExit as err:  # --help
        return err.code if isinstance(err.code, int) else 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    # numpy's BLAS threads fight the JAX phases for the same two cores: the driver's host
    # work per instance measured 740 us with OpenBLAS threads, 104 us with one (workers
    # already run with one). Set before numpy is first imported, which is after this.
    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if getattr(args, "no_bound", False):  # read by jaxdrift.bound.gap, workers included
        os.environ["JAXDRIFT_BOUND"] = "off"
    try:
        return args.func(args)
    except UsageError as err:
        if args.debug:
            raise
        print(f"jaxdrift {args.command}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"jaxdrift {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as err:  # the machine's state (a full disk, a folder made read-only)
        if args.debug:
            raise
        where = f" ({err.filename})" if err.filename else ""
        print(
            f"jaxdrift {args.command}: {err.strerror or err}{where}; whatever was written "
            "before it is kept",
            file=sys.stderr,
        )
        return 1
