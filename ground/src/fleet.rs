//! The ground station's picture of the fleet, built from the vehicles' zenoh messages: per
//! vehicle the grid and map, the flown path, status, pose, alerts, stage liveliness and the
//! answers to its commands; and the commands it has sent and still waits for.
//!
//! Vehicles that search one probability map together say so in their fleet messages
//! ([`FleetMsg`], on `fleet-obs` and `fleet-claim`): the picture groups them by the search's
//! fingerprint ([`Fleet::searches`]; a vehicle that sends none is on its own), keeps each
//! one's latest claim until the next replaces it or the vehicle goes quiet
//! ([`VehicleState::active_claim`]), counts the observations it shared, and sends a
//! fleet-wide command as one command per vehicle ([`Fleet::search_command`]).
//!
//! This is the domain part: no I/O. The zenoh side ([`crate::link`]) feeds it
//! [`GroundEvent`]s; the web page, the status line, the JSON log and the MCAP recorder read it.

use crate::health::LinkHealth;
use base64::Engine;
use groundlink::unix_ms;
use groundlink::wire::{
    AlertMsg, CatchUp, CommandKind, CommandMsg, DetectionMsg, FleetMsg, FleetMsgKind, GridInfo,
    MapDelta, MissionState, PoseMsg, PriorMsg, ReplyMsg, StatusMsg, WaypointMsg,
    ZENOH_WIRE_VERSION,
};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

/// Replies kept per vehicle for display.
pub const REPLIES_KEPT: usize = 20;

/// How long a vehicle's claim stands after the vehicle was last heard, by default: the
/// vehicles' own default (`fleet.claim_ttl_s` of the mission file, 60 s), so that the page
/// shows the claims the planners still plan around.
pub const CLAIM_TTL: Duration = Duration::from_secs(60);

/// One thing a ground station learnt.
// A catch-up is much larger than the other events, but rare and moved once: not worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "kebab-case")]
pub enum GroundEvent {
    /// A pose.
    Pose(PoseMsg),
    /// A status.
    Status(StatusMsg),
    /// A detection.
    Detection(DetectionMsg),
    /// An alert opened or closed.
    Alert(AlertMsg),
    /// A map delta.
    Map(MapDelta),
    /// A waypoint sent.
    Waypoint(WaypointMsg),
    /// A reply to a command.
    Reply(ReplyMsg),
    /// A stage appeared or disappeared.
    Stage {
        /// The vehicle.
        vehicle: String,
        /// The stage.
        stage: String,
        /// Alive now.
        alive: bool,
    },
    /// A whole state (after connecting, reconnecting or a gap).
    CatchUp(CatchUp),
    /// A fleet message: an observation shared with the other vehicles of its search, or its
    /// claim (checked by [`crate::link`] against its key before it gets here).
    Fleet(FleetMsg),
}

impl GroundEvent {
    /// The vehicle the event is about.
    pub fn vehicle(&self) -> &str {
        match self {
            GroundEvent::Pose(m) => &m.vehicle,
            GroundEvent::Status(m) => &m.vehicle,
            GroundEvent::Detection(m) => &m.vehicle,
            GroundEvent::Alert(m) => &m.vehicle,
            GroundEvent::Map(m) => &m.vehicle,
            GroundEvent::Waypoint(m) => &m.vehicle,
            GroundEvent::Reply(m) => &m.vehicle,
            GroundEvent::Stage { vehicle, .. } => vehicle,
            GroundEvent::CatchUp(m) => &m.vehicle,
            GroundEvent::Fleet(m) => &m.vehicle,
        }
    }
}

/// Why a catch-up could not be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CatchUpError {
    /// Another version of the messages.
    #[error(
        "catch-up of {vehicle} has wire version {got}, this ground station reads {ZENOH_WIRE_VERSION}"
    )]
    Version {
        /// The vehicle.
        vehicle: String,
        /// Its version.
        got: u32,
    },
    /// The map does not decode or does not fit the grid.
    #[error("catch-up of {vehicle}: {reason}")]
    BadMap {
        /// The vehicle.
        vehicle: String,
        /// What is wrong.
        reason: String,
    },
}

/// What the ground knows of one vehicle.
#[derive(Clone, Debug, Default, Serialize)]
pub struct VehicleState {
    /// The vehicle.
    pub vehicle: String,
    /// Its grid, once caught up.
    pub grid: Option<GridInfo>,
    /// The probability map, one value per cell (empty before the first catch-up).
    #[serde(skip)]
    pub map: Vec<f64>,
    /// Version of `map`.
    pub map_version: u64,
    /// Cells photographed, in order.
    pub path: Vec<u32>,
    /// Latest status.
    pub status: Option<StatusMsg>,
    /// Latest pose.
    pub pose: Option<PoseMsg>,
    /// Where the drone flies now.
    pub next: Option<WaypointMsg>,
    /// Alerts by look, open and closed.
    pub alerts: BTreeMap<u64, AlertMsg>,
    /// Stages and whether each is alive.
    pub stages: BTreeMap<String, bool>,
    /// Latest replies to commands, newest last.
    pub replies: Vec<ReplyMsg>,
    /// Latest detection.
    pub last_detection: Option<DetectionMsg>,
    /// The map misses deltas (or was never received): a catch-up is due.
    pub needs_catch_up: bool,
    /// When the station last heard from the vehicle (any message, a stage appearing, a
    /// catch-up), Unix milliseconds; `None` before it was ever heard.
    pub last_heard_unix_ms: Option<u64>,
    /// The fingerprint (16 lower-case hex digits) of the search the vehicle flies with
    /// others, from its latest fleet message; `None` for a vehicle on its own.
    pub search: Option<String>,
    /// Looks the vehicle shared with its search (distinct sequence numbers on `fleet-obs`).
    pub fleet_looks: u64,
    /// Observations of every kind it shared (looks, rejections, confirmations).
    pub fleet_observations: u64,
    /// Its shared observation with the highest sequence number.
    pub last_observation: Option<FleetMsg>,
    /// Its latest claim, lapsed or not (see [`VehicleState::active_claim`]; the JSON API
    /// shows only a standing one).
    #[serde(skip)]
    pub claim: Option<Claim>,
    /// The sequence numbers of its observations heard, so that a repeat counts once.
    #[serde(skip)]
    observation_seqs: BTreeSet<u64>,
}

/// The cells a vehicle plans to photograph next, as its latest `fleet-claim` said.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Claim {
    /// The cells, in the order the vehicle plans them (at most 16).
    pub cells: Vec<u32>,
    /// The vehicle's mission clock when it made the claim, seconds.
    pub time_s: f64,
    /// When the station received it, Unix milliseconds.
    pub heard_unix_ms: u64,
}

impl VehicleState {
    fn new(vehicle: &str) -> VehicleState {
        VehicleState {
            vehicle: vehicle.to_owned(),
            needs_catch_up: true,
            ..VehicleState::default()
        }
    }

    /// The mission state last heard.
    pub fn state(&self) -> Option<MissionState> {
        self.status.as_ref().map(|s| s.state)
    }

    /// Whether the vehicle may still be searching: no status yet, or a running mission.
    pub fn searching(&self) -> bool {
        self.state().is_none_or(|s| s == MissionState::Running)
    }

    /// Whether the station holds the whole map on the vehicle's grid.
    pub fn has_map(&self) -> bool {
        self.grid
            .as_ref()
            .is_some_and(|g| g.cols * g.rows == self.map.len() && !self.map.is_empty())
    }

    /// The vehicle's claim while it stands at `now_unix_ms`: as the planners do, a claim
    /// lapses once its vehicle has been quiet (nothing heard) for longer than `ttl`, and is
    /// dropped when its mission has ended.
    pub fn active_claim(&self, now_unix_ms: u64, ttl: Duration) -> Option<&Claim> {
        let heard = self.last_heard_unix_ms?;
        let quiet_ms = now_unix_ms.saturating_sub(heard);
        let ttl_ms = u64::try_from(ttl.as_millis()).unwrap_or(u64::MAX);
        self.claim
            .as_ref()
            .filter(|_| self.searching() && quiet_ms <= ttl_ms)
    }

    /// Alerts the ground still has to answer, oldest first.
    pub fn open_alerts(&self) -> impl Iterator<Item = &AlertMsg> {
        self.alerts.values().filter(|a| a.state.is_open())
    }

    /// The photo of the alert of `look`, decoded from base64.
    pub fn alert_jpeg(&self, look: u64) -> Option<Vec<u8>> {
        let b64 = self.alerts.get(&look)?.jpeg_base64.as_ref()?;
        base64::engine::general_purpose::STANDARD.decode(b64).ok()
    }

    /// Follows the path from the statuses (one per record, in order): a status with one more
    /// look than the path adds the drone's cell; a status further ahead means messages were
    /// missed, and a catch-up is due.
    fn follow_path(&mut self, looks: u64, cell: u32) {
        let have = self.path.len() as u64;
        if looks == have + 1 {
            self.path.push(cell);
        } else if looks > have + 1 {
            self.needs_catch_up = true;
        }
    }

    /// Takes a fleet message heard at `now_unix_ms`: the vehicle's search (a vehicle that moves
    /// to another search starts afresh there), its claim replaced, or an observation counted
    /// once by its sequence number.
    fn apply_fleet(&mut self, m: &FleetMsg, now_unix_ms: u64) {
        let search = m.search.to_ascii_lowercase();
        if self.search.as_deref() != Some(search.as_str()) {
            self.search = Some(search);
            self.fleet_looks = 0;
            self.fleet_observations = 0;
            self.last_observation = None;
            self.claim = None;
            self.observation_seqs.clear();
        }
        if m.kind == FleetMsgKind::Claim {
            self.claim = Some(Claim {
                cells: m.cells.clone(),
                time_s: m.time_s,
                heard_unix_ms: now_unix_ms,
            });
            return;
        }
        if !self.observation_seqs.insert(m.seq) {
            return;
        }
        self.fleet_observations += 1;
        if m.kind == FleetMsgKind::Look {
            self.fleet_looks += 1;
        }
        if self.last_observation.as_ref().is_none_or(|o| m.seq > o.seq) {
            self.last_observation = Some(m.clone());
        }
    }

    fn apply_map(&mut self, delta: &MapDelta) {
        if self.needs_catch_up || delta.base_version != self.map_version {
            self.needs_catch_up = true;
            return;
        }
        if delta.scale != 1.0 {
            for p in &mut self.map {
                *p *= delta.scale;
            }
        }
        for &(cell, p) in &delta.cells {
            match self.map.get_mut(cell as usize) {
                Some(slot) => *slot = p,
                None => {
                    self.needs_catch_up = true;
                    return;
                }
            }
        }
        self.map_version = delta.version;
    }

    fn apply_catch_up(&mut self, c: &CatchUp) -> Result<(), CatchUpError> {
        if c.wire_version != ZENOH_WIRE_VERSION {
            return Err(CatchUpError::Version {
                vehicle: c.vehicle.clone(),
                got: c.wire_version,
            });
        }
        let bad = |reason: String| CatchUpError::BadMap {
            vehicle: c.vehicle.clone(),
            reason,
        };
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(&c.map_f32_base64)
            .map_err(|e| bad(format!("map is not base64: {e}")))?;
        let cells = c.grid.cols * c.grid.rows;
        if bytes.len() != cells * 4 {
            return Err(bad(format!(
                "map holds {} bytes, the grid of {cells} cells needs {}",
                bytes.len(),
                cells * 4
            )));
        }
        self.map = bytes
            .chunks_exact(4)
            .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .collect();
        self.grid = Some(c.grid.clone());
        self.map_version = c.map_version;
        self.path = c.path.clone();
        if c.status.is_some() {
            self.status = c.status.clone();
        }
        if c.pose.is_some() {
            self.pose = c.pose.clone();
        }
        self.next = c.next.clone();
        // Open here but not in the vehicle's list: it was answered while we were away, and
        // its closing message was missed; the vehicle's list is the truth.
        self.alerts
            .retain(|look, a| !a.state.is_open() || c.alerts.iter().any(|o| o.look == *look));
        for a in &c.alerts {
            self.alerts.insert(a.look, a.clone());
        }
        for s in &c.stages {
            self.stages.insert(s.clone(), true);
        }
        self.needs_catch_up = false;
        Ok(())
    }
}

/// A command sent and not yet answered.
#[derive(Clone, Debug, PartialEq)]
pub struct PendingCommand {
    /// The vehicle.
    pub vehicle: String,
    /// The command, resent as is.
    pub command: CommandMsg,
}

/// Why a command for a whole search cannot go out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SearchCommandError {
    /// The search is not named by its fingerprint.
    #[error("{0:?} is not a search fingerprint: it is 16 hex digits")]
    BadFingerprint(String),
    /// No vehicle of that search has been heard.
    #[error("unknown search {0}: no vehicle of it has been heard")]
    UnknownSearch(String),
    /// Every vehicle of the search has ended its mission.
    #[error("search {search} has no vehicle still searching ({ended} ended their mission)")]
    NoVehicles {
        /// The search.
        search: String,
        /// Its vehicles heard, all ended.
        ended: usize,
    },
    /// A verdict answers one vehicle's alert, not a search.
    #[error("a {kind} answers one vehicle's alert: send it to that vehicle")]
    NotFleetWide {
        /// The kind asked, as the wire spells it.
        kind: &'static str,
    },
}

/// A search's fingerprint as the picture keeps it (16 lower-case hex digits), or why not.
pub fn search_fingerprint(text: &str) -> Result<String, SearchCommandError> {
    if text.len() == 16 && text.bytes().all(|b| b.is_ascii_hexdigit()) {
        Ok(text.to_ascii_lowercase())
    } else {
        Err(SearchCommandError::BadFingerprint(text.to_owned()))
    }
}

/// The ground station's whole picture.
#[derive(Debug)]
pub struct Fleet {
    /// Vehicles by id.
    pub vehicles: BTreeMap<String, VehicleState>,
    /// Commands sent and not yet answered, by id.
    pub pending: BTreeMap<u64, PendingCommand>,
    /// The station's link: peers, refusals.
    pub link: LinkHealth,
    /// How long a claim stands after its vehicle was last heard ([`CLAIM_TTL`] by default).
    pub claim_ttl: Duration,
    next_id: u64,
    station: String,
}

impl Default for Fleet {
    fn default() -> Fleet {
        Fleet {
            vehicles: BTreeMap::new(),
            pending: BTreeMap::new(),
            link: LinkHealth::default(),
            claim_ttl: CLAIM_TTL,
            next_id: 0,
            station: String::new(),
        }
    }
}

impl Fleet {
    /// An empty picture for the ground station named `station` (it signs its commands).
    pub fn new(station: &str) -> Fleet {
        // Ids start from the clock so that a restarted station does not reuse its old ids.
        Fleet {
            next_id: unix_ms() << 12,
            station: station.to_owned(),
            ..Fleet::default()
        }
    }

    /// The searches flown by several vehicles: each fingerprint with its vehicles, by id
    /// (a vehicle that sent no fleet message is in none).
    pub fn searches(&self) -> BTreeMap<&str, Vec<&VehicleState>> {
        let mut out: BTreeMap<&str, Vec<&VehicleState>> = BTreeMap::new();
        for v in self.vehicles.values() {
            if let Some(s) = &v.search {
                out.entry(s.as_str()).or_default().push(v);
            }
        }
        out
    }

    /// The vehicles of `search` (a fingerprint as [`search_fingerprint`] gives it), by id.
    pub fn search_vehicles<'f>(
        &'f self,
        search: &'f str,
    ) -> impl Iterator<Item = &'f VehicleState> + 'f {
        self.vehicles
            .values()
            .filter(move |v| v.search.as_deref() == Some(search))
    }

    /// The search's map: the one of its vehicle heard most recently that holds a whole map
    /// (each vehicle's map already takes in the whole fleet's looks).
    pub fn search_map_vehicle<'f>(&'f self, search: &'f str) -> Option<&'f VehicleState> {
        self.search_vehicles(search)
            .filter(|v| v.has_map())
            .max_by_key(|v| v.last_heard_unix_ms)
    }

    /// A command for every vehicle of `search` still searching, each its own command
    /// ([`Fleet::command`]: pending, resent until that vehicle answers), by vehicle id. Only
    /// what a whole search can be asked (abort, return home, a new prior); refused for an
    /// unknown search or one with no vehicle still searching.
    pub fn search_command(
        &mut self,
        search: &str,
        kind: CommandKind,
        prior: Option<PriorMsg>,
    ) -> Result<Vec<(String, CommandMsg)>, SearchCommandError> {
        let search = search_fingerprint(search)?;
        if matches!(kind, CommandKind::Confirm | CommandKind::Reject) {
            return Err(SearchCommandError::NotFleetWide { kind: kind.name() });
        }
        let members: Vec<&VehicleState> = self.search_vehicles(&search).collect();
        if members.is_empty() {
            return Err(SearchCommandError::UnknownSearch(search));
        }
        let targets: Vec<String> = members
            .iter()
            .filter(|v| v.searching())
            .map(|v| v.vehicle.clone())
            .collect();
        if targets.is_empty() {
            let ended = members.len();
            return Err(SearchCommandError::NoVehicles { search, ended });
        }
        Ok(targets
            .into_iter()
            .map(|v| {
                let c = self.command(&v, kind, None, prior.clone());
                (v, c)
            })
            .collect())
    }

    /// The vehicle's state, created on first sight.
    pub fn vehicle_mut(&mut self, vehicle: &str) -> &mut VehicleState {
        self.vehicles
            .entry(vehicle.to_owned())
            .or_insert_with(|| VehicleState::new(vehicle))
    }

    /// Applies one event; a catch-up that cannot be used is refused with the reason.
    pub fn apply(&mut self, event: &GroundEvent) -> Result<(), CatchUpError> {
        let now = unix_ms();
        let v = self.vehicle_mut(event.vehicle());
        // A stage's token withdrawn is zenoh's news (the link dropped), not the vehicle's.
        if !matches!(event, GroundEvent::Stage { alive: false, .. }) {
            v.last_heard_unix_ms = Some(now);
        }
        match event {
            GroundEvent::Pose(p) => v.pose = Some(p.clone()),
            GroundEvent::Status(s) => {
                if !v.needs_catch_up {
                    v.follow_path(s.looks, s.cell);
                }
                v.status = Some(s.clone());
            }
            GroundEvent::Detection(d) => v.last_detection = Some(d.clone()),
            GroundEvent::Alert(a) => {
                let mut a = a.clone();
                // A later word on an alert without its photo or persons (the vehicle dropped
                // the photo to keep its store within bounds) keeps what the ground has.
                if let Some(old) = v.alerts.get(&a.look) {
                    if a.jpeg_base64.is_none() {
                        a.jpeg_base64 = old.jpeg_base64.clone();
                    }
                    if a.persons.is_empty() && a.seen.is_none() {
                        a.persons = old.persons.clone();
                        a.seen = old.seen;
                    }
                }
                v.alerts.insert(a.look, a);
            }
            GroundEvent::Map(d) => v.apply_map(d),
            GroundEvent::Waypoint(w) => v.next = Some(w.clone()),
            GroundEvent::Reply(r) => {
                v.replies.push(r.clone());
                let excess = v.replies.len().saturating_sub(REPLIES_KEPT);
                v.replies.drain(..excess);
                self.pending.remove(&r.id);
            }
            GroundEvent::Stage { stage, alive, .. } => {
                v.stages.insert(stage.clone(), *alive);
            }
            GroundEvent::CatchUp(c) => v.apply_catch_up(c)?,
            GroundEvent::Fleet(m) => v.apply_fleet(m, now),
        }
        Ok(())
    }

    /// A new command for `vehicle`, recorded as pending until the vehicle answers.
    pub fn command(
        &mut self,
        vehicle: &str,
        kind: CommandKind,
        alert: Option<(u64, u32)>,
        prior: Option<PriorMsg>,
    ) -> CommandMsg {
        self.next_id += 1;
        let command = CommandMsg {
            id: self.next_id,
            kind,
            look: alert.map(|a| a.0),
            cell: alert.map(|a| a.1),
            prior,
            issued_unix_ms: unix_ms(),
            from: Some(self.station.clone()),
        };
        self.pending.insert(
            command.id,
            PendingCommand {
                vehicle: vehicle.to_owned(),
                command: command.clone(),
            },
        );
        command
    }

    /// Pending commands to send again; those older than `ttl` are dropped (the vehicle
    /// refuses them as stale anyway).
    pub fn to_resend(&mut self, ttl: Duration) -> Vec<PendingCommand> {
        let now = unix_ms();
        let ttl_ms = ttl.as_millis() as u64;
        self.pending
            .retain(|_, p| now.saturating_sub(p.command.issued_unix_ms) <= ttl_ms);
        self.pending.values().cloned().collect()
    }

    /// Whether some vehicle has been heard.
    pub fn heard_any(&self) -> bool {
        self.vehicles
            .values()
            .any(|v| v.last_heard_unix_ms.is_some())
    }

    /// The terminal's lines: the link's, then one per vehicle with when it was last heard.
    pub fn status_lines(&self) -> Vec<String> {
        let now = unix_ms();
        let link = std::iter::once(self.link.line());
        link.chain(self.vehicles.values().map(|v| {
            let heard = match v.last_heard_unix_ms {
                Some(t) => format!("heard {:.1} s ago", now.saturating_sub(t) as f64 / 1e3),
                None => "never heard".to_owned(),
            };
            let stages: Vec<String> = v
                .stages
                .iter()
                .map(|(s, alive)| format!("{s}{}", if *alive { "+" } else { "-" }))
                .collect();
            let status = match &v.status {
                Some(s) => format!(
                    "{} look {} t {:.0} s E {:.0} kJ searched {:.1}% false alarms {}",
                    s.state.name(),
                    s.looks,
                    s.time_s,
                    s.energy_j / 1e3,
                    100.0 * s.searched,
                    s.false_alarms
                ),
                None => "no status yet".into(),
            };
            let search = match &v.search {
                Some(s) => format!(" | search {s} shared {} looks", v.fleet_looks),
                None => String::new(),
            };
            format!(
                "{}: {heard} | {status} | open alerts {} | {}{search}",
                v.vehicle,
                v.open_alerts().count(),
                stages.join(" ")
            )
        }))
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use groundlink::wire::{AlertState, GroundPointMsg};

    fn grid() -> GridInfo {
        GridInfo {
            cols: 2,
            rows: 2,
            cell_w_m: 10.0,
            cell_h_m: 10.0,
            altitude_m: 50.0,
            origin_lat_deg: None,
            origin_lon_deg: None,
        }
    }

    fn catch_up(map: &[f32], version: u64) -> CatchUp {
        let bytes: Vec<u8> = map.iter().flat_map(|p| p.to_le_bytes()).collect();
        CatchUp {
            wire_version: ZENOH_WIRE_VERSION,
            vehicle: "uav1".into(),
            grid: grid(),
            map_version: version,
            map_f32_base64: base64::engine::general_purpose::STANDARD.encode(bytes),
            path: vec![0],
            status: None,
            pose: None,
            next: None,
            alerts: vec![],
            stages: vec!["camera".into()],
        }
    }

    #[test]
    fn deltas_apply_in_order_and_a_gap_asks_for_a_catch_up() {
        let mut f = Fleet::new("g");
        f.apply(&GroundEvent::CatchUp(catch_up(&[0.25; 4], 3)))
            .expect("caught up");
        let v = &f.vehicles["uav1"];
        assert!(!v.needs_catch_up);
        assert_eq!(v.stages.get("camera"), Some(&true));
        // Cell 1 seen empty: 0.25 → 0.1, the others scaled by 0.9 / 0.75.
        let delta = MapDelta {
            vehicle: "uav1".into(),
            version: 4,
            base_version: 3,
            scale: 0.9 / 0.75,
            cells: vec![(1, 0.1)],
            searched: 0.1,
        };
        f.apply(&GroundEvent::Map(delta.clone())).expect("applied");
        let v = &f.vehicles["uav1"];
        assert_eq!(v.map_version, 4);
        assert!((v.map[1] - 0.1).abs() < 1e-12);
        assert!((v.map.iter().sum::<f64>() - 1.0).abs() < 1e-6);
        let gap = MapDelta {
            version: 6,
            base_version: 5,
            ..delta
        };
        f.apply(&GroundEvent::Map(gap)).expect("applied");
        assert!(f.vehicles["uav1"].needs_catch_up);
        assert_eq!(
            f.vehicles["uav1"].map_version, 4,
            "a delta past a gap is not applied"
        );
    }

    #[test]
    fn a_bad_catch_up_is_refused_and_changes_nothing() {
        let mut f = Fleet::new("g");
        let mut c = catch_up(&[0.5; 2], 1);
        assert!(matches!(
            f.apply(&GroundEvent::CatchUp(c.clone())),
            Err(CatchUpError::BadMap { .. })
        ));
        c.wire_version = 99;
        assert!(matches!(
            f.apply(&GroundEvent::CatchUp(c)),
            Err(CatchUpError::Version { .. })
        ));
        assert!(f.vehicles["uav1"].map.is_empty());
    }

    #[test]
    fn replies_clear_pending_commands_and_old_ones_expire() {
        let mut f = Fleet::new("g");
        let c = f.command("uav1", CommandKind::Confirm, Some((4, 9)), None);
        assert_eq!((c.look, c.cell), (Some(4), Some(9)));
        let d = f.command("uav1", CommandKind::Abort, None, None);
        assert_ne!(c.id, d.id);
        assert_eq!(f.to_resend(Duration::from_secs(60)).len(), 2);
        f.apply(&GroundEvent::Reply(ReplyMsg {
            vehicle: "uav1".into(),
            id: c.id,
            outcome: groundlink::wire::ReplyOutcome::Applied,
            reason: None,
        }))
        .expect("applied");
        assert_eq!(f.pending.len(), 1);
        f.pending
            .get_mut(&d.id)
            .expect("pending")
            .command
            .issued_unix_ms -= 120_000;
        assert!(f.to_resend(Duration::from_secs(60)).is_empty());
    }

    #[test]
    fn the_path_follows_the_statuses_and_alerts_keep_their_photo() {
        let mut f = Fleet::new("g");
        f.apply(&GroundEvent::CatchUp(catch_up(&[0.25; 4], 1)))
            .expect("caught up");
        let status = |looks, cell| StatusMsg {
            vehicle: "uav1".into(),
            state: MissionState::Running,
            looks,
            time_s: 0.0,
            energy_j: 0.0,
            searched: 0.0,
            cell,
            false_alarms: 0,
            found_cell: None,
            cells: 4,
        };
        // A status per record: a verdict repeats its look's count.
        for (looks, cell) in [(1, 0), (2, 3), (2, 3), (3, 1)] {
            f.apply(&GroundEvent::Status(status(looks, cell)))
                .expect("applied");
        }
        assert_eq!(f.vehicles["uav1"].path, vec![0, 3, 1]);
        assert!(!f.vehicles["uav1"].needs_catch_up);
        f.apply(&GroundEvent::Status(status(5, 2)))
            .expect("applied");
        assert!(
            f.vehicles["uav1"].needs_catch_up,
            "a missed status asks for a catch-up"
        );
        assert_eq!(f.vehicles["uav1"].path, vec![0, 3, 1]);
        let alert = AlertMsg {
            vehicle: "uav1".into(),
            look: 2,
            cell: 1,
            state: AlertState::Open,
            frame_sequence: 2,
            score: 0.9,
            class_index: 0,
            model: "sar".into(),
            tile: [0, 0, 256, 256],
            x_m: 0.0,
            y_m: 0.0,
            lat_deg: None,
            lon_deg: None,
            time_s: 10.0,
            jpeg_base64: Some(base64::engine::general_purpose::STANDARD.encode([1u8, 2, 3])),
            detected_unix_ns: 0,
            persons: vec![],
            seen: Some(GroundPointMsg {
                east_m: 3.0,
                north_m: 4.0,
                lat_deg: None,
                lon_deg: None,
            }),
        };
        f.apply(&GroundEvent::Alert(alert.clone()))
            .expect("applied");
        let closed = AlertMsg {
            state: AlertState::Rejected,
            jpeg_base64: None,
            seen: None,
            ..alert
        };
        f.apply(&GroundEvent::Alert(closed)).expect("applied");
        let v = &f.vehicles["uav1"];
        assert_eq!(v.open_alerts().count(), 0);
        assert_eq!(v.alert_jpeg(2), Some(vec![1, 2, 3]));
        assert_eq!(
            v.alerts[&2].seen.map(|s| s.east_m),
            Some(3.0),
            "the point is kept"
        );
    }

    const S1: &str = "00000000000000a1";
    const S2: &str = "00000000000000b2";

    fn fleet_msg(
        vehicle: &str,
        search: &str,
        kind: FleetMsgKind,
        seq: u64,
        cells: &[u32],
    ) -> FleetMsg {
        FleetMsg {
            vehicle: vehicle.into(),
            search: search.into(),
            kind,
            seq,
            cell: cells.first().copied().unwrap_or(0),
            ratio: (kind == FleetMsgKind::Look).then_some(0.5),
            time_s: seq as f64,
            cells: if kind == FleetMsgKind::Claim {
                cells.to_vec()
            } else {
                vec![]
            },
        }
    }

    fn status_of(vehicle: &str, state: MissionState) -> StatusMsg {
        StatusMsg {
            vehicle: vehicle.into(),
            state,
            looks: 0,
            time_s: 0.0,
            energy_j: 0.0,
            searched: 0.0,
            cell: 0,
            false_alarms: 0,
            found_cell: None,
            cells: 4,
        }
    }

    fn take(f: &mut Fleet, m: FleetMsg) {
        f.apply(&GroundEvent::Fleet(m))
            .expect("a fleet message applies");
    }

    #[test]
    fn vehicles_are_grouped_by_the_search_of_their_fleet_messages() {
        let mut f = Fleet::new("g");
        take(
            &mut f,
            fleet_msg("uav1", S1, FleetMsgKind::Claim, 0, &[1, 2]),
        );
        // Upper-case hex names the same search.
        take(
            &mut f,
            fleet_msg("uav2", &S1.to_uppercase(), FleetMsgKind::Look, 1, &[7]),
        );
        take(&mut f, fleet_msg("uav3", S2, FleetMsgKind::Claim, 0, &[9]));
        f.apply(&GroundEvent::Status(status_of(
            "uav4",
            MissionState::Running,
        )))
        .expect("applies");
        let groups: Vec<(&str, Vec<&str>)> = f
            .searches()
            .into_iter()
            .map(|(s, vs)| (s, vs.iter().map(|v| v.vehicle.as_str()).collect()))
            .collect();
        assert_eq!(groups, vec![(S1, vec!["uav1", "uav2"]), (S2, vec!["uav3"])]);
        assert_eq!(
            f.vehicles["uav4"].search, None,
            "no fleet message: on its own"
        );
        // The search's map is the one of its vehicle heard last that has a map.
        assert!(f.search_map_vehicle(S1).is_none(), "no map yet");
        for v in ["uav1", "uav2"] {
            let mut c = catch_up(&[0.25; 4], 1);
            c.vehicle = v.into();
            f.apply(&GroundEvent::CatchUp(c)).expect("caught up");
        }
        f.vehicle_mut("uav1").last_heard_unix_ms = Some(unix_ms() + 1_000);
        assert_eq!(
            f.search_map_vehicle(S1).map(|v| v.vehicle.as_str()),
            Some("uav1")
        );
        f.vehicle_mut("uav2").last_heard_unix_ms = Some(unix_ms() + 2_000);
        assert_eq!(
            f.search_map_vehicle(S1).map(|v| v.vehicle.as_str()),
            Some("uav2")
        );
        // A vehicle that moves to another search starts afresh there.
        take(&mut f, fleet_msg("uav1", S2, FleetMsgKind::Look, 1, &[3]));
        let v = &f.vehicles["uav1"];
        assert_eq!((v.search.as_deref(), v.claim.as_ref()), (Some(S2), None));
        assert_eq!(f.search_vehicles(S1).count(), 1);
    }

    #[test]
    fn a_claim_is_replaced_by_the_next_and_lapses_when_its_vehicle_is_quiet() {
        let mut f = Fleet::new("g");
        let ttl = Duration::from_secs(60);
        take(
            &mut f,
            fleet_msg("uav1", S1, FleetMsgKind::Claim, 0, &[1, 2, 3]),
        );
        take(
            &mut f,
            fleet_msg("uav1", S1, FleetMsgKind::Claim, 0, &[4, 5]),
        );
        let now = unix_ms();
        let cells = |f: &Fleet, now| {
            f.vehicles["uav1"]
                .active_claim(now, ttl)
                .map(|c| c.cells.clone())
        };
        assert_eq!(
            cells(&f, now),
            Some(vec![4, 5]),
            "the next claim replaces the last"
        );
        assert_eq!(cells(&f, now + 59_000), Some(vec![4, 5]));
        assert_eq!(
            cells(&f, now + 61_000),
            None,
            "quiet for longer than the ttl"
        );
        // Any message keeps the claim standing, as on the vehicles.
        f.vehicle_mut("uav1").last_heard_unix_ms = Some(now + 50_000);
        assert_eq!(cells(&f, now + 100_000), Some(vec![4, 5]));
        // An ended mission drops its claim.
        f.apply(&GroundEvent::Status(status_of("uav1", MissionState::Found)))
            .expect("applies");
        assert_eq!(
            cells(&f, unix_ms()),
            None,
            "a vehicle done searching claims nothing"
        );
    }

    #[test]
    fn shared_observations_count_once_and_the_latest_is_kept() {
        let mut f = Fleet::new("g");
        for seq in [1, 2, 2, 4, 3, 1] {
            take(
                &mut f,
                fleet_msg("uav1", S1, FleetMsgKind::Look, seq, &[seq as u32 + 10]),
            );
        }
        take(
            &mut f,
            fleet_msg("uav1", S1, FleetMsgKind::Rejected, 5, &[12]),
        );
        let v = &f.vehicles["uav1"];
        assert_eq!((v.fleet_looks, v.fleet_observations), (4, 5));
        let last = v.last_observation.as_ref().expect("the latest");
        assert_eq!(
            (last.seq, last.kind, last.cell),
            (5, FleetMsgKind::Rejected, 12)
        );
        assert!(
            f.status_lines()[1].contains("search 00000000000000a1 shared 4 looks"),
            "{:?}",
            f.status_lines()
        );
    }

    #[test]
    fn a_search_command_is_one_command_per_vehicle_still_searching() {
        let mut f = Fleet::new("g");
        for v in ["uav1", "uav2", "uav3"] {
            take(&mut f, fleet_msg(v, S1, FleetMsgKind::Claim, 0, &[1]));
        }
        take(&mut f, fleet_msg("uav9", S2, FleetMsgKind::Claim, 0, &[1]));
        let mut done = status_of("uav3", MissionState::EnergyBudget);
        f.apply(&GroundEvent::Status(done.clone()))
            .expect("applies");
        let sent = f
            .search_command(&S1.to_uppercase(), CommandKind::Abort, None)
            .expect("sent");
        let to: Vec<&str> = sent.iter().map(|(v, _)| v.as_str()).collect();
        assert_eq!(to, ["uav1", "uav2"]);
        assert_ne!(sent[0].1.id, sent[1].1.id, "each its own command");
        assert_eq!(f.pending.len(), 2);
        assert!(sent.iter().all(|(v, c)| f.pending[&c.id].vehicle == *v));
        let err = |f: &mut Fleet, s: &str, k| f.search_command(s, k, None).expect_err("refused");
        assert_eq!(
            err(&mut f, "00000000000000c3", CommandKind::Abort),
            SearchCommandError::UnknownSearch("00000000000000c3".into())
        );
        assert!(matches!(
            err(&mut f, "c3", CommandKind::Abort),
            SearchCommandError::BadFingerprint(_)
        ));
        assert!(matches!(
            err(&mut f, S1, CommandKind::Confirm),
            SearchCommandError::NotFleetWide { kind: "confirm" }
        ));
        done.vehicle = "uav9".into();
        f.apply(&GroundEvent::Status(done)).expect("applies");
        assert_eq!(
            err(&mut f, S2, CommandKind::ReturnHome),
            SearchCommandError::NoVehicles {
                search: S2.into(),
                ended: 1
            }
        );
        assert_eq!(f.pending.len(), 2, "nothing more pending");
    }
}
