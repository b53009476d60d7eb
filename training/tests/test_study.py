"""`ustar-train study`: the plan, the t intervals, the paper's tables, and a killed-and-resumed
study on a local Ray (2 variants x 2 seeds, ci profile) that retrains nothing finished and
leaves no Ray process behind."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from ustar_train import study, study_report
from ustar_train.cli import main

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO.parent / "shared" / "paper" / "u-star-piml-drones-2026.txt"


def test_plan_runs_e1_at_the_first_seed_only():
    trials = study.plan(study.VARIANTS, study.PAPER_SEEDS)
    assert len(trials) == 36
    assert [t.name for t in trials if t.variant == "e1"] == ["e1-s42"]
    assert [t.name for t in trials if t.variant == "e8"] == [f"e8-s{s}" for s in study.PAPER_SEEDS]
    assert study.plan(["e2", "e1"], [7, 8])[-1].name == "e1-s7"


def test_bad_lists_are_user_errors(tmp_path, capsys):
    assert main(["study", "--variants", "e2,e9", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "--variants: unknown variant(s) e9" in capsys.readouterr().err
    assert main(["study", "--seeds", "42,x", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "--seeds: 'x' is not an integer" in capsys.readouterr().err
    assert main(["study", "--seeds", "42,42", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "names an item twice" in capsys.readouterr().err


def test_missing_preset_file_is_named_before_any_training(ci_data, tmp_path, capsys):
    rc = main(["study", "--variants", "e2", "--seeds", "1", "--profile", "ci", "--data", str(ci_data),
               "--out", str(tmp_path / "o"), "--presets", "id_test,no_such_preset"])
    assert rc == 2
    assert "no_such_preset.csv: --presets no_such_preset: no such file" in capsys.readouterr().err
    assert not (tmp_path / "o" / "checkpoints").exists()


def test_t_interval_with_and_without_scipy(monkeypatch):
    vals = [0.005537, 0.005530, 0.005545, 0.005541, 0.005532]
    st = study_report.seed_stats(vals)
    m = sum(vals) / 5
    sd = math.sqrt(sum((v - m) ** 2 for v in vals) / 4)
    assert st["n"] == 5 and abs(st["mean"] - m) < 1e-15 and abs(st["sd"] - sd) < 1e-15
    assert abs(st["t_crit"] - 2.7764451051977987) < 1e-12  # t_{0.975, 4}
    assert abs(st["ci95_high"] - (m + 2.7764451051977987 * sd / math.sqrt(5))) < 1e-12
    # the fallback when scipy is missing: the exact incomplete-beta inversion of metrics.py
    monkeypatch.setitem(sys.modules, "scipy.stats", None)
    for df, t in ((1, 12.706204736174698), (4, 2.7764451051977987), (9, 2.2621571627409915)):
        assert abs(study_report.t_crit95(df) - t) < 1e-9
    one = study_report.seed_stats([1.0, None])
    assert one["n"] == 1 and one["mean"] == 1.0 and one["sd"] is None and one["ci95_low"] is None


def test_paper_tables_have_every_cell():
    p = study_report.paper_tables()
    assert sorted(p["table9"]) == study.VARIANTS
    for v, row in p["table9"].items():
        for m in ("one_step_rmse", "rollout_position_rmse", "rollout_rmse_20s", "runtime_ms"):
            assert isinstance(row[m], float) and row[m] > 0, (v, m)
        assert (row["picp95"] is not None) == (v == "e5")
    assert sorted(p["table10"]) == study.VARIANTS[1:]
    for v, row in p["table10"].items():
        for m in study_report.SEED_METRICS:
            mean, sd = row[m]
            assert mean > 0 and sd > 0, (v, m)
    for m in ("rollout_position_rmse", "rollout_rmse_20s"):
        assert len(p["seed_winners"][m]) == 5 and set(p["seed_winners"][m]) <= set(study.VARIANTS[1:])


@pytest.mark.skipif(not PAPER.is_file(), reason="needs ../shared/paper (the paper's text)")
def test_paper_tables_match_the_paper_text():
    """Each Table 9 row, printed with the paper's decimals, is the paper's (run-together) line,
    and each Table 10 row is the paper's `mean ± sd` triple."""
    text = PAPER.read_text(encoding="utf-8")
    p = study_report.paper_tables()
    for v, r in p["table9"].items():
        picp = "" if r["picp95"] is None else f"{r['picp95']:.4f}"
        line = (f"{v.upper()}{r['model']}{r['one_step_rmse']:.6f}{r['rollout_position_rmse']:.2f}"
                f"{r['rollout_rmse_20s']:.3f}{picp}{r['runtime_ms']:.4f}")
        assert f"\n{line}\n" in text, line
    for v, r in p["table10"].items():
        a, b, c = (r[m] for m in study_report.SEED_METRICS)
        line = f"{v.upper()} {a[0]:.6f} ± {a[1]:.6f} {b[0]:.2f} ± {b[1]:.2f} {c[0]:.3f} ± {c[1]:.3f}"
        assert f"\n{line}\n" in text, line
    assert "E8 to E4, E5, E5, and E2" in text and p["seed_winners"]["rollout_position_rmse"] == [
        "e8", "e4", "e5", "e5", "e2"]
    assert "E3, E7, E2, E2, and E2" in text and p["seed_winners"]["rollout_rmse_20s"] == [
        "e3", "e7", "e2", "e2", "e2"]


def test_finished_rejects_a_changed_checkpoint(tmp_path):
    d = tmp_path / "e2-s1"
    d.mkdir()
    (d / "model.json").write_text("{}")
    assert study.finished(d) is None  # no marker
    from ustar_train.export import sha256_file

    (d / study.DONE_MARKER).write_text(json.dumps({"sha256": {"model.json": sha256_file(d / "model.json")}}))
    assert study.finished(d) is not None
    (d / "model.json").write_text("{ }")
    assert study.finished(d) is None


# --- the real command on a local Ray ---------------------------------------------------------

def _tagged(tag: str) -> list[str]:
    """Command lines of the live processes whose environment carries our tag (the study's
    driver, Ray's gcs_server, raylet and workers inherit it), read from /proc."""
    needle = f"USTAR_STUDY_TEST_TAG={tag}".encode()
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if needle not in (d / "environ").read_bytes().split(b"\0"):
                continue
            if ") Z " in (d / "stat").read_text():  # a zombie is gone, only not yet reaped
                continue
            out.append((d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:120])
        except OSError:
            continue
    return out


def _wait_gone(tag: str, seconds: float) -> list[str]:
    end = time.monotonic() + seconds
    left = _tagged(tag)
    while left and time.monotonic() < end:
        time.sleep(0.5)
        left = _tagged(tag)
    return left


def _ustar_bin() -> Path | None:
    env = os.environ.get("USTAR_BIN")
    p = Path(env) if env else REPO / "target" / "release" / "ustar"
    return p if p.is_file() else None


@pytest.fixture(scope="module")
def study_data(tmp_path_factory) -> Path:
    """CI-size data with id_test and ood_wind flights long enough for the 20 s horizon:
    USTAR_CI_DATA (scripts/test.sh), else a 2-episode JSBSim datagen."""
    env = os.environ.get("USTAR_CI_DATA")
    if env:
        return Path(env)
    d = tmp_path_factory.mktemp("study_data")
    for preset in ("id_train", "id_val", "id_test", "ood_wind"):
        assert main(["datagen", "--preset", preset, "--episodes", "2", "--out", str(d), "--no-progress"]) == 0
    return d


@pytest.mark.skipif(_ustar_bin() is None, reason="needs target/release/ustar (cargo build --release) or USTAR_BIN")
@pytest.mark.skipif(not Path("/proc/self/environ").is_file(), reason="finds Ray's processes through /proc")
def test_killed_study_resumes_without_retraining(study_data, tmp_path):
    tag = uuid.uuid4().hex
    out = tmp_path / "study"
    env = dict(os.environ, USTAR_STUDY_TEST_TAG=tag, USTAR_BIN=str(_ustar_bin()),
               PYTHONPATH=os.pathsep.join([str(REPO / "training"), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "ustar_train.cli", "study", "--variants", "e2,e5", "--seeds", "42,142",
           "--profile", "ci", "--data", str(study_data), "--out", str(out), "--max-concurrent", "1",
           "--presets", "id_test,ood_wind", "--threads", "1"]
    ck = out / "checkpoints"
    with open(tmp_path / "run1.log", "w") as log1:
        proc = subprocess.Popen(cmd, env=env, stdout=log1, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 240
            done: list[Path] = []
            while not done:
                assert proc.poll() is None, (tmp_path / "run1.log").read_text()
                assert time.monotonic() < deadline, "no trial finished in 240 s"
                done = sorted(ck.glob(f"*/{study.DONE_MARKER}"))
                time.sleep(0.1)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)  # the driver and everything in its session, at once
            proc.wait()
    first = done[0].parent
    assert len(done) == 1, done
    model = first / "model.safetensors"
    before = (model.stat().st_mtime_ns, study.finished(first), (out / "logs" / f"{first.name}.log").stat().st_mtime_ns)
    assert before[1] is not None
    left = _wait_gone(tag, 60)
    assert not left, f"Ray processes left after the kill: {left}"

    run2 = subprocess.run(cmd + ["--json"], env=env, capture_output=True, text=True, timeout=400)
    assert run2.returncode == 0, run2.stdout + run2.stderr
    assert f"study: skipped {first.name}: finished earlier" in run2.stderr
    assert re.search(r"study: 3 trial\(s\) on Ray", run2.stderr), run2.stderr
    result = json.loads(run2.stdout)  # --json: only the result on stdout, Tune's output on stderr
    assert result["skipped"] == [first.name] and len(result["trained"]) == 3
    after = (model.stat().st_mtime_ns, study.finished(first), (out / "logs" / f"{first.name}.log").stat().st_mtime_ns)
    assert after == before, "the finished trial was trained again"
    assert not list((ck / study.PARTIAL).glob("*")), "the killed trial's partial folder was not cleaned"

    doc = json.loads((out / "report" / "study.json").read_text())
    assert [r["variant"] for r in doc["table9"]] == ["e2", "e5"]
    for r in doc["table9"]:
        for m in study_report.METRICS:
            if m == "picp95" and r["variant"] != "e5":
                assert r["ours"][m] is None
                continue
            assert isinstance(r["ours"][m], float) and math.isfinite(r["ours"][m]), (r["variant"], m)
            assert isinstance(r["paper"][m], float), (r["variant"], m)
    assert [r["variant"] for r in doc["table10"]] == ["e2", "e5"]
    for r in doc["table10"]:
        for m in study_report.SEED_METRICS:
            st = r["metrics"][m]
            assert st["n"] == 2 and all(st[k] is not None for k in ("mean", "sd", "ci95_low", "ci95_high")), (r, m)
            assert abs(st["t_crit"] - 12.706204736174698) < 1e-9
            assert st["paper"] is not None
    for m in study_report.SEED_METRICS:
        assert [w["winner"] in ("e2", "e5") for w in doc["winners"][m]["per_seed"]] == [True, True]
    assert list(doc["shift"]) == ["ood_wind"]
    h = doc["header"]
    assert h["profile"] == "ci" and h["ray_version"] and h["machine"]["cores"] >= 1 and h["wall_time_s"] > 0
    md = (out / "report" / "study.md").read_text()
    t10 = md.split("## Table 10")[1].split("##")[0]
    e5 = [line for line in t10.splitlines() if line.startswith("| E5 | 2 |")]
    assert "## Table 9" in md and len(e5) == 1 and "–" not in e5[0], t10
    assert "<svg" in (out / "report" / "study.html").read_text()
    left = _wait_gone(tag, 60)
    assert not left, f"Ray processes left after the study: {left}"


@pytest.mark.skipif(_ustar_bin() is None, reason="needs target/release/ustar (cargo build --release) or USTAR_BIN")
@pytest.mark.skipif(not Path("/proc/self/environ").is_file(), reason="finds Ray's processes through /proc")
def test_failed_trial_exits_1_and_shuts_ray_down(tmp_path):
    import synth

    data = tmp_path / "data"
    synth.make_dataset(data, samples=300)
    (data / "id_val.csv").unlink()  # the trial's training needs id_val: it fails inside Ray
    tag = uuid.uuid4().hex
    env = dict(os.environ, USTAR_STUDY_TEST_TAG=tag, USTAR_BIN=str(_ustar_bin()),
               PYTHONPATH=os.pathsep.join([str(REPO / "training"), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-m", "ustar_train.cli", "study", "--variants", "e2", "--seeds", "1",
                        "--profile", "ci", "--data", str(data), "--out", str(tmp_path / "o"), "--presets", "id_test"],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "1 trial(s) failed; first: e2-s1" in r.stderr and "no id_val episodes" in r.stderr, r.stderr
    assert study.finished(tmp_path / "o" / "checkpoints" / "e2-s1") is None
    left = _wait_gone(tag, 60)
    assert not left, f"Ray processes left after the failed study: {left}"
