//! Exclusive `flock(2)` locks on files, held until dropped: one launch per vehicle on this
//! machine ([`vehicle_lock_path`]), one repair of a vehicle's services at a time
//! ([`repair_lock_path`]). The kernel releases a lock when its holder dies, however it dies, so
//! a lock is never left stale; the file names who holds it, so a refused caller can say who.
//!
//! The vehicle locks live beside iceoryx2's own files (its root folder, `/tmp/iceoryx2` unless
//! an iceoryx2 config moves it), not in `$TMPDIR`: two launches of one vehicle with different
//! temporary folders share iceoryx2's services, so they must share the lock too.

use iceoryx2::config::Config;
use nix::errno::Errno;
use nix::fcntl::{Flock, FlockArg};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "{what} is already flown by another launch ({holder}; lock {path}): stop that one first"
    )]
    Busy {
        /// What is locked: a vehicle, an output folder.
        what: String,
        /// The lock file.
        path: PathBuf,
        /// What the holder wrote into it.
        holder: String,
    },
    /// The lock file could not be created or locked.
    #[error("cannot lock {path}")]
    Io {
        /// The lock file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// A lock held until dropped; dropping it removes its file.
#[derive(Debug)]
pub struct HeldLock {
    lock: Flock<File>,
    path: PathBuf,
}

impl Drop for HeldLock {
    fn drop(&mut self) {
        // Removed while still held: a process that opened the file meanwhile finds on locking
        // it that the path no longer names its file, and tries again (see `take`).
        let _ = std::fs::remove_file(&self.path);
        let _ = self.lock.set_len(0);
    }
}

/// Whether [`take`] waits for the holder to let go, or refuses at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Refuse with [`LockError::Busy`] when another process holds it.
    No,
    /// Block until it is free (for short critical sections only).
    Yes,
}

/// The folder of this project's per-vehicle locks: `sar/` in iceoryx2's root folder.
pub fn lock_dir() -> PathBuf {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let root = Config::global_config().global.root_path();
    PathBuf::from(root.to_string()).join("sar")
}

/// Vehicle `vehicle`'s launch lock: whoever holds it is the one launch that flies it here.
pub fn vehicle_lock_path(vehicle: &str) -> PathBuf {
    lock_dir().join(format!("{vehicle}.lock"))
}

/// Vehicle `vehicle`'s repair lock, held while a half-made service of it is judged and removed.
pub fn repair_lock_path(vehicle: &str) -> PathBuf {
    lock_dir().join(format!("{vehicle}.repair.lock"))
}

/// Takes the lock at `path` (creating its folder), writing `holder` (who takes it) into it.
pub fn take(path: &Path, what: &str, holder: &str, wait: Wait) -> Result<HeldLock, LockError> {
    let io = |source| LockError::Io {
        path: path.to_owned(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mode = match wait {
        Wait::No => FlockArg::LockExclusiveNonblock,
        Wait::Yes => FlockArg::LockExclusive,
    };
    // A few tries: the holder may remove the file between our open and our lock.
    for _ in 0..5 {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(io)?;
        let lock = match Flock::lock(file, mode) {
            Ok(lock) => lock,
            Err((file, Errno::EWOULDBLOCK)) => {
                return Err(LockError::Busy {
                    what: what.to_owned(),
                    path: path.to_owned(),
                    holder: read_holder(file),
                });
            }
            Err((_, errno)) => return Err(io(errno.into())),
        };
        let ours = lock.metadata().map_err(io)?;
        match std::fs::metadata(path) {
            Ok(now) if now.ino() == ours.ino() && now.dev() == ours.dev() => {}
            _ => continue,
        }
        lock.set_len(0).map_err(io)?;
        (&*lock).write_all(holder.as_bytes()).map_err(io)?;
        return Ok(HeldLock {
            lock,
            path: path.to_owned(),
        });
    }
    Err(io(std::io::Error::other(
        "its file kept being replaced while it was being locked",
    )))
}

/// What the holder of a lock wrote into `file`: it writes just after it locks, so an empty
/// file is read again for a moment.
fn read_holder(mut file: File) -> String {
    use std::io::Seek;
    for _ in 0..50 {
        let mut text = String::new();
        let _ = file.rewind();
        let _ = file.read_to_string(&mut text);
        if !text.trim().is_empty() {
            return text.trim().to_owned();
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    "it gave no pid".to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_of_the_same_file_is_refused_with_the_holder_and_freed_on_drop() {
        let dir = std::env::temp_dir().join(format!("transport-lock-test-{}", std::process::id()));
        let path = dir.join("v.lock");
        let first = take(&path, "vehicle v", "pid 1, mission a.toml", Wait::No).expect("first");
        let e = take(&path, "vehicle v", "pid 2", Wait::No).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, LockError::Busy { .. }), "{text}");
        assert!(
            text.contains("vehicle v") && text.contains("pid 1, mission a.toml"),
            "{text}"
        );
        drop(first);
        assert!(!path.exists(), "the lock file goes with its lock");
        let again = take(&path, "vehicle v", "pid 3", Wait::Yes).expect("free again");
        drop(again);
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
