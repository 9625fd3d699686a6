//! The fixed-size messages that pass between the stages over iceoryx2 besides frames:
//! waypoints (planner → camera), detections (detector → planner), map changes and mission
//! status (planner → telemetry, launch).
//!
//! Every type is `#[repr(C)]`, holds only integers, floats and byte arrays (no pointers, no
//! `Vec`), has no implicit padding, and carries [`crate::WIRE_VERSION`]; enums travel as raw
//! integers and are parsed with a checked conversion, so any bit pattern read from shared
//! memory is a valid value.

use crate::{CellId, WIRE_VERSION};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Bit of [`Waypoint::flags`]: the mission is over, hold position (no photo is wanted).
pub const WAYPOINT_MISSION_OVER: u32 = 1;

/// Where the planner sends the drone next, and the photo it wants there.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct Waypoint {
    /// Look number of the mission, from 1; a resent waypoint keeps its sequence.
    pub sequence: u64,
    /// Mission clock when the drone leaves the previous waypoint, nanoseconds.
    pub depart_time_ns: u64,
    /// Target east of the area's origin, metres.
    pub x_m: f64,
    /// Target north of the area's origin, metres.
    pub y_m: f64,
    /// Where the drone leaves from, east, metres.
    pub from_x_m: f64,
    /// Where the drone leaves from, north, metres.
    pub from_y_m: f64,
    /// Flight altitude, metres.
    pub altitude_m: f64,
    /// WGS84 latitude of the target, degrees (NaN without a geographic origin).
    pub latitude_deg: f64,
    /// WGS84 longitude of the target, degrees (NaN without a geographic origin).
    pub longitude_deg: f64,
    /// Cruise speed to the waypoint, m/s.
    pub speed_mps: f64,
    /// Hover time for the photo, seconds.
    pub hover_s: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// The cell to photograph.
    pub cell: CellId,
    /// Photos of this cell taken before this one (0 on the first visit).
    pub visit: u32,
    /// Bit set of `WAYPOINT_*` flags.
    pub flags: u32,
}

impl Waypoint {
    /// True when the planner has ended the mission.
    pub fn mission_over(&self) -> bool {
        self.flags & WAYPOINT_MISSION_OVER != 0
    }

    /// Mission seconds from departure to the photo: distance / speed + hover (the camera's
    /// simulated flight; the planner's expectation of when the detection comes).
    pub fn flight_s(&self) -> f64 {
        let distance = (self.x_m - self.from_x_m).hypot(self.y_m - self.from_y_m);
        distance / self.speed_mps + self.hover_s
    }

    /// Wall time of [`Waypoint::flight_s`] for a simulated camera whose clock runs
    /// `time_scale` times real time; zero when it does not wait (`time_scale` 0) or the
    /// time is not a duration.
    pub fn flight_wall_time(&self, time_scale: f64) -> std::time::Duration {
        if time_scale <= 0.0 {
            return std::time::Duration::ZERO;
        }
        std::time::Duration::try_from_secs_f64(self.flight_s() / time_scale)
            .unwrap_or(std::time::Duration::ZERO)
    }
}

/// Length of [`Detection::model_id`].
pub const MODEL_ID_LEN: usize = 32;

/// Most persons one [`Detection`] carries; a frame with more reports its strongest.
pub const MAX_PERSONS: usize = 8;

/// One person seen in a frame: its box in the frame and where its centre lies on the ground.
///
/// Layout: 56 bytes, 8-byte aligned, no padding.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct PersonBox {
    /// Ground point of the box centre, east of the area's origin, metres (NaN when the ray
    /// through the centre does not meet the ground).
    pub east_m: f64,
    /// Ground point of the box centre, north of the area's origin, metres (NaN as above).
    pub north_m: f64,
    /// WGS84 latitude of the ground point, degrees (NaN without a geographic origin).
    pub latitude_deg: f64,
    /// WGS84 longitude of the ground point, degrees (NaN without a geographic origin).
    pub longitude_deg: f64,
    /// Box centre, column in pixels from the frame's left edge.
    pub centre_x_px: f32,
    /// Box centre, row in pixels from the frame's top edge.
    pub centre_y_px: f32,
    /// Box width in pixels.
    pub width_px: f32,
    /// Box height in pixels.
    pub height_px: f32,
    /// The detector's score for this box, in [0, 1].
    pub score: f32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl Default for PersonBox {
    fn default() -> Self {
        PersonBox {
            east_m: f64::NAN,
            north_m: f64::NAN,
            latitude_deg: f64::NAN,
            longitude_deg: f64::NAN,
            centre_x_px: 0.0,
            centre_y_px: 0.0,
            width_px: 0.0,
            height_px: 0.0,
            score: 0.0,
            reserved: 0,
        }
    }
}

/// The detector's answer for one frame (detector → planner, telemetry).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Detection {
    /// Sequence of the frame classified.
    pub frame_sequence: u64,
    /// Sequence of the waypoint the frame was taken at.
    pub waypoint_sequence: u64,
    /// Time from receiving the frame to publishing this detection, nanoseconds.
    pub latency_ns: u64,
    /// The frame's capture time (wall clock, ns since the Unix epoch), for end-to-end latency.
    pub capture_timestamp_ns: u64,
    /// The frame's score: for a tile classifier the target probability of the best tile, for
    /// a whole-frame detector its calibrated frame score (the strongest person).
    pub score: f32,
    /// The operating threshold the score was compared with (from the model card).
    pub threshold: f32,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// The cell the frame shows.
    pub cell: CellId,
    /// Most probable class of the best tile (index into the model card's classes).
    pub class_index: u32,
    /// 1 when `score ≥ threshold` (a target is reported), else 0.
    pub positive: u32,
    /// Best tile (or, for a whole-frame detector, the whole frame), left column in pixels.
    pub tile_x: u32,
    /// Best tile, top row in pixels.
    pub tile_y: u32,
    /// Best tile width in pixels.
    pub tile_width: u32,
    /// Best tile height in pixels.
    pub tile_height: u32,
    /// Tiles classified in the frame (1 for a whole-frame detector).
    pub tiles: u32,
    /// Valid entries of [`Detection::persons`], at most [`MAX_PERSONS`].
    pub person_count: u32,
    /// The model card's name, UTF-8, NUL-padded.
    pub model_id: [u8; MODEL_ID_LEN],
    /// The persons seen, strongest first; a tile classifier reports its best tile as one box.
    pub persons: [PersonBox; MAX_PERSONS],
}

impl Detection {
    /// The valid entries of [`Detection::persons`] (a count above [`MAX_PERSONS`] from another
    /// process is read as [`MAX_PERSONS`]).
    pub fn persons(&self) -> &[PersonBox] {
        &self.persons[..(self.person_count as usize).min(MAX_PERSONS)]
    }

    /// The strongest person, if any.
    pub fn best_person(&self) -> Option<&PersonBox> {
        self.persons().first()
    }
}

impl Default for Detection {
    fn default() -> Self {
        Detection {
            frame_sequence: 0,
            waypoint_sequence: 0,
            latency_ns: 0,
            capture_timestamp_ns: 0,
            score: 0.0,
            threshold: 0.0,
            version: WIRE_VERSION,
            cell: 0,
            class_index: 0,
            positive: 0,
            tile_x: 0,
            tile_y: 0,
            tile_width: 0,
            tile_height: 0,
            tiles: 0,
            person_count: 0,
            model_id: [0; MODEL_ID_LEN],
            persons: [PersonBox::default(); MAX_PERSONS],
        }
    }
}

impl Detection {
    /// Whether the detector reports a target.
    pub fn is_positive(&self) -> bool {
        self.positive != 0
    }

    /// Stores `name` as the model id, cut to [`MODEL_ID_LEN`] bytes at a character boundary.
    pub fn set_model_id(&mut self, name: &str) {
        self.model_id = padded(name);
    }

    /// The model id as text (up to the first NUL; invalid UTF-8 is replaced).
    pub fn model_id(&self) -> String {
        unpadded(&self.model_id)
    }
}

/// One cell's probability changed after an observation (the paper's update, eq. `updateprob`).
/// Every other cell was scaled by one common factor, so this and the new total describe the map.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct MapChange {
    /// Sequence of the waypoint whose observation caused the change.
    pub waypoint_sequence: u64,
    /// Records the planner had applied with this change (its journal's length): a receiver
    /// that loaded a [`SnapshotHeader`] of `records` ≥ this skips the change.
    pub record: u64,
    /// The cell's probability before the update.
    pub p_before: f64,
    /// The cell's probability after the update.
    pub p_after: f64,
    /// Probability that the search would have detected the target by now.
    pub searched: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// The updated cell.
    pub cell: CellId,
}

/// How a mission stands, as [`MissionStatus::state`] carries it (and, by its lower-case
/// [`MissionState::name`], the ground link's JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u32)]
pub enum MissionState {
    /// Searching.
    Running = 1,
    /// The target was found (the ground confirmed a detection).
    Found = 2,
    /// The time limit ran out.
    TimeLimit = 3,
    /// The energy budget ran out.
    EnergyBudget = 4,
    /// Stopped by command.
    Aborted = 5,
}

impl MissionState {
    /// Parses a wire value; `None` for an unknown one.
    pub fn from_raw(raw: u32) -> Option<MissionState> {
        [
            Self::Running,
            Self::Found,
            Self::TimeLimit,
            Self::EnergyBudget,
            Self::Aborted,
        ]
        .into_iter()
        .find(|s| *s as u32 == raw)
    }

    /// Lower-case name, as in result files and logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Found => "found",
            Self::TimeLimit => "time-limit",
            Self::EnergyBudget => "energy-budget",
            Self::Aborted => "aborted",
        }
    }
}

/// No cell: [`MissionStatus::found_cell`] before the target is found.
pub const NO_CELL: CellId = CellId::MAX;

/// The mission's progress after each look.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MissionStatus {
    /// Photos applied so far.
    pub looks: u64,
    /// Mission clock, seconds.
    pub time_s: f64,
    /// Propulsion energy used, joules.
    pub energy_j: f64,
    /// Probability that the search would have detected the target by now.
    pub searched: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// [`MissionState`] wire value.
    pub state: u32,
    /// The cell the drone is over.
    pub cell: CellId,
    /// False alarms so far.
    pub false_alarms: u32,
    /// Where the target was found, or [`NO_CELL`].
    pub found_cell: CellId,
    /// Cells in the grid.
    pub cells: u32,
}

impl Default for MissionStatus {
    fn default() -> Self {
        MissionStatus {
            looks: 0,
            time_s: 0.0,
            energy_j: 0.0,
            searched: 0.0,
            version: WIRE_VERSION,
            state: MissionState::Running as u32,
            cell: 0,
            false_alarms: 0,
            found_cell: NO_CELL,
            cells: 0,
        }
    }
}

/// What a [`Command`] asks of the planner, as [`Command::kind`] carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandCode {
    /// The alert of `look` shows the target: the mission ends, found.
    Confirm = 1,
    /// The alert of `look` is a false alarm: the cell is ruled out, the search goes on.
    Reject = 2,
    /// Stop the search and hold position.
    Abort = 3,
    /// Stop the search and fly back to the start.
    ReturnHome = 4,
    /// Replace the prior by one Gaussian bump plus a uniform share.
    NewPrior = 5,
    /// Telemetry (re)joined: publish the whole map and every open alert again. Not journaled.
    Sync = 6,
}

impl CommandCode {
    /// Parses a wire value; `None` for an unknown one.
    pub fn from_raw(raw: u32) -> Option<CommandCode> {
        [
            Self::Confirm,
            Self::Reject,
            Self::Abort,
            Self::ReturnHome,
            Self::NewPrior,
            Self::Sync,
        ]
        .into_iter()
        .find(|c| *c as u32 == raw)
    }
}

/// A ground command handed to the planner by telemetry (which checked its form and age).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct Command {
    /// The ground's id of the command: the planner applies each id once.
    pub id: u64,
    /// (confirm, reject) the alert's look.
    pub look: u64,
    /// When the ground issued it, milliseconds since the Unix epoch.
    pub issued_unix_ms: u64,
    /// (new prior) mean east, metres.
    pub prior_x_m: f64,
    /// (new prior) mean north, metres.
    pub prior_y_m: f64,
    /// (new prior) standard deviation, metres.
    pub prior_sigma_m: f64,
    /// (new prior) share of the mass spread evenly, in [0, 1).
    pub prior_uniform_weight: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// [`CommandCode`] wire value.
    pub kind: u32,
    /// (confirm, reject) the alert's cell, checked against the look's.
    pub cell: CellId,
    /// Reserved, zero.
    pub reserved: u32,
}

/// How the planner took a command, as [`CommandReply::outcome`] carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ReplyCode {
    /// Applied now.
    Applied = 1,
    /// Applied before: nothing changed now.
    Duplicate = 2,
    /// Refused: nothing changed.
    Refused = 3,
}

impl ReplyCode {
    /// Parses a wire value; `None` for an unknown one.
    pub fn from_raw(raw: u32) -> Option<ReplyCode> {
        [Self::Applied, Self::Duplicate, Self::Refused]
            .into_iter()
            .find(|c| *c as u32 == raw)
    }
}

/// Length of [`CommandReply::reason`].
pub const REASON_LEN: usize = 120;

/// The planner's answer to a [`Command`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct CommandReply {
    /// The command's id.
    pub id: u64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// [`ReplyCode`] wire value.
    pub outcome: u32,
    /// Why it was refused, UTF-8, NUL-padded.
    pub reason: [u8; REASON_LEN],
}

impl CommandReply {
    /// A reply to command `id`; `reason` is cut to [`REASON_LEN`] bytes at a character.
    pub fn new(id: u64, outcome: ReplyCode, reason: &str) -> CommandReply {
        CommandReply {
            id,
            version: WIRE_VERSION,
            outcome: outcome as u32,
            reason: padded(reason),
        }
    }

    /// The reason as text.
    pub fn reason(&self) -> String {
        unpadded(&self.reason)
    }
}

/// How an alert stands, as [`AlertEvent::state`] carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AlertCode {
    /// The drone holds and waits for the ground's word.
    Open = 1,
    /// No word came in time: the search went on, the alert stays open.
    Deferred = 2,
    /// Confirmed: the target is found.
    Confirmed = 3,
    /// Rejected: a false alarm.
    Rejected = 4,
}

impl AlertCode {
    /// Parses a wire value; `None` for an unknown one.
    pub fn from_raw(raw: u32) -> Option<AlertCode> {
        [Self::Open, Self::Deferred, Self::Confirmed, Self::Rejected]
            .into_iter()
            .find(|c| *c as u32 == raw)
    }
}

/// The planner's word on a positive detection: opened, deferred or closed.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct AlertEvent {
    /// The look whose photo is positive.
    pub look: u64,
    /// Mission clock at the look, seconds.
    pub time_s: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// [`AlertCode`] wire value.
    pub state: u32,
    /// The cell photographed.
    pub cell: CellId,
    /// Reserved, zero.
    pub reserved: u32,
}

/// The header of a whole-map snapshot (planner → telemetry); the payload holds `cells`
/// little-endian `f64` probabilities, then `path_len` little-endian `u32` cells flown.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct SnapshotHeader {
    /// Looks applied when the snapshot was taken.
    pub looks: u64,
    /// Records applied when the snapshot was taken (see [`MapChange::record`]).
    pub records: u64,
    /// Probability that the search would have detected the target by now.
    pub searched: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// Cells in the map.
    pub cells: u32,
    /// Cells in the path.
    pub path_len: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl SnapshotHeader {
    /// Payload bytes for this header.
    pub fn payload_len(&self) -> usize {
        self.cells as usize * 8 + self.path_len as usize * 4
    }
}

/// A stage's sign of life (every stage → launch), sent from its event loop at least every
/// [`HEARTBEAT_PERIOD_MS`] while the loop turns: a stage that stops sending is hung (frozen,
/// deadlocked or stuck in a call), and launch restarts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    /// Turns of the stage's loop so far.
    pub turns: u64,
    /// The sender's process id: launch knows which stage it is by the pid it started.
    pub pid: u32,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
}

/// How often a stage's loop sends its [`Heartbeat`], milliseconds.
pub const HEARTBEAT_PERIOD_MS: u64 = 250;

/// Bit of [`AutopilotState::flags`]: the autopilot's heartbeat came within the link timeout.
pub const AUTOPILOT_LINK_UP: u32 = 1;
/// Bit of [`AutopilotState::flags`]: the autopilot reports itself armed.
pub const AUTOPILOT_ARMED: u32 = 1 << 1;
/// Bit of [`AutopilotState::flags`]: the stage has the vehicle hold (planner quiet, link
/// regained, mission over or aborted) and sends no waypoint until the planner's next one.
pub const AUTOPILOT_HOLDING: u32 = 1 << 2;
/// Bit of [`AutopilotState::flags`]: the vehicle is returning to its launch point.
pub const AUTOPILOT_RETURNING: u32 = 1 << 3;

/// The vehicle as its autopilot reports it (autopilot stage → camera, telemetry, launch),
/// sent for every position the autopilot streams and whenever the stage's view changes.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct AutopilotState {
    /// When the stage received the position, on the companion's wall clock (ns since the Unix
    /// epoch): a frame's capture time is matched against it.
    pub companion_time_ns: u64,
    /// The autopilot's own time of the position (`time_boot_ms`), milliseconds.
    pub autopilot_time_ms: u64,
    /// The planner's waypoint (its sequence) the vehicle last reached, 0 before the first.
    pub reached_sequence: u64,
    /// The planner's waypoint the autopilot accepted and is flying to, 0 when none.
    pub flying_sequence: u64,
    /// The last waypoint the stage refused to send (outside the area or the geofence), 0 when
    /// none.
    pub refused_sequence: u64,
    /// WGS84 latitude, degrees.
    pub latitude_deg: f64,
    /// WGS84 longitude, degrees.
    pub longitude_deg: f64,
    /// Height above the launch point, metres.
    pub altitude_m: f64,
    /// East of the search area's origin, metres.
    pub x_m: f64,
    /// North of the search area's origin, metres.
    pub y_m: f64,
    /// Roll, radians.
    pub roll_rad: f64,
    /// Pitch, radians.
    pub pitch_rad: f64,
    /// Heading, radians clockwise from north.
    pub yaw_rad: f64,
    /// Battery left, 0..1; NaN while the autopilot has not said.
    pub battery_fraction: f32,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// Bit set of `AUTOPILOT_*` flags.
    pub flags: u32,
    /// The autopilot's flight mode as its heartbeat carries it (`custom_mode`).
    pub custom_mode: u32,
}

impl AutopilotState {
    /// True when the autopilot's heartbeat is fresh.
    pub fn link_up(&self) -> bool {
        self.flags & AUTOPILOT_LINK_UP != 0
    }

    /// True when the stage has the vehicle hold.
    pub fn holding(&self) -> bool {
        self.flags & AUTOPILOT_HOLDING != 0
    }
}

/// Cells one [`FleetRecord`] claim can carry: the gain-rate planner's plan is 12 looks.
pub const MAX_CLAIM_CELLS: usize = 16;
/// Bytes of a vehicle id in a [`FleetRecord`] (the id's rule allows at most 64).
pub const VEHICLE_ID_LEN: usize = 64;

/// What a [`FleetRecord`] carries, as its `kind` holds it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FleetKind {
    /// A look with its likelihood ratio.
    Look = 1,
    /// The ground team rejected a detection in the cell: ruled out.
    Rejected = 2,
    /// The ground team confirmed the target in the cell: the search is over for the fleet.
    Confirmed = 3,
    /// The cells the vehicle plans to photograph next (its claim).
    Claim = 4,
    /// (telemetry → its own planner, on [`FleetIn`]) send the vehicle's own observations again
    /// from `sequence` on: telemetry lost some (it restarted, or its inbox overflowed).
    Resend = 5,
}

impl FleetKind {
    /// Parses a wire value; `None` for an unknown one.
    pub fn from_raw(raw: u32) -> Option<FleetKind> {
        [
            Self::Look,
            Self::Rejected,
            Self::Confirmed,
            Self::Claim,
            Self::Resend,
        ]
        .into_iter()
        .find(|k| *k as u32 == raw)
    }
}

/// One vehicle's word to the rest of its fleet (one search, several vehicles): an observation
/// (look, rejection, confirmation) keyed by (vehicle, sequence), or its claim. It travels
/// planner → telemetry as [`FleetOut`] (the vehicle's own) and telemetry → planner as
/// [`FleetIn`] (the others'), and between vehicles over zenoh as JSON.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct FleetRecord {
    /// The observation's place in its vehicle's sequence (1, 2, …); 0 for a claim.
    pub sequence: u64,
    /// The search's fingerprint (its id, grid and prior): a record of another search, or of
    /// the same id on another grid, is refused.
    pub search: u64,
    /// The sender's mission clock when it made the record, seconds.
    pub time_s: f64,
    /// A look's likelihood ratio; NaN for the other kinds.
    pub ratio: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// [`FleetKind`] wire value.
    pub kind: u32,
    /// The observed cell (an observation).
    pub cell: CellId,
    /// Cells of a claim in use in `cells`.
    pub claim_len: u32,
    /// A claim's cells, the first `claim_len` in use.
    pub cells: [CellId; MAX_CLAIM_CELLS],
    /// The id of the vehicle that made it, UTF-8, NUL-padded.
    pub vehicle: [u8; VEHICLE_ID_LEN],
}

impl FleetRecord {
    /// An empty record of `kind` from `vehicle` (cut to [`VEHICLE_ID_LEN`] bytes).
    pub fn new(kind: FleetKind, vehicle: &str, search: u64) -> FleetRecord {
        FleetRecord {
            sequence: 0,
            search,
            time_s: 0.0,
            ratio: f64::NAN,
            version: WIRE_VERSION,
            kind: kind as u32,
            cell: 0,
            claim_len: 0,
            cells: [0; MAX_CLAIM_CELLS],
            vehicle: padded(vehicle),
        }
    }

    /// The sender's vehicle id.
    pub fn vehicle(&self) -> String {
        unpadded(&self.vehicle)
    }

    /// The claim's cells (at most [`MAX_CLAIM_CELLS`], whatever `claim_len` says).
    pub fn claim(&self) -> &[CellId] {
        &self.cells[..(self.claim_len as usize).min(MAX_CLAIM_CELLS)]
    }

    /// Sets the claim to the first [`MAX_CLAIM_CELLS`] of `cells`.
    pub fn set_claim(&mut self, cells: &[CellId]) {
        let n = cells.len().min(MAX_CLAIM_CELLS);
        self.cells[..n].copy_from_slice(&cells[..n]);
        self.claim_len = n as u32;
    }
}

/// The vehicle's own [`FleetRecord`], planner → telemetry (which shares it with the fleet).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct FleetOut(pub FleetRecord);

/// Another vehicle's [`FleetRecord`], telemetry → planner.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct FleetIn(pub FleetRecord);

fn padded<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

fn unpadded(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn layouts_have_no_padding() {
        assert_eq!(size_of::<Waypoint>(), 2 * 8 + 9 * 8 + 4 * 4);
        assert_eq!(
            size_of::<Detection>(),
            4 * 8 + 12 * 4 + MODEL_ID_LEN + MAX_PERSONS * size_of::<PersonBox>()
        );
        assert_eq!(size_of::<PersonBox>(), 4 * 8 + 6 * 4);
        assert_eq!(size_of::<MapChange>(), 5 * 8 + 2 * 4);
        assert_eq!(size_of::<Heartbeat>(), 8 + 2 * 4);
        assert_eq!(size_of::<AutopilotState>(), 5 * 8 + 8 * 8 + 4 * 4);
        assert_eq!(size_of::<MissionStatus>(), 4 * 8 + 6 * 4);
        assert_eq!(align_of::<Detection>(), 8);
        assert_eq!(size_of::<Command>(), 7 * 8 + 4 * 4);
        assert_eq!(size_of::<CommandReply>(), 8 + 2 * 4 + REASON_LEN);
        assert_eq!(size_of::<AlertEvent>(), 2 * 8 + 4 * 4);
        assert_eq!(size_of::<SnapshotHeader>(), 3 * 8 + 4 * 4);
        assert_eq!(
            size_of::<FleetRecord>(),
            4 * 8 + 4 * 4 + MAX_CLAIM_CELLS * 4 + VEHICLE_ID_LEN
        );
        assert_eq!(size_of::<FleetOut>(), size_of::<FleetRecord>());
    }

    #[test]
    fn a_fleet_record_keeps_its_vehicle_and_at_most_a_full_claim() {
        let mut r = FleetRecord::new(FleetKind::Claim, "uav-2", 9);
        assert_eq!(r.vehicle(), "uav-2");
        assert_eq!(FleetKind::from_raw(r.kind), Some(FleetKind::Claim));
        assert_eq!(FleetKind::from_raw(0), None);
        let cells: Vec<CellId> = (0..40).collect();
        r.set_claim(&cells);
        assert_eq!(r.claim(), &cells[..MAX_CLAIM_CELLS]);
        r.claim_len = 1000; // from shared memory: never read past the array
        assert_eq!(r.claim().len(), MAX_CLAIM_CELLS);
    }

    #[test]
    fn codes_refuse_unknown_values_and_reasons_are_cut_at_a_character() {
        assert_eq!(CommandCode::from_raw(5), Some(CommandCode::NewPrior));
        assert_eq!(CommandCode::from_raw(0), None);
        assert_eq!(ReplyCode::from_raw(4), None);
        assert_eq!(AlertCode::from_raw(2), Some(AlertCode::Deferred));
        let r = CommandReply::new(7, ReplyCode::Refused, &"ü".repeat(100));
        assert_eq!(r.reason(), "ü".repeat(60));
        assert_eq!(ReplyCode::from_raw(r.outcome), Some(ReplyCode::Refused));
    }

    #[test]
    fn model_id_round_trips_and_cuts_at_a_character() {
        let mut d = Detection::default();
        d.set_model_id("sar");
        assert_eq!(d.model_id(), "sar");
        d.set_model_id(&"é".repeat(20));
        assert_eq!(d.model_id(), "é".repeat(16));
    }

    #[test]
    fn mission_state_refuses_unknown_values() {
        assert_eq!(MissionState::from_raw(2), Some(MissionState::Found));
        assert_eq!(MissionState::from_raw(0), None);
        assert_eq!(MissionState::from_raw(99), None);
    }
}
