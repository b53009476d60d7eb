"""The one user-error type of `ustar-train` and the checks every command shares.

A `UserError` is raised where bad input is detected (a missing folder, a file without a
column, a flag out of range); `cli.main` catches it once and prints one line,
`ustar-train <command>: <message>`, exit status 2. The message names the file or flag
first. Anything else is a failure of the tool: exit status 1 (traceback with `--debug`).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path


class UserError(Exception):
    """Bad input from the user: one line naming the file or flag and the problem (exit 2)."""


def positive_int(text: str) -> int:
    """argparse type: an integer of at least 1 (e.g. --threads, --episodes)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def window_length_problem(v: int) -> str | None:
    """What is wrong with `v` as a window length (at least 2 samples: a window needs one
    increment), or None; the one rule behind `--history` and `train_model(history=...)`."""
    return None if v >= 2 else f"must be at least 2 (a window needs one increment), got {v}"


def window_length(text: str) -> int:
    """argparse type: a window length of at least 2 samples (`window_length_problem`)."""
    v = positive_int(text)
    if (problem := window_length_problem(v)) is not None:
        raise argparse.ArgumentTypeError(problem)
    return v


def factor_problem(v: float) -> str | None:
    """What is wrong with `v` as a factor (a finite number of at least 1), or None; the one
    rule behind `--oversample` and `train_model(oversample=...)`."""
    return None if math.isfinite(v) and v >= 1.0 else f"must be a finite number of at least 1, got {v!r}"


def factor(text: str) -> float:
    """argparse type: a finite number of at least 1 (`factor_problem`; e.g. --oversample)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if (problem := factor_problem(v)) is not None:
        raise argparse.ArgumentTypeError(problem)
    return v


def data_dir(path: str | os.PathLike, flag: str = "--data") -> Path:
    """An existing folder holding at least one episode CSV, else UserError."""
    if str(path) == "":
        raise UserError(f"{flag}: empty path")
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: {flag} folder does not exist")
    if not p.is_dir():
        raise UserError(f"{p}: {flag} is not a folder")
    if not any(p.glob("*.csv")):
        raise UserError(f"{p}: {flag} folder holds no episode CSV files (*.csv); "
                        f"make some with `ustar-train datagen --out {p}`")
    return p


def out_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """A folder to write into: may be missing (it is created), must not be a file."""
    if str(path) == "":
        raise UserError(f"{flag}: empty path")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{p}: {flag} is a file, expected a folder")
    for parent in p.parents:
        if parent.exists() and not parent.is_dir():
            raise UserError(f"{p}: {flag}: {parent} is a file, expected a folder")
    return p


def out_file(path: str | os.PathLike, flag: str = "--out") -> Path:
    """A file to write: must not be a folder; its parent must not be a file."""
    if str(path) == "":
        raise UserError(f"{flag}: empty path")
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{p}: {flag} is a folder, expected a file name")
    for parent in p.parents:
        if parent.exists() and not parent.is_dir():
            raise UserError(f"{p}: {flag}: {parent} is a file, expected a folder")
    return p


def model_dir(path: str | os.PathLike, flag: str = "--model") -> Path:
    """An existing checkpoint folder with model.json and model.safetensors, else UserError."""
    if str(path) == "":
        raise UserError(f"{flag}: empty path")
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: {flag} folder does not exist")
    if not p.is_dir():
        raise UserError(f"{p}: {flag} is not a folder (a checkpoint folder holds model.json and model.safetensors)")
    if (p / "switch.json").is_file():  # a switch folder (switch.py): its loader checks the experts
        return p
    for name in ("model.json", "model.safetensors"):
        if not (p / name).is_file():
            raise UserError(f"{p / name}: missing (not a checkpoint folder?)")
    return p
