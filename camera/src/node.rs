//! The camera stage's process: waypoints in, frames out over iceoryx2, until asked to stop.
//!
//! The stage runs the transport's [`run_loop`]: it sleeps on the waypoint topic's event (no
//! polling), drains what arrived and, for the newest good waypoint, captures a frame straight
//! into a shared-memory loan and publishes it.
//! A waypoint received again with the same sequence (the planner re-requests after a lost
//! frame or detection) is captured again and shows the same frame with a new frame sequence.

use crate::source::check_waypoint;
use crate::{Camera, CameraError};
use messages::{FrameHeader, Waypoint};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;
use transport::{
    Flow, FrameOutbox, HeartbeatSender, Inbox, Link, StageLoop, TransportError, run_loop,
};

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
    let mut stage = CameraStage {
        waypoints: link.inbox::<Waypoint>()?,
        frames: link.frame_outbox(len)?,
        camera,
        summary: RunSummary::default(),
        holding: false,
        heartbeat: HeartbeatSender::open(&link)?,
    };
    let spec = stage.camera.spec();
    tracing::info!(
        "ready: {}x{} {}, {len} bytes per frame, first frame sequence {}",
        spec.width,
        spec.height,
        spec.format,
        stage.camera.next_sequence()
    );
    run_loop(&mut stage, &stop)?;
    let summary = stage.summary;
    tracing::info!(
        "stopping: {} frames sent, {} waypoints refused",
        summary.frames,
        summary.refused
    );
    Ok(summary)
}

/// The camera stage between turns: its ports, the camera and what it has done.
struct CameraStage {
    waypoints: Inbox<Waypoint>,
    frames: FrameOutbox,
    camera: Camera,
    summary: RunSummary,
    holding: bool,
    heartbeat: HeartbeatSender,
}

impl StageLoop for CameraStage {
    type Error = NodeError;

    fn wait(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.waypoints.wait(timeout)
    }

    fn heartbeat(&mut self) -> Option<&mut HeartbeatSender> {
        Some(&mut self.heartbeat)
    }

    /// Captures and publishes a frame for the newest good waypoint that arrived.
    fn turn(&mut self) -> Result<Flow, NodeError> {
        let Some(w) = newest_good(self.waypoints.drain()?, &mut self.summary) else {
            return Ok(Flow::Continue);
        };
        if w.mission_over() {
            if !self.holding {
                tracing::info!("mission over (waypoint {}): holding", w.sequence);
                self.holding = true;
            }
            return Ok(Flow::Continue);
        }
        self.holding = false;
        let camera = &mut self.camera;
        let heartbeat = &mut self.heartbeat;
        let mut sent: Option<FrameHeader> = None;
        let result = self.frames.send_with(camera.frame_bytes(), |out| {
            // A long leg beats while it is flown, so launch does not take it for a hang.
            let h = camera.capture_with(&w, out, &mut || heartbeat.beat())?;
            sent = Some(h);
            Ok::<_, CameraError>(h)
        })?;
        match result {
            Ok(()) => {
                self.summary.frames += 1;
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
            // The capture saw the stop flag: the loop sees it before the next turn.
            Err(CameraError::Stopped { .. }) => {}
            Err(e @ CameraError::BadWaypoint { .. }) => {
                self.summary.refused += 1;
                tracing::warn!("{e}");
            }
            Err(e) => return Err(e.into()),
        }
        Ok(Flow::Continue)
    }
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
