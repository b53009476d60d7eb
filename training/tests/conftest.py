"""Shared fixtures: CI data and the CI-trained E5 checkpoint.

scripts/test.sh generates the JSBSim CI data and trains the CI model first and exports
USTAR_CI_DATA / USTAR_CI_MODEL; without them (a bare `pytest`), small synthetic episodes are
written and a CI-profile model is trained into a temporary folder instead.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope="session")
def ci_data(tmp_path_factory) -> Path:
    env = os.environ.get("USTAR_CI_DATA")
    if env:
        return Path(env)
    import synth

    d = tmp_path_factory.mktemp("ci_data")
    synth.make_dataset(d, samples=300)
    return d


@pytest.fixture(scope="session")
def ci_model(ci_data, tmp_path_factory) -> Path:
    env = os.environ.get("USTAR_CI_MODEL")
    if env:
        return Path(env)
    from ustar_train.cli import main

    out = tmp_path_factory.mktemp("ci_models")
    rc = main(["train", "--variant", "e5", "--profile", "ci", "--data", str(ci_data), "--out", str(out),
               "--name", "e5-ci", "--threads", "1"])
    assert rc == 0
    return out / "e5-ci"
