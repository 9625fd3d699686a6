//! The telemetry stage's process code: subscribes to the vehicle's iceoryx2 topics and
//! publishes them under `<prefix>/<vehicle>/…` over zenoh, answers catch-up queries, declares
//! a liveliness token per live stage, and hands the ground's commands to the planner.
//!
//! The camera → detector → planner path never waits on this stage: telemetry only subscribes
//! to their topics (with safe overflow, so a slow telemetry drops its own oldest samples), and
//! its one message into the loop, a command, is a non-blocking send the planner drains between
//! looks. zenoh's callbacks run on zenoh's threads and only push into channels; every
//! iceoryx2 port stays on the stage's own thread.

mod fleet;

use crate::bridge::{
    AlertBook, BridgeError, CellPlace, CommandBounds, FrameStore, MapMirror, StoreLimits,
    check_command, jpeg_with_boxes, photo_boxes,
};
use crate::own_log::OwnLogError;
use fleet::FleetNode;
use groundlink::keys::{Topic, alive_key, key};
use groundlink::session::{SessionError, open_session};
use groundlink::{ZenohError, unix_ms, zenoh_error};

use groundlink::wire::{
    CatchUp, CommandMsg, DetectionMsg, GridInfo, PersonMsg, PoseMsg, ReplyMsg, ReplyOutcome,
    StatusMsg, WaypointMsg, ZENOH_WIRE_VERSION, persons_of,
};
use messages::wire::{AlertCode, NO_CELL, ReplyCode};
use messages::{
    AlertEvent, Command, CommandReply, Detection, FrameHeader, MapChange, MissionState,
    MissionStatus, Waypoint,
};
use mission::grid::Grid;
use mission::{MissionError, MissionFile, TelemetryConfig};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use transport::{
    Flow, FrameInbox, FrameSample, HeartbeatSender, Inbox, Link, Outbox, SnapshotInbox, StageLoop,
    TransportError, live_nodes, run_loop, stop_flag,
};
use zenoh::Session;
use zenoh::Wait;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::query::Queryable;

/// Why the telemetry stage stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The mission file is bad.
    #[error(transparent)]
    Mission(#[from] MissionError),
    /// The mission has no `[telemetry]` section.
    #[error("mission file {0} has no [telemetry] section")]
    NoTelemetry(String),
    /// The grid cannot be built.
    #[error("the mission's grid: {0}")]
    Grid(#[from] mission::grid::GridError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// zenoh could not be set up.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// zenoh refused a declaration.
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
    /// The alert store failed.
    #[error(transparent)]
    Bridge(#[from] BridgeError),
    /// The fleet's own log failed.
    #[error(transparent)]
    OwnLog(#[from] OwnLogError),
}

impl StageError {
    /// Whether a restart would meet the same error: a bad mission or telemetry section, a
    /// session zenoh refuses (a TLS or access-control file, a listen port another program
    /// holds), an alert store without room.
    pub fn is_configuration(&self) -> bool {
        match self {
            StageError::Mission(_)
            | StageError::NoTelemetry(_)
            | StageError::Grid(_)
            | StageError::Session(_)
            | StageError::Bridge(BridgeError::NoSpace { .. }) => true,
            StageError::Transport(e) => e.is_incurable(),
            StageError::Zenoh(_) | StageError::Bridge(_) | StageError::OwnLog(_) => false,
        }
    }
}

/// What the catch-up queryable answers from; the stage's thread keeps it current.
struct Shared {
    vehicle: String,
    grid: GridInfo,
    mirror: MapMirror,
    status: Option<StatusMsg>,
    pose: Option<PoseMsg>,
    next: Option<WaypointMsg>,
    alerts: Vec<groundlink::wire::AlertMsg>,
    stages: Vec<String>,
}

impl Shared {
    fn catch_up(&self) -> Option<CatchUp> {
        self.mirror.is_ready().then(|| CatchUp {
            wire_version: ZENOH_WIRE_VERSION,
            vehicle: self.vehicle.clone(),
            grid: self.grid.clone(),
            map_version: self.mirror.version(),
            map_f32_base64: self.mirror.map_f32_base64(),
            path: self.mirror.path().to_vec(),
            status: self.status.clone(),
            pose: self.pose.clone(),
            next: self.next.clone(),
            alerts: self.alerts.clone(),
            stages: self.stages.clone(),
        })
    }
}

/// The grid as the ground sees it.
pub fn grid_info(grid: &Grid, mission: &MissionFile) -> GridInfo {
    GridInfo {
        cols: grid.cols,
        rows: grid.rows,
        cell_w_m: grid.cell_w,
        cell_h_m: grid.cell_h,
        altitude_m: mission.area.altitude_m,
        origin_lat_deg: mission.area.origin_lat_deg,
        origin_lon_deg: mission.area.origin_lon_deg,
    }
}

/// The status message of a wire status; `None` for a state value this version does not know.
pub fn status_msg(vehicle: &str, s: &MissionStatus) -> Option<StatusMsg> {
    Some(StatusMsg {
        vehicle: vehicle.to_owned(),
        state: MissionState::from_raw(s.state)?,
        looks: s.looks,
        time_s: s.time_s,
        energy_j: s.energy_j,
        searched: s.searched,
        cell: s.cell,
        false_alarms: s.false_alarms,
        found_cell: (s.found_cell != NO_CELL).then_some(s.found_cell),
        cells: s.cells,
    })
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// How often stage liveliness is checked.
const LIVENESS_EVERY: Duration = Duration::from_millis(250);
/// How often a command the planner has not answered is handed over again.
const RESEND_EVERY: Duration = Duration::from_millis(500);

/// How long one sleep on the planner's output event lasts at most.
const WAIT: Duration = Duration::from_millis(50);
/// The same with a fleet: the other vehicles' records arrive on zenoh's threads, which
/// cannot wake an iceoryx2 listener, so the loop looks at them at least this often (a turn
/// with nothing to do costs about 0.1 ms). iceoryx2's timed wait rounds up to kernel ticks
/// (4 ms at `CONFIG_HZ=250`): this bound sleeps 12–16 ms, and a shorter one gained under a
/// millisecond of the 8 ms median a peer's look takes to reach the planner.
const FLEET_WAIT: Duration = Duration::from_millis(10);

/// Runs the telemetry stage for the mission file at `mission_path` until asked to stop.
pub fn run(mission_path: &Path) -> Result<(), StageError> {
    let mission = MissionFile::load(mission_path)?;
    let Some(cfg) = mission.telemetry.clone() else {
        return Err(StageError::NoTelemetry(mission_path.display().to_string()));
    };
    let stop = stop_flag()?;
    let link = Link::open(&mission.vehicle, "telemetry")?;
    let session = open_session(
        session_mode(&cfg),
        &cfg.listen,
        &cfg.connect,
        cfg.tls.as_ref(),
        cfg.access_control.as_deref(),
    )?;
    let mut stage = Telemetry::open(&mission, &cfg, &link, session)?;
    run_loop(&mut stage, &stop)?;
    Ok(())
}

/// The zenoh mode of the vehicle's session: a peer, unless it listens nowhere and only
/// connects (to a router, `ground router`): then a client, because a zenoh router does not
/// route between peers (its peers are expected to reach each other directly, which gossip,
/// off here, would arrange), so two vehicles' peers behind one router would never meet.
pub fn session_mode(cfg: &TelemetryConfig) -> &'static str {
    if cfg.listen.is_empty() && !cfg.connect.is_empty() {
        "client"
    } else {
        "peer"
    }
}

/// The vehicle's iceoryx2 ports: what telemetry reads, and the command port it writes.
struct Ports {
    /// The one wake-up: the planner's outputs (it publishes after every record). The rest
    /// is drained on each pass, with no listener of its own to fill up (`inbox_unwoken`).
    alert_events: Inbox<AlertEvent>,
    frames: FrameInbox,
    detections: Inbox<Detection>,
    waypoints: Inbox<Waypoint>,
    statuses: Inbox<MissionStatus>,
    changes: Inbox<MapChange>,
    replies: Inbox<CommandReply>,
    snapshots: SnapshotInbox,
    commands: Outbox<Command>,
}

impl Ports {
    fn open(link: &Link) -> Result<Ports, TransportError> {
        Ok(Ports {
            alert_events: link.inbox::<AlertEvent>()?,
            frames: link.frame_inbox_unwoken()?,
            detections: link.inbox_unwoken::<Detection>()?,
            waypoints: link.inbox_unwoken::<Waypoint>()?,
            statuses: link.inbox_unwoken::<MissionStatus>()?,
            changes: link.inbox_unwoken::<MapChange>()?,
            replies: link.inbox_unwoken::<CommandReply>()?,
            snapshots: link.snapshot_inbox()?,
            commands: link.outbox::<Command>()?,
        })
    }
}

/// One zenoh publisher per topic the vehicle puts.
struct Publishers {
    pose: Publisher<'static>,
    status: Publisher<'static>,
    detection: Publisher<'static>,
    alert: Publisher<'static>,
    map: Publisher<'static>,
    waypoint: Publisher<'static>,
    reply: Publisher<'static>,
}

/// The publisher of `topic` in `vehicle`'s tree, with the topic's congestion policy (the loop's topics
/// and the fleet's alike).
fn declare_publisher(
    session: &Session,
    prefix: &str,
    vehicle: &str,
    topic: Topic,
) -> Result<Publisher<'static>, ZenohError> {
    session
        .declare_publisher(key(prefix, vehicle, topic))
        .congestion_control(topic.congestion_control())
        .wait()
        .map_err(zenoh_error(format!(
            "declare the {} publisher",
            topic.name()
        )))
}

impl Publishers {
    fn declare(session: &Session, prefix: &str, vehicle: &str) -> Result<Publishers, ZenohError> {
        let publisher = |topic: Topic| declare_publisher(session, prefix, vehicle, topic);
        Ok(Publishers {
            pose: publisher(Topic::Pose)?,
            status: publisher(Topic::Status)?,
            detection: publisher(Topic::Detection)?,
            alert: publisher(Topic::Alert)?,
            map: publisher(Topic::Map)?,
            waypoint: publisher(Topic::Waypoint)?,
            reply: publisher(Topic::Reply)?,
        })
    }
}

/// The frame in hand: kept in shared memory (no copy: copying every frame slowed the loop by
/// about 0.7 ms a cell on 2 cores, even under SCHED_IDLE) until the next one comes, and
/// copied into the [`FrameStore`] only if its detection has not come by then.
#[derive(Default)]
struct HeldFrame {
    frame: Option<FrameSample>,
    answered: bool,
}

/// The telemetry stage between turns of the transport's loop.
struct Telemetry {
    vehicle: String,
    prefix: String,
    grid: Grid,
    ports: Ports,
    session: Session,
    publishers: Publishers,
    shared: Arc<Mutex<Shared>>,
    book: AlertBook,
    bounds: CommandBounds,
    command_rx: mpsc::Receiver<Vec<u8>>,
    /// Commands handed to the planner and not answered yet, with when they were last sent.
    forwarded: BTreeMap<u64, (Command, Instant)>,
    store: FrameStore,
    held: HeldFrame,
    /// The planner's alert events of this pass, drained before the detections: each names a
    /// look whose detection was published before it, so the pass holds that detection too.
    events: Vec<AlertEvent>,
    /// Alert events drained later in the pass (to see whether a frame about to go is an
    /// alert's), handled in the next pass, once their detections have been drained.
    late_events: Vec<AlertEvent>,
    tokens: BTreeMap<String, LivelinessToken>,
    map_every: Duration,
    last_map: Instant,
    last_liveness: Instant,
    synced_at: Option<Instant>,
    have_snapshot: bool,
    searched: f64,
    heartbeat: HeartbeatSender,
    /// The fleet's side, when the mission has `[fleet]`.
    fleet: Option<FleetNode>,
    _queryable: Queryable<()>,
    _commands_in: Subscriber<()>,
}

impl Telemetry {
    /// Opens the ports, the publishers, the alert store, the catch-up queryable and the
    /// command subscriber.
    fn open(
        mission: &MissionFile,
        cfg: &TelemetryConfig,
        link: &Link,
        session: Session,
    ) -> Result<Telemetry, StageError> {
        let vehicle = mission.vehicle.clone();
        let grid = mission.grid()?;
        let ports = Ports::open(link)?;
        let publishers = Publishers::declare(&session, &cfg.prefix, &vehicle)?;
        let (book, opened) =
            AlertBook::open(&vehicle, &mission.output.alerts(), StoreLimits::default())?;
        for p in opened.unreadable {
            tracing::warn!("alert store: kept aside an unreadable alert: {p}");
        }
        for t in opened.temporaries_removed {
            tracing::info!(
                "alert store: removed {}, left by a write that never finished",
                t.display()
            );
        }
        if !opened.photos_dropped.is_empty() {
            tracing::warn!(
                "alert store: dropped the photos of looks {:?} to keep within its bounds; their alerts are kept",
                opened.photos_dropped
            );
        }
        let shared = Arc::new(Mutex::new(Shared {
            vehicle: vehicle.clone(),
            grid: grid_info(&grid, mission),
            mirror: MapMirror::new(unix_ms() * 1000),
            status: None,
            pose: None,
            next: None,
            alerts: book.open_alerts(),
            stages: Vec::new(),
        }));
        let queryable = declare_catch_up(&session, &cfg.prefix, &vehicle, shared.clone())?;
        let (command_tx, command_rx) = mpsc::channel::<Vec<u8>>();
        let commands_in = session
            .declare_subscriber(key(&cfg.prefix, &vehicle, Topic::Command))
            .callback(move |sample| {
                let _ = command_tx.send(sample.payload().to_bytes().into_owned());
            })
            .wait()
            .map_err(zenoh_error("subscribe to commands"))?;
        let bounds = CommandBounds {
            cells: grid.len() as u32,
            width_m: grid.cols as f64 * grid.cell_w,
            height_m: grid.rows as f64 * grid.cell_h,
            ttl_ms: (cfg.command_ttl_s * 1000.0) as u64,
        };
        let map_every = Duration::from_secs_f64(1.0 / cfg.map_rate_hz);
        let fleet = FleetNode::open(mission, &cfg.prefix, grid.len() as u32, link, &session)?;
        Ok(Telemetry {
            vehicle,
            prefix: cfg.prefix.clone(),
            grid,
            ports,
            session,
            publishers,
            shared,
            book,
            bounds,
            command_rx,
            forwarded: BTreeMap::new(),
            store: FrameStore::default(),
            held: HeldFrame::default(),
            events: Vec::new(),
            late_events: Vec::new(),
            tokens: BTreeMap::new(),
            map_every,
            last_map: Instant::now() - map_every,
            last_liveness: Instant::now() - LIVENESS_EVERY,
            synced_at: None,
            have_snapshot: false,
            searched: 0.0,
            heartbeat: HeartbeatSender::open(link)?,
            fleet,
            _queryable: queryable,
            _commands_in: commands_in,
        })
    }

    /// Runs `f` on the state the catch-up queryable answers from (a poisoned lock skips it:
    /// the next message brings the state up to date).
    fn with_shared(&self, f: impl FnOnce(&mut Shared)) {
        if let Ok(mut s) = self.shared.lock() {
            f(&mut s);
        }
    }

    /// One pass over every port; `stopping` sends the map's last changes whatever the rate.
    fn pass(&mut self, stopping: bool) -> Result<(), StageError> {
        let events = self.ports.alert_events.drain()?;
        self.events.extend(events);
        self.take_frames_and_detections()?;
        self.take_waypoints()?;
        self.take_map()?;
        self.take_alerts()?;
        self.take_statuses()?;
        self.take_replies()?;
        self.take_commands()?;
        self.resend_commands()?;
        if let Some(fleet) = self.fleet.as_mut() {
            fleet.turn()?;
        }
        self.publish_map(stopping);
        self.update_liveliness()?;
        Ok(())
    }

    /// Asks a (re)started planner for the whole state until its snapshot arrives.
    fn sync_if_due(&mut self) -> Result<(), TransportError> {
        if !self.have_snapshot && self.synced_at.is_none_or(|t| t.elapsed() >= RESEND_EVERY) {
            self.ports.commands.send(Command::sync())?;
            self.synced_at = Some(Instant::now());
        }
        Ok(())
    }

    /// Detections first: each names a frame published before it, so the frames received here
    /// include every one of theirs. Publishes each frame's pose and each detection.
    fn take_frames_and_detections(&mut self) -> Result<(), StageError> {
        let mut pending = self.ports.detections.drain()?;
        while self.ports.frames.has_frames()? {
            if let Some(old) = self.held.frame.take() {
                let sequence = old.user_header().sequence;
                let (now, later) = pending
                    .into_iter()
                    .partition(|d: &Detection| d.frame_sequence == sequence);
                pending = later;
                for d in &now {
                    self.publish_detection(d, Some(&old));
                }
                if now.is_empty() && !self.held.answered {
                    self.store.keep(*old.user_header(), old.payload());
                } else {
                    self.photo_if_alerted(&old)?;
                }
            }
            let Some(frame) = self.ports.frames.receive()? else {
                break;
            };
            let pose = pose_msg(&self.vehicle, frame.user_header());
            self.held = HeldFrame {
                frame: Some(frame),
                answered: false,
            };
            put(&self.publishers.pose, &pose);
            self.with_shared(|s| s.pose = Some(pose));
        }
        for d in &pending {
            let held = self.held.frame.take();
            let in_hand = held
                .as_ref()
                .filter(|f| f.user_header().sequence == d.frame_sequence);
            self.held.answered |= in_hand.is_some();
            self.publish_detection(d, in_hand);
            self.held.frame = held;
        }
        Ok(())
    }

    /// Publishes detection `d` (see [`on_detection`]).
    fn publish_detection(&mut self, d: &Detection, in_hand: Option<&FrameSample>) {
        on_detection(
            d,
            in_hand,
            &self.store,
            &self.grid,
            &self.vehicle,
            &self.publishers.detection,
            &mut self.book,
        );
    }

    /// A frame whose detection came is about to go (a newer one arrived): if the planner has
    /// opened an alert on its look (a look below the detector's threshold has no photo yet),
    /// makes the photo now. The newer frame was taken after the planner's word on this look,
    /// so that word is already in the alert events' inbox.
    fn photo_if_alerted(&mut self, frame: &FrameSample) -> Result<(), TransportError> {
        let late = self.ports.alert_events.drain()?;
        self.late_events.extend(late);
        let h = frame.user_header();
        let alerted = self
            .events
            .iter()
            .chain(&self.late_events)
            .any(|e| e.look == h.waypoint_sequence && e.state == AlertCode::Open as u32);
        if alerted && self.book.needs_photo(h.waypoint_sequence) {
            let photo = self
                .book
                .detection(h.waypoint_sequence)
                .filter(|d| d.frame_sequence == h.sequence)
                .and_then(|d| photo_of(h, frame.payload(), d));
            if let Some(jpeg) = photo {
                self.book.attach_photo(h.waypoint_sequence, &jpeg);
            }
        }
        Ok(())
    }

    /// The photo of an alert's look that has none yet, from its frame if still held (in
    /// shared memory or copied).
    fn photo_from_frames(&mut self, e: &AlertEvent) {
        if e.state != AlertCode::Open as u32 || !self.book.needs_photo(e.look) {
            return;
        }
        let Some(d) = self.book.detection(e.look) else {
            return;
        };
        let held = self
            .held
            .frame
            .as_ref()
            .filter(|f| f.user_header().sequence == d.frame_sequence)
            .map(|f| (f.user_header(), f.payload()));
        let photo = held
            .or_else(|| self.store.get(d.frame_sequence))
            .and_then(|(h, px)| photo_of(h, px, d));
        if let Some(jpeg) = photo {
            self.book.attach_photo(e.look, &jpeg);
        }
    }

    /// Publishes each next waypoint (none once the mission is over and the drone holds).
    fn take_waypoints(&mut self) -> Result<(), TransportError> {
        for w in self.ports.waypoints.drain()? {
            if w.mission_over() && (w.x_m, w.y_m) == (w.from_x_m, w.from_y_m) {
                self.with_shared(|s| s.next = None);
                continue;
            }
            let msg = WaypointMsg {
                vehicle: self.vehicle.clone(),
                look: w.sequence,
                cell: w.cell,
                x_m: w.x_m,
                y_m: w.y_m,
                altitude_m: w.altitude_m,
                lat_deg: finite(w.latitude_deg),
                lon_deg: finite(w.longitude_deg),
            };
            put(&self.publishers.waypoint, &msg);
            self.with_shared(|s| s.next = Some(msg));
        }
        Ok(())
    }

    /// Mirrors the planner's map: its latest snapshot, then its changes.
    fn take_map(&mut self) -> Result<(), TransportError> {
        if let Some((h, payload)) = self.ports.snapshots.latest()? {
            let mut loaded = false;
            self.with_shared(|s| match s.mirror.load_snapshot(&h, &payload) {
                Ok(()) => loaded = true,
                Err(e) => tracing::warn!("refused a map snapshot: {e}"),
            });
            self.have_snapshot |= loaded;
            self.searched = h.searched;
        }
        for c in self.ports.changes.drain()? {
            self.searched = c.searched;
            self.with_shared(|s| s.mirror.apply_change(&c));
        }
        Ok(())
    }

    /// Records and publishes each alert event of the planner.
    fn take_alerts(&mut self) -> Result<(), StageError> {
        let events = std::mem::replace(&mut self.events, std::mem::take(&mut self.late_events));
        for e in events {
            self.photo_from_frames(&e);
            let alert = self.book.planner_event(&e, self.place(e.cell))?;
            // As with statuses: a catch-up answered in between already lists the alert.
            let open = self.book.open_alerts();
            self.with_shared(|s| s.alerts = open);
            if let Some(alert) = alert {
                put(&self.publishers.alert, &alert);
            }
        }
        Ok(())
    }

    /// Where cell `cell`'s centre is, in local metres and WGS84.
    fn place(&self, cell: u32) -> CellPlace {
        let (x, y) = self.grid.centre((cell as usize).min(self.grid.len() - 1));
        CellPlace {
            x_m: x,
            y_m: y,
            lat_lon: self.grid.to_geo(x, y),
        }
    }

    /// Publishes each status; a gap in the path asks the planner for the whole state.
    fn take_statuses(&mut self) -> Result<(), TransportError> {
        for st in self.ports.statuses.drain()? {
            let Some(msg) = status_msg(&self.vehicle, &st) else {
                tracing::warn!("refused a status with unknown state value {}", st.state);
                continue;
            };
            // Kept before it is sent, so a catch-up answered in between is never older than
            // a status the ground already has.
            let have_snapshot = self.have_snapshot;
            let mut gap = false;
            self.with_shared(|s| {
                s.status = Some(msg.clone());
                gap = have_snapshot && !s.mirror.note_status(st.looks, st.cell);
            });
            if gap {
                // Statuses were dropped: the path has a gap; ask for the whole state.
                self.have_snapshot = false;
                self.synced_at = None;
            }
            put(&self.publishers.status, &msg);
        }
        Ok(())
    }

    /// Passes the planner's answers to forwarded commands on to the ground.
    fn take_replies(&mut self) -> Result<(), TransportError> {
        for r in self.ports.replies.drain()? {
            if self.forwarded.remove(&r.id).is_none() {
                continue;
            }
            let outcome = match ReplyCode::from_raw(r.outcome) {
                Some(ReplyCode::Applied) => ReplyOutcome::Applied,
                Some(ReplyCode::Duplicate) => ReplyOutcome::Duplicate,
                _ => ReplyOutcome::Refused,
            };
            let reason = Some(r.reason()).filter(|t| !t.is_empty());
            self.reply(r.id, outcome, reason);
        }
        Ok(())
    }

    /// Puts a reply to command `id` for the ground.
    fn reply(&self, id: u64, outcome: ReplyOutcome, reason: Option<String>) {
        let msg = ReplyMsg {
            vehicle: self.vehicle.clone(),
            id,
            outcome,
            reason,
        };
        put(&self.publishers.reply, &msg);
    }

    /// Checks each command from the ground and hands the good ones to the planner; a bad one
    /// is answered at once with the reason.
    fn take_commands(&mut self) -> Result<(), TransportError> {
        while let Ok(bytes) = self.command_rx.try_recv() {
            let msg = match serde_json::from_slice::<CommandMsg>(&bytes) {
                Ok(msg) => msg,
                Err(e) => {
                    let id = serde_json::from_slice::<serde_json::Value>(&bytes)
                        .ok()
                        .and_then(|v| v.get("id").and_then(serde_json::Value::as_u64))
                        .unwrap_or(0);
                    tracing::warn!("refused an unreadable command: {e}");
                    let reason = format!("unreadable command: {e}");
                    self.reply(id, ReplyOutcome::Refused, Some(reason));
                    continue;
                }
            };
            match check_command(&msg, &self.bounds, unix_ms()) {
                Err(refusal) => {
                    tracing::warn!("refused command {}: {refusal}", msg.id);
                    self.reply(msg.id, ReplyOutcome::Refused, Some(refusal.to_string()));
                }
                Ok(c) => {
                    self.ports.commands.send(c)?;
                    self.forwarded.insert(c.id, (c, Instant::now()));
                }
            }
        }
        Ok(())
    }

    /// Hands unanswered commands to the planner again; drops those past their time to live.
    fn resend_commands(&mut self) -> Result<(), TransportError> {
        let ttl_ms = self.bounds.ttl_ms;
        self.forwarded
            .retain(|_, (c, _)| unix_ms().saturating_sub(c.issued_unix_ms) <= ttl_ms);
        for (c, at) in self.forwarded.values_mut() {
            if at.elapsed() >= RESEND_EVERY {
                self.ports.commands.send(*c)?;
                *at = Instant::now();
            }
        }
        Ok(())
    }

    /// Puts the map's changes since the last put, at most `map_rate_hz` times a second
    /// (always when `now`).
    fn publish_map(&mut self, now: bool) {
        if !(now || self.last_map.elapsed() >= self.map_every) {
            return;
        }
        let (vehicle, searched) = (&self.vehicle, self.searched);
        let delta = self
            .shared
            .lock()
            .ok()
            .and_then(|mut s| s.mirror.take_delta(vehicle, searched));
        if let Some(d) = delta {
            put(&self.publishers.map, &d);
            self.last_map = Instant::now();
        }
    }

    /// Declares a liveliness token per live stage of the vehicle, and undeclares the gone.
    fn update_liveliness(&mut self) -> Result<(), StageError> {
        if self.last_liveness.elapsed() < LIVENESS_EVERY {
            return Ok(());
        }
        self.last_liveness = Instant::now();
        let prefix_len = self.vehicle.len() + 1;
        let alive: BTreeSet<String> = live_nodes(&self.vehicle)?
            .into_iter()
            .map(|n| n[prefix_len..].to_owned())
            .collect();
        self.tokens.retain(|stage, _| alive.contains(stage));
        for stage in &alive {
            if !self.tokens.contains_key(stage) {
                let token = self
                    .session
                    .liveliness()
                    .declare_token(alive_key(&self.prefix, &self.vehicle, stage))
                    .wait()
                    .map_err(zenoh_error(format!("declare the liveliness of {stage}")))?;
                self.tokens.insert(stage.clone(), token);
            }
        }
        self.with_shared(|s| s.stages = alive.into_iter().collect());
        Ok(())
    }
}

impl StageLoop for Telemetry {
    type Error = StageError;

    fn wait(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.ports.alert_events.wait(timeout)
    }

    fn timeout(&self) -> Duration {
        if self.fleet.is_some() {
            FLEET_WAIT
        } else {
            WAIT
        }
    }

    fn heartbeat(&mut self) -> Option<&mut HeartbeatSender> {
        Some(&mut self.heartbeat)
    }

    fn turn(&mut self) -> Result<Flow, StageError> {
        self.sync_if_due()?;
        self.pass(false)?;
        Ok(Flow::Continue)
    }

    /// One last pass, so what the planner published before launch stopped the stages (the
    /// final status and map) still goes out.
    fn on_stop(&mut self) -> Result<(), StageError> {
        self.pass(true)
    }
}

/// The catch-up queryable: answers a ground's query with the vehicle's whole state.
fn declare_catch_up(
    session: &Session,
    prefix: &str,
    vehicle: &str,
    shared: Arc<Mutex<Shared>>,
) -> Result<Queryable<()>, ZenohError> {
    let state_key = key(prefix, vehicle, Topic::State);
    let reply_key = state_key.clone();
    session
        .declare_queryable(&state_key)
        .callback(move |query| {
            let answer = shared
                .lock()
                .ok()
                .and_then(|s| s.catch_up())
                .and_then(|c| serde_json::to_vec(&c).ok());
            let sent = match answer {
                Some(bytes) => query.reply(&reply_key, bytes).wait(),
                None => query
                    .reply_err("no map yet: the planner has not sent one")
                    .wait(),
            };
            if let Err(e) = sent {
                tracing::warn!("catch-up reply failed: {e}");
            }
        })
        .wait()
        .map_err(zenoh_error("declare the catch-up queryable"))
}

/// The pose message of a frame's header.
fn pose_msg(vehicle: &str, h: &FrameHeader) -> PoseMsg {
    PoseMsg {
        vehicle: vehicle.to_owned(),
        frame_sequence: h.sequence,
        look: h.waypoint_sequence,
        cell: h.cell,
        x_m: h.x_m,
        y_m: h.y_m,
        altitude_m: h.altitude_m,
        lat_deg: finite(h.latitude_deg),
        lon_deg: finite(h.longitude_deg),
        capture_unix_ns: h.timestamp_ns,
    }
}

/// Publishes detection `d` and keeps it for an alert; a positive one with its photo from
/// `in_hand` (its frame, still in shared memory) or else from a copy in `store` (a look below
/// the threshold gets its photo only if the planner opens an alert on it).
fn on_detection(
    d: &Detection,
    in_hand: Option<&FrameSample>,
    store: &FrameStore,
    grid: &Grid,
    vehicle: &str,
    publisher: &zenoh::pubsub::Publisher<'_>,
    book: &mut AlertBook,
) {
    let msg = detection_msg(vehicle, d, grid);
    put(publisher, &msg);
    let jpeg = if msg.positive {
        let frame = match in_hand {
            Some(f) => Some((f.user_header(), f.payload())),
            None => store.get(d.frame_sequence),
        };
        frame.and_then(|(h, px)| photo_of(h, px, &msg))
    } else {
        None
    };
    book.note_detection(msg, jpeg);
}

/// The ground's message of a detection, each person located in WGS84 by the grid when the
/// detector left it unplaced there.
pub fn detection_msg(vehicle: &str, d: &Detection, grid: &Grid) -> DetectionMsg {
    let mut persons = persons_of(d);
    for p in &mut persons {
        locate(p, grid);
    }
    DetectionMsg {
        vehicle: vehicle.to_owned(),
        frame_sequence: d.frame_sequence,
        look: d.waypoint_sequence,
        cell: d.cell,
        score: d.score,
        threshold: d.threshold,
        positive: d.is_positive(),
        class_index: d.class_index,
        model: d.model_id(),
        tile: [d.tile_x, d.tile_y, d.tile_width, d.tile_height],
        detector_ms: d.latency_ns as f64 / 1e6,
        detected_unix_ns: d.capture_timestamp_ns.saturating_add(d.latency_ns),
        persons,
    }
}

/// Gives a person's ground point its latitude and longitude from the grid's origin when it
/// has none.
fn locate(p: &mut PersonMsg, grid: &Grid) {
    if let Some(g) = p.ground.as_mut().filter(|g| g.lat_deg.is_none()) {
        if let Some((lat, lon)) = grid.to_geo(g.east_m, g.north_m) {
            (g.lat_deg, g.lon_deg) = (Some(lat), Some(lon));
        }
    }
}

/// The alert photo of a frame: a JPEG with the detection's boxes outlined (`None`, logged,
/// when it cannot be made).
fn photo_of(h: &FrameHeader, pixels: &[u8], d: &DetectionMsg) -> Option<Vec<u8>> {
    jpeg_with_boxes(h, pixels, &photo_boxes(d))
        .map_err(|e| tracing::warn!("alert photo: {e}"))
        .ok()
}

/// Publishes `value` as JSON; a failed put is logged, never stops the stage (the ground
/// catches up on the next message or query).
fn put<T: Serialize>(publisher: &zenoh::pubsub::Publisher<'_>, value: &T) {
    let bytes = match serde_json::to_vec(value) {
        Ok(b) => b,
        Err(e) => {
            tracing::warn!("cannot encode a message for {}: {e}", publisher.key_expr());
            return;
        }
    };
    if let Err(e) = publisher.put(bytes).wait() {
        tracing::warn!("zenoh put on {} failed: {e}", publisher.key_expr());
    }
}
