"""`ustar-train`: one console command, one subcommand per stage of the training path.

Each subcommand lives in its own module exposing `add_arguments(parser)`, `run(args) -> int`
and `EXAMPLES` (lines for the end of its --help); this file only wires them together and
turns errors into exit codes, once for every command:

- 0: success;
- 2: user error (`errors.UserError`, a bad episode file, a bad flag): one line on stderr,
  `ustar-train <command>: <file or flag>: <problem>`, no traceback;
- 1: any other failure: one line on stderr; `ustar-train --debug ...` prints the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

from .episodes import EpisodeFormatError
from .errors import UserError

# subcommand -> (module, help)
SUBCOMMANDS = {
    "datagen": ("ustar_train.datagen", "generate JSBSim C172x episodes for the Table 3 presets"),
    "train": ("ustar_train.train", "train a variant (E1-E5) with a profile and export it"),
    "evaluate": ("ustar_train.evaluate", "compute the paper's metrics for a checkpoint on a preset"),
    "export": ("ustar_train.export", "export a training checkpoint to models/<name>/"),
    "fleet": ("ustar_train.fleet", "replay many flights with several checkpoints on Ray shards, then merge"),
    "finetune": ("ustar_train.finetune", "adapt a checkpoint to a target vehicle's flights (scalers, heads, residual)"),
    "study": ("ustar_train.study", "the E1-E8 x seeds study on Ray Tune: train, replay, Tables 9-10 beside the paper"),
    "switch": ("ustar_train.switch", "pair a nominal and a robust checkpoint with the rule that picks one per flight"),
    "envelope": ("ustar_train.envelope_cmd", "add the training envelope to an existing checkpoint's model.json"),
}

# Exceptions that are the user's input, not the tool's fault. EpisodeFormatError (episodes.py)
# names the file, row and column of a malformed episode CSV.
USER_ERRORS = (UserError, EpisodeFormatError)


def run_script(main, name: str) -> int:
    """Exit status of a repository script's `main()`: its own, or 2 after one line
    `name: message` on stderr for a user error (`USER_ERRORS`, as the commands do)."""
    try:
        return main()
    except USER_ERRORS as e:
        print(f"{name}: {_one_line(e)}", file=sys.stderr)
        return 2


EXIT_CODES = "exit status: 0 success, 2 user error (one line on stderr naming the file or flag), 1 other failure"


class _UsageError(UserError):
    """A bad command line; `prog` is the (sub)command whose parser found it."""

    def __init__(self, prog: str, message: str):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors raised as UserError (one line, exit 2) instead of printed usage."""

    def error(self, message: str):
        raise _UsageError(self.prog, f"{message} (see `{self.prog} --help`)")


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    """The `ustar-train` parser and {command: module}."""
    parser = _Parser(prog="ustar-train", description=__doc__.splitlines()[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog="examples:\n" + "\n".join(
                         f"  ustar-train {c} --help" for c in SUBCOMMANDS) + "\n\n" + EXIT_CODES)
    parser.add_argument("--debug", action="store_true", help="print the traceback of any error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    for name, (mod_name, help_text) in SUBCOMMANDS.items():
        mod = importlib.import_module(mod_name)
        modules[name] = mod
        epilog = "examples:\n" + "\n".join(f"  {e}" for e in mod.EXAMPLES) + "\n\n" + EXIT_CODES
        p = sub.add_parser(name, help=help_text, description=help_text, epilog=epilog,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
    return parser, modules


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: sys.argv), run the chosen subcommand, return its exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = argv[:1] == ["--debug"]
    prog = "ustar-train"
    try:
        parser, modules = build_parser()
        args = parser.parse_args(argv)
        debug = args.debug
        prog = f"ustar-train {args.command}"
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except USER_ERRORS as e:
        if debug:
            traceback.print_exc()
        print(f"{getattr(e, 'prog', prog)}: {_one_line(e)}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - the one place that turns failures into exit 1
        if debug:
            traceback.print_exc()
            print(f"{prog}: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        else:
            print(f"{prog}: {type(e).__name__}: {_one_line(e)} (rerun with `ustar-train --debug ...` "
                  f"for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
