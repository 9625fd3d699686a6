//! The camera stage's process: waypoints in, frames out over iceoryx2, until asked to stop.
//!
//! The loop sleeps on the waypoint topic's event (no polling), drains what arrived and, for the
//! newest good waypoint, captures a frame straight into a shared-memory loan and publishes it.
//! A waypoint received again with the same sequence (the planner re-requests after a lost
//! frame or detection) is captured again and shows the same frame with a new frame sequence.

use crate::source::check_waypoint;
use crate::{Camera, CameraError};
use messages::{FrameHeader, Waypoint};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use transport::{Link, TransportError};

/// Longest sleep on the waypoint event before the stop flag is looked at again.
pub const WAIT: Duration = Duration::from_millis(200);

/// Waits in a row that may fail (e.g. interrupted by a signal) before the stage gives up.
const MAX_FAILED_WAITS: u32 = 5;

/// Why the stage stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Shared memory could not be opened or used.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The camera failed for another reason than a bad waypoint.
    #[error(transparent)]
    Camera(#[from] CameraError),
}

/// What a run did, returned when it stops.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Frames published.
    pub frames: u64,
    /// Waypoints refused as bad.
    pub refused: u64,
}

/// Runs the camera stage of vehicle `vehicle` until `stop` is set: opens the node `camera`,
/// subscribes to waypoints, publishes a frame per waypoint, and drops every port on return.
/// Bad waypoints are logged and refused; the loop goes on.
pub fn run(
    vehicle: &str,
    mut camera: Camera,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, NodeError> {
    camera.set_stop_flag(stop.clone());
    let len = camera.frame_bytes();
    let link = Link::open(vehicle, "camera")?;
    let waypoints = link.inbox::<Waypoint>()?;
    let frames = link.frame_outbox(len)?;
    let spec = camera.spec();
    tracing::info!(
        "ready: {}x{} {}, {len} bytes per frame, first frame sequence {}",
        spec.width,
        spec.height,
        spec.format,
        camera.next_sequence()
    );
    let mut summary = RunSummary::default();
    let mut holding = false;
    let mut failed_waits = 0;
    while !stop.load(Ordering::SeqCst) {
        // A signal interrupts the wait with an error before the stop handler's thread has set
        // the flag; treat it as a wake-up, and give up only when waiting keeps failing.
        if let Err(e) = waypoints.wait(WAIT) {
            failed_waits += 1;
            if failed_waits >= MAX_FAILED_WAITS {
                return Err(e.into());
            }
        } else {
            failed_waits = 0;
        }
        let Some(w) = newest_good(waypoints.drain()?, &mut summary) else {
            continue;
        };
        if w.mission_over() {
            if !holding {
                tracing::info!("mission over (waypoint {}): holding", w.sequence);
                holding = true;
            }
            continue;
        }
        holding = false;
        let mut sent: Option<FrameHeader> = None;
        let result = frames.send_with(len, |out| {
            let h = camera.capture(&w, out)?;
            sent = Some(h);
            Ok::<_, CameraError>(h)
        })?;
        match result {
            Ok(()) => {
                summary.frames += 1;
                if let Some(h) = sent {
                    tracing::debug!(
                        "frame {}: waypoint {} cell {} visit {} at t={:.1} s ({})",
                        h.sequence,
                        w.sequence,
                        w.cell,
                        w.visit,
                        h.mission_time_ns as f64 * 1e-9,
                        camera.last_label()
                    );
                }
            }
            Err(CameraError::Stopped { .. }) => break,
            Err(e @ CameraError::BadWaypoint { .. }) => {
                summary.refused += 1;
                tracing::warn!("{e}");
            }
            Err(e) => return Err(e.into()),
        }
    }
    tracing::info!(
        "stopping: {} frames sent, {} waypoints refused",
        summary.frames,
        summary.refused
    );
    Ok(summary)
}

/// The last waypoint of `batch` that passes [`check_waypoint`]; the others that fail are
/// logged and counted.
fn newest_good(batch: Vec<Waypoint>, summary: &mut RunSummary) -> Option<Waypoint> {
    let mut newest = None;
    for w in batch {
        match check_waypoint(&w) {
            Ok(()) => newest = Some(w),
            Err(e) => {
                summary.refused += 1;
                tracing::warn!("{e}");
            }
        }
    }
    newest
}
