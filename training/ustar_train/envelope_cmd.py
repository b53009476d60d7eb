"""`ustar-train envelope --model DIR --data DIR`: adds the training envelope
(envelope.py, docs/metrics.md "Training envelope") to an existing checkpoint's model.json,
rewriting only that file (atomically) and setting format_version 2. The data must be what the
card was trained on: its id_train manifest sha256 must equal `training.data_manifest_sha256`
(`--force` writes anyway).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from . import errors
from .envelope import compute
from .episodes import read_dir
from .errors import UserError
from .export import FORMAT_VERSION, data_manifest, load_checkpoint, sha256_file


def for_data(data_dir: str | os.PathLike, history: int, split: str = "id_train") -> dict:
    """The envelope of `split` (comma-separated for several, as `train --train-split` takes
    them) in an episode folder (error naming the folder when absent)."""
    groups = read_dir(data_dir)
    splits = [x for x in split.split(",") if x]
    for sp in splits or [split]:
        if not groups.get(sp):
            raise UserError(f"--data {data_dir}: no {sp} episodes (the envelope is taken over the training split)")
    eps = [e for sp in splits for e in groups[sp]]
    return compute(eps, history, ",".join(splits), data_manifest(data_dir, splits[0]))


EXAMPLES = [
    "ustar-train envelope --model models/e5-default --data data/",
    "ustar-train envelope --model models/e5-default --data data/ --force   # data differs from the card's",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train envelope`."""
    p.add_argument("--model", required=True, help="checkpoint folder whose model.json gets the envelope")
    p.add_argument("--data", required=True, help="episode folder holding the split the model was trained on")
    p.add_argument("--split", default=None,
                   help="training split(s), comma-separated (default: the card's training.train_splits, "
                        "else id_train)")
    p.add_argument("--force", action="store_true",
                   help="write even when the data's manifest sha256 differs from the card's (default: refuse)")
    p.add_argument("--json", action="store_true", help='print {"model_json": path, "sha256": hex} on stdout')


def run(args: argparse.Namespace) -> int:
    """`ustar-train envelope`: add the training envelope to an existing card; exit status."""
    mdir = errors.model_dir(args.model)
    _, card = load_checkpoint(mdir)
    data = errors.data_dir(args.data)
    split = args.split or ",".join(card.get("training", {}).get("train_splits") or ["id_train"])
    env = for_data(data, int(card["architecture"]["history"]), split)
    want = card.get("training", {}).get("data_manifest_sha256")
    got = env.get("data_manifest_sha256")
    if want and got != want and not args.force:
        raise UserError(f"--data {data}: {split} manifest sha256 {got} differs from the card's "
                        f"training.data_manifest_sha256 {want} (not the data it was trained on; "
                        "--force to write anyway)")
    card["envelope"] = env
    card["format_version"] = FORMAT_VERSION
    path = Path(mdir) / "model.json"
    fd, tmp = tempfile.mkstemp(prefix=".model.json.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(card, f, indent=2)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    digest = sha256_file(path)
    print(json.dumps({"model_json": str(path), "sha256": digest}) if args.json
          else f"envelope added to {path} (sha256 {digest})")
    return 0
