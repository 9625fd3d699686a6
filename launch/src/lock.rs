//! One launch per vehicle and per output folder: an exclusive `flock(2)` on a lock file for
//! the vehicle (in the temporary folder) and one in the output folder, held for launch's
//! lifetime. The kernel releases them when launch dies, however it dies, so a lock is never
//! left stale; the file names who holds it, so a second launch can say which one flies.

use nix::errno::Errno;
use nix::fcntl::{Flock, FlockArg};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another launch holds it.
    #[error(
        "{what} is already flown by another launch ({holder}; lock {path}): stop that one first"
    )]
    Busy {
        /// What is locked: the vehicle, or the output folder.
        what: String,
        /// The lock file.
        path: PathBuf,
        /// What the holder wrote into it.
        holder: String,
    },
    /// The lock file could not be created or locked.
    #[error("cannot lock {path}: {source}")]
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
        // Removed while still held: a launch that opened the file meanwhile finds on locking
        // it that the path no longer names its file, and tries again (see `take`).
        let _ = std::fs::remove_file(&self.path);
        let _ = self.lock.set_len(0);
    }
}

/// The locks of one mission: its vehicle's and its output folder's.
#[derive(Debug)]
pub struct MissionLock {
    /// The vehicle's lock.
    pub vehicle: HeldLock,
    /// The output folder's lock.
    pub output: HeldLock,
}

/// The vehicle's lock file: `sar-launch/<vehicle>.lock` in the temporary folder.
pub fn vehicle_lock_path(vehicle: &str) -> PathBuf {
    std::env::temp_dir()
        .join("sar-launch")
        .join(format!("{vehicle}.lock"))
}

/// The output folder's lock file.
pub fn output_lock_path(output: &Path) -> PathBuf {
    output.join(".launch.lock")
}

/// Takes vehicle `vehicle`'s lock and output folder `output`'s (creating both folders),
/// writing `holder` (who this launch is) into each.
pub fn lock_mission(vehicle: &str, output: &Path, holder: &str) -> Result<MissionLock, LockError> {
    let vehicle_lock = vehicle_lock_path(vehicle);
    let vehicle = take(&vehicle_lock, &format!("vehicle {vehicle}"), holder)?;
    let output = take(
        &output_lock_path(output),
        &format!("output folder {}", output.display()),
        holder,
    )?;
    Ok(MissionLock { vehicle, output })
}

/// Takes the lock at `path` without waiting.
pub fn take(path: &Path, what: &str, holder: &str) -> Result<HeldLock, LockError> {
    let io = |source| LockError::Io {
        path: path.to_owned(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    // A few tries: the holder may remove the file between our open and our lock.
    for _ in 0..5 {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(io)?;
        let lock = match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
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
        let dir = std::env::temp_dir().join(format!("launch-lock-test-{}", std::process::id()));
        let path = dir.join("v.lock");
        let first = take(&path, "vehicle v", "pid 1, mission a.toml").expect("first lock");
        let e = take(&path, "vehicle v", "pid 2").unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, LockError::Busy { .. }), "{text}");
        assert!(
            text.contains("vehicle v") && text.contains("pid 1, mission a.toml"),
            "{text}"
        );
        drop(first);
        assert!(!path.exists(), "the lock file goes with its lock");
        let again = take(&path, "vehicle v", "pid 3").expect("free again");
        drop(again);
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
