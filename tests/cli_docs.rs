//! The README's "Commands, flags and exit status" section agrees with `--help`: every
//! `--flag` of each command's help is in its README subsection and vice versa, `--help`
//! ends with examples, and every exit status the help names is in the README.

use std::collections::BTreeSet;
use std::process::Command;

fn flags(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = text.as_bytes();
    let mut i = 0;
    while i + 2 < b.len() {
        let boundary = i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'-');
        if boundary && b[i] == b'-' && b[i + 1] == b'-' && b[i + 2].is_ascii_lowercase() {
            let mut j = i + 2;
            while j < b.len() && (b[j].is_ascii_lowercase() || b[j] == b'-') {
                j += 1;
            }
            out.insert(text[i..j].trim_end_matches('-').to_string());
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

fn readme_section(cmd: &str) -> String {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let head = format!("### `ustar {cmd}`");
    let start = readme
        .find(&head)
        .unwrap_or_else(|| panic!("README has no section {head}"));
    let rest = &readme[start + head.len()..];
    let end = rest.find("\n#").unwrap_or(rest.len());
    rest[..end].to_string()
}

fn help(cmd: &str) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(cmd.split(' '))
        .arg("--help")
        .output()
        .unwrap();
    assert!(o.status.success());
    String::from_utf8(o.stdout).unwrap()
}

#[test]
fn readme_and_help_agree() {
    let common: BTreeSet<String> = ["--help", "--version"].map(String::from).into();
    for cmd in [
        "replay",
        "report merge",
        "calibrate",
        "import",
        "shadow",
        "identify",
    ] {
        let h = help(cmd);
        let sec = readme_section(cmd);
        let hf: BTreeSet<String> = flags(&h).difference(&common).cloned().collect();
        let rf: BTreeSet<String> = flags(&sec).difference(&common).cloned().collect();
        // --jobs is a hidden alias: documented in the README, absent from --help
        let rf: BTreeSet<String> = rf.into_iter().filter(|f| f != "--jobs").collect();
        let missing: Vec<_> = hf.difference(&rf).collect();
        let extra: Vec<_> = rf.difference(&hf).collect();
        assert!(
            missing.is_empty(),
            "ustar {cmd}: in --help, not in the README: {missing:?}"
        );
        assert!(
            extra.is_empty(),
            "ustar {cmd}: in the README, not in --help: {extra:?}"
        );
        assert!(
            h.contains("Examples:"),
            "ustar {cmd} --help has no examples"
        );
        let status = h
            .lines()
            .find(|l| l.starts_with("Exit status:"))
            .unwrap_or_else(|| panic!("ustar {cmd} --help names no exit status"));
        for tok in status.split(|c: char| !c.is_ascii_digit()) {
            if !tok.is_empty() {
                assert!(
                    sec.contains(&format!("`{tok}`")),
                    "ustar {cmd}: exit status {tok} not in the README"
                );
            }
        }
        assert!(
            sec.contains("Exit status"),
            "ustar {cmd}: README has no exit status"
        );
    }
}

#[test]
fn every_command_has_threads_or_json() {
    for cmd in [
        "replay",
        "report merge",
        "calibrate",
        "import",
        "shadow",
        "identify",
    ] {
        assert!(help(cmd).contains("--json"), "ustar {cmd} has no --json");
    }
    for cmd in ["replay", "import"] {
        assert!(
            help(cmd).contains("--threads"),
            "ustar {cmd} has no --threads"
        );
    }
}
