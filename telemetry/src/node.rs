//! The telemetry stage's process code: subscribes to the vehicle's iceoryx2 topics and
//! publishes them under `<prefix>/<vehicle>/…` over zenoh, answers catch-up queries, declares
//! a liveliness token per live stage, and hands the ground's commands to the planner.
//!
//! The camera → detector → planner path never waits on this stage: telemetry only subscribes
//! to their topics (with safe overflow, so a slow telemetry drops its own oldest samples), and
//! its one message into the loop, a command, is a non-blocking send the planner drains between
//! looks. zenoh's callbacks run on zenoh's threads and only push into channels; every
//! iceoryx2 port stays on the stage's own thread.

use crate::bridge::{
    AlertBook, BridgeError, CellPlace, CommandBounds, FrameStore, MapMirror, check_command,
    jpeg_with_tile,
};
use groundlink::keys::{Topic, alive_key, key};
use groundlink::session::{SessionError, open_session};
use groundlink::{ZenohError, unix_ms, zenoh_error};

use groundlink::wire::{
    CatchUp, CommandMsg, DetectionMsg, GridInfo, PoseMsg, ReplyMsg, ReplyOutcome, StatusMsg,
    WaypointMsg, ZENOH_WIRE_VERSION,
};
use messages::wire::{CommandCode, NO_CELL, ReplyCode};
use messages::{
    AlertEvent, Command, CommandReply, Detection, MapChange, MissionState, MissionStatus,
    WIRE_VERSION, Waypoint,
};
use mission::grid::Grid;
use mission::{MissionError, MissionFile};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use transport::{FrameSample, Link, TransportError, live_nodes, stop_flag};
use zenoh::Wait;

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

/// Runs the telemetry stage for the mission file at `mission_path` until asked to stop.
pub fn run(mission_path: &Path) -> Result<(), StageError> {
    let mission = MissionFile::load(mission_path)?;
    let Some(cfg) = mission.telemetry.clone() else {
        return Err(StageError::NoTelemetry(mission_path.display().to_string()));
    };
    let vehicle = mission.vehicle.clone();
    let grid = mission.grid()?;
    let stop = stop_flag()?;
    let link = Link::open(&vehicle, "telemetry")?;
    // One wake-up: the planner's outputs (it publishes after every record). The rest is
    // drained on each pass, with no listener of its own to fill up (see `inbox_unwoken`).
    let alert_events = link.inbox::<AlertEvent>()?;
    let frames = link.frame_inbox_unwoken()?;
    let detections = link.inbox_unwoken::<Detection>()?;
    let waypoints = link.inbox_unwoken::<Waypoint>()?;
    let statuses = link.inbox_unwoken::<MissionStatus>()?;
    let changes = link.inbox_unwoken::<MapChange>()?;
    let replies = link.inbox_unwoken::<CommandReply>()?;
    let snapshots = link.snapshot_inbox()?;
    let commands_out = link.outbox::<Command>()?;

    let session = open_session(
        "peer",
        &cfg.listen,
        &cfg.connect,
        cfg.tls.as_ref(),
        cfg.access_control.as_deref(),
    )?;
    let prefix = cfg.prefix.clone();
    let publisher = |topic: Topic| {
        session
            .declare_publisher(key(&prefix, &vehicle, topic))
            .congestion_control(topic.congestion_control())
            .wait()
            .map_err(zenoh_error(format!(
                "declare the {} publisher",
                topic.name()
            )))
    };
    let pub_pose = publisher(Topic::Pose)?;
    let pub_status = publisher(Topic::Status)?;
    let pub_detection = publisher(Topic::Detection)?;
    let pub_alert = publisher(Topic::Alert)?;
    let pub_map = publisher(Topic::Map)?;
    let pub_waypoint = publisher(Topic::Waypoint)?;
    let pub_reply = publisher(Topic::Reply)?;

    let (book, problems) = AlertBook::open(&vehicle, &mission.output.alerts())?;
    for p in problems {
        tracing::warn!("alert store: kept aside an unreadable alert: {p}");
    }
    let mut book = book;
    let shared = Arc::new(Mutex::new(Shared {
        vehicle: vehicle.clone(),
        grid: grid_info(&grid, &mission),
        mirror: MapMirror::new(unix_ms() * 1000),
        status: None,
        pose: None,
        next: None,
        alerts: book.open_alerts(),
        stages: Vec::new(),
    }));

    let state_key = key(&prefix, &vehicle, Topic::State);
    let q_shared = shared.clone();
    let q_key = state_key.clone();
    let _queryable = session
        .declare_queryable(&state_key)
        .callback(move |query| {
            let answer = q_shared
                .lock()
                .ok()
                .and_then(|s| s.catch_up())
                .and_then(|c| serde_json::to_vec(&c).ok());
            let sent = match answer {
                Some(bytes) => query.reply(&q_key, bytes).wait(),
                None => query
                    .reply_err("no map yet: the planner has not sent one")
                    .wait(),
            };
            if let Err(e) = sent {
                tracing::warn!("catch-up reply failed: {e}");
            }
        })
        .wait()
        .map_err(zenoh_error("declare the catch-up queryable"))?;

    let (cmd_tx, cmd_rx) = mpsc::channel::<Vec<u8>>();
    let _commands_in = session
        .declare_subscriber(key(&prefix, &vehicle, Topic::Command))
        .callback(move |sample| {
            let _ = cmd_tx.send(sample.payload().to_bytes().into_owned());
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
    let mut tokens: BTreeMap<String, zenoh::liveliness::LivelinessToken> = BTreeMap::new();
    let mut forwarded: BTreeMap<u64, (Command, Instant)> = BTreeMap::new();
    let mut store = FrameStore::default();
    let mut held: Option<FrameSample> = None;
    let mut held_answered = false;
    let mut last_map = Instant::now() - map_every;
    let mut last_liveness = Instant::now() - LIVENESS_EVERY;
    let mut synced_at: Option<Instant> = None;
    let mut have_snapshot = false;
    let mut searched = 0.0;
    let place = |cell: u32| {
        let (x, y) = grid.centre((cell as usize).min(grid.len() - 1));
        CellPlace {
            x_m: x,
            y_m: y,
            lat_lon: grid.to_geo(x, y),
        }
    };
    let reply = |id: u64, outcome: ReplyOutcome, reason: Option<String>| ReplyMsg {
        vehicle: vehicle.clone(),
        id,
        outcome,
        reason,
    };

    loop {
        // Ask a (re)started planner for the whole state until its snapshot arrives.
        if !have_snapshot && synced_at.is_none_or(|t| t.elapsed() >= RESEND_EVERY) {
            commands_out.send(Command {
                kind: CommandCode::Sync as u32,
                version: WIRE_VERSION,
                ..Command::default()
            })?;
            synced_at = Some(Instant::now());
        }
        alert_events.wait(Duration::from_millis(50))?;

        // Detections first: each names a frame published before it, so the frames received
        // below include every one of theirs. The frame in hand stays in shared memory (no
        // copy: copying every frame slowed the loop by about 0.7 ms a cell on 2 cores, even
        // under SCHED_IDLE) until the next one comes; it is copied into `store` only if its
        // detection has not come by then.
        let mut pending = detections.drain()?;
        while frames.has_frames()? {
            if let Some(old) = held.take() {
                let sequence = old.user_header().sequence;
                let (now, later) = pending
                    .into_iter()
                    .partition(|d: &Detection| d.frame_sequence == sequence);
                pending = later;
                for d in &now {
                    on_detection(d, Some(&old), &store, &vehicle, &pub_detection, &mut book);
                }
                if now.is_empty() && !held_answered {
                    store.keep(*old.user_header(), old.payload());
                }
            }
            let Some(frame) = frames.receive()? else {
                break;
            };
            let h = *frame.user_header();
            held = Some(frame);
            held_answered = false;
            let pose = PoseMsg {
                vehicle: vehicle.clone(),
                frame_sequence: h.sequence,
                look: h.waypoint_sequence,
                cell: h.cell,
                x_m: h.x_m,
                y_m: h.y_m,
                altitude_m: h.altitude_m,
                lat_deg: finite(h.latitude_deg),
                lon_deg: finite(h.longitude_deg),
                capture_unix_ns: h.timestamp_ns,
            };
            put(&pub_pose, &pose);
            if let Ok(mut s) = shared.lock() {
                s.pose = Some(pose);
            }
        }
        for d in &pending {
            let in_hand = held
                .as_ref()
                .filter(|f| f.user_header().sequence == d.frame_sequence);
            held_answered |= in_hand.is_some();
            on_detection(d, in_hand, &store, &vehicle, &pub_detection, &mut book);
        }
        for w in waypoints.drain()? {
            if w.mission_over() && (w.x_m, w.y_m) == (w.from_x_m, w.from_y_m) {
                // The mission is over and the drone holds where it is: nothing is next.
                if let Ok(mut s) = shared.lock() {
                    s.next = None;
                }
                continue;
            }
            let msg = WaypointMsg {
                vehicle: vehicle.clone(),
                look: w.sequence,
                cell: w.cell,
                x_m: w.x_m,
                y_m: w.y_m,
                altitude_m: w.altitude_m,
                lat_deg: finite(w.latitude_deg),
                lon_deg: finite(w.longitude_deg),
            };
            put(&pub_waypoint, &msg);
            if let Ok(mut s) = shared.lock() {
                s.next = Some(msg);
            }
        }
        if let Some((h, payload)) = snapshots.latest()? {
            if let Ok(mut s) = shared.lock() {
                match s.mirror.load_snapshot(&h, &payload) {
                    Ok(()) => have_snapshot = true,
                    Err(e) => tracing::warn!("refused a map snapshot: {e}"),
                }
            }
            searched = h.searched;
        }
        for c in changes.drain()? {
            searched = c.searched;
            if let Ok(mut s) = shared.lock() {
                s.mirror.apply_change(&c);
            }
        }
        for e in alert_events.drain()? {
            let alert = book.planner_event(&e, place(e.cell))?;
            // As with statuses: a catch-up answered in between already lists the alert.
            if let Ok(mut s) = shared.lock() {
                s.alerts = book.open_alerts();
            }
            if let Some(alert) = alert {
                put(&pub_alert, &alert);
            }
        }
        for st in statuses.drain()? {
            let Some(msg) = status_msg(&vehicle, &st) else {
                tracing::warn!("refused a status with unknown state value {}", st.state);
                continue;
            };
            // Kept before it is sent, so a catch-up answered in between is never older than
            // a status the ground already has.
            if let Ok(mut s) = shared.lock() {
                s.status = Some(msg.clone());
                if have_snapshot && !s.mirror.note_status(st.looks, st.cell) {
                    // Statuses were dropped: the path has a gap; ask for the whole state.
                    have_snapshot = false;
                    synced_at = None;
                }
            }
            put(&pub_status, &msg);
        }
        for r in replies.drain()? {
            if forwarded.remove(&r.id).is_none() {
                continue;
            }
            let outcome = match ReplyCode::from_raw(r.outcome) {
                Some(ReplyCode::Applied) => ReplyOutcome::Applied,
                Some(ReplyCode::Duplicate) => ReplyOutcome::Duplicate,
                _ => ReplyOutcome::Refused,
            };
            let reason = Some(r.reason()).filter(|t| !t.is_empty());
            put(&pub_reply, &reply(r.id, outcome, reason));
        }
        while let Ok(bytes) = cmd_rx.try_recv() {
            match serde_json::from_slice::<CommandMsg>(&bytes) {
                Err(e) => {
                    let id = serde_json::from_slice::<serde_json::Value>(&bytes)
                        .ok()
                        .and_then(|v| v.get("id").and_then(serde_json::Value::as_u64))
                        .unwrap_or(0);
                    tracing::warn!("refused an unreadable command: {e}");
                    put(
                        &pub_reply,
                        &reply(
                            id,
                            ReplyOutcome::Refused,
                            Some(format!("unreadable command: {e}")),
                        ),
                    );
                }
                Ok(msg) => match check_command(&msg, &bounds, unix_ms()) {
                    Err(reason) => {
                        tracing::warn!("refused command {}: {reason}", msg.id);
                        put(
                            &pub_reply,
                            &reply(msg.id, ReplyOutcome::Refused, Some(reason)),
                        );
                    }
                    Ok(c) => {
                        commands_out.send(c)?;
                        forwarded.insert(c.id, (c, Instant::now()));
                    }
                },
            }
        }
        let ttl = Duration::from_millis(bounds.ttl_ms);
        forwarded.retain(|_, (c, _)| {
            unix_ms().saturating_sub(c.issued_unix_ms) <= ttl.as_millis() as u64
        });
        for (c, at) in forwarded.values_mut() {
            if at.elapsed() >= RESEND_EVERY {
                commands_out.send(*c)?;
                *at = Instant::now();
            }
        }
        let stopping = stop.load(Ordering::SeqCst);
        if stopping || last_map.elapsed() >= map_every {
            let delta = shared
                .lock()
                .ok()
                .and_then(|mut s| s.mirror.take_delta(&vehicle, searched));
            if let Some(d) = delta {
                put(&pub_map, &d);
                last_map = Instant::now();
            }
        }
        if last_liveness.elapsed() >= LIVENESS_EVERY {
            last_liveness = Instant::now();
            let prefix_len = vehicle.len() + 1;
            let alive: BTreeSet<String> = live_nodes(&vehicle)?
                .into_iter()
                .map(|n| n[prefix_len..].to_owned())
                .collect();
            tokens.retain(|stage, _| alive.contains(stage));
            for stage in &alive {
                if !tokens.contains_key(stage) {
                    let token = session
                        .liveliness()
                        .declare_token(alive_key(&prefix, &vehicle, stage))
                        .wait()
                        .map_err(zenoh_error(format!("declare the liveliness of {stage}")))?;
                    tokens.insert(stage.clone(), token);
                }
            }
            if let Ok(mut s) = shared.lock() {
                s.stages = alive.into_iter().collect();
            }
        }
        // Checked after a pass, so what the planner published before launch stopped the
        // stages (the final status and map) still goes out.
        if stopping {
            return Ok(());
        }
    }
}

/// Publishes detection `d`, and keeps it for an alert when positive, with its photo from
/// `in_hand` (its frame, still in shared memory) or else from a copy in `store`.
fn on_detection(
    d: &Detection,
    in_hand: Option<&FrameSample>,
    store: &FrameStore,
    vehicle: &str,
    publisher: &zenoh::pubsub::Publisher<'_>,
    book: &mut AlertBook,
) {
    let msg = DetectionMsg {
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
        detected_unix_ns: d.capture_timestamp_ns + d.latency_ns,
    };
    put(publisher, &msg);
    if msg.positive {
        let frame = match in_hand {
            Some(f) => Some((f.user_header(), f.payload())),
            None => store.get(d.frame_sequence),
        };
        let jpeg = frame.and_then(|(h, px)| {
            jpeg_with_tile(h, px, msg.tile)
                .map_err(|e| tracing::warn!("alert photo: {e}"))
                .ok()
        });
        book.positive(msg, jpeg);
    }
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
