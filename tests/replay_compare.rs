//! `ustar replay` with several checkpoints, batches and shards: the comparison's pairwise
//! interval equals a numpy/scipy computation on report.json's per-flight values; a folder
//! walked recursively with corrupt files in it completes (exit 4, the files listed); a
//! rerun with `--cache` computes nothing and writes the same report.json, a changed option
//! or input recomputes; four shards merged give the one-run bytes, and a part given twice
//! or a missing shard is refused.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn ustar(args: &[&str], extra: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args(args)
        .args(extra)
        .output()
        .expect("run ustar")
}

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

const THREE: [&str; 6] = [
    "--model",
    "models/e5-default",
    "--model",
    "models/e2-gru",
    "--model",
    "models/e1-physics",
];

#[test]
fn pairwise_interval_equals_numpy_on_the_per_flight_values() {
    let td = tempfile::tempdir().unwrap();
    let out = td.path().join("cmp");
    let mut args = vec!["replay", "--no-rollout", "--threads", "2"];
    args.extend(THREE);
    args.push("--out");
    let o = ustar(&args, &[&out]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.starts_with("Checkpoint comparison"), "{stdout}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Checkpoint comparison"), "{md}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let cmp_at = html.find("<h2>Checkpoint comparison</h2>").unwrap();
    assert!(cmp_at < html.find("<h2>Verdict</h2>").unwrap());
    let r = json(&out.join("report.json"));
    assert_eq!(r["schema_version"], 4);
    let c = &r["comparison"];
    let labels: Vec<&str> = c["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["e5-default", "e2-gru", "e1-physics"]);
    assert_eq!(c["pairs"].as_array().unwrap().len(), 3);
    assert_eq!(c["flights"].as_array().unwrap().len(), 6);
    // The pooled leaderboard has each checkpoint, Persistence and the physics branches.
    let rows: Vec<&str> = c["pooled"]["groups"][4]["one_step"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["predictor"].as_str().unwrap())
        .collect();
    for want in [
        "e5-default",
        "e2-gru",
        "e1-physics",
        "Persistence",
        "e5-default physics-only",
    ] {
        assert!(rows.contains(&want), "{rows:?}");
    }

    // The per-flight values are each checkpoint's own: e2 alone gives the same column.
    let solo = td.path().join("e2");
    let o = ustar(
        &[
            "replay",
            "--no-rollout",
            "--threads",
            "2",
            "--model",
            "models/e2-gru",
            "--out",
        ],
        &[&solo],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = json(&solo.join("report.json"));
    assert!(
        s.get("comparison").is_none(),
        "one --model: no comparison block"
    );
    for (k, f) in s["flights"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            f["one_step"]["model"]["all"], c["flights"][k]["one_step_all"][1],
            "flight {k}"
        );
    }

    // numpy / scipy on report.json: mean, sd, t interval, p and Holm of every pair.
    let py = root().join(".venv/bin/python");
    if !py.exists() {
        eprintln!("skipped the numpy half: no .venv/bin/python (scripts/setup.sh)");
        return;
    }
    let script = r#"
import json, sys
import numpy as np
from scipy import stats
c = json.load(open(sys.argv[1]))["comparison"]
labels = [m["label"] for m in c["models"]]
vals = np.array([[np.nan if v is None else v for v in f["one_step_all"]] for f in c["flights"]])
out, ps = [], []
for p in c["pairs"]:
    a, b = labels.index(p["a"]), labels.index(p["b"])
    d = vals[:, b] - vals[:, a]
    d = d[np.isfinite(d)]
    n = len(d)
    m, sd = d.mean(), d.std(ddof=1)
    t = stats.t.ppf(0.975, n - 1)
    half = t * sd / np.sqrt(n)
    pv = stats.ttest_rel(vals[:, b], vals[:, a]).pvalue
    ps.append(pv)
    out.append(dict(a=p["a"], b=p["b"], n=n, mean=m, sd=sd, lo=m - half, hi=m + half, t=t, p=pv))
order = np.argsort(ps, kind="stable")
run = 0.0
for j, i in enumerate(order):
    run = max(run, min(1.0, (len(ps) - j) * ps[i]))
    out[i]["holm"] = run
print(json.dumps(out))
"#;
    let o = Command::new(&py)
        .args(["-c", script])
        .arg(out.join("report.json"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let want: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let close = |a: &serde_json::Value, b: &serde_json::Value, what: &str| {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!(
            (a - b).abs() <= 1e-12 * a.abs().max(b.abs()) + 1e-15,
            "{what}: ustar {a} numpy {b}"
        );
    };
    for (p, w) in c["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .zip(want.as_array().unwrap())
    {
        let what = format!("{} vs {}", p["a"], p["b"]);
        assert_eq!(p["n"], w["n"], "{what}");
        close(&p["mean_diff"], &w["mean"], &format!("{what} mean"));
        close(&p["sd"], &w["sd"], &format!("{what} sd"));
        close(&p["ci95_low"], &w["lo"], &format!("{what} ci95_low"));
        close(&p["ci95_high"], &w["hi"], &format!("{what} ci95_high"));
        close(&p["t_crit"], &w["t"], &format!("{what} t_crit"));
        // p from the regularised incomplete beta: agree to 1e-9 relative.
        let (pa, pb) = (p["p_value"].as_f64().unwrap(), w["p"].as_f64().unwrap());
        assert!((pa - pb).abs() <= 1e-9 * pb, "{what} p: {pa} vs {pb}");
        let (ha, hb) = (p["p_holm"].as_f64().unwrap(), w["holm"].as_f64().unwrap());
        assert!((ha - hb).abs() <= 1e-9 * hb, "{what} Holm: {ha} vs {hb}");
    }
    assert_eq!(c["pairs"][0]["a"], "e5-default");
    assert_eq!(c["pairs"][0]["b"], "e2-gru");
}

/// A nested folder: three sample CSVs (one twice, in two sub-folders), a corrupt .ulg, a
/// CSV with a missing column, and a file of another type (ignored).
fn batch_folder(dir: &Path) -> PathBuf {
    let b = dir.join("batch");
    let s = root().join("data/samples");
    std::fs::create_dir_all(b.join("a/deep")).unwrap();
    std::fs::create_dir_all(b.join("b")).unwrap();
    for (from, to) in [
        ("sim_id_test_48.csv", "a/sim_id_test_48.csv"),
        ("sim_id_test_49.csv", "a/deep/sim_id_test_49.csv"),
        ("sim_id_test_49.csv", "b/copy_49.csv"),
        ("sim_ood_wind_58.csv", "b/sim_ood_wind_58.csv"),
    ] {
        std::fs::copy(s.join(from), b.join(to)).unwrap();
    }
    let mut junk = b"ULog\x01\x12\x35".to_vec();
    junk.extend((0..4000u32).map(|i| (i.wrapping_mul(2654435761) >> 24) as u8));
    std::fs::write(b.join("a/corrupt.ulg"), junk).unwrap();
    let t = std::fs::read_to_string(s.join("sim_id_test_48.csv")).unwrap();
    // The required state column `u` renamed: an invalid episode CSV.
    std::fs::write(
        b.join("b/missing_column.csv"),
        t.replacen(",u,", ",u_renamed,", 1),
    )
    .unwrap();
    std::fs::write(b.join("b/notes.txt"), "not an input").unwrap();
    b
}

#[test]
fn batch_skips_bad_files_and_a_cached_rerun_computes_nothing() {
    let td = tempfile::tempdir().unwrap();
    let b = batch_folder(td.path());
    let cache = td.path().join("cache");
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec!["replay", "--threads", "2", "--model", "models/e5-default"];
        args.extend(extra);
        args.extend(["--cache", cache.to_str().unwrap(), "--out"]);
        ustar(&args, &[out, &b])
    };
    let first = td.path().join("r1");
    let o = run(&first, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("corrupt.ulg gave no flight"), "{stdout}");
    assert!(
        stdout.contains("missing_column.csv gave no flight"),
        "{stdout}"
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("0 file(s) from the cache, 6 computed"),
        "{err}"
    );
    let r = json(&first.join("report.json"));
    assert_eq!(r["flights"].as_array().unwrap().len(), 4);
    let skipped = r["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|w| w["message"].as_str().unwrap().starts_with("file skipped"))
        .count();
    assert_eq!(skipped, 2);

    let second = td.path().join("r2");
    let o = run(&second, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("6 file(s) from the cache, 0 computed"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(first.join("report.json")).unwrap(),
        std::fs::read(second.join("report.json")).unwrap()
    );
    assert_eq!(
        std::fs::read(first.join("report.md")).unwrap(),
        std::fs::read(second.join("report.md")).unwrap()
    );

    // A second checkpoint added: e5's entries are read, e2's computed (the files read
    // again), and e5's per-flight values are those of the first run.
    let both = td.path().join("both");
    let o = run(&both, &["--model", "models/e2-gru"]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("0 file(s) from the cache, 6 computed"),
        "{err}"
    );
    let rb = json(&both.join("report.json"));
    for (k, f) in r["flights"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            f["one_step"]["model"]["all"],
            rb["comparison"]["flights"][k]["one_step_all"][0]
        );
    }
    let o = run(&td.path().join("both2"), &["--model", "models/e2-gru"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("6 file(s) from the cache, 0 computed"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(both.join("report.json")).unwrap(),
        std::fs::read(td.path().join("both2/report.json")).unwrap()
    );

    // A changed option invalidates every entry; a changed input only its own.
    let o = run(&td.path().join("r3"), &["--no-rollout"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("0 file(s) from the cache, 6 computed"),
        "{err}"
    );
    let p = b.join("b/copy_49.csv");
    let t = std::fs::read_to_string(&p).unwrap();
    std::fs::write(
        &p,
        t.lines().take(400).collect::<Vec<_>>().join("\n") + "\n",
    )
    .unwrap();
    let o = run(&td.path().join("r4"), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("5 file(s) from the cache, 1 computed"),
        "{err}"
    );
    let r4 = json(&td.path().join("r4/report.json"));
    let copy = r4["flights"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["source"].as_str().unwrap().ends_with("copy_49.csv"))
        .unwrap();
    assert_eq!(copy["samples"], 399, "the header and 399 rows kept");
}

#[test]
fn four_shards_merge_to_the_one_run_bytes() {
    let td = tempfile::tempdir().unwrap();
    let b = batch_folder(td.path());
    let models = ["--model", "models/e5-default", "--model", "models/e2-gru"];
    let one = td.path().join("one");
    // shard parts keep no per-sample series, so the one run to match is one without the
    // diagnostics (docs/report-schema.md, "Batches, cache and shards")
    let mut args = vec!["replay", "--threads", "2", "--no-diagnostics"];
    args.extend(models);
    args.push("--out");
    let o = ustar(&args, &[&one, &b]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    let parts = td.path().join("parts");
    for i in 1..=4 {
        let shard = format!("{i}/4");
        let mut args = vec!["replay", "--threads", "2", "--shard", &shard];
        args.extend(models);
        args.push("--out");
        let o = ustar(&args, &[&parts, &b]);
        assert!(matches!(o.status.code(), Some(0) | Some(4)), "{}", text(&o));
        assert!(parts.join(format!("part-{i}-of-4.json")).is_file());
    }
    let merged = td.path().join("merged");
    let o = ustar(&["report", "merge", "--out"], &[&merged, &parts]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    for f in ["report.json", "flights.csv", "report.md"] {
        assert!(
            std::fs::read(one.join(f)).unwrap() == std::fs::read(merged.join(f)).unwrap(),
            "{f} differs between one run and the merge of 4 shards"
        );
    }
    assert!(json(&merged.join("report.json"))["comparison"]["pairs"][0]["n"] == 4);

    // A part given twice would count its flights twice; a missing shard loses some.
    let p1 = parts.join("part-1-of-4.json");
    let o = ustar(
        &["report", "merge", "--out"],
        &[&td.path().join("m2"), &parts, &p1],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("counted twice"), "{}", text(&o));
    std::fs::remove_file(parts.join("part-3-of-4.json")).unwrap();
    let o = ustar(
        &["report", "merge", "--out"],
        &[&td.path().join("m3"), &parts],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("missing shard(s) 3"), "{}", text(&o));
}
