//! Truncated and corrupted logs: every shared log cut at many offsets imports what is
//! valid and reports where it stopped; seeded byte mutations never panic. (The open-ended
//! search is the cargo-fuzz target in `fuzz/`, run briefly by `scripts/fuzz-smoke.sh`.)

mod common;

use std::path::Path;

use ulog_import::meaning::NEEDED_TOPICS;
use ulog_import::source::ulog::{frame_only, read_bytes};
use ulog_import::{import_path, import_ulog_bytes, Completeness, ImportOptions};

fn cut_offsets(len: usize, n: usize) -> Vec<usize> {
    let mut v: Vec<usize> = vec![
        0,
        1,
        7,
        15,
        16,
        17,
        18,
        19,
        100,
        1000,
        len - 1,
        len - 2,
        len - 3,
    ];
    // Deterministic spread plus odd offsets, so cuts fall inside records, not only between.
    for k in 1..n {
        v.push((len as u64 * k as u64 / n as u64) as usize + (k * 7919) % 97);
    }
    v.retain(|&c| c < len);
    v.sort_unstable();
    v.dedup();
    v
}

fn check_cuts(path: &Path, n: usize) {
    let bytes = std::fs::read(path).unwrap();
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    let full = read_bytes(path, &bytes, &NEEDED_TOPICS).unwrap();
    let full_imp = import_path(path, &ImportOptions::default()).ok();
    let fixed_wing = name.starts_with("fw_") && full_imp.is_some();
    let (mut truncated, mut with_episodes) = (0, 0);
    for cut in cut_offsets(bytes.len(), n) {
        let part = &bytes[..cut];
        let mut cut_inside_record = cut < 16;
        match read_bytes(path, part, &NEEDED_TOPICS) {
            Err(e) => {
                // Only an input without a whole header is refused outright.
                assert!(cut < 16, "{name} cut at {cut}: {e}");
                assert!(e.to_string().contains(&name), "{e}");
            }
            Ok(log) => {
                match &log.completeness {
                    Completeness::Truncated {
                        at_byte,
                        file_bytes,
                        reason,
                    } => {
                        truncated += 1;
                        cut_inside_record = true;
                        assert!(
                            *at_byte as usize <= cut && *file_bytes as usize == cut,
                            "{name} cut {cut}: {at_byte}"
                        );
                        assert!(reason.contains("ends inside"), "{reason}");
                    }
                    // A cut exactly between two records is indistinguishable from a complete file.
                    Completeness::Complete => {
                        assert_eq!(frame_only(part).end as usize, cut, "{name} cut {cut}")
                    }
                }
                // What was read is a prefix of the full read.
                for t in &log.topics {
                    let f = full.topic(&t.topic, t.instance).unwrap();
                    assert_eq!(
                        t.timestamp[..],
                        f.timestamp[..t.len()],
                        "{name} cut {cut}: {} timestamps",
                        t.topic
                    );
                    for (k, c) in t.columns.iter().enumerate() {
                        let fc = f.column(&t.fields[k]).unwrap();
                        assert!(c
                            .values()
                            .iter()
                            .zip(fc.iter())
                            .all(|(a, b)| a == b || (a.is_nan() && b.is_nan())));
                    }
                }
            }
        }
        if !fixed_wing {
            let _ = import_ulog_bytes(path, part, &ImportOptions::default());
            continue;
        }
        match import_ulog_bytes(path, part, &ImportOptions::default()) {
            Ok(imp) => {
                with_episodes += 1;
                // Rows of the cut log equal the full import's rows at the same time.
                let full_eps = &full_imp.as_ref().unwrap().episodes;
                for ep in &imp.episodes {
                    let fe = full_eps
                        .iter()
                        .find(|f| f.t.first() <= ep.t.first() && f.t.last() >= ep.t.first())
                        .unwrap();
                    let off = ((ep.t[0] - fe.t[0]) / 0.02).round() as usize;
                    for i in 0..ep.len() {
                        assert_eq!(ep.t[i], fe.t[off + i]);
                        assert_eq!(ep.state[i], fe.state[off + i], "{name} cut {cut} row {i}");
                        assert_eq!(ep.controls[i], fe.controls[off + i]);
                    }
                }
                if cut + 3 < bytes.len()
                    && !matches!(imp.summary.completeness, Completeness::Complete)
                {
                    assert!(imp
                        .summary
                        .warnings
                        .iter()
                        .any(|w| w.contains("truncated at byte")));
                }
            }
            Err(e) => {
                let msg = e.to_string();
                assert!(
                    !cut_inside_record || cut < 16 || msg.contains("truncated"),
                    "{name} cut at {cut}: error does not mention the truncation: {msg}"
                );
            }
        }
    }
    println!(
        "{name}: {} cuts, {truncated} reported truncated, {with_episodes} still gave episodes",
        cut_offsets(bytes.len(), n).len()
    );
    if fixed_wing {
        assert!(with_episodes > 0, "{name}: no cut kept any flight");
    }
}

#[test]
fn every_log_cut_at_many_offsets_imports_what_is_valid_and_reports_truncation() {
    for p in common::all_fixtures() {
        let big = std::fs::metadata(&p).unwrap().len() > 10_000_000;
        check_cuts(&p, if big { 16 } else { 40 });
    }
    for p in common::shared_sitl_logs() {
        check_cuts(&p, 8);
    }
}

/// A small deterministic generator (xorshift64*), so the mutations are the same every run.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

#[test]
fn seeded_byte_mutations_never_panic() {
    let base = std::fs::read(common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg")).unwrap();
    let mut rng = Rng(0x5eed_0001);
    let name = Path::new("mutated.ulg");
    let mut outcomes = [0usize; 3];
    for _ in 0..150 {
        let mut b = base.clone();
        for _ in 0..(1 + rng.next() % 8) {
            let i = (rng.next() % b.len() as u64) as usize;
            b[i] = rng.next() as u8;
        }
        // Sometimes cut as well.
        if rng.next() % 3 == 1 {
            let cut = (rng.next() % b.len() as u64) as usize;
            b.truncate(cut);
        }
        match import_ulog_bytes(name, &b, &ImportOptions::default()) {
            Ok(_) => outcomes[0] += 1,
            Err(e) => {
                assert!(e.to_string().contains("mutated.ulg"), "{e}");
                outcomes[if matches!(e, ulog_import::ImportError::Format { .. }) {
                    1
                } else {
                    2
                }] += 1;
            }
        }
    }
    println!(
        "150 mutated logs: {} imported, {} format errors, {} other refusals",
        outcomes[0], outcomes[1], outcomes[2]
    );
}

#[test]
fn short_records_that_px4_ulog_would_index_are_rejected_not_panicking() {
    // Regression: px4-ulog 0.6.1 indexes `A` and `P` payloads without a length check.
    let base = std::fs::read(common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg")).unwrap();
    let header = &base[..16];
    for rec in [
        &[0u8, 0, b'A'][..],
        &[1, 0, b'A', 0],
        &[0, 0, b'P'],
        &[2, 0, b'P', 200, 0],
    ] {
        let mut b = header.to_vec();
        // A valid flag-bits record first (40 zero bytes), then the bad one.
        b.extend_from_slice(&[40, 0, b'B']);
        b.extend_from_slice(&[0u8; 40]);
        b.extend_from_slice(rec);
        let e =
            import_ulog_bytes(Path::new("short.ulg"), &b, &ImportOptions::default()).unwrap_err();
        assert!(e.to_string().contains("short.ulg"), "{e}");
    }
}

#[test]
fn format_definitions_that_expand_without_bound_are_refused() {
    // Nested arrays: each level multiplies the flattened field count by 30000.
    let mut b = std::fs::read(common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg")).unwrap()
        [..16]
        .to_vec();
    b.extend_from_slice(&[40, 0, b'B']);
    b.extend_from_slice(&[0u8; 40]);
    let mut push = |s: &str, t: u8| {
        b.extend_from_slice(&(s.len() as u16).to_le_bytes());
        b.push(t);
        b.extend_from_slice(s.as_bytes());
    };
    push("c:uint8_t[30000] x;", b'F');
    push("b:c[30000] y;", b'F');
    push("a:uint64_t timestamp;b[30000] z;", b'F');
    let mut add = vec![0u8, 0, 0];
    add.extend_from_slice(b"a");
    let s = String::from_utf8_lossy(&add).into_owned();
    push(&s, b'A');
    let e = import_ulog_bytes(Path::new("bomb.ulg"), &b, &ImportOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("expand to") && e.to_string().contains("bomb.ulg"),
        "{e}"
    );
}

/// Issue 20 item 10: a concatenated log (two logs back to back) is refused or truncated
/// with a one-line reason of a few hundred characters, not px4-ulog's 15 KB Debug dump
/// of a format.
#[test]
fn concatenated_log_error_is_one_short_line() {
    let one = std::fs::read(common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg")).unwrap();
    let mut b = one.clone();
    b.extend_from_slice(&one);
    let check = |s: &str| {
        assert!(!s.contains('\n'), "multi-line: {s}");
        assert!(s.len() < 700, "{} characters: {s}", s.len());
    };
    // What a concatenation does inside px4-ulog: a second subscription of a msg_id, whose
    // error text holds the pretty Debug of both formats.
    let mut d = one[..16].to_vec();
    d.extend_from_slice(&[40, 0, b'B']);
    d.extend_from_slice(&[0u8; 40]);
    let mut push = |s: &[u8], t: u8| {
        d.extend_from_slice(&(s.len() as u16).to_le_bytes());
        d.push(t);
        d.extend_from_slice(s);
    };
    let fields: String = (0..60).map(|k| format!("float field_{k};")).collect();
    push(format!("a:uint64_t timestamp;{fields}").as_bytes(), b'F');
    push(b"\x00\x00\x00a", b'A');
    push(b"\x00\x00\x00a", b'A');
    match import_ulog_bytes(Path::new("dup.ulg"), &d, &ImportOptions::default()) {
        Err(e) => check(&e.to_string()),
        Ok(imp) => {
            if let Completeness::Truncated { reason, .. } = &imp.summary.completeness {
                check(reason);
            }
        }
    }
    match import_ulog_bytes(Path::new("cat.ulg"), &b, &ImportOptions::default()) {
        Err(e) => check(&e.to_string()),
        Ok(imp) => {
            let json = serde_json::to_string(&imp.summary).unwrap();
            for w in &imp.summary.warnings {
                check(&w.to_string());
            }
            if let ulog_import::Completeness::Truncated { reason, .. } = &imp.summary.completeness {
                check(reason);
            }
            assert!(json.len() < 20_000, "summary {} bytes", json.len());
        }
    }
}
