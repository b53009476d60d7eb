//! Publishing the four report files as one set (docs/report-schema.md, "Writing"): they
//! are written and synced in a fresh sibling folder of `--out`, which then replaces
//! `--out` with one rename ([`ustar_episode::atomic::StagedDir`]). Because `--out` is
//! replaced as a whole, it may hold nothing but a report set: see [`check_out_folder`].

use std::path::{Path, PathBuf};

use ustar_episode::atomic::{remove_stale_siblings, StagedDir};

use super::ReportError;

/// The files of a report set, in the order [`super::report_paths`] gives them.
pub const REPORT_FILES: [&str; 4] = ["flights.csv", "report.json", "report.md", "report.html"];

fn io(path: &Path, source: std::io::Error) -> ReportError {
    ReportError::Io {
        path: path.into(),
        source,
    }
}

/// The folder a report set goes to: `out` made canonical when it exists (so `.` works,
/// and for a symbolic link `out` the link is kept and its target replaced).
pub fn resolve_out(out: &Path) -> Result<PathBuf, ReportError> {
    // Canonical when it exists, so `.`, `dir/..` and a link name the folder replaced.
    match std::fs::symlink_metadata(out) {
        Ok(_) => std::fs::canonicalize(out).map_err(|e| io(out, e)),
        Err(_) => Ok(out.to_path_buf()),
    }
}

/// `Ok` when `out` may be replaced by a new report set: it does not exist, or it is a
/// folder holding only report files (and hidden `*.tmp` files an earlier ustar left). Any
/// other entry is the user's, and the run is refused naming it rather than deleting it.
pub fn check_out_folder(out: &Path) -> Result<(), ReportError> {
    let out = resolve_out(out)?;
    let rd = match std::fs::read_dir(&out) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(&out, e)),
    };
    for e in rd {
        let e = e.map_err(|e| io(&out, e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let is_dir = e.file_type().map_err(|err| io(&e.path(), err))?.is_dir();
        let ours = !is_dir
            && (REPORT_FILES.contains(&name.as_str())
                || (name.starts_with('.') && name.ends_with(".tmp")));
        if !ours {
            return Err(ReportError::ForeignEntry {
                out: out.clone(),
                entry: name,
            });
        }
    }
    Ok(())
}

/// Writes `contents` (one per [`REPORT_FILES`] name) as a new set in place of `out`.
/// The caller holds [`ustar_episode::atomic::DirLock`] on `out`. Returns the folder.
pub fn publish_set(out: &Path, contents: &[Vec<u8>; 4]) -> Result<PathBuf, ReportError> {
    let out = resolve_out(out)?;
    check_out_folder(&out)?;
    remove_stale_siblings(&out);
    let err = |e: ustar_episode::atomic::AtomicWriteError| io(&e.path, e.source);
    let staged = StagedDir::new(&out).map_err(err)?;
    for (name, bytes) in REPORT_FILES.iter().zip(contents) {
        staged.write(name, bytes).map_err(err)?;
    }
    staged.publish().map_err(err)?;
    Ok(out)
}
