"""`ustar-train`: one console command, one subcommand per stage of the training path.

Each subcommand lives in its own module exposing `add_arguments(parser)` and
`run(args) -> int`; this file only wires them together.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> (module, help)
SUBCOMMANDS = {
    "datagen": ("ustar_train.datagen", "generate JSBSim C172x episodes for the Table 3 presets"),
    "train": ("ustar_train.train", "train a variant (E1-E5) with a profile and export it"),
    "evaluate": ("ustar_train.evaluate", "compute the paper's metrics for a checkpoint on a preset"),
    "export": ("ustar_train.export", "export a training checkpoint to models/<name>/"),
}


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: sys.argv), run the chosen subcommand, return its exit status."""
    parser = argparse.ArgumentParser(prog="ustar-train", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (mod_name, help_text) in SUBCOMMANDS.items():
        mod = importlib.import_module(mod_name)
        modules[name] = mod
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print("ustar-train: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
