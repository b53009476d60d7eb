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

/// Suffix of a folder being built by [`StagedDir`] (a sibling of its destination).
pub const STAGING_SUFFIX: &str = ".ustar-new";
/// Suffix of a replaced folder on its way out (platforms without an atomic exchange).
const OLD_SUFFIX: &str = ".ustar-old";

fn parent_of(dest: &Path) -> &Path {
    match dest.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

fn name_of(dest: &Path) -> String {
    dest.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into())
}

fn sync_dir(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    {
        File::open(dir)?.sync_all()
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(())
    }
}

/// A folder built beside its destination (`.<name>.XXXXXX.ustar-new`, created exclusively)
/// and published as one with [`StagedDir::publish`]: readers see the previous folder or the
/// new one whole, never a mix. Dropped unpublished, the staging folder is removed.
#[derive(Debug)]
pub struct StagedDir {
    tmp: Option<tempfile::TempDir>,
    dest: PathBuf,
}

impl StagedDir {
    /// Creates the staging folder beside `dest` (creating `dest`'s parent if needed).
    pub fn new(dest: &Path) -> Result<StagedDir, AtomicWriteError> {
        let err = |source| AtomicWriteError {
            path: dest.into(),
            source,
        };
        let parent = parent_of(dest);
        std::fs::create_dir_all(parent).map_err(err)?;
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{}.", name_of(dest)))
            .suffix(STAGING_SUFFIX)
            .tempdir_in(parent)
            .map_err(err)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o755))
                .map_err(err)?;
        }
        Ok(StagedDir {
            tmp: Some(tmp),
            dest: dest.into(),
        })
    }

    /// The staging folder (write into it; see [`StagedDir::write`]).
    pub fn path(&self) -> &Path {
        self.tmp.as_ref().expect("present until published").path()
    }

    /// The destination folder.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Creates `name` in the staging folder (exclusively: never through a planted link),
    /// fills it through a buffer and syncs it. Returns the path it will have once published.
    pub fn write_with(
        &self,
        name: &str,
        write: impl FnOnce(&mut BufWriter<&File>) -> io::Result<()>,
    ) -> Result<PathBuf, AtomicWriteError> {
        let final_path = self.dest.join(name);
        let err = |source| AtomicWriteError {
            path: final_path.clone(),
            source,
        };
        let f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(self.path().join(name))
            .map_err(err)?;
        {
            let mut w = BufWriter::with_capacity(1 << 20, &f);
            write(&mut w).map_err(err)?;
            w.flush().map_err(err)?;
        }
        f.sync_all().map_err(err)?;
        Ok(final_path)
    }

    /// [`StagedDir::write_with`] for bytes at hand.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<PathBuf, AtomicWriteError> {
        self.write_with(name, |w| w.write_all(bytes))
    }

    /// Syncs the staging folder and puts it in place of the destination with one rename
    /// (Linux: `renameat2(RENAME_EXCHANGE)` when the destination exists, so there is no
    /// moment without it), then removes the previous folder and syncs the parent.
    pub fn publish(mut self) -> Result<(), AtomicWriteError> {
        let dest = self.dest.clone();
        let err = |source| AtomicWriteError {
            path: dest.clone(),
            source,
        };
        let tmp = self.tmp.take().expect("present until published");
        sync_dir(tmp.path()).map_err(err)?;
        let staged = tmp.keep();
        let parent = parent_of(&dest);
        let result = publish_path(&staged, &dest, parent);
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&staged);
        }
        result.map_err(err)?;
        sync_dir(parent).map_err(err)
    }
}

fn publish_path(staged: &Path, dest: &Path, parent: &Path) -> io::Result<()> {
    match std::fs::symlink_metadata(dest) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => return std::fs::rename(staged, dest),
        Err(e) => return Err(e),
        Ok(md) if !md.is_dir() => {
            return Err(io::Error::other("exists and is not a folder"));
        }
        Ok(_) => {}
    }
    #[cfg(any(target_os = "linux", target_os = "android"))]
    {
        use rustix::fs::{renameat_with, RenameFlags, CWD};
        match renameat_with(CWD, staged, CWD, dest, RenameFlags::EXCHANGE) {
            // `staged` now holds the previous folder.
            Ok(()) => return std::fs::remove_dir_all(staged),
            // A file system without RENAME_EXCHANGE: the two-rename way below.
            Err(e) if e == rustix::io::Errno::INVAL || e == rustix::io::Errno::NOSYS => {}
            Err(e) => return Err(e.into()),
        }
    }
    let old = tempfile::Builder::new()
        .prefix(&format!(".{}.", name_of(dest)))
        .suffix(OLD_SUFFIX)
        .tempdir_in(parent)?
        .keep();
    std::fs::remove_dir(&old)?;
    std::fs::rename(dest, &old)?;
    if let Err(e) = std::fs::rename(staged, dest) {
        let _ = std::fs::rename(&old, dest);
        return Err(e);
    }
    std::fs::remove_dir_all(&old)
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        // TempDir removes itself; nothing else to undo.
        self.tmp.take();
    }
}

/// Removes staging and replaced folders of `dest` that a killed run left beside it
/// (`.<name>.*.ustar-new`, `.<name>.*.ustar-old`). Call it holding [`DirLock`].
pub fn remove_stale_siblings(dest: &Path) {
    let prefix = format!(".{}.", name_of(dest));
    let Ok(rd) = std::fs::read_dir(parent_of(dest)) else {
        return;
    };
    for e in rd.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        let stale =
            n.starts_with(&prefix) && (n.ends_with(STAGING_SUFFIX) || n.ends_with(OLD_SUFFIX));
        if stale && e.file_type().is_ok_and(|t| t.is_dir()) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// An advisory lock on an output folder, held until dropped: the file
/// `.<name>.ustar-lock` beside the folder (beside, so that publishing the folder does
/// not replace it), locked with `flock`. A second ustar writing the same folder fails
/// at once with [`LockError::Busy`].
#[derive(Debug)]
pub struct DirLock {
    _file: File,
    path: PathBuf,
}

/// Why [`DirLock::acquire`] failed.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds the lock.
    #[error("{dest}: another ustar run is writing this folder (lock {lock} is held); wait for it to finish or choose another folder")]
    Busy { dest: PathBuf, lock: PathBuf },
    /// The lock file could not be created or locked.
    #[error("{lock}: cannot lock the output folder {dest}: {source}")]
    Io {
        dest: PathBuf,
        lock: PathBuf,
        source: io::Error,
    },
}

impl DirLock {
    /// Locks `dest` (which need not exist; its parent is created).
    pub fn acquire(dest: &Path) -> Result<DirLock, LockError> {
        let early = |source| LockError::Io {
            dest: dest.into(),
            lock: dest.into(),
            source,
        };
        // Canonical, so `out`, `./out` and `.` (from inside) share one lock beside the folder.
        let canon = match std::fs::canonicalize(dest) {
            Ok(c) => c,
            Err(_) => {
                let parent = parent_of(dest);
                std::fs::create_dir_all(parent).map_err(early)?;
                std::fs::canonicalize(parent)
                    .map_err(early)?
                    .join(name_of(dest))
            }
        };
        let parent = parent_of(&canon);
        let lock = parent.join(format!(".{}.ustar-lock", name_of(&canon)));
        let ioerr = |source| LockError::Io {
            dest: dest.into(),
            lock: lock.clone(),
            source,
        };
        #[cfg(unix)]
        {
            use rustix::fs::{flock, open, FlockOperation, Mode, OFlags};
            let fd = open(
                &lock,
                OFlags::RDWR | OFlags::CREATE | OFlags::NOFOLLOW | OFlags::CLOEXEC,
                Mode::from_raw_mode(0o644),
            )
            .map_err(|e| ioerr(e.into()))?;
            match flock(&fd, FlockOperation::NonBlockingLockExclusive) {
                Ok(()) => {}
                Err(e) if e == rustix::io::Errno::WOULDBLOCK => {
                    return Err(LockError::Busy {
                        dest: dest.into(),
                        lock,
                    })
                }
                Err(e) => return Err(ioerr(e.into())),
            }
            Ok(DirLock {
                _file: File::from(fd),
                path: lock,
            })
        }
        #[cfg(not(unix))]
        {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(false)
                .open(&lock)
                .map_err(ioerr)?;
            Ok(DirLock {
                _file: f,
                path: lock,
            })
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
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

    /// Issue 20 item 3: a folder is replaced as one set; a failed build keeps the old one.
    #[test]
    fn report_set_is_published_as_one_folder_and_a_failed_build_keeps_the_old_set() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let s = StagedDir::new(&out).unwrap();
        s.write("a", b"1").unwrap();
        s.write("b", b"1").unwrap();
        s.publish().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a")).unwrap(), "1");
        let s = StagedDir::new(&out).unwrap();
        s.write("a", b"2").unwrap();
        drop(s); // failed half way: nothing published, staging removed
        assert_eq!(std::fs::read_to_string(out.join("a")).unwrap(), "1");
        let s = StagedDir::new(&out).unwrap();
        s.write("a", b"3").unwrap();
        s.publish().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a")).unwrap(), "3");
        assert!(
            !out.join("b").exists(),
            "the new set replaces the old one whole"
        );
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("out")], "{names:?}");
    }

    /// Issue 20 item 4: a second writer of one folder fails at once, naming the lock.
    #[test]
    fn second_writer_of_one_out_folder_fails_with_a_clear_message() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let first = DirLock::acquire(&out).unwrap();
        let e = DirLock::acquire(&out).unwrap_err();
        assert!(
            e.to_string().contains("another ustar run is writing"),
            "{e}"
        );
        drop(first);
        DirLock::acquire(&out).unwrap();
    }

    /// Issue 20 item 5: a planted symlink inside the staging area or at the lock name is
    /// never written through.
    #[cfg(unix)]
    #[test]
    fn planted_symlink_at_lock_name_is_not_followed() {
        let d = tempfile::tempdir().unwrap();
        let victim = d.path().join("victim");
        std::fs::write(&victim, "keep").unwrap();
        std::os::unix::fs::symlink(&victim, d.path().join(".out.ustar-lock")).unwrap();
        assert!(DirLock::acquire(&d.path().join("out")).is_err());
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    }
}
