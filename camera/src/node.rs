//! The camera stage's process: waypoints in, frames out over iceoryx2, until asked to stop.
//!
//! The stage runs the transport's [`run_loop`]: it sleeps on the waypoint topic's event (no
//! polling), drains what arrived and, for the newest good waypoint, captures a frame straight
//! into a shared-memory loan and publishes it.
//! A waypoint received again with the same sequence (the planner re-requests after a lost
//! frame or detection) is captured again and shows the same frame with a new frame sequence.
//!
//! With a real autopilot ([`Flight::Autopilot`]) the camera does not fly: it waits until the
//! autopilot stage reports the waypoint reached ([`AutopilotState::reached_sequence`]), then
//! captures, and the frame carries the pose the autopilot streamed at the frame's capture
//! time (position and attitude: heading, pitch and roll in degrees, interpolated between the
//! two states around it, [`PoseTrack`]) instead of the waypoint's and the simulated level,
//! north-up attitude; without any autopilot state yet the attitude is unknown (NaN).

use crate::pose::{Matched, PoseTrack};
use crate::source::check_waypoint;
use crate::{Camera, CameraError};
use messages::{AutopilotState, FrameHeader, Waypoint};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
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

impl NodeError {
    /// Whether a restart would meet the same error (launch does not restart the stage).
    pub fn is_configuration(&self) -> bool {
        matches!(self, NodeError::Transport(e) if e.is_incurable())
    }
}

/// Who flies the vehicle to each waypoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flight {
    /// The camera's source (the simulated vehicle, or none for a replayed folder).
    Simulated,
    /// A real autopilot, through the autopilot stage: the camera waits for its arrival.
    Autopilot,
}

/// How often the camera looks at the autopilot's states while it waits for an arrival.
const ARRIVAL_POLL: Duration = Duration::from_millis(5);
/// How long after a capture the camera waits for the autopilot's next state, so that two
/// states bracket the capture time (a 20 Hz stream sends one every 50 ms).
const BRACKET_WAIT: Duration = Duration::from_millis(200);

/// What a run did, returned when it stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// Frames published.
    pub frames: u64,
    /// Waypoints refused as bad.
    pub refused: u64,
    /// (autopilot) For each frame, the time from its capture to the nearest autopilot state
    /// its pose was taken from, seconds.
    pub pose_gaps_s: Vec<f64>,
}

/// Runs the camera stage of vehicle `vehicle` until `stop` is set: opens the node `camera`,
/// subscribes to waypoints, publishes a frame per waypoint, and drops every port on return.
/// Bad waypoints are logged and refused; the loop goes on.
pub fn run(
    vehicle: &str,
    mut camera: Camera,
    flight: Flight,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, NodeError> {
    camera.set_stop_flag(stop.clone());
    let len = camera.frame_bytes();
    let link = Link::open(vehicle, "camera")?;
    let arrivals = match flight {
        Flight::Simulated => None,
        Flight::Autopilot => Some(Arrivals {
            states: link.inbox_unwoken::<AutopilotState>()?,
            track: PoseTrack::new(),
            reached: 0,
        }),
    };
    let mut stage = CameraStage {
        waypoints: link.inbox::<Waypoint>()?,
        frames: link.frame_outbox(len)?,
        camera,
        summary: RunSummary::default(),
        holding: false,
        heartbeat: HeartbeatSender::open(&link)?,
        arrivals,
        stop: stop.clone(),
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
    if !summary.pose_gaps_s.is_empty() {
        let mut gaps = summary.pose_gaps_s.clone();
        gaps.sort_by(f64::total_cmp);
        let at = |q: f64| gaps[((gaps.len() - 1) as f64 * q).round() as usize] * 1e3;
        tracing::info!(
            "capture → autopilot pose match over {} frames: p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
            gaps.len(),
            at(0.5),
            at(0.99),
            at(1.0)
        );
    }
    Ok(summary)
}

/// The autopilot's states as the camera follows them.
struct Arrivals {
    states: Inbox<AutopilotState>,
    track: PoseTrack,
    /// The newest waypoint the autopilot reported reached.
    reached: u64,
}

impl Arrivals {
    fn take(&mut self) -> Result<(), TransportError> {
        for s in self.states.drain()? {
            self.reached = self.reached.max(s.reached_sequence);
            self.track.push(s);
        }
        Ok(())
    }

    /// Waits until waypoint `w` is reached: true then, false when the stop flag is set or
    /// the vehicle has already gone on past it (a stale waypoint: no photo).
    fn wait_for(
        &mut self,
        w: &Waypoint,
        stop: &AtomicBool,
        heartbeat: &mut HeartbeatSender,
    ) -> Result<bool, TransportError> {
        let mut told = Instant::now();
        loop {
            self.take()?;
            if self.reached == w.sequence {
                return Ok(true);
            }
            if self.reached > w.sequence || stop.load(Ordering::SeqCst) {
                return Ok(false);
            }
            if told.elapsed() > Duration::from_secs(30) {
                tracing::info!(
                    "waypoint {}: waiting for the autopilot's arrival",
                    w.sequence
                );
                told = Instant::now();
            }
            heartbeat.beat();
            std::thread::sleep(ARRIVAL_POLL);
        }
    }

    /// Puts the pose (position and attitude) at the frame's capture time into its header,
    /// after waiting briefly for the state that follows the capture.
    fn stamp(&mut self, h: &mut FrameHeader, gaps: &mut Vec<f64>) {
        let until = Instant::now() + BRACKET_WAIT;
        while !self.track.covers(h.timestamp_ns) && Instant::now() < until {
            std::thread::sleep(ARRIVAL_POLL);
            if let Err(e) = self.take() {
                tracing::warn!("cannot read the autopilot's states: {e}");
                break;
            }
        }
        match put_pose(h, self.track.at(h.timestamp_ns)) {
            Some(gap_ns) => gaps.push(gap_ns as f64 * 1e-9),
            None => tracing::warn!(
                "frame {}: no autopilot position yet; the frame keeps the waypoint's, its attitude unknown",
                h.sequence
            ),
        }
    }
}

/// Writes a matched pose into a frame's header: position, and attitude in degrees; returns
/// the match's gap. Without a match the header keeps the waypoint's position and its
/// attitude is unknown (NaN), as no autopilot has said how the vehicle is turned.
fn put_pose(h: &mut FrameHeader, matched: Option<Matched>) -> Option<u64> {
    let Some(m) = matched else {
        h.heading_deg = f32::NAN;
        h.pitch_deg = f32::NAN;
        h.roll_deg = f32::NAN;
        return None;
    };
    h.latitude_deg = m.pose.latitude_deg;
    h.longitude_deg = m.pose.longitude_deg;
    h.altitude_m = m.pose.altitude_m;
    h.x_m = m.pose.x_m;
    h.y_m = m.pose.y_m;
    h.heading_deg = m.pose.heading_deg as f32;
    h.pitch_deg = m.pose.pitch_deg as f32;
    h.roll_deg = m.pose.roll_deg as f32;
    Some(m.gap_ns)
}

/// The camera stage between turns: its ports, the camera and what it has done.
struct CameraStage {
    waypoints: Inbox<Waypoint>,
    frames: FrameOutbox,
    camera: Camera,
    summary: RunSummary,
    holding: bool,
    heartbeat: HeartbeatSender,
    /// With a real autopilot: its states.
    arrivals: Option<Arrivals>,
    stop: Arc<AtomicBool>,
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
        if let Some(arrivals) = &mut self.arrivals {
            if !arrivals.wait_for(&w, &self.stop, &mut self.heartbeat)? {
                return Ok(Flow::Continue);
            }
        }
        let camera = &mut self.camera;
        let heartbeat = &mut self.heartbeat;
        let arrivals = &mut self.arrivals;
        let gaps = &mut self.summary.pose_gaps_s;
        let mut sent: Option<FrameHeader> = None;
        let result = self.frames.send_with(camera.frame_bytes(), |out| {
            // A long leg beats while it is flown, so launch does not take it for a hang.
            let mut h = camera.capture_with(&w, out, &mut || heartbeat.beat())?;
            if let Some(a) = arrivals {
                a.stamp(&mut h, gaps);
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Pose;

    #[test]
    fn a_matched_pose_goes_into_the_header_with_its_attitude_in_degrees() {
        let mut h = FrameHeader {
            x_m: 1.0,
            ..FrameHeader::default()
        };
        let pose = Pose {
            latitude_deg: 47.0,
            longitude_deg: 8.0,
            altitude_m: 30.0,
            x_m: 12.0,
            y_m: 34.0,
            heading_deg: 359.5,
            pitch_deg: -3.0,
            roll_deg: 1.5,
        };
        let m = Matched {
            pose,
            gap_ns: 40,
            interpolated: true,
        };
        assert_eq!(put_pose(&mut h, Some(m)), Some(40));
        assert_eq!((h.x_m, h.y_m, h.altitude_m), (12.0, 34.0, 30.0));
        assert_eq!((h.heading_deg, h.pitch_deg, h.roll_deg), (359.5, -3.0, 1.5));
        assert_eq!(put_pose(&mut h, None), None);
        assert_eq!(h.x_m, 12.0, "the position is left as it was");
        assert!(h.heading_deg.is_nan() && h.pitch_deg.is_nan() && h.roll_deg.is_nan());
    }
}
