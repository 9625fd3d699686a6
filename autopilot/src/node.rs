//! The autopilot stage's process: the planner's waypoints in over iceoryx2, MAVLink to the
//! autopilot, the vehicle's [`AutopilotState`] out, until asked to stop.
//!
//! Each new waypoint is checked by the [`Guard`], uploaded as a [`Leg`] (mission protocol,
//! every item acknowledged) and started (the autopilot's mission mode, acknowledged); the
//! autopilot's MISSION_ITEM_REACHED for the waypoint item, with the vehicle within twice the
//! acceptance radius (or its MISSION_CURRENT saying the mission is complete, should the REACHED
//! be lost), is the arrival the camera waits for. A waypoint sent again by the
//! planner (it re-requests when no detection comes) is not flown again unless its leg failed
//! or was interrupted; then it is uploaded again. A waypoint that marks the mission over ends
//! the flight: the mission's end action (hold), or the autopilot's return to launch when the
//! planner flies home.

use crate::AutopilotError;
use crate::guard::Guard;
use crate::link::{Link, Received, unix_now_ns};
use crate::protocol::{
    CommandRequest, FlightMode, Leg, MissionUpload, Outcome, RetryPolicy, Target, WAYPOINT_ITEM,
    mode_command,
};
use crate::vehicle::{Update, VehicleView};
use mavlink::dialects::common::{MavAutopilot, MavMessage, MissionState};
use messages::{
    AUTOPILOT_ARMED, AUTOPILOT_HOLDING, AUTOPILOT_LINK_UP, AUTOPILOT_RETURNING, AutopilotState,
    WIRE_VERSION, Waypoint,
};
use mission::grid::GeoOrigin;
use mission::{AutopilotConfig, EndAction, MissionFile};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use transport::{Flow, HeartbeatSender, Inbox, Link as Ipc, Outbox, StageLoop, run_loop};

/// Longest sleep between turns: MAVLink messages wait on a channel, not on the loop's event,
/// so this bounds how late one is handled.
const TURN: Duration = Duration::from_millis(10);
/// The state is published at least this often, positions or not (so the link's loss shows).
const STATE_PERIOD: Duration = Duration::from_millis(200);
/// How often the stage looks for the planner's node.
const PLANNER_CHECK: Duration = Duration::from_secs(1);
/// Most MAVLink messages handled in one turn.
const MESSAGES_PER_TURN: usize = 1000;

/// What a run did, returned when it stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// Legs the autopilot accepted and started.
    pub legs: u64,
    /// Waypoints reached.
    pub reached: u64,
    /// Waypoints refused (outside the area or the geofence).
    pub refused: u64,
    /// Uploads or mode changes that failed after every retry or were refused.
    pub failures: u64,
    /// Times the link was lost.
    pub link_losses: u64,
    /// From the start of each leg's upload to the autopilot's acknowledgement of its mission
    /// start, seconds (the upload and the mode change together).
    pub ack_latencies_s: Vec<f64>,
}

/// Runs the autopilot stage of the mission until `stop` is set.
pub fn run(m: &MissionFile, stop: Arc<AtomicBool>) -> Result<RunSummary, AutopilotError> {
    let config = m.autopilot.clone().ok_or_else(|| {
        AutopilotError::Config("the mission file has no [autopilot] section".into())
    })?;
    let origin = match (m.area.origin_lat_deg, m.area.origin_lon_deg) {
        (Some(lat), Some(lon)) => GeoOrigin::new(lat, lon)
            .map_err(|e| AutopilotError::Config(format!("area origin: {e}")))?,
        _ => {
            return Err(AutopilotError::Config(
                "the area has no geographic origin (area.origin_lat_deg, area.origin_lon_deg)"
                    .into(),
            ));
        }
    };
    // The grid the planner flies: whole cells, which may reach a little past the area's edge.
    let grid = m
        .grid()
        .map_err(|e| AutopilotError::Config(format!("the search grid: {e}")))?;
    let (width_m, height_m) = (
        grid.cols as f64 * grid.cell_w,
        grid.rows as f64 * grid.cell_h,
    );
    let guard = Guard::new(width_m, height_m, origin, config.geofence.clone());
    let ipc = Ipc::open(&m.vehicle, "autopilot")?;
    let link = Link::open(&config.url, config.target_system, config.own_component)?;
    tracing::info!("ready: MAVLink on {}", config.url);
    let mut stage = AutopilotStage::new(&m.vehicle, config, guard, link, &ipc)?;
    run_loop(&mut stage, &stop)?;
    let s = &stage.summary;
    tracing::info!(
        "stopping: {} legs flown, {} reached, {} refused, {} failures, {} link losses; \
         waypoint → start acknowledged p50 {:.1} ms, p99 {:.1} ms",
        s.legs,
        s.reached,
        s.refused,
        s.failures,
        s.link_losses,
        quantile(&s.ack_latencies_s, 0.5) * 1e3,
        quantile(&s.ack_latencies_s, 0.99) * 1e3,
    );
    Ok(stage.summary)
}

/// The `q` quantile of `v` (nearest rank), 0 when empty.
fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return 0.0;
    }
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// Where the leg to the planner's current waypoint stands.
#[derive(Debug)]
enum LegStage {
    /// To be uploaded (new, interrupted by a lost link or a hold, or failed).
    ToUpload,
    /// Its mission is being uploaded.
    Uploading(MissionUpload),
    /// Uploaded; the autopilot is being asked to fly it.
    Starting(CommandRequest),
    /// The autopilot flies it.
    Flying,
    /// Reached: the camera may take its photo.
    Reached,
}

/// The planner's current waypoint and its leg.
#[derive(Debug)]
struct CurrentLeg {
    waypoint: Waypoint,
    leg: Leg,
    stage: LegStage,
    /// When the waypoint came, then when its upload began (the acknowledgement latency counts
    /// from there: a leg that waits for the link is not the autopilot's delay).
    since: Instant,
}

/// The stage between turns.
struct AutopilotStage {
    vehicle_id: String,
    config: AutopilotConfig,
    target: Target,
    policy: RetryPolicy,
    guard: Guard,
    link: Link,
    view: VehicleView,
    waypoints: Inbox<Waypoint>,
    states: Outbox<AutopilotState>,
    heartbeat: HeartbeatSender,
    current: Option<CurrentLeg>,
    mode: Option<(FlightMode, CommandRequest)>,
    /// The mode the stage last had the autopilot accept.
    flight_mode: Option<FlightMode>,
    mission_over: bool,
    reached: u64,
    refused: u64,
    link_was_up: bool,
    planner_seen: Instant,
    planner_checked: Instant,
    state_sent: Instant,
    summary: RunSummary,
}

impl AutopilotStage {
    fn new(
        vehicle: &str,
        config: AutopilotConfig,
        guard: Guard,
        link: Link,
        ipc: &Ipc,
    ) -> Result<AutopilotStage, AutopilotError> {
        let now = Instant::now();
        Ok(AutopilotStage {
            vehicle_id: vehicle.to_owned(),
            target: Target {
                system: config.target_system,
                component: config.target_component,
            },
            policy: RetryPolicy {
                timeout: Duration::from_millis(config.ack_timeout_ms),
                retries: config.retries,
            },
            config,
            guard,
            link,
            view: VehicleView::new(),
            waypoints: ipc.inbox::<Waypoint>()?,
            states: ipc.outbox::<AutopilotState>()?,
            heartbeat: HeartbeatSender::open(ipc)?,
            current: None,
            mode: None,
            flight_mode: None,
            mission_over: false,
            reached: 0,
            refused: 0,
            link_was_up: false,
            planner_seen: now,
            planner_checked: now,
            state_sent: now,
            summary: RunSummary::default(),
        })
    }

    fn send(&mut self, message: &MavMessage) {
        if let Err(e) = self.link.send(message) {
            // UDP to a peer that is gone: the link's loss shows by its heartbeat.
            tracing::debug!("{e}");
        }
    }

    fn autopilot_kind(&self) -> MavAutopilot {
        self.view
            .autopilot
            .unwrap_or(MavAutopilot::MAV_AUTOPILOT_GENERIC)
    }

    /// Asks the autopilot for `mode` (replacing a request still pending).
    fn request_mode(&mut self, mode: FlightMode, now: Instant) {
        let command = mode_command(self.autopilot_kind(), mode, self.target);
        let (request, message) = CommandRequest::start(command, self.policy, now);
        self.mode = Some((mode, request));
        self.send(&message);
    }

    /// Handles what the autopilot sent since the last turn.
    fn take_messages(&mut self, now: Instant) {
        for _ in 0..MESSAGES_PER_TURN {
            let Some(r) = self.link.recv_timeout(Duration::ZERO) else {
                break;
            };
            self.take(&r, now);
        }
        if let Some(e) = self.link.take_read_error() {
            tracing::debug!("MAVLink read: {e}");
        }
    }

    fn take(&mut self, r: &Received, now: Instant) {
        let update = self.view.take(r, self.target, now);
        if r.header.system_id != u32::from(self.target.system)
            || r.header.component_id != self.target.component
        {
            return;
        }
        if let Some((_, request)) = &mut self.mode {
            request.on_message(&r.message, now);
        }
        let mut reply = None;
        if let Some(current) = &mut self.current {
            match &mut current.stage {
                LegStage::Uploading(upload) => reply = upload.on_message(&r.message, now),
                LegStage::Starting(request) => request.on_message(&r.message, now),
                LegStage::Flying => {
                    // MISSION_ITEM_REACHED says it once; MISSION_CURRENT (PX4 streams it once a
                    // second) says the mission is complete, so a lost REACHED costs a second.
                    // Either counts only with the vehicle at the waypoint (`arrived`).
                    let there = match &r.message {
                        MavMessage::MISSION_ITEM_REACHED(item) => item.seq == WAYPOINT_ITEM,
                        MavMessage::MISSION_CURRENT(c) => {
                            c.mission_state == MissionState::MISSION_STATE_COMPLETE
                        }
                        _ => false,
                    };
                    if there {
                        self.arrived(now);
                    }
                }
                LegStage::ToUpload | LegStage::Reached => {}
            }
        }
        if let Some(reply) = reply {
            self.send(&reply);
        }
        if update == Update::Position {
            self.publish();
        }
    }

    /// The autopilot reported the waypoint item reached; taken when the vehicle is there.
    fn arrived(&mut self, now: Instant) {
        let Some(current) = &mut self.current else {
            return;
        };
        if let Some(fix) = self.view.fix {
            let (x, y) = self.guard.origin().from_geo(fix.lat_deg, fix.lon_deg);
            let off = (x - current.waypoint.x_m).hypot(y - current.waypoint.y_m);
            if off > 2.0 * self.config.acceptance_radius_m {
                tracing::warn!(
                    "the autopilot reports waypoint {} reached {off:.1} m away from it: ignored",
                    current.waypoint.sequence
                );
                return;
            }
        }
        current.stage = LegStage::Reached;
        self.reached = current.waypoint.sequence;
        self.summary.reached += 1;
        tracing::debug!(
            "waypoint {} (cell {}) reached {:.1} s after its upload began",
            current.waypoint.sequence,
            current.waypoint.cell,
            now.duration_since(current.since).as_secs_f64()
        );
        self.publish();
    }

    /// Takes the planner's newest waypoint.
    fn take_waypoints(&mut self, now: Instant) -> Result<(), AutopilotError> {
        let Some(w) = self.waypoints.drain()?.into_iter().last() else {
            return Ok(());
        };
        self.planner_seen = now;
        if w.mission_over() {
            self.end_flight(&w, now);
            return Ok(());
        }
        if let Some(current) = &mut self.current {
            if current.waypoint.sequence == w.sequence {
                // A re-request: published again so a camera that missed the arrival sees it.
                if matches!(current.stage, LegStage::Reached) {
                    self.publish();
                }
                return Ok(());
            }
            if w.sequence < current.waypoint.sequence {
                return Ok(());
            }
        }
        if w.sequence == self.refused {
            return Ok(());
        }
        self.mission_over = false;
        match self.guard.check(&w) {
            Ok((lat_deg, lon_deg)) => {
                let leg = Leg {
                    lat_deg,
                    lon_deg,
                    altitude_m: w.altitude_m,
                    speed_mps: w.speed_mps,
                    hold_s: w.hover_s,
                    radius_m: self.config.acceptance_radius_m,
                };
                self.current = Some(CurrentLeg {
                    waypoint: w,
                    leg,
                    stage: LegStage::ToUpload,
                    since: now,
                });
            }
            Err(refusal) => {
                tracing::error!("refused: {refusal}; the vehicle holds");
                self.refused = w.sequence;
                self.summary.refused += 1;
                self.current = None;
                self.request_mode(FlightMode::Hold, now);
                self.publish();
            }
        }
        Ok(())
    }

    /// The planner ended the mission: hold, or return to launch when it flies home or the
    /// mission says so.
    fn end_flight(&mut self, w: &Waypoint, now: Instant) {
        if self.mission_over {
            return;
        }
        self.mission_over = true;
        self.current = None;
        let flies_home = (w.x_m - w.from_x_m).hypot(w.y_m - w.from_y_m) > 0.0;
        let mode = if flies_home || self.config.on_end == EndAction::ReturnHome {
            FlightMode::ReturnHome
        } else {
            FlightMode::Hold
        };
        tracing::info!("mission over: {mode:?}");
        self.request_mode(mode, now);
    }

    /// Uploads, starts and follows the current leg; follows a pending mode change.
    fn advance(&mut self, now: Instant, link_up: bool) {
        self.advance_mode(now);
        let kind = self.autopilot_kind();
        let Some(current) = &mut self.current else {
            return;
        };
        let mut out = None;
        match &mut current.stage {
            LegStage::ToUpload if link_up => {
                let (upload, count) = MissionUpload::start(
                    self.target,
                    current.leg.items(self.target),
                    self.policy,
                    now,
                );
                current.stage = LegStage::Uploading(upload);
                current.since = now;
                out = Some(count);
            }
            LegStage::Uploading(upload) => {
                out = upload.poll(now);
                match upload.outcome().clone() {
                    Outcome::Accepted => {
                        let command = mode_command(kind, FlightMode::Mission, self.target);
                        let (request, message) = CommandRequest::start(command, self.policy, now);
                        current.stage = LegStage::Starting(request);
                        // Its acknowledgement answers the same command (MAV_CMD_DO_SET_MODE):
                        // an earlier hold still waiting for one is superseded.
                        self.mode = None;
                        out = Some(message);
                    }
                    Outcome::Failed(reason) => {
                        tracing::error!(
                            "waypoint {}: {reason}; it is sent again when the planner asks",
                            current.waypoint.sequence
                        );
                        current.stage = LegStage::ToUpload;
                        self.summary.failures += 1;
                    }
                    Outcome::Pending => {}
                }
            }
            LegStage::Starting(request) => {
                out = request.poll(now);
                match request.outcome().clone() {
                    Outcome::Accepted => {
                        let took = now.duration_since(current.since).as_secs_f64();
                        self.summary.ack_latencies_s.push(took);
                        self.summary.legs += 1;
                        tracing::debug!(
                            "waypoint {} accepted and started in {:.1} ms",
                            current.waypoint.sequence,
                            took * 1e3
                        );
                        current.stage = LegStage::Flying;
                        self.flight_mode = Some(FlightMode::Mission);
                        self.publish();
                    }
                    Outcome::Failed(reason) => {
                        tracing::error!(
                            "waypoint {}: cannot start the mission: {reason}",
                            current.waypoint.sequence
                        );
                        current.stage = LegStage::ToUpload;
                        self.summary.failures += 1;
                    }
                    Outcome::Pending => {}
                }
            }
            LegStage::ToUpload | LegStage::Flying | LegStage::Reached => {}
        }
        if let Some(message) = out {
            self.send(&message);
        }
    }

    fn advance_mode(&mut self, now: Instant) {
        let Some((mode, request)) = &mut self.mode else {
            return;
        };
        let again = request.poll(now);
        let (mode, outcome) = (*mode, request.outcome().clone());
        if let Some(message) = again {
            self.send(&message);
        }
        match outcome {
            Outcome::Accepted => {
                tracing::info!("the autopilot accepted {mode:?}");
                self.flight_mode = Some(mode);
                self.mode = None;
                self.publish();
            }
            Outcome::Failed(reason) => {
                tracing::error!("cannot switch the autopilot to {mode:?}: {reason}");
                self.summary.failures += 1;
                self.mode = None;
            }
            Outcome::Pending => {}
        }
    }

    /// Notices the link's loss and return; after a loss the vehicle holds until its leg is
    /// uploaded again.
    fn watch_link(&mut self, now: Instant) -> bool {
        let up = self
            .view
            .link_up(now, Duration::from_millis(self.config.link_timeout_ms));
        if up == self.link_was_up {
            return up;
        }
        self.link_was_up = up;
        if !up {
            self.summary.link_losses += 1;
            tracing::warn!(
                "autopilot link lost: no heartbeat for {} ms",
                self.config.link_timeout_ms
            );
            self.mode = None;
            if let Some(current) = &mut self.current {
                if !matches!(current.stage, LegStage::Reached) {
                    current.stage = LegStage::ToUpload;
                }
            }
        } else {
            tracing::info!("autopilot link up ({:?})", self.autopilot_kind());
            // After a loss, whatever it did meanwhile, it holds until the leg is flown again;
            // after the mission's end it holds.
            if self.summary.link_losses > 0 || self.mission_over {
                self.request_mode(FlightMode::Hold, now);
            }
        }
        self.publish();
        up
    }

    /// Has the vehicle hold when the planner's node has been gone for the planner timeout.
    fn watch_planner(&mut self, now: Instant) {
        if now.duration_since(self.planner_checked) < PLANNER_CHECK {
            return;
        }
        self.planner_checked = now;
        let name = format!("{}-planner", self.vehicle_id);
        match transport::live_nodes(&self.vehicle_id) {
            Ok(nodes) if nodes.contains(&name) => self.planner_seen = now,
            Ok(_) => {}
            Err(e) => tracing::debug!("cannot list the nodes: {e}"),
        }
        let quiet = now.duration_since(self.planner_seen);
        let flying = self
            .current
            .as_ref()
            .is_some_and(|c| !matches!(c.stage, LegStage::Reached | LegStage::ToUpload));
        if flying && quiet > Duration::from_millis(self.config.planner_timeout_ms) {
            tracing::warn!(
                "no planner for {:.1} s: the vehicle holds until its next waypoint",
                quiet.as_secs_f64()
            );
            if let Some(current) = &mut self.current {
                current.stage = LegStage::ToUpload;
            }
            self.request_mode(FlightMode::Hold, now);
        }
    }

    /// Publishes the vehicle's state as the stage sees it now.
    fn publish(&mut self) {
        let mut flags = 0;
        if self.link_was_up {
            flags |= AUTOPILOT_LINK_UP;
        }
        if self.view.armed {
            flags |= AUTOPILOT_ARMED;
        }
        let flying_leg = self
            .current
            .as_ref()
            .filter(|c| matches!(c.stage, LegStage::Flying | LegStage::Reached));
        if flying_leg.is_none() && self.flight_mode == Some(FlightMode::Hold) {
            flags |= AUTOPILOT_HOLDING;
        }
        if self.flight_mode == Some(FlightMode::ReturnHome) {
            flags |= AUTOPILOT_RETURNING;
        }
        let fix = self.view.fix;
        let (x_m, y_m) = fix.map_or((f64::NAN, f64::NAN), |f| {
            self.guard.origin().from_geo(f.lat_deg, f.lon_deg)
        });
        let [roll_rad, pitch_rad, yaw_rad] = self.view.attitude;
        let state = AutopilotState {
            companion_time_ns: fix.map_or_else(unix_now_ns, |f| f.at_unix_ns),
            autopilot_time_ms: fix.map_or(0, |f| u64::from(f.autopilot_ms)),
            reached_sequence: self.reached,
            flying_sequence: flying_leg.map_or(0, |c| c.waypoint.sequence),
            refused_sequence: self.refused,
            latitude_deg: fix.map_or(f64::NAN, |f| f.lat_deg),
            longitude_deg: fix.map_or(f64::NAN, |f| f.lon_deg),
            altitude_m: fix.map_or(f64::NAN, |f| f.altitude_m),
            x_m,
            y_m,
            roll_rad,
            pitch_rad,
            yaw_rad,
            battery_fraction: self.view.battery,
            version: WIRE_VERSION,
            flags,
            custom_mode: self.view.custom_mode,
        };
        if let Err(e) = self.states.send(state) {
            tracing::warn!("cannot publish the vehicle's state: {e}");
        }
        self.state_sent = Instant::now();
    }
}

impl StageLoop for AutopilotStage {
    type Error = AutopilotError;

    fn wait(&mut self, timeout: Duration) -> Result<(), transport::TransportError> {
        self.waypoints.wait(timeout)
    }

    fn timeout(&self) -> Duration {
        TURN
    }

    fn heartbeat(&mut self) -> Option<&mut HeartbeatSender> {
        Some(&mut self.heartbeat)
    }

    fn turn(&mut self) -> Result<Flow, AutopilotError> {
        let now = Instant::now();
        self.take_messages(now);
        let link_up = self.watch_link(now);
        self.take_waypoints(now)?;
        self.watch_planner(now);
        self.advance(now, link_up);
        if now.duration_since(self.state_sent) >= STATE_PERIOD {
            self.publish();
        }
        Ok(Flow::Continue)
    }

    /// Leaves the vehicle holding when the stage is stopped mid-leg (never mid-air without a
    /// mode the pilot knows).
    fn on_stop(&mut self) -> Result<(), AutopilotError> {
        let flying = self
            .current
            .as_ref()
            .is_some_and(|c| matches!(c.stage, LegStage::Flying | LegStage::Starting(_)));
        if flying && self.link_was_up {
            let command = mode_command(self.autopilot_kind(), FlightMode::Hold, self.target);
            self.send(&MavMessage::COMMAND_LONG(command));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::quantile;

    #[test]
    fn quantiles_take_the_nearest_rank() {
        assert_eq!(quantile(&[], 0.5), 0.0);
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), 2.0);
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.99), 3.0);
    }
}
