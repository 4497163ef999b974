//! Exclusive locks on the folders a command writes: a dataset while it is collected, a run while it
//! trains, an evaluation's report folder while it is written. The lock is the file `<folder>/.lock`,
//! created atomically, holding the owner's pid and what it does; a lock whose process no longer
//! runs (a killed job) is stale and taken over with a note. Released when the guard drops.

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The lock file's name inside a locked folder.
pub const LOCK_FILE: &str = ".lock";

/// Holds a folder's lock until dropped.
#[derive(Debug)]
pub struct FolderLock {
    path: PathBuf,
}

impl FolderLock {
    /// Locks `dir` (created if missing) for `what` (e.g. "collect"), or an error naming the process
    /// that holds it.
    pub fn acquire(dir: &Path, what: &str) -> Result<FolderLock> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join(LOCK_FILE);
        // Two tries: the second after removing a stale lock.
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    writeln!(f, "{} {what}", std::process::id())
                        .with_context(|| format!("writing the lock {}", path.display()))?;
                    return Ok(FolderLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    let mut parts = text.trim().splitn(2, ' ');
                    let pid = parts.next().and_then(|p| p.parse::<u32>().ok());
                    let holder = parts.next().unwrap_or("?").to_string();
                    match pid {
                        Some(pid) if process_alive(pid) => bail!(
                            "{} is in use by process {pid} ({holder}): wait for it to finish or stop it \
                             (if no such job runs, delete {})",
                            dir.display(),
                            path.display()
                        ),
                        _ => {
                            eprintln!(
                                "note: {}: taking over a stale lock ({holder}, process {} no longer runs)",
                                dir.display(),
                                pid.map_or_else(|| "?".to_string(), |p| p.to_string())
                            );
                            let _ = std::fs::remove_file(&path);
                        }
                    }
                }
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("{} is not writable (creating {})", dir.display(), LOCK_FILE));
                }
            }
        }
        bail!("{}: could not take the lock {}", dir.display(), path.display())
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether process `pid` runs (Linux: `/proc/<pid>`; elsewhere every holder is assumed alive).
fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") { Path::new(&format!("/proc/{pid}")).exists() } else { true }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_and_a_stale_lock_is_taken_over() {
        let dir = std::env::temp_dir().join(format!("dtamp-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let lock = FolderLock::acquire(&dir, "collect").unwrap();
        let err = FolderLock::acquire(&dir, "calvin-train").unwrap_err().to_string();
        assert!(err.contains(&format!("process {}", std::process::id())) && err.contains("collect"), "{err}");
        drop(lock);
        assert!(!dir.join(LOCK_FILE).exists());
        // A lock left by a process that is gone (pid beyond the kernel's maximum).
        std::fs::write(dir.join(LOCK_FILE), "4294967295 collect\n").unwrap();
        let lock = FolderLock::acquire(&dir, "evaluate").unwrap();
        let text = std::fs::read_to_string(dir.join(LOCK_FILE)).unwrap();
        assert_eq!(text, format!("{} evaluate\n", std::process::id()));
        drop(lock);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
