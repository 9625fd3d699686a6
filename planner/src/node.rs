//! The planner stage's process code: receives detections over iceoryx2, journals and applies
//! them to the [`OnlineMission`], holds over positive ones for the ground check
//! ([`crate::ground_check`]: the simulated team or the ground station), and
//! publishes the next waypoint, map changes and the mission status; writes the mission result
//! when the mission ends.
//!
//! Recovery: on start it replays the journal, so a restarted planner resumes with the pending
//! waypoint of the planner it replaces. While it waits for a detection it sleeps on the
//! detections' event; when none came within `planner.rerequest_ms` it sends the pending
//! waypoint again (the camera re-captures the same deterministic frame), so a camera or detector
//! that died with the look in hand costs one re-request, never a lost or doubled observation.
//!
//! In a fleet (`[fleet]`) it also opens `FleetOut` and `FleetIn`: each own observation and
//! each new own claim goes out as a [`FleetOut`] (telemetry shares it with the other vehicles);
//! every [`FleetIn`] record is checked, journaled and applied once (a refused one is logged),
//! and a [`FleetKind::Resend`] from telemetry has the own observations from its sequence on
//! sent again, [`RESEND_BATCH`] at a time. Alone, no fleet service is opened.

use crate::fleet::{FleetRefused, FleetSpec};
use crate::ground_check::{self, Answer, GroundCheck};
use crate::journal::{Journal, JournalError};
use crate::online::{
    AlertStatus, LookRecord, MissionSpec, ObservationError, OnlineMission, PlannedLook, Verdict,
};
use crate::setup::{SetupError, VehicleSetup, vehicle_setup};
use messages::wire::{AlertCode, NO_CELL, ReplyCode, WAYPOINT_MISSION_OVER};
use messages::{
    AlertEvent, Command, CommandReply, Detection, FleetIn, FleetKind, FleetOut, FleetRecord,
    MapChange, MissionState, MissionStatus, PlannerCommand, SnapshotHeader, WIRE_VERSION, Waypoint,
};
use mission::grid::CellId;
use mission::result::{InFlightRates, LoopTiming, MissionEnd, MissionResult};
use mission::{MissionError, MissionFile};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use transport::{
    Ended, Flow, HeartbeatSender, Inbox, Link, Outbox, SnapshotOutbox, StageLoop, TransportError,
    run_loop, stop_flag,
};

/// Why the planner stage stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The mission file is bad.
    #[error(transparent)]
    Mission(#[from] MissionError),
    /// The mission cannot be set up.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The journal failed.
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// The journal does not replay on this mission.
    #[error("journal {path} does not replay: {source}")]
    Replay {
        /// The journal.
        path: PathBuf,
        /// Where it diverged.
        source: ObservationError,
    },
    /// The result could not be written.
    #[error("cannot write the mission result {path}: {reason}")]
    Result {
        /// The result file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl StageError {
    /// Whether a restart would meet the same error: a bad mission or set-up, a journal of
    /// another mission or that does not parse or replay, an output folder it may not write.
    pub fn is_configuration(&self) -> bool {
        match self {
            StageError::Mission(_) | StageError::Setup(_) | StageError::Replay { .. } => true,
            StageError::Journal(
                JournalError::Malformed { .. } | JournalError::OtherMission { .. },
            ) => true,
            StageError::Journal(JournalError::Io { source, .. }) => matches!(
                source.kind(),
                std::io::ErrorKind::PermissionDenied
                    | std::io::ErrorKind::ReadOnlyFilesystem
                    | std::io::ErrorKind::NotADirectory
            ),
            StageError::Transport(e) => e.is_incurable(),
            StageError::Result { .. } => false,
        }
    }
}

/// The detector's in-flight rates: the journal's looks counted against the target cell.
pub fn in_flight_rates(records: &[LookRecord], target: CellId) -> InFlightRates {
    let mut r = InFlightRates::default();
    for rec in records {
        if let LookRecord::Look { cell, detected, .. } = *rec {
            if cell == target {
                r.target_looks += 1;
                r.missed += u64::from(!detected);
            } else {
                r.empty_looks += 1;
                r.false_alarms += u64::from(detected);
            }
        }
    }
    let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    r.e_d = ratio(r.missed, r.target_looks);
    r.e_f = ratio(r.false_alarms, r.empty_looks);
    r
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn state_of(end: Option<MissionEnd>) -> MissionState {
    match end {
        None => MissionState::Running,
        Some(MissionEnd::Found) => MissionState::Found,
        Some(MissionEnd::TimeLimit) => MissionState::TimeLimit,
        Some(MissionEnd::EnergyBudget) => MissionState::EnergyBudget,
        Some(MissionEnd::Aborted) => MissionState::Aborted,
    }
}

/// The status message of `mission` now.
pub fn status(mission: &OnlineMission) -> MissionStatus {
    let clock = mission.clock();
    MissionStatus {
        looks: mission.looks(),
        time_s: clock.time_s,
        energy_j: clock.energy_j,
        searched: mission.searched(),
        version: WIRE_VERSION,
        state: state_of(mission.end()) as u32,
        cell: mission.current() as u32,
        false_alarms: mission.false_alarms(),
        found_cell: mission.found_cell().map_or(NO_CELL, |c| c as u32),
        cells: mission.grid().len() as u32,
    }
}

/// The waypoint message for `look`.
pub fn waypoint(mission: &OnlineMission, look: &PlannedLook, altitude_m: f64) -> Waypoint {
    let grid = mission.grid();
    let (x, y) = grid.centre(look.cell);
    let (fx, fy) = grid.centre(look.from);
    let (lat, lon) = grid.to_geo(x, y).unwrap_or((f64::NAN, f64::NAN));
    let kin = mission.params().kinematics;
    Waypoint {
        sequence: look.sequence,
        depart_time_ns: (look.depart_time_s * 1e9) as u64,
        x_m: x,
        y_m: y,
        from_x_m: fx,
        from_y_m: fy,
        altitude_m,
        latitude_deg: lat,
        longitude_deg: lon,
        speed_mps: kin.speed_mps,
        hover_s: kin.hover_s,
        version: WIRE_VERSION,
        cell: look.cell as u32,
        visit: look.visit,
        flags: 0,
    }
}

/// The result of `mission` as it stands (call once it has ended).
pub fn result(
    mission: &OnlineMission,
    vehicle: &str,
    records: &[LookRecord],
    target: CellId,
    card: (f64, f64),
) -> MissionResult {
    let end = mission.end().unwrap_or(MissionEnd::TimeLimit);
    let found = end == MissionEnd::Found;
    let grid = mission.grid();
    let here = mission.found_cell().unwrap_or(mission.current());
    let xy = grid.centre(here);
    let found_person = if found { found_person(records) } else { None };
    let found_by = found.then(|| mission.found_by().unwrap_or(vehicle).to_owned());
    MissionResult {
        vehicle: vehicle.to_owned(),
        planner: mission.planner_name().to_owned(),
        end,
        found,
        target_cell: target,
        found_cell: found.then_some(here),
        found_col_row: found.then(|| grid.col_row(here)),
        found_xy_m: found.then_some(xy),
        found_lat_lon: if found { grid.to_geo(xy.0, xy.1) } else { None },
        found_person,
        found_by,
        time_s: mission.clock().time_s,
        energy_j: mission.clock().energy_j,
        looks: mission.looks(),
        false_alarms: mission.false_alarms(),
        visited: mission.path().to_vec(),
        final_map: mission.belief().probabilities(),
        in_flight: in_flight_rates(records, target),
        card_e_d: card.0,
        card_e_f: card.1,
        timing: LoopTiming::default(),
    }
}

/// Where the detector saw the person in the look the ground confirmed: its strongest person's
/// ground point, from the journal.
pub fn found_person(records: &[LookRecord]) -> Option<mission::result::PersonPoint> {
    let confirmed = records.iter().find_map(|r| match *r {
        LookRecord::Verdict {
            sequence,
            verdict: Verdict::Confirmed,
            ..
        } => Some(sequence),
        _ => None,
    })?;
    records.iter().find_map(|r| match *r {
        LookRecord::Look {
            sequence, person, ..
        } if sequence == confirmed => person,
        _ => None,
    })
}

/// The look record of detection `d` of the pending look at `cell`: its yes/no, its score and
/// its strongest person's ground point.
pub fn look_record(d: &Detection, cell: CellId) -> LookRecord {
    let person = d.best_person().and_then(|b| {
        mission::result::PersonPoint::new(
            b.east_m,
            b.north_m,
            b.latitude_deg,
            b.longitude_deg,
            f64::from(b.score),
        )
    });
    LookRecord::Look {
        sequence: d.waypoint_sequence,
        cell,
        detected: d.is_positive(),
        score: Some(f64::from(d.score)),
        person,
    }
}

/// How the stage ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageExit {
    /// The mission ended and its result is written.
    MissionOver,
    /// Asked to stop (SIGINT/SIGTERM) before the mission ended.
    Stopped,
}

/// Own observations sent again per [`FleetKind::Resend`] request: telemetry asks again while
/// it is still behind, and iceoryx2 buffers 16 samples per subscriber.
pub const RESEND_BATCH: usize = 8;

/// The records answering a resend request from own observation `from` on: at most
/// [`RESEND_BATCH`] (empty alone).
pub fn resend_records(mission: &OnlineMission, from: u64) -> Vec<FleetRecord> {
    mission
        .own_observations_from(from)
        .iter()
        .take(RESEND_BATCH)
        .filter_map(|obs| mission.observation_record(obs))
        .collect()
}

/// The fleet's ports of a vehicle that flies in one.
struct FleetPorts {
    outbox: Outbox<FleetOut>,
    inbox: Inbox<FleetIn>,
}

/// The ports of the planner stage.
struct Ports {
    waypoints: Outbox<Waypoint>,
    map: Outbox<MapChange>,
    statuses: Outbox<MissionStatus>,
    alerts: Outbox<AlertEvent>,
    replies: Outbox<CommandReply>,
    snapshots: SnapshotOutbox,
    detections: Inbox<Detection>,
    commands: Inbox<Command>,
    heartbeat: HeartbeatSender,
    fleet: Option<FleetPorts>,
}

/// The planner stage's state between loop turns: the mission, its journal and the ports.
struct Stage {
    mission: OnlineMission,
    journal: Journal,
    journal_path: PathBuf,
    records: Vec<LookRecord>,
    ports: Ports,
}

impl Stage {
    /// Journals `record` (fsynced), applies it and publishes what changed.
    fn apply(&mut self, record: LookRecord) -> Result<(), StageError> {
        let cell = self.cell_of(&record);
        let p_before = cell.map(|c| self.mission.belief().p(c));
        self.journal.append(&record)?;
        self.records.push(record.clone());
        self.mission
            .replay(&record)
            .map_err(|source| StageError::Replay {
                path: self.journal_path.clone(),
                source,
            })?;
        let alert = |state: AlertCode, sequence: u64, cell: CellId| AlertEvent {
            look: sequence,
            time_s: self.mission.clock().time_s,
            version: WIRE_VERSION,
            state: state as u32,
            cell: cell as u32,
            reserved: 0,
        };
        let checks = |seq| self.mission.awaiting_verdict().map(|l| l.sequence) == Some(seq);
        match record {
            // The look called the ground team (a positive one, or under the posterior policy
            // one that pushed the cell past the check level).
            LookRecord::Look { sequence, cell, .. } if checks(sequence) => self
                .ports
                .alerts
                .send(alert(AlertCode::Open, sequence, cell))?,
            LookRecord::Verdict {
                sequence, verdict, ..
            } => {
                let state = match verdict {
                    Verdict::Confirmed => AlertCode::Confirmed,
                    Verdict::Rejected => AlertCode::Rejected,
                };
                self.ports
                    .alerts
                    .send(alert(state, sequence, cell.unwrap_or(0)))?;
            }
            LookRecord::Deferred { sequence } => {
                self.ports
                    .alerts
                    .send(alert(AlertCode::Deferred, sequence, cell.unwrap_or(0)))?
            }
            LookRecord::NewPrior { .. } => self.send_snapshot()?,
            LookRecord::Look { .. }
            | LookRecord::Stop { .. }
            | LookRecord::Fleet(_)
            | LookRecord::Claim(_) => {}
        }
        if let (Some(cell), Some(p_before)) = (cell, p_before) {
            let p_after = self.mission.belief().p(cell);
            if p_after != p_before
                || matches!(
                    record,
                    LookRecord::Look {
                        detected: false,
                        ..
                    }
                )
            {
                self.ports.map.send(MapChange {
                    waypoint_sequence: record_sequence(&record),
                    record: self.records.len() as u64,
                    p_before,
                    p_after,
                    searched: self.mission.searched(),
                    version: WIRE_VERSION,
                    cell: cell as u32,
                })?;
            }
        }
        self.ports.statuses.send(status(&self.mission))?;
        self.share()
    }

    /// Sends the own observations not sent yet and the own claim when it changed (in a fleet).
    fn share(&mut self) -> Result<(), StageError> {
        for obs in self.mission.take_unsent_observations() {
            self.send_fleet(self.mission.observation_record(&obs))?;
        }
        if let Some(cells) = self.mission.take_claim() {
            self.send_fleet(self.mission.claim_record(&cells))?;
        }
        Ok(())
    }

    /// After the journal's replay: the own observations replayed count as sent except the
    /// last [`RESEND_BATCH`], which go out again (repeats the others recognise), so telemetry
    /// learns where the sequence stands and asks for any gap; then the own claim.
    fn share_after_restart(&mut self) -> Result<(), StageError> {
        let replayed = self.mission.take_unsent_observations();
        let last = replayed.len().saturating_sub(RESEND_BATCH);
        for obs in &replayed[last..] {
            self.send_fleet(self.mission.observation_record(obs))?;
        }
        self.share()
    }

    /// Sends `record` to telemetry on `FleetOut` (nothing alone or without a record).
    fn send_fleet(&self, record: Option<FleetRecord>) -> Result<(), StageError> {
        if let (Some(fleet), Some(r)) = (&self.ports.fleet, record) {
            fleet.outbox.send(FleetOut(r))?;
        }
        Ok(())
    }

    /// Takes the fleet's records that arrived: a resend request is answered, another
    /// vehicle's record is journaled and applied once, a refused one is logged (at debug level
    /// once this mission is over: the others fly on and their looks keep coming).
    fn take_fleet(&mut self) -> Result<(), StageError> {
        let Some(fleet) = &self.ports.fleet else {
            return Ok(());
        };
        for FleetIn(r) in fleet.inbox.drain()? {
            if r.kind == FleetKind::Resend as u32 {
                self.resend(r.sequence)?;
                continue;
            }
            match self.mission.fleet_record(&r) {
                Ok(Some(record)) => self.apply(record)?,
                Ok(None) => {}
                Err(ended @ FleetRefused::Ended { .. }) => tracing::debug!("{ended}"),
                Err(refused) => tracing::warn!("refused fleet record: {refused}"),
            }
        }
        Ok(())
    }

    /// Sends the own observations from sequence `from` on again (at most [`RESEND_BATCH`]),
    /// and the own claim.
    fn resend(&self, from: u64) -> Result<(), StageError> {
        for r in resend_records(&self.mission, from) {
            self.send_fleet(Some(r))?;
        }
        self.send_claim()
    }

    /// Sends the own claim as it stands (in a fleet).
    fn send_claim(&self) -> Result<(), StageError> {
        self.send_fleet(self.mission.claim_record(&self.mission.claim()))
    }

    /// The cell a record is about: the look's (a verdict's look was photographed as the
    /// `sequence`-th entry of the path).
    fn cell_of(&self, record: &LookRecord) -> Option<CellId> {
        match *record {
            LookRecord::Look { cell, .. } => Some(cell),
            LookRecord::Verdict { sequence, .. } | LookRecord::Deferred { sequence } => {
                let index = usize::try_from(sequence).ok()?.checked_sub(1)?;
                self.mission.path().get(index).copied()
            }
            LookRecord::Fleet(ref obs) => Some(obs.cell),
            LookRecord::Stop { .. } | LookRecord::NewPrior { .. } | LookRecord::Claim(_) => None,
        }
    }

    /// Publishes the whole map and the path flown.
    fn send_snapshot(&self) -> Result<(), TransportError> {
        let map = self.mission.belief().probabilities();
        let path = self.mission.path();
        let mut payload = Vec::with_capacity(map.len() * 8 + path.len() * 4);
        for p in &map {
            payload.extend_from_slice(&p.to_le_bytes());
        }
        for &c in path {
            payload.extend_from_slice(&(c as u32).to_le_bytes());
        }
        self.ports.snapshots.send(
            SnapshotHeader {
                looks: self.mission.looks(),
                records: self.records.len() as u64,
                searched: self.mission.searched(),
                version: WIRE_VERSION,
                cells: map.len() as u32,
                path_len: path.len() as u32,
                reserved: 0,
            },
            &payload,
        )
    }

    /// Publishes the map, every open alert, the status and the own claim again (telemetry
    /// (re)joined).
    fn sync(&self) -> Result<(), StageError> {
        self.send_snapshot()?;
        for (look, status) in self.mission.open_alerts() {
            let state = match status {
                AlertStatus::Open => AlertCode::Open,
                AlertStatus::Deferred => AlertCode::Deferred,
            };
            self.ports.alerts.send(AlertEvent {
                look: look.sequence,
                time_s: self.mission.clock().time_s,
                version: WIRE_VERSION,
                state: state as u32,
                cell: look.cell as u32,
                reserved: 0,
            })?;
        }
        self.ports.statuses.send(status(&self.mission))?;
        self.send_claim()
    }

    /// Takes one ground command: applies it once (journaled), or refuses it; replies.
    fn command(&mut self, c: &Command) -> Result<(), StageError> {
        let reply = |outcome, reason: &str| CommandReply::new(c.id, outcome, reason);
        let answer = match PlannerCommand::try_from(c) {
            Err(bad) => reply(ReplyCode::Refused, &bad.to_string()),
            Ok(PlannerCommand::Sync) => {
                self.sync()?;
                return Ok(());
            }
            Ok(PlannerCommand::Ground(command)) => {
                match self.mission.command_record(c.id, &command) {
                    Ok(Some(record)) => {
                        tracing::info!("ground command {}: {command:?}", c.id);
                        self.apply(record)?;
                        reply(ReplyCode::Applied, "")
                    }
                    Ok(None) => reply(ReplyCode::Duplicate, "applied before"),
                    Err(refused) => {
                        tracing::warn!("ground command {} refused: {refused}", c.id);
                        reply(ReplyCode::Refused, &refused.to_string())
                    }
                }
            }
        };
        self.ports.replies.send(answer)?;
        Ok(())
    }
}

fn record_sequence(record: &LookRecord) -> u64 {
    match *record {
        LookRecord::Look { sequence, .. }
        | LookRecord::Verdict { sequence, .. }
        | LookRecord::Deferred { sequence } => sequence,
        LookRecord::Stop { .. }
        | LookRecord::NewPrior { .. }
        | LookRecord::Fleet(_)
        | LookRecord::Claim(_) => 0,
    }
}

/// Runs the planner stage for the mission file at `mission_path` until the mission ends or
/// the process is asked to stop.
pub fn run(mission_path: &Path) -> Result<StageExit, StageError> {
    // Before any port is opened: a stop request while the ports are being created is seen
    // by the loop, instead of killing the process half-way through creating a service.
    let stop = stop_flag()?;
    let mission_file = MissionFile::load(mission_path)?;
    let VehicleSetup {
        spec,
        target,
        card,
        fingerprint,
        fleet,
    } = vehicle_setup(&mission_file)?;
    let mut stage = Stage::open(&mission_file, spec, fleet, &fingerprint)?;
    // A telemetry stage already running learns the state of a (re)started planner.
    stage.sync()?;
    stage.share_after_restart()?;
    let mut flight = Flight {
        stage,
        ground: ground_check::for_mission(&mission_file, target),
        requests: Requests::new(&mission_file),
        hold_left: None,
        mission_file,
        target,
        card: (card.e_d, card.e_f),
    };
    Ok(match run_loop(&mut flight, &stop)? {
        Ended::Done => StageExit::MissionOver,
        Ended::Stopped => StageExit::Stopped,
    })
}

/// The planner stage as the transport's loop drives it: the stage, the ground check, the
/// waypoint requests, and how long the ground check still lets the drone hold.
struct Flight {
    stage: Stage,
    ground: Box<dyn GroundCheck>,
    requests: Requests,
    hold_left: Option<Duration>,
    mission_file: MissionFile,
    /// The simulated world's target cell, for the result.
    target: CellId,
    /// The card's (e_d, e_f), for the result.
    card: (f64, f64),
}

impl StageLoop for Flight {
    type Error = StageError;

    /// Commands wake the planner through the detections' listener (one shared event).
    fn wait(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.stage.ports.detections.wait(timeout)
    }

    /// While holding, until the ground check's next look at its answer; else until the
    /// pending waypoint's re-request is due.
    fn timeout(&self) -> Duration {
        match self.hold_left {
            Some(left) => left.clamp(Duration::from_millis(1), Duration::from_millis(200)),
            None => self.requests.timeout(),
        }
    }

    fn heartbeat(&mut self) -> Option<&mut HeartbeatSender> {
        Some(&mut self.stage.ports.heartbeat)
    }

    /// Applies commands and detections until the mission needs to wait: for the ground's
    /// word over a positive look, or for the pending look's detection.
    fn turn(&mut self) -> Result<Flow, StageError> {
        let stage = &mut self.stage;
        loop {
            for c in stage.ports.commands.drain()? {
                stage.command(&c)?;
            }
            stage.take_fleet()?;
            if stage.mission.end().is_some() {
                let timing = LoopTiming::from_samples(&self.requests.samples);
                stage.finish(&self.mission_file, self.target, self.card, timing)?;
                return Ok(Flow::Done);
            }
            self.hold_left = None;
            if let Some(look) = stage.mission.awaiting_verdict() {
                match stage.hold(&look, self.ground.as_mut())? {
                    Some(left) => {
                        self.hold_left = Some(left);
                        return Ok(Flow::Continue);
                    }
                    None => continue,
                }
            }
            let Some(look) = stage.mission.pending() else {
                return Ok(Flow::Continue);
            };
            if stage.take_detections(&mut self.requests)? {
                continue;
            }
            self.requests.send_if_due(stage, &look)?;
            return Ok(Flow::Continue);
        }
    }
}

/// The waypoint requests of the flight: when the pending look's waypoint was sent, and the
/// loop's timing per look (frame captured → next waypoint sent, and the detector's share).
struct Requests {
    rerequest: Duration,
    altitude_m: f64,
    /// The camera's clock speed (0: as fast as the loop allows).
    time_scale: f64,
    /// The pending look's sequence, when its waypoint was last sent, and how long to wait
    /// for its detection before sending it again.
    last_sent: Option<(u64, Instant, Duration)>,
    timed: Option<(u64, u64)>,
    samples: Vec<(u64, u64)>,
}

impl Requests {
    fn new(mission: &MissionFile) -> Requests {
        Requests {
            rerequest: Duration::from_millis(mission.planner.rerequest_ms),
            altitude_m: mission.area.altitude_m,
            time_scale: mission.camera.time_scale,
            last_sent: None,
            timed: None,
            samples: Vec::new(),
        }
    }

    /// How long to wait for the detection of `w` before sending it again: the wall time
    /// the camera takes to fly and hover there at its clock speed, plus `rerequest_ms`.
    fn patience(&self, w: &Waypoint) -> Duration {
        w.flight_wall_time(self.time_scale) + self.rerequest
    }

    /// Sends `look`'s waypoint the first time, and again once its [`Requests::patience`]
    /// passed without its detection (the camera re-captures the same frame).
    fn send_if_due(&mut self, stage: &Stage, look: &PlannedLook) -> Result<(), StageError> {
        if let Some((seq, at, patience)) = self.last_sent {
            if seq == look.sequence {
                if at.elapsed() < patience {
                    return Ok(());
                }
                tracing::warn!(
                    "no detection for look {} within {} ms: sending its waypoint again",
                    look.sequence,
                    patience.as_millis()
                );
            }
        }
        let w = waypoint(&stage.mission, look, self.altitude_m);
        stage.ports.waypoints.send(w)?;
        if let Some((captured, detector_ns)) = self.timed.take() {
            self.samples
                .push((wall_ns().saturating_sub(captured), detector_ns));
        }
        self.last_sent = Some((look.sequence, Instant::now(), self.patience(&w)));
        Ok(())
    }

    /// How long to sleep on the detections' event: until the re-request is due, at most 200 ms.
    fn timeout(&self) -> Duration {
        let left = self.last_sent.map_or(self.rerequest, |(_, at, patience)| {
            patience.saturating_sub(at.elapsed())
        });
        left.min(Duration::from_millis(200))
            .max(Duration::from_millis(1))
    }
}

impl Stage {
    /// Opens the journal (a torn last line is dropped, the rest replayed), the mission and
    /// the stage's ports.
    fn open(
        mission_file: &MissionFile,
        spec: MissionSpec,
        fleet: Option<FleetSpec>,
        fingerprint: &str,
    ) -> Result<Stage, StageError> {
        let journal_path = mission_file.output.journal();
        let (journal, recovered) = Journal::open(&journal_path, fingerprint)?;
        if recovered.dropped_tail_bytes > 0 {
            tracing::warn!(
                "journal: dropped a torn last line of {} bytes (never acknowledged); its look will be asked for again",
                recovered.dropped_tail_bytes
            );
        }
        let mut mission = OnlineMission::new(spec).map_err(SetupError::from)?;
        if let Some(fleet) = fleet {
            mission = mission.with_fleet(fleet);
        }
        for record in &recovered.records {
            mission
                .replay(record)
                .map_err(|source| StageError::Replay {
                    path: journal_path.clone(),
                    source,
                })?;
        }
        if !recovered.records.is_empty() {
            tracing::info!(
                "resumed from the journal: {} looks applied, at t = {:.0} s",
                mission.looks(),
                mission.clock().time_s
            );
        }
        let link = Link::open(&mission_file.vehicle, "planner")?;
        let cells = mission.grid().len();
        let ports = Ports {
            waypoints: link.outbox::<Waypoint>()?,
            map: link.outbox::<MapChange>()?,
            statuses: link.outbox::<MissionStatus>()?,
            alerts: link.outbox::<AlertEvent>()?,
            replies: link.outbox::<CommandReply>()?,
            snapshots: link.snapshot_outbox(cells * 12)?,
            detections: link.inbox::<Detection>()?,
            // Commands wake the planner through the detections' listener (one shared event).
            commands: link.inbox_unwoken::<Command>()?,
            heartbeat: HeartbeatSender::open(&link)?,
            fleet: match mission.fleet() {
                // Fleet records wake the planner through the detections' listener too.
                Some(_) => Some(FleetPorts {
                    outbox: link.outbox::<FleetOut>()?,
                    inbox: link.inbox_unwoken::<FleetIn>()?,
                }),
                None => None,
            },
        };
        Ok(Stage {
            mission,
            journal,
            journal_path,
            records: recovered.records,
            ports,
        })
    }

    /// Holds over the positive `look` as the ground check says: applies its verdict, or gives
    /// up holding (deferred), or returns how long the check still waits for the ground's word.
    fn hold(
        &mut self,
        look: &PlannedLook,
        ground: &mut dyn GroundCheck,
    ) -> Result<Option<Duration>, StageError> {
        match ground.answer(look) {
            Answer::Verdict(verdict) => {
                tracing::info!(
                    "ground check of look {} at cell {}: {verdict:?}",
                    look.sequence,
                    look.cell
                );
                self.apply(LookRecord::Verdict {
                    sequence: look.sequence,
                    verdict,
                    command: None,
                })?;
            }
            Answer::Defer => {
                tracing::warn!(
                    "no word from the ground on look {} in time: searching on, the alert stays open",
                    look.sequence
                );
                self.apply(LookRecord::Deferred {
                    sequence: look.sequence,
                })?;
            }
            Answer::Wait(left) => {
                // Detections that arrive meanwhile are resends of the held look: drop them.
                self.ports.detections.drain()?;
                return Ok(Some(left));
            }
        }
        Ok(None)
    }

    /// Applies the detections that arrived: the pending look's is journaled and applied, a
    /// repeat is ignored, anything else is refused and logged. True when a look was applied.
    fn take_detections(&mut self, requests: &mut Requests) -> Result<bool, StageError> {
        let mut applied = false;
        for d in self.ports.detections.drain()? {
            if d.version != WIRE_VERSION {
                tracing::warn!(
                    "refused detection of frame {}: wire version {} (expected {WIRE_VERSION})",
                    d.frame_sequence,
                    d.version
                );
                continue;
            }
            let cell = d.cell as CellId;
            match self.mission.check(d.waypoint_sequence, cell) {
                Ok(false) => {}
                Ok(true) => {
                    self.apply(look_record(&d, cell))?;
                    requests.timed = Some((d.capture_timestamp_ns, d.latency_ns));
                    applied = true;
                }
                Err(e) => tracing::warn!("refused detection of frame {}: {e}", d.frame_sequence),
            }
        }
        Ok(applied)
    }

    /// Writes the result, publishes the last status and the hold (or return-home) waypoint.
    fn finish(
        &self,
        mission_file: &MissionFile,
        target: CellId,
        card: (f64, f64),
        timing: LoopTiming,
    ) -> Result<(), StageError> {
        let mission = &self.mission;
        let mut res = result(mission, &mission_file.vehicle, &self.records, target, card);
        res.timing = timing;
        write_result(&mission_file.output.result(), &res)?;
        self.ports.statuses.send(status(mission))?;
        let here = mission.current();
        let goal = if mission.returns_home() {
            mission.start()
        } else {
            here
        };
        let hold = PlannedLook {
            sequence: mission.looks() + 1,
            cell: goal,
            from: here,
            visit: 0,
            depart_time_s: mission.clock().time_s,
        };
        let mut over = waypoint(mission, &hold, mission_file.area.altitude_m);
        over.flags = WAYPOINT_MISSION_OVER;
        self.ports.waypoints.send(over)?;
        Ok(())
    }
}

fn write_result(path: &Path, result: &MissionResult) -> Result<(), StageError> {
    let bad = |reason: String| StageError::Result {
        path: path.to_owned(),
        reason,
    };
    let text = serde_json::to_string_pretty(result).map_err(|e| bad(e.to_string()))?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| bad(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| bad(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn requests(time_scale: f64) -> Requests {
        Requests {
            rerequest: Duration::from_millis(500),
            altitude_m: 60.0,
            time_scale,
            last_sent: None,
            timed: None,
            samples: Vec::new(),
        }
    }

    /// A 100 m leg at 20 m/s with 3 s of hover: 8 s of mission time.
    fn leg() -> Waypoint {
        Waypoint {
            x_m: 100.0,
            speed_mps: 20.0,
            hover_s: 3.0,
            ..Waypoint::default()
        }
    }

    #[test]
    fn a_waypoint_is_sent_again_only_after_the_look_could_have_been_flown() {
        // At time scale 10 the camera takes 0.8 s to fly and hover: the planner waits that
        // plus its 500 ms before sending again (it once re-sent 34 times in 96 looks).
        assert_eq!(requests(10.0).patience(&leg()), Duration::from_millis(1300));
        assert_eq!(requests(1.0).patience(&leg()), Duration::from_millis(8500));
        // As fast as the loop allows: only the re-request time.
        assert_eq!(requests(0.0).patience(&leg()), Duration::from_millis(500));
        let mut r = requests(10.0);
        r.last_sent = Some((1, Instant::now(), r.patience(&leg())));
        assert_eq!(
            r.timeout(),
            Duration::from_millis(200),
            "sleeps in steps of 200 ms"
        );
        r.last_sent = Some((
            1,
            Instant::now() - Duration::from_millis(1250),
            r.patience(&leg()),
        ));
        assert!(
            r.timeout() <= Duration::from_millis(50),
            "{:?}",
            r.timeout()
        );
    }

    #[test]
    fn the_confirmed_looks_person_is_where_the_result_says_it_was_seen() {
        let mut d = Detection {
            waypoint_sequence: 2,
            score: 0.75,
            positive: 1,
            person_count: 1,
            ..Detection::default()
        };
        d.persons[0] = messages::PersonBox {
            east_m: 120.5,
            north_m: 88.0,
            latitude_deg: f64::NAN,
            longitude_deg: f64::NAN,
            score: 0.75,
            ..messages::PersonBox::default()
        };
        let look = look_record(&d, 9);
        let LookRecord::Look {
            score,
            person,
            detected,
            ..
        } = look
        else {
            panic!("a look record");
        };
        assert_eq!((score, detected), (Some(0.75), true));
        let seen = person.expect("a ground point");
        assert_eq!(
            (seen.east_m, seen.north_m, seen.latitude_deg),
            (120.5, 88.0, None)
        );
        let empty = look_record(&Detection::default(), 3);
        assert!(matches!(empty, LookRecord::Look { person: None, .. }));
        let verdict = |verdict| LookRecord::Verdict {
            sequence: 2,
            verdict,
            command: None,
        };
        assert_eq!(
            found_person(&[look.clone(), verdict(Verdict::Rejected)]),
            None
        );
        assert_eq!(
            found_person(&[look, verdict(Verdict::Confirmed)]),
            Some(seen)
        );
    }
}
