//! What travels over zenoh between a vehicle's telemetry stage and a ground station: JSON
//! messages under `<prefix>/<vehicle>/…` (see [`crate::keys`]).
//!
//! The vehicle's own stages talk fixed-size `#[repr(C)]` messages over iceoryx2 (the
//! `messages` crate); across the radio link a self-describing, versioned text format is worth
//! its bytes: a ground station of another version, a script or a log reader can read it.

pub use messages::MissionState;
pub use messages::{CommandError, GroundCommand, PriorUpdate, Verdict};
use serde::{Deserialize, Serialize};

/// Version of these messages; a ground station refuses a catch-up of another version.
pub const ZENOH_WIRE_VERSION: u32 = 1;

/// The search grid, so that a ground station can draw the map and place the drone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridInfo {
    /// Columns (east).
    pub cols: usize,
    /// Rows (north); row 0 is the south edge.
    pub rows: usize,
    /// Cell width east, metres.
    pub cell_w_m: f64,
    /// Cell height north, metres.
    pub cell_h_m: f64,
    /// Flight altitude, metres.
    pub altitude_m: f64,
    /// WGS84 latitude of the area's south-west corner, if the area has one.
    pub origin_lat_deg: Option<f64>,
    /// WGS84 longitude of the south-west corner.
    pub origin_lon_deg: Option<f64>,
}

/// Where the drone is: sent with every photo it takes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    /// The vehicle.
    pub vehicle: String,
    /// Sequence of the frame taken here.
    pub frame_sequence: u64,
    /// The look (waypoint) the frame was taken for.
    pub look: u64,
    /// The cell below.
    pub cell: u32,
    /// East of the area's origin, metres.
    pub x_m: f64,
    /// North of the area's origin, metres.
    pub y_m: f64,
    /// Altitude above ground, metres.
    pub altitude_m: f64,
    /// WGS84 latitude, degrees, if the area has an origin.
    pub lat_deg: Option<f64>,
    /// WGS84 longitude, degrees.
    pub lon_deg: Option<f64>,
    /// Capture time, nanoseconds since the Unix epoch.
    pub capture_unix_ns: u64,
}

/// The mission's progress after each look.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StatusMsg {
    /// The vehicle.
    pub vehicle: String,
    /// `running`, `found`, `time-limit`, `energy-budget` or `aborted`.
    pub state: MissionState,
    /// Photos applied.
    pub looks: u64,
    /// Mission clock, seconds.
    pub time_s: f64,
    /// Propulsion energy, joules.
    pub energy_j: f64,
    /// Probability that the search would have detected the target by now.
    pub searched: f64,
    /// The cell the drone is over.
    pub cell: u32,
    /// False alarms rejected so far.
    pub false_alarms: u32,
    /// Where the target was found.
    pub found_cell: Option<u32>,
    /// Cells in the grid.
    pub cells: u32,
}

/// The detector's answer for one frame (every frame, positive or not).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectionMsg {
    /// The vehicle.
    pub vehicle: String,
    /// The frame classified.
    pub frame_sequence: u64,
    /// The look it was taken for.
    pub look: u64,
    /// The cell it shows.
    pub cell: u32,
    /// Probability of the target classes in the best tile.
    pub score: f32,
    /// The threshold it was compared with.
    pub threshold: f32,
    /// Whether a target is reported.
    pub positive: bool,
    /// Class of the best tile (index into the model card's classes).
    pub class_index: u32,
    /// The model card's name.
    pub model: String,
    /// Best tile: x, y, width, height in pixels.
    pub tile: [u32; 4],
    /// The detector's time for the frame, milliseconds.
    pub detector_ms: f64,
    /// When the detector published it, nanoseconds since the Unix epoch.
    pub detected_unix_ns: u64,
    /// The persons seen, strongest first, at most [`MAX_PERSONS`] (empty from a vehicle of
    /// an earlier version: `#[serde(default)]`).
    #[serde(default, deserialize_with = "bounded_persons")]
    pub persons: Vec<PersonMsg>,
}

/// Most persons a [`DetectionMsg`] or an [`AlertMsg`] carries (the vehicle's
/// [`messages::MAX_PERSONS`]); a message with more is refused.
pub const MAX_PERSONS: usize = messages::MAX_PERSONS;

/// A point on the flat ground: local metres of the area and, when the area has a geographic
/// origin, WGS84.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundPointMsg {
    /// East of the area's origin, metres.
    pub east_m: f64,
    /// North of the area's origin, metres.
    pub north_m: f64,
    /// WGS84 latitude, degrees, if the area has an origin.
    pub lat_deg: Option<f64>,
    /// WGS84 longitude, degrees, if the area has an origin.
    pub lon_deg: Option<f64>,
}

impl GroundPointMsg {
    /// The point of a person's box as the vehicle's [`messages::PersonBox`] holds it: `None`
    /// when its east or north is not a finite number (the ray through the box's centre does
    /// not meet the ground); latitude and longitude each `None` when not finite.
    pub fn from_parts(east_m: f64, north_m: f64, lat_deg: f64, lon_deg: f64) -> Option<Self> {
        let finite = |v: f64| v.is_finite().then_some(v);
        let geo = finite(lat_deg).zip(finite(lon_deg));
        Some(GroundPointMsg {
            east_m: finite(east_m)?,
            north_m: finite(north_m)?,
            lat_deg: geo.map(|g| g.0),
            lon_deg: geo.map(|g| g.1),
        })
    }
}

/// One person the detector saw in a frame: its box and where the box's centre lies on the
/// ground.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PersonMsg {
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
    /// Where the box's centre lies on the ground; `None` when its ray does not meet it.
    pub ground: Option<GroundPointMsg>,
}

impl PersonMsg {
    /// The message of a person as the detector reports it.
    pub fn from_box(p: &messages::PersonBox) -> PersonMsg {
        PersonMsg {
            centre_x_px: p.centre_x_px,
            centre_y_px: p.centre_y_px,
            width_px: p.width_px,
            height_px: p.height_px,
            score: p.score,
            ground: GroundPointMsg::from_parts(
                p.east_m,
                p.north_m,
                p.latitude_deg,
                p.longitude_deg,
            ),
        }
    }

    /// The box as whole pixels: left, top, width, height, clamped to non-negative values
    /// (a box that is not a finite number is empty).
    pub fn rect_px(&self) -> [u32; 4] {
        let px = |v: f32| {
            if v.is_finite() {
                v.max(0.0).round() as u32
            } else {
                0
            }
        };
        let (w, h) = (px(self.width_px), px(self.height_px));
        let left = px(self.centre_x_px - self.width_px / 2.0);
        let top = px(self.centre_y_px - self.height_px / 2.0);
        [left, top, w, h]
    }
}

/// The persons of a detection as messages, strongest first (at most [`MAX_PERSONS`]).
pub fn persons_of(d: &messages::Detection) -> Vec<PersonMsg> {
    d.persons().iter().map(PersonMsg::from_box).collect()
}

/// Reads a list of persons, refusing one longer than [`MAX_PERSONS`].
fn bounded_persons<'de, D>(deserializer: D) -> Result<Vec<PersonMsg>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    let persons = Vec::<PersonMsg>::deserialize(deserializer)?;
    if persons.len() > MAX_PERSONS {
        return Err(serde::de::Error::invalid_length(
            persons.len(),
            &"at most MAX_PERSONS (8) persons",
        ));
    }
    Ok(persons)
}

/// Where an alert stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlertState {
    /// The drone holds over the cell and waits for the ground's word.
    Open,
    /// No word came in time: the search went on, the alert stays open for a late verdict.
    Deferred,
    /// The ground confirmed it: the target is found.
    Confirmed,
    /// The ground rejected it: a false alarm.
    Rejected,
}

impl AlertState {
    /// Whether the ground still has to answer.
    pub fn is_open(self) -> bool {
        matches!(self, AlertState::Open | AlertState::Deferred)
    }
}

/// A look for the ground to check (a positive detection, or a look whose evidence brought
/// its cell's probability to the planner's level), with the photo.
///
/// Where to send the team: [`AlertMsg::team_point`], the best person's ground point `seen`
/// when the vehicle knows it, else the cell's centre (`x_m`, `y_m`, `lat_deg`, `lon_deg`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlertMsg {
    /// The vehicle.
    pub vehicle: String,
    /// The look whose photo is positive: what a verdict names.
    pub look: u64,
    /// The cell photographed: a verdict names it too.
    pub cell: u32,
    /// Where it stands.
    pub state: AlertState,
    /// The frame.
    pub frame_sequence: u64,
    /// The detector's score (0 when telemetry did not see the detection: it was not running).
    pub score: f32,
    /// Class of the best tile.
    pub class_index: u32,
    /// The model card's name.
    pub model: String,
    /// Best tile: x, y, width, height in pixels.
    pub tile: [u32; 4],
    /// Cell centre east, metres.
    pub x_m: f64,
    /// Cell centre north, metres.
    pub y_m: f64,
    /// WGS84 latitude of the cell centre, if the area has an origin.
    pub lat_deg: Option<f64>,
    /// WGS84 longitude.
    pub lon_deg: Option<f64>,
    /// Mission clock at the look, seconds.
    pub time_s: f64,
    /// The frame as JPEG with the persons' boxes (or, without any, the best tile) outlined,
    /// base64; `None` when telemetry did not hold the frame (it was not running when the
    /// frame was taken).
    pub jpeg_base64: Option<String>,
    /// When the detector published the detection, nanoseconds since the Unix epoch.
    pub detected_unix_ns: u64,
    /// The persons the look's detection saw, strongest first, at most [`MAX_PERSONS`] (empty
    /// when none, or from a vehicle of an earlier version).
    #[serde(default, deserialize_with = "bounded_persons")]
    pub persons: Vec<PersonMsg>,
    /// Where the best (strongest) person stands on the ground, when known: the point to send
    /// the team to. `None` without a person, when its ray does not meet the ground, or from
    /// a vehicle of an earlier version; then the team goes to the cell's centre.
    #[serde(default)]
    pub seen: Option<GroundPointMsg>,
}

impl AlertMsg {
    /// Where to send the team: [`AlertMsg::seen`] when known, else the cell's centre.
    pub fn team_point(&self) -> GroundPointMsg {
        self.seen.unwrap_or(GroundPointMsg {
            east_m: self.x_m,
            north_m: self.y_m,
            lat_deg: self.lat_deg,
            lon_deg: self.lon_deg,
        })
    }
}

/// The map changes since the previous delta: every cell not listed was scaled by `scale`
/// (the paper's update normalises the whole map), the listed cells hold their new value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapDelta {
    /// The vehicle.
    pub vehicle: String,
    /// Counts deltas and snapshots; a ground station that sees a gap asks for a catch-up.
    pub version: u64,
    /// The version this delta applies on.
    pub base_version: u64,
    /// Factor applied to every cell not in `cells`.
    pub scale: f64,
    /// Changed cells and their probability now.
    pub cells: Vec<(u32, f64)>,
    /// Probability that the search would have detected the target by now.
    pub searched: f64,
}

/// A waypoint the planner has sent the drone to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WaypointMsg {
    /// The vehicle.
    pub vehicle: String,
    /// Its look number.
    pub look: u64,
    /// The cell.
    pub cell: u32,
    /// East, metres.
    pub x_m: f64,
    /// North, metres.
    pub y_m: f64,
    /// Altitude above ground, metres.
    pub altitude_m: f64,
    /// WGS84 latitude, if the area has an origin.
    pub lat_deg: Option<f64>,
    /// WGS84 longitude.
    pub lon_deg: Option<f64>,
}

/// Everything a ground station needs to join a mission under way: the answer of the
/// vehicle's `state` queryable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CatchUp {
    /// [`ZENOH_WIRE_VERSION`].
    pub wire_version: u32,
    /// The vehicle.
    pub vehicle: String,
    /// The grid.
    pub grid: GridInfo,
    /// Map version (see [`MapDelta::version`]).
    pub map_version: u64,
    /// The whole map, one little-endian `f32` per cell, base64.
    pub map_f32_base64: String,
    /// Cells photographed, in order.
    pub path: Vec<u32>,
    /// The latest status.
    pub status: Option<StatusMsg>,
    /// The latest pose.
    pub pose: Option<PoseMsg>,
    /// The waypoint the drone flies to now.
    pub next: Option<WaypointMsg>,
    /// Alerts still open, oldest first.
    pub alerts: Vec<AlertMsg>,
    /// Stages alive now.
    pub stages: Vec<String>,
}

/// What a ground command asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CommandKind {
    /// The alert shows the target: the mission ends, found.
    Confirm,
    /// The alert is a false alarm: the paper's update, the search goes on.
    Reject,
    /// Stop the search and hold position.
    Abort,
    /// Stop the search and fly back to the start.
    ReturnHome,
    /// Replace the prior (new information on where the target is).
    NewPrior,
}

/// A new prior: one Gaussian bump plus a uniform share, as in the mission file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriorMsg {
    /// Mean east, metres.
    pub x_m: f64,
    /// Mean north, metres.
    pub y_m: f64,
    /// Standard deviation, metres.
    pub sigma_m: f64,
    /// Share of the mass spread evenly, in [0, 1).
    #[serde(default)]
    pub uniform_weight: f64,
}

/// A command from a ground station.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandMsg {
    /// Unique per command (a resent command keeps its id): the vehicle applies each id once.
    pub id: u64,
    /// What it asks.
    pub kind: CommandKind,
    /// (confirm, reject) the alert's look.
    #[serde(default)]
    pub look: Option<u64>,
    /// (confirm, reject) the alert's cell, checked against the look's.
    #[serde(default)]
    pub cell: Option<u32>,
    /// (new-prior) the prior.
    #[serde(default)]
    pub prior: Option<PriorMsg>,
    /// When the ground issued it, milliseconds since the Unix epoch: an old one is refused.
    pub issued_unix_ms: u64,
    /// Who sent it (for the log).
    #[serde(default)]
    pub from: Option<String>,
}

impl CommandMsg {
    /// What the command asks, as the wire spells it.
    pub fn body(&self) -> CommandBody {
        CommandBody {
            kind: self.kind,
            look: self.look,
            cell: self.cell,
            prior: self.prior.clone(),
        }
    }
}

/// What a command asks, as the wire spells it: the kind and the fields it takes (a station's
/// page posts this; the station adds the id, the time and its name).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandBody {
    /// What it asks.
    pub kind: CommandKind,
    /// (confirm, reject) the alert's look.
    #[serde(default)]
    pub look: Option<u64>,
    /// (confirm, reject) the alert's cell.
    #[serde(default)]
    pub cell: Option<u32>,
    /// (new-prior) the prior.
    #[serde(default)]
    pub prior: Option<PriorMsg>,
}

impl TryFrom<&CommandBody> for GroundCommand {
    type Error = CommandError;

    /// The one reading of a wire command: each kind with exactly the fields it takes, and its
    /// numbers checked ([`GroundCommand::check`]; the grid's bounds are the vehicle's to check).
    fn try_from(b: &CommandBody) -> Result<GroundCommand, CommandError> {
        let kind = b.kind.name();
        let command = match b.kind {
            CommandKind::Confirm | CommandKind::Reject => {
                if b.prior.is_some() {
                    return Err(CommandError::Extra {
                        kind,
                        fields: "prior",
                    });
                }
                let (Some(look), Some(cell)) = (b.look, b.cell) else {
                    return Err(CommandError::Missing {
                        kind,
                        fields: "look` and `cell",
                    });
                };
                let verdict = if b.kind == CommandKind::Confirm {
                    Verdict::Confirmed
                } else {
                    Verdict::Rejected
                };
                GroundCommand::Verdict {
                    look,
                    cell,
                    verdict,
                }
            }
            CommandKind::Abort | CommandKind::ReturnHome => {
                if b.look.is_some() || b.cell.is_some() || b.prior.is_some() {
                    return Err(CommandError::Extra {
                        kind,
                        fields: "look`, `cell` or `prior",
                    });
                }
                GroundCommand::Stop {
                    home: b.kind == CommandKind::ReturnHome,
                }
            }
            CommandKind::NewPrior => {
                if b.look.is_some() || b.cell.is_some() {
                    return Err(CommandError::Extra {
                        kind,
                        fields: "look` or `cell",
                    });
                }
                let Some(p) = &b.prior else {
                    return Err(CommandError::Missing {
                        kind,
                        fields: "prior",
                    });
                };
                GroundCommand::NewPrior(PriorUpdate::from(p))
            }
        };
        command.check(None)?;
        Ok(command)
    }
}

impl TryFrom<&CommandMsg> for GroundCommand {
    type Error = CommandError;

    /// Reads the command's body (see [`CommandBody`]'s conversion).
    fn try_from(c: &CommandMsg) -> Result<GroundCommand, CommandError> {
        GroundCommand::try_from(&c.body())
    }
}

impl From<&PriorMsg> for PriorUpdate {
    fn from(p: &PriorMsg) -> PriorUpdate {
        PriorUpdate {
            x_m: p.x_m,
            y_m: p.y_m,
            sigma_m: p.sigma_m,
            uniform_weight: p.uniform_weight,
        }
    }
}

impl CommandKind {
    /// The kind as the wire spells it (`return-home`, …).
    pub fn name(self) -> &'static str {
        match self {
            CommandKind::Confirm => "confirm",
            CommandKind::Reject => "reject",
            CommandKind::Abort => "abort",
            CommandKind::ReturnHome => "return-home",
            CommandKind::NewPrior => "new-prior",
        }
    }
}

/// How the vehicle took a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReplyOutcome {
    /// Applied now.
    Applied,
    /// Applied before (a resent command): nothing changed now.
    Duplicate,
    /// Refused: nothing changed; `reason` says why.
    Refused,
}

/// The vehicle's answer to a command.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplyMsg {
    /// The vehicle.
    pub vehicle: String,
    /// The command's id (0 when the command could not be read at all).
    pub id: u64,
    /// How it was taken.
    pub outcome: ReplyOutcome,
    /// Why it was refused.
    pub reason: Option<String>,
}

/// What a [`FleetMsg`] carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FleetMsgKind {
    /// A look with its likelihood ratio.
    Look,
    /// A detection the ground team rejected: the cell is ruled out.
    Rejected,
    /// The target confirmed: the search is over for the fleet.
    Confirmed,
    /// The cells the vehicle plans to photograph next.
    Claim,
}

/// One vehicle's word to the others of its search, on `<prefix>/<vehicle>/fleet-obs` (an
/// observation, kept and answered again by the vehicle's `fleet-history` queryable) or
/// `<prefix>/<vehicle>/fleet-claim` (its claim): the JSON form of a [`messages::FleetRecord`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetMsg {
    /// The vehicle that made it.
    pub vehicle: String,
    /// The search's fingerprint, 16 hex digits (a JSON number cannot hold 64 bits exactly
    /// in a browser).
    pub search: String,
    /// What it carries.
    pub kind: FleetMsgKind,
    /// (observation) its place in the vehicle's sequence, from 1.
    #[serde(default)]
    pub seq: u64,
    /// (observation) the cell.
    #[serde(default)]
    pub cell: u32,
    /// (look) the likelihood ratio.
    #[serde(default)]
    pub ratio: Option<f64>,
    /// The sender's mission clock, seconds.
    pub time_s: f64,
    /// (claim) the claimed cells.
    #[serde(default)]
    pub cells: Vec<u32>,
}

/// Why a fleet message or record cannot cross between the ground link and the vehicle.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FleetMsgError {
    /// The vehicle id cannot name a vehicle.
    #[error(transparent)]
    Vehicle(#[from] messages::VehicleIdError),
    /// The search fingerprint is not 16 hex digits.
    #[error("fleet message from {vehicle}: search {search:?} is not 16 hex digits")]
    Search {
        /// The sender.
        vehicle: String,
        /// What it gave.
        search: String,
    },
    /// An observation's sequence is 0.
    #[error("fleet message {vehicle}#0: sequence numbers start at 1")]
    ZeroSequence {
        /// The sender.
        vehicle: String,
    },
    /// A look's ratio is missing, not finite or negative.
    #[error(
        "fleet message {vehicle}#{seq}: a look needs a finite likelihood ratio ≥ 0, got {ratio:?}"
    )]
    Ratio {
        /// The sender.
        vehicle: String,
        /// The observation.
        seq: u64,
        /// What it gave.
        ratio: Option<f64>,
    },
    /// A claim holds more cells than a record carries.
    #[error("fleet claim from {vehicle}: {cells} cells, at most {max}")]
    ClaimTooLong {
        /// The sender.
        vehicle: String,
        /// Cells given.
        cells: usize,
        /// [`messages::MAX_CLAIM_CELLS`].
        max: usize,
    },
    /// The record's kind does not travel between vehicles (a resend request) or is unknown.
    #[error("fleet record of kind {0} does not travel between vehicles")]
    Kind(u32),
}

impl TryFrom<&messages::FleetRecord> for FleetMsg {
    type Error = FleetMsgError;

    /// The wire form of a record the planner made.
    fn try_from(r: &messages::FleetRecord) -> Result<FleetMsg, FleetMsgError> {
        use messages::FleetKind;
        let kind = match FleetKind::from_raw(r.kind) {
            Some(FleetKind::Look) => FleetMsgKind::Look,
            Some(FleetKind::Rejected) => FleetMsgKind::Rejected,
            Some(FleetKind::Confirmed) => FleetMsgKind::Confirmed,
            Some(FleetKind::Claim) => FleetMsgKind::Claim,
            Some(FleetKind::Resend) | None => return Err(FleetMsgError::Kind(r.kind)),
        };
        let msg = FleetMsg {
            vehicle: r.vehicle(),
            search: format!("{:016x}", r.search),
            kind,
            seq: r.sequence,
            cell: r.cell,
            ratio: (kind == FleetMsgKind::Look).then_some(r.ratio),
            time_s: r.time_s,
            cells: if kind == FleetMsgKind::Claim {
                r.claim().to_vec()
            } else {
                Vec::new()
            },
        };
        msg.record().map(|_| msg)
    }
}

impl FleetMsg {
    /// The search fingerprint as a number.
    pub fn search_fingerprint(&self) -> Result<u64, FleetMsgError> {
        let bad = || FleetMsgError::Search {
            vehicle: self.vehicle.clone(),
            search: self.search.clone(),
        };
        if self.search.len() != 16 {
            return Err(bad());
        }
        u64::from_str_radix(&self.search, 16).map_err(|_| bad())
    }

    /// The checked record for the planner's `fleet-in` topic: a valid vehicle id and search,
    /// an observation's sequence from 1, a look's finite ratio ≥ 0, a claim that fits.
    pub fn record(&self) -> Result<messages::FleetRecord, FleetMsgError> {
        use messages::FleetKind;
        messages::validate_vehicle_id(&self.vehicle)?;
        let search = self.search_fingerprint()?;
        let vehicle = self.vehicle.clone();
        let kind = match self.kind {
            FleetMsgKind::Look => FleetKind::Look,
            FleetMsgKind::Rejected => FleetKind::Rejected,
            FleetMsgKind::Confirmed => FleetKind::Confirmed,
            FleetMsgKind::Claim => FleetKind::Claim,
        };
        let mut r = messages::FleetRecord::new(kind, &self.vehicle, search);
        r.time_s = self.time_s;
        if kind == FleetKind::Claim {
            if self.cells.len() > messages::MAX_CLAIM_CELLS {
                return Err(FleetMsgError::ClaimTooLong {
                    vehicle,
                    cells: self.cells.len(),
                    max: messages::MAX_CLAIM_CELLS,
                });
            }
            r.set_claim(&self.cells);
            return Ok(r);
        }
        if self.seq == 0 {
            return Err(FleetMsgError::ZeroSequence { vehicle });
        }
        r.sequence = self.seq;
        r.cell = self.cell;
        if kind == FleetKind::Look {
            match self.ratio {
                Some(x) if x.is_finite() && x >= 0.0 => r.ratio = x,
                ratio => {
                    return Err(FleetMsgError::Ratio {
                        vehicle,
                        seq: self.seq,
                        ratio,
                    });
                }
            }
        }
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fleet_records_cross_the_wire_and_back_and_bad_messages_are_named() {
        use messages::{FleetKind, FleetRecord};
        let mut look = FleetRecord::new(FleetKind::Look, "uav2", 0xdead_beef_0000_0001);
        (look.sequence, look.cell, look.ratio, look.time_s) = (7, 42, 0.125, 31.5);
        let msg = FleetMsg::try_from(&look).expect("a look");
        assert_eq!(msg.search, "deadbeef00000001");
        let json = serde_json::to_string(&msg).expect("json");
        let back: FleetMsg = serde_json::from_str(&json).expect("parsed");
        assert_eq!(back.record().expect("valid"), look);
        let mut claim = FleetRecord::new(FleetKind::Claim, "uav3", 5);
        claim.set_claim(&[3, 4, 5]);
        let msg = FleetMsg::try_from(&claim).expect("a claim");
        assert_eq!((msg.cells.as_slice(), msg.ratio), (&[3, 4, 5][..], None));
        let back = msg.record().expect("valid");
        assert_eq!(
            (back.kind, back.vehicle(), back.search, back.claim()),
            (claim.kind, claim.vehicle(), claim.search, claim.claim())
        );
        let resend = FleetRecord::new(FleetKind::Resend, "uav2", 5);
        assert_eq!(FleetMsg::try_from(&resend), Err(FleetMsgError::Kind(5)));
        let base = FleetMsg::try_from(&look).expect("a look");
        type Edit = fn(&mut FleetMsg);
        let cases: [(Edit, &str); 5] = [
            (
                |m| m.search = "xyz".into(),
                "search \"xyz\" is not 16 hex digits",
            ),
            (|m| m.seq = 0, "uav2#0: sequence numbers start at 1"),
            (
                |m| m.ratio = Some(f64::INFINITY),
                "uav2#7: a look needs a finite likelihood ratio",
            ),
            (
                |m| m.vehicle = "a b".into(),
                "vehicle id \"a b\" is not valid",
            ),
            (
                |m| {
                    m.kind = FleetMsgKind::Claim;
                    m.cells = vec![1; 17];
                },
                "17 cells, at most 16",
            ),
        ];
        for (edit, want) in cases {
            let mut m = base.clone();
            edit(&mut m);
            let e = m.record().expect_err("refused").to_string();
            assert!(e.contains(want), "{e}");
        }
        let unknown =
            r#"{"vehicle":"uav2","search":"0000000000000005","kind":"look","time_s":1,"extra":1}"#;
        assert!(serde_json::from_str::<FleetMsg>(unknown).is_err());
    }

    fn body(kind: CommandKind, look: Option<u64>, cell: Option<u32>, prior: bool) -> CommandBody {
        CommandBody {
            kind,
            look,
            cell,
            prior: prior.then_some(PriorMsg {
                x_m: 10.0,
                y_m: 20.0,
                sigma_m: 30.0,
                uniform_weight: 0.1,
            }),
        }
    }

    #[test]
    fn each_kind_reads_with_exactly_its_fields() {
        let read = |b: CommandBody| GroundCommand::try_from(&b);
        assert_eq!(
            read(body(CommandKind::Confirm, Some(3), Some(7), false)),
            Ok(GroundCommand::Verdict {
                look: 3,
                cell: 7,
                verdict: Verdict::Confirmed
            })
        );
        assert_eq!(
            read(body(CommandKind::ReturnHome, None, None, false)),
            Ok(GroundCommand::Stop { home: true })
        );
        assert!(matches!(
            read(body(CommandKind::NewPrior, None, None, true)),
            Ok(GroundCommand::NewPrior(p)) if p.sigma_m == 30.0
        ));
        assert!(matches!(
            read(body(CommandKind::Reject, Some(3), None, false)),
            Err(CommandError::Missing { kind: "reject", .. })
        ));
        assert!(matches!(
            read(body(CommandKind::Abort, Some(3), None, false)),
            Err(CommandError::Extra { kind: "abort", .. })
        ));
        assert!(matches!(
            read(body(CommandKind::NewPrior, None, None, false)),
            Err(CommandError::Missing {
                kind: "new-prior",
                ..
            })
        ));
        assert_eq!(
            read(body(CommandKind::Confirm, Some(0), Some(7), false)),
            Err(CommandError::LookZero)
        );
    }

    fn person(east_m: f64, lat_deg: f64) -> messages::PersonBox {
        messages::PersonBox {
            east_m,
            north_m: 20.0,
            latitude_deg: lat_deg,
            longitude_deg: 8.5,
            centre_x_px: 100.0,
            centre_y_px: 50.0,
            width_px: 20.0,
            height_px: 40.0,
            score: 0.8,
            reserved: 0,
        }
    }

    #[test]
    fn a_persons_ground_point_is_none_where_the_vehicle_wrote_nan() {
        let p = PersonMsg::from_box(&person(10.0, 47.1));
        assert_eq!(
            p.ground,
            Some(GroundPointMsg {
                east_m: 10.0,
                north_m: 20.0,
                lat_deg: Some(47.1),
                lon_deg: Some(8.5)
            })
        );
        assert_eq!(p.rect_px(), [90, 30, 20, 40]);
        let no_origin = PersonMsg::from_box(&person(10.0, f64::NAN)).ground;
        assert_eq!(
            no_origin.map(|g| (g.lat_deg, g.lon_deg)),
            Some((None, None))
        );
        assert_eq!(PersonMsg::from_box(&person(f64::NAN, 47.1)).ground, None);
        let mut d = messages::Detection {
            person_count: 2,
            ..messages::Detection::default()
        };
        d.persons[0] = person(1.0, 47.0);
        d.persons[1] = person(2.0, 47.0);
        d.persons[2] = person(3.0, 47.0);
        let east: Vec<f64> = persons_of(&d)
            .iter()
            .filter_map(|p| p.ground)
            .map(|g| g.east_m)
            .collect();
        assert_eq!(east, vec![1.0, 2.0], "only the valid entries");
    }

    /// An alert as a vehicle of the earlier version wrote it: no persons, no `seen`.
    const OLD_ALERT: &str = r#"{"vehicle":"uav1","look":4,"cell":8,"state":"open",
        "frame_sequence":5,"score":0.9,"class_index":1,"model":"m","tile":[0,0,8,8],
        "x_m":15.0,"y_m":25.0,"lat_deg":47.0,"lon_deg":8.0,"time_s":3.0,
        "jpeg_base64":null,"detected_unix_ns":1}"#;

    #[test]
    fn an_alert_without_persons_parses_and_sends_the_team_to_the_cell_centre() {
        let mut a: AlertMsg = serde_json::from_str(OLD_ALERT).expect("an older alert parses");
        assert!(a.persons.is_empty() && a.seen.is_none());
        let centre = a.team_point();
        assert_eq!((centre.east_m, centre.north_m), (15.0, 25.0));
        assert_eq!((centre.lat_deg, centre.lon_deg), (Some(47.0), Some(8.0)));
        a.seen = PersonMsg::from_box(&person(12.5, 47.2)).ground;
        a.persons = vec![PersonMsg::from_box(&person(12.5, 47.2))];
        let back: AlertMsg =
            serde_json::from_str(&serde_json::to_string(&a).expect("encodes")).expect("parses");
        assert_eq!(back, a);
        let seen = back.team_point();
        assert_eq!((seen.east_m, seen.lat_deg), (12.5, Some(47.2)));
    }

    #[test]
    fn a_message_with_more_persons_than_the_bound_is_refused() {
        let mut a: AlertMsg = serde_json::from_str(OLD_ALERT).expect("parses");
        a.persons = vec![PersonMsg::from_box(&person(1.0, 47.0)); MAX_PERSONS + 1];
        let text = serde_json::to_string(&a).expect("encodes");
        let e = serde_json::from_str::<AlertMsg>(&text).expect_err("too many persons");
        assert!(e.to_string().contains("at most"), "{e}");
        a.persons.truncate(MAX_PERSONS);
        let text = serde_json::to_string(&a).expect("encodes");
        assert!(serde_json::from_str::<AlertMsg>(&text).is_ok());
    }

    #[test]
    fn a_kinds_name_is_its_wire_spelling() {
        for kind in [
            CommandKind::Confirm,
            CommandKind::Reject,
            CommandKind::Abort,
            CommandKind::ReturnHome,
            CommandKind::NewPrior,
        ] {
            let wire = serde_json::to_value(kind).expect("a kind serializes");
            assert_eq!(wire.as_str(), Some(kind.name()));
        }
    }
}
