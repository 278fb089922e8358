//! Atomic file writes, the one way every nerf-rs crate replaces a file.
//!
//! [`write_with`] streams into a temporary sibling of the target (`.NAME.tmp-PID-N`), syncs
//! it, renames it over the target and syncs the folder: a process killed at any moment leaves
//! the old file or the complete new one, never a mix. [`remove_stale_temporaries`] removes
//! the temporaries a killed writer left behind (they are never read).
//!
//! ```
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("notes.txt");
//! nerf_fs::write_bytes(&path, b"first")?;
//! nerf_fs::write_bytes(&path, b"second")?;
//! assert_eq!(std::fs::read(&path)?, b"second");
//! assert_eq!(nerf_fs::remove_stale_temporaries(dir.path(), "notes.txt"), 0);
//! # Ok::<(), std::io::Error>(())
//! ```
#![deny(missing_docs)]

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Temporaries of one process get distinct names even when written at the same time.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The prefix of every temporary sibling of a file named `file_name`.
pub fn temporary_prefix(file_name: &str) -> String {
    format!(".{file_name}.tmp-")
}

fn temporary_for(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "file".into());
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    path.with_file_name(format!(
        "{}{}-{n}",
        temporary_prefix(&name),
        std::process::id()
    ))
}

/// Streams `write`'s output to `path` atomically: a temporary sibling, synced, renamed over
/// `path`, then the folder synced. On any error the temporary is removed and `path` is
/// untouched. New files are `rw-r--r--` (less the umask).
///
/// # Errors
/// The I/O error of creating, writing, syncing or renaming (the caller names the file).
pub fn write_with(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let tmp = temporary_for(path);
    let result = (|| {
        let mut f = BufWriter::with_capacity(1 << 20, File::create(&tmp)?);
        write(&mut f)?;
        f.flush()?;
        f.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    sync_parent(path);
    Ok(())
}

/// [`write_with`] for bytes in memory.
///
/// # Errors
/// As [`write_with`].
pub fn write_bytes(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_with(path, |f| f.write_all(bytes))
}

/// Syncs the folder holding `path`, so that the rename itself survives a power cut. Best
/// effort: some file systems cannot open or sync a folder, and the data is already synced.
fn sync_parent(path: &Path) {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Removes the temporaries of `file_name` in `dir` that a killed writer left (never read:
/// the file itself is only ever replaced whole); the number removed. Call it only when no
/// other process is writing that file.
pub fn remove_stale_temporaries(dir: &Path, file_name: &str) -> usize {
    let prefix = temporary_prefix(file_name);
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bin");
        write_bytes(&path, b"old").unwrap();
        let err = write_with(&path, |f| {
            f.write_all(b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert_eq!(err.to_string(), "disk full");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.bin")]);
    }

    #[test]
    fn stale_temporaries_of_that_file_only_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(".a.bin.tmp-1-0"), b"x").unwrap();
        std::fs::write(dir.path().join(".b.bin.tmp-1-0"), b"x").unwrap();
        std::fs::write(dir.path().join("a.bin"), b"x").unwrap();
        assert_eq!(remove_stale_temporaries(dir.path(), "a.bin"), 1);
        assert!(dir.path().join(".b.bin.tmp-1-0").exists());
        assert!(dir.path().join("a.bin").exists());
    }

    #[cfg(unix)]
    #[test]
    fn new_files_are_readable_by_others() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.png");
        write_bytes(&path, b"png").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o044, 0o044, "{mode:o}");
    }
}
