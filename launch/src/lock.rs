//! One launch per vehicle on this machine and one per output folder: `flock(2)` locks held for
//! launch's lifetime (see [`transport::lock`]: the kernel frees them when launch dies, and each
//! names its holder). The vehicle's lock lives beside iceoryx2's files, whatever `$TMPDIR` says.

use std::path::{Path, PathBuf};
pub use transport::lock::{HeldLock, LockError, vehicle_lock_path};
use transport::lock::{Wait, take};

/// The locks of one mission: its vehicle's and its output folder's.
#[derive(Debug)]
pub struct MissionLock {
    /// The vehicle's lock.
    pub vehicle: HeldLock,
    /// The output folder's lock.
    pub output: HeldLock,
}

/// The output folder's lock file.
pub fn output_lock_path(output: &Path) -> PathBuf {
    output.join(".launch.lock")
}

/// Takes vehicle `vehicle`'s lock and output folder `output`'s (creating both folders),
/// writing `holder` (who this launch is) into each.
pub fn lock_mission(vehicle: &str, output: &Path, holder: &str) -> Result<MissionLock, LockError> {
    let vehicle_lock = vehicle_lock_path(vehicle);
    let vehicle = take(
        &vehicle_lock,
        &format!("vehicle {vehicle}"),
        holder,
        Wait::No,
    )?;
    let output = take(
        &output_lock_path(output),
        &format!("output folder {}", output.display()),
        holder,
        Wait::No,
    )?;
    Ok(MissionLock { vehicle, output })
}
