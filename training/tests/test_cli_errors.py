"""Every user error of `ustar-train` is one line on stderr naming the file or flag, exit 2.

Each case runs `python -m ustar_train.cli` as a subprocess (what a user runs) and checks
the exit status, that stderr is exactly one line, that it names the file or flag, and
that no traceback is printed (tracebacks only behind the global `--debug`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import synth
from ustar_train.episodes import COLUMNS, write_episodes

TRAINING = Path(__file__).resolve().parents[1]


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(TRAINING) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.run([sys.executable, "-m", "ustar_train.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def bad(tmp_path_factory, ci_model) -> dict[str, Path]:
    """Folders and files for the bad-input cases (built once)."""
    d = tmp_path_factory.mktemp("bad_inputs")
    empty = d / "empty"
    empty.mkdir()
    a_file = d / "a_file.txt"
    a_file.write_text("not a folder\n")
    no_card = d / "no_card"
    no_card.mkdir()
    (no_card / "model.safetensors").write_bytes((ci_model / "model.safetensors").read_bytes())
    cols = d / "missing_column"
    cols.mkdir()
    header = [c for c in COLUMNS if c != "wind_d"]
    (cols / "flights.csv").write_text(",".join(header) + "\n" + ",".join("0" for _ in header) + "\n")
    train_only = d / "train_only"
    train_only.mkdir()
    write_episodes(train_only / "id_train.csv", synth.make_episodes(1, 120, "id_train", seed=3))
    return {"empty": empty, "file": a_file, "no_card": no_card, "missing_column": cols, "train_only": train_only,
            "missing": d / "does_not_exist"}


# (case id, argv builder, strings the one stderr line must contain)
CASES = [
    ("train-missing-data", lambda b, m, data: ["train", "--variant", "e5", "--data", str(b["missing"])],
     lambda b, data: [str(b["missing"]), "--data", "does not exist"]),
    ("evaluate-empty-data", lambda b, m, data: ["evaluate", "--model", str(m), "--data", str(b["empty"]),
                                                "--preset", "id_test"],
     lambda b, data: [str(b["empty"]), "--data", "no episode CSV"]),
    ("evaluate-empty-data-path", lambda b, m, data: ["evaluate", "--model", str(m), "--data", "",
                                                     "--preset", "id_test"],
     lambda b, data: ["--data", "empty path"]),
    ("evaluate-missing-model-json", lambda b, m, data: ["evaluate", "--model", str(b["no_card"]), "--data", str(data),
                                                        "--preset", "id_test"],
     lambda b, data: [str(b["no_card"] / "model.json"), "missing"]),
    ("export-missing-model-json", lambda b, m, data: ["export", "--model", str(b["no_card"]), "--data", str(data),
                                                      "--out", str(b["empty"])],
     lambda b, data: [str(b["no_card"] / "model.json"), "missing"]),
    ("train-out-is-a-file", lambda b, m, data: ["train", "--variant", "e5", "--data", str(data),
                                                "--out", str(b["file"])],
     lambda b, data: [str(b["file"]), "--out", "is a file"]),
    ("datagen-out-is-a-file", lambda b, m, data: ["datagen", "--preset", "id_val", "--out", str(b["file"])],
     lambda b, data: [str(b["file"]), "--out", "is a file"]),
    ("evaluate-out-is-a-folder", lambda b, m, data: ["evaluate", "--model", str(m), "--data", str(data),
                                                     "--preset", "id_test", "--out", str(b["empty"])],
     lambda b, data: [str(b["empty"]), "--out", "is a folder"]),
    ("evaluate-csv-missing-column", lambda b, m, data: ["evaluate", "--model", str(m), "--data",
                                                        str(b["missing_column"]), "--preset", "id_test"],
     lambda b, data: [str(b["missing_column"] / "flights.csv"), "wind_d"]),
    ("train-threads-0", lambda b, m, data: ["train", "--variant", "e5", "--data", str(data), "--threads", "0"],
     lambda b, data: ["--threads", "at least 1"]),
    ("train-oversample-below-1", lambda b, m, data: ["train", "--variant", "e5", "--data", str(data),
                                                     "--oversample", "0.5"],
     lambda b, data: ["--oversample", "at least 1"]),
    ("train-history-below-2", lambda b, m, data: ["train", "--variant", "e5", "--data", str(data), "--history", "1"],
     lambda b, data: ["--history", "at least 2"]),
    ("evaluate-threads-0", lambda b, m, data: ["evaluate", "--model", str(m), "--data", str(data),
                                               "--preset", "id_test", "--threads", "0"],
     lambda b, data: ["--threads", "at least 1"]),
    ("datagen-threads-0", lambda b, m, data: ["datagen", "--out", str(b["empty"]), "--threads", "0"],
     lambda b, data: ["--threads", "at least 1"]),
    ("datagen-unknown-preset", lambda b, m, data: ["datagen", "--preset", "id_bogus", "--out", str(b["empty"])],
     lambda b, data: ["--preset", "id_bogus", "id_val"]),
    ("evaluate-unknown-preset", lambda b, m, data: ["evaluate", "--model", str(m), "--data", str(data),
                                                    "--preset", "id_bogus"],
     lambda b, data: [str(data), "--preset", "id_bogus"]),
    ("train-without-id-val", lambda b, m, data: ["train", "--variant", "e5", "--data", str(b["train_only"]),
                                                 "--out", str(b["empty"])],
     lambda b, data: [str(b["train_only"]), "id_val", "ustar-train datagen --preset id_val"]),
    ("train-missing-flag", lambda b, m, data: ["train", "--data", str(data)],
     lambda b, data: ["ustar-train train", "--variant"]),
    ("unknown-variant", lambda b, m, data: ["train", "--variant", "e9", "--data", str(data)],
     lambda b, data: ["--variant", "e9"]),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_user_error_is_one_line_exit_2(case, bad, ci_model, ci_data):
    name, argv, needles = case
    r = cli(*argv(bad, ci_model, ci_data))
    assert r.returncode == 2, f"{name}: exit {r.returncode}\nstdout: {r.stdout}\nstderr: {r.stderr}"
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, f"{name}: stderr is not one line:\n{r.stderr}"
    assert lines[0].startswith("ustar-train "), lines[0]
    for s in needles(bad, ci_data):
        assert s in lines[0], f"{name}: {s!r} not in {lines[0]!r}"


def test_debug_prints_the_traceback(bad):
    r = cli("--debug", "train", "--variant", "e5", "--data", str(bad["missing"]))
    assert r.returncode == 2
    assert "Traceback" in r.stderr and "UserError" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("ustar-train train: ")


def test_every_help_ends_with_examples_and_exit_codes():
    for cmd in ("datagen", "train", "evaluate", "export", "study"):
        r = cli(cmd, "--help")
        assert r.returncode == 0
        text = r.stdout
        assert "examples:" in text and f"ustar-train {cmd}" in text.split("examples:")[1], cmd
        assert text.rstrip().splitlines()[-1].startswith("exit status: 0 success, 2 user error"), cmd
        assert "--threads" in text or cmd == "export", cmd
        assert "--json" in text, cmd
