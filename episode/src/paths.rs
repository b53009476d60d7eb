//! What is wrong with an input path, in words: a missing path, a broken symbolic link
//! and a symbolic-link loop are told apart (std's `exists` says `false` for all three).

use std::io;
use std::path::Path;

/// `None` when `path` resolves to something (file, folder, ...); otherwise why not:
/// "no such file or folder", "is a broken symbolic link (to ...)", "is a symbolic link
/// loop", or the OS error.
pub fn unresolvable(path: &Path) -> Option<String> {
    match std::fs::metadata(path) {
        Ok(_) => None,
        Err(e) => Some(describe(path, &e)),
    }
}

/// `None` when `path` is (or links to) a regular file; otherwise why not, in words
/// fitting after the path: "is missing", "is a directory", "is a symbolic link loop",
/// "is a FIFO", ...
pub fn not_a_regular_file(path: &Path) -> Option<String> {
    match std::fs::metadata(path) {
        Ok(md) if md.is_file() => None,
        Ok(md) if md.is_dir() => Some("is a directory, not a file".into()),
        Ok(md) => Some(format!(
            "is {}, not a regular file",
            crate::format::file_kind(&md.file_type())
        )),
        Err(e) if e.kind() == io::ErrorKind::NotFound && std::fs::read_link(path).is_err() => {
            Some("is missing".into())
        }
        Err(e) => Some(describe(path, &e)),
    }
}

/// The reason `e` (from resolving `path`) in words.
pub fn describe(path: &Path, e: &io::Error) -> String {
    // ELOOP (40 on Linux, 62 on the BSDs and macOS): std has no stable ErrorKind for it.
    const ELOOP: i32 = if cfg!(target_os = "linux") { 40 } else { 62 };
    if cfg!(unix) && e.raw_os_error() == Some(ELOOP) {
        return "is a symbolic link loop".into();
    }
    if e.kind() == io::ErrorKind::NotFound {
        if let Ok(target) = std::fs::read_link(path) {
            return format!("is a broken symbolic link (to {})", target.display());
        }
        return "no such file or folder".into();
    }
    e.to_string()
}

/// `Ok` when `path` is (or links to) a regular file; else an `InvalidInput` error saying
/// what it is ("not a regular file (a FIFO)"). Checked before opening: opening a FIFO
/// blocks, and a device such as /dev/zero never ends.
pub fn check_regular_file(path: &Path) -> io::Result<()> {
    let md = std::fs::metadata(path)?;
    if md.is_file() {
        Ok(())
    } else {
        Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "not a regular file ({})",
                crate::format::file_kind(&md.file_type())
            ),
        ))
    }
}

/// Reads a whole regular file of at most `max` bytes ([`check_regular_file`] first, and
/// the read is bounded even if the file grows meanwhile).
pub fn read_capped(path: &Path, max: u64) -> io::Result<Vec<u8>> {
    use std::io::Read;
    check_regular_file(path)?;
    let f = std::fs::File::open(path)?;
    let mut data = Vec::new();
    f.take(max.saturating_add(1)).read_to_end(&mut data)?;
    if data.len() as u64 > max {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("larger than the {max}-byte limit"),
        ));
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn symlink_loop_input_says_it_is_a_symlink_loop() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("a.csv");
        let b = d.path().join("b.csv");
        std::os::unix::fs::symlink(&b, &a).unwrap();
        std::os::unix::fs::symlink(&a, &b).unwrap();
        assert_eq!(unresolvable(&a).unwrap(), "is a symbolic link loop");
        let c = d.path().join("c.csv");
        std::os::unix::fs::symlink(d.path().join("gone"), &c).unwrap();
        assert!(unresolvable(&c)
            .unwrap()
            .starts_with("is a broken symbolic link"));
        assert_eq!(
            unresolvable(&d.path().join("none")).unwrap(),
            "no such file or folder"
        );
        assert!(unresolvable(d.path()).is_none());
        assert_eq!(not_a_regular_file(&a).unwrap(), "is a symbolic link loop");
    }

    /// Issue 20 "Also": a directory named model.json is called a directory, not missing.
    #[test]
    fn directory_named_model_json_says_it_is_a_directory() {
        let d = tempfile::tempdir().unwrap();
        let m = d.path().join("model.json");
        assert_eq!(not_a_regular_file(&m).unwrap(), "is missing");
        std::fs::create_dir(&m).unwrap();
        assert_eq!(
            not_a_regular_file(&m).unwrap(),
            "is a directory, not a file"
        );
        std::fs::remove_dir(&m).unwrap();
        std::fs::write(&m, "{}").unwrap();
        assert!(not_a_regular_file(&m).is_none());
    }
}
