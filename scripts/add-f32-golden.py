"""Adds the float32 PyTorch outputs (`f32.*` tensors, docs/checkpoint-format.md) to the
golden.safetensors of existing checkpoints, keeping their inputs and float64 outputs.
New exports (`ustar-train train` / `export`) write them already.

Usage: PYTHONPATH=training .venv/bin/python scripts/add-f32-golden.py [CHECKPOINT_DIR...]
(default: every models/*/ that has a golden.safetensors).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ustar_train.export import add_f32_golden


def main() -> None:
    root = Path(__file__).resolve().parent.parent
    dirs = [Path(a) for a in sys.argv[1:]] or sorted(p.parent for p in (root / "models").glob("*/golden.safetensors"))
    for d in dirs:
        print(f"added f32 outputs to {add_f32_golden(d)}")


if __name__ == "__main__":
    main()
