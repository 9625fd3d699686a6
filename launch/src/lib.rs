//! `launch`: starts the vehicle's stages from one mission file, restarts a stage that dies
//! according to its policy, shows the mission's progress, and stops every stage cleanly when
//! the mission ends or on Ctrl-C.
//!
//! Before anything starts, the mission file is checked ([`mission::MissionFile`]),
//! the mission is set up as the planner will fly it ([`planner::setup::vehicle_setup`]), the
//! frames in flight are checked to fit `/dev/shm`, the camera's folders, the output folder and
//! the journal are checked, the vehicle and its output folder are locked ([`lock`]), and what
//! dead nodes of earlier runs left in shared memory is removed.

pub mod lock;
pub mod policy;
pub mod process;
pub mod report;
pub mod supervise;

use std::path::Path;
use transport::{FRAME_SUBSCRIBERS, MAX_PUBLISHERS, frame_shm_bytes};

/// Why a mission cannot start.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The mission file is bad.
    #[error(transparent)]
    Mission(#[from] mission::MissionError),
    /// The mission cannot be set up.
    #[error("mission file {path}: {source}")]
    Setup {
        /// The mission file.
        path: std::path::PathBuf,
        /// Why.
        source: planner::setup::SetupError,
    },
    /// The frames in flight would not fit in shared memory.
    #[error(
        "frames of {frame_bytes} bytes need {need_mib} MiB of /dev/shm with room to spare ({publishers} camera publishers × chunks for {FRAME_SUBSCRIBERS} subscribers, twice over), but only {free_mib} MiB are free: lower camera.width/height or enlarge /dev/shm"
    )]
    SharedMemory {
        /// One frame's size.
        frame_bytes: usize,
        /// What is needed, MiB.
        need_mib: u64,
        /// What is free, MiB.
        free_mib: u64,
        /// Camera publishers counted.
        publishers: usize,
    },
    /// `/dev/shm` could not be examined.
    #[error("cannot examine /dev/shm: {0}")]
    NoSharedMemory(std::io::Error),
    /// The Ctrl-C handler could not be installed.
    #[error("cannot install the Ctrl-C handler: {0}")]
    Signal(String),
    /// A stage could not be started.
    #[error(transparent)]
    Spawn(#[from] process::SpawnError),
    /// Shared memory could not be cleaned or watched.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
    /// The output folder of an ended mission could not be set aside.
    #[error("cannot set aside {path} of the ended mission: {reason}")]
    Output {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// The camera's image folders cannot be shown.
    #[error("the camera cannot start: {0}")]
    Frames(camera::CameraError),
    /// The vehicle or the output folder is locked by another launch, or cannot be locked.
    #[error(transparent)]
    Lock(#[from] lock::LockError),
    /// The output folder has too little free space.
    #[error(
        "output folder {dir} has {free} bytes free, but a mission needs at least {need}: free some space or choose another `output.dir`"
    )]
    OutputFull {
        /// The folder.
        dir: std::path::PathBuf,
        /// Bytes free.
        free: u64,
        /// Bytes needed.
        need: u64,
    },
    /// The journal of the unfinished mission cannot be resumed.
    #[error("the unfinished mission cannot be resumed: {0}")]
    Journal(#[from] planner::journal::JournalError),
    /// A telemetry listen endpoint cannot be bound.
    #[error("telemetry cannot listen on {endpoint}: {source}")]
    Port {
        /// The endpoint.
        endpoint: String,
        /// The bind error.
        source: std::io::Error,
    },
    /// The autopilot stage's MAVLink address cannot be used (a listen port in use, no such
    /// serial device).
    #[error("the autopilot link {url} cannot be opened: {reason}")]
    AutopilotLink {
        /// `autopilot.url`.
        url: String,
        /// Why.
        reason: String,
    },
    /// Another launch flies this vehicle.
    #[error(
        "vehicle {vehicle} already has live stages ({nodes}): another launch is running it; stop it or use another vehicle id"
    )]
    VehicleBusy {
        /// The vehicle.
        vehicle: String,
        /// The live nodes.
        nodes: String,
    },
}

/// Free bytes of the file system at `path` (for an unprivileged writer).
pub fn free_bytes(path: &Path) -> Result<u64, std::io::Error> {
    let s = nix::sys::statvfs::statvfs(path)?;
    Ok(s.blocks_available().saturating_mul(s.fragment_size()))
}

/// Checks that frames of `frame_bytes` fit `/dev/shm` twice over (a restarted camera's
/// publisher may briefly overlap its predecessor's, so both are counted).
pub fn check_shared_memory(frame_bytes: usize, free: u64) -> Result<u64, LaunchError> {
    let need = frame_shm_bytes(frame_bytes) * MAX_PUBLISHERS as u64;
    if need * 2 > free {
        return Err(LaunchError::SharedMemory {
            frame_bytes,
            need_mib: need * 2 / (1 << 20),
            free_mib: free / (1 << 20),
            publishers: MAX_PUBLISHERS,
        });
    }
    Ok(need)
}

/// Not `#[from]`: the camera's error is shown in this one's message already, and as a source
/// it would be printed twice in the error's chain.
impl From<camera::CameraError> for LaunchError {
    fn from(e: camera::CameraError) -> Self {
        LaunchError::Frames(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_memory_check_refuses_what_does_not_fit() {
        let four_k = 3840 * 2160 * 3;
        let need = check_shared_memory(four_k, 24 << 30).expect("fits 24 GiB");
        assert!(need > 7 * four_k as u64, "every chunk counted: {need}");
        let e = check_shared_memory(four_k, 256 << 20).unwrap_err();
        assert!(e.to_string().contains("MiB of /dev/shm"), "{e}");
    }
}
