//! Write-then-rename: every file ustar writes appears whole or not at all. A file is
//! written into a fresh temporary sibling (created exclusively, never through a symlink,
//! with a random name), synced, then renamed over its destination.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// An I/O error while writing `path` (the destination, not the temporary).
#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct AtomicWriteError {
    /// The destination file.
    pub path: PathBuf,
    /// What failed.
    pub source: io::Error,
}

/// A written and synced temporary file waiting to be renamed over its destination; dropped
/// without [`Staged::commit`], the temporary is removed.
#[derive(Debug)]
pub struct Staged {
    tmp: tempfile::NamedTempFile,
    dest: PathBuf,
}

impl Staged {
    /// Creates the temporary beside `dest`, lets `write` fill it through a buffer, syncs it.
    pub fn write_with(
        dest: &Path,
        write: impl FnOnce(&mut BufWriter<&File>) -> io::Result<()>,
    ) -> Result<Staged, AtomicWriteError> {
        let err = |source| AtomicWriteError {
            path: dest.into(),
            source,
        };
        let dir = match dest.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let name = dest.file_name().map(|n| n.to_string_lossy().into_owned());
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{}.", name.as_deref().unwrap_or("out")))
            .suffix(".tmp")
            .tempfile_in(dir)
            .map_err(err)?;
        {
            let mut w = BufWriter::with_capacity(1 << 20, tmp.as_file());
            write(&mut w).map_err(err)?;
            w.flush().map_err(err)?;
        }
        tmp.as_file().sync_all().map_err(err)?;
        Ok(Staged {
            tmp,
            dest: dest.into(),
        })
    }

    /// [`Staged::write_with`] for bytes at hand.
    pub fn write(dest: &Path, bytes: &[u8]) -> Result<Staged, AtomicWriteError> {
        Self::write_with(dest, |w| w.write_all(bytes))
    }

    /// The destination.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Renames the temporary over the destination.
    pub fn commit(self) -> Result<(), AtomicWriteError> {
        let dest = self.dest;
        self.tmp
            .persist(&dest)
            .map(drop)
            .map_err(|e| AtomicWriteError {
                path: dest,
                source: e.error,
            })
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AtomicWriteError> {
    Staged::write(path, bytes)?.commit()
}

/// Writes `path` atomically from what `write` puts into a buffered writer.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<&File>) -> io::Result<()>,
) -> Result<(), AtomicWriteError> {
    Staged::write_with(path, write)?.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_and_leaves_no_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.json");
        std::fs::write(&p, "old").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_removes_the_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.csv");
        std::fs::write(&p, "old").unwrap();
        let e = write_atomic_with(&p, |_| Err(io::Error::other("disk full"))).unwrap_err();
        assert!(e.to_string().contains("a.csv: disk full"), "{e}");
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_planted_symlink_at_a_temporary_name_is_not_followed() {
        let d = tempfile::tempdir().unwrap();
        let victim = d.path().join("victim");
        std::fs::write(&victim, "keep").unwrap();
        #[cfg(unix)]
        std::os::unix::fs::symlink(&victim, d.path().join(".r.json.tmp")).unwrap();
        write_atomic(&d.path().join("r.json"), b"x").unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    }
}
